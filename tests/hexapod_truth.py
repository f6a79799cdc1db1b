"""A simulated 6-UPS Gough-Stewart hexapod written from the textbook equations, independently of
psu_opt (nothing here imports psu_opt): the acceptance tests of issue 26 drive it as a lab machine
and compare psu_opt's calibration and compensation with it.

Conventions (the contract's): a pose is (px, py, pz) in mm and (rx, ry, rz) in rad with
R = Rz(rz) Ry(ry) Rx(rx); leg i reads d_i = |p + R P_i - B_i| - dl_i; the targets sit at
p + R (t_j + dt_j) in the base frame and the tracker reads them in its own frame,
p_tracker = Q^T (p_base - c) for the registration p_base = Q p_tracker + c. The pose a target
pose means is the frame fitted (least squares) to the targets' *nominal* coordinates t_j.

Besides the machine, :func:`fit` is an independent maximum-likelihood calibration of the same
51 parameters (Gauss-Newton on the readings with the implicit-function Jacobian of the forward
solve, minimum-norm steps in the six null directions): the best fit that the readings allow.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np


# ---- rotations --------------------------------------------------------------------------------

def _rx(a):
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.stack([np.stack([o, z, z], -1), np.stack([z, c, -s], -1), np.stack([z, s, c], -1)], -2)


def _ry(a):
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.stack([np.stack([c, z, s], -1), np.stack([z, o, z], -1), np.stack([-s, z, c], -1)], -2)


def _rz(a):
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.stack([np.stack([c, -s, z], -1), np.stack([s, c, z], -1), np.stack([z, z, o], -1)], -2)


def rotation(angles):
    """(..., 3) (rx, ry, rz) in rad -> (..., 3, 3) Rz(rz) @ Ry(ry) @ Rx(rx), as matrix products."""
    a = np.asarray(angles, dtype=float)
    return _rz(a[..., 2]) @ _ry(a[..., 1]) @ _rx(a[..., 0])


def rotation_derivatives(angles):
    """(..., 3, 3, 3): dR/drx, dR/dry, dR/drz stacked on axis -3."""
    a = np.asarray(angles, dtype=float)
    X, Y, Z = _rx(a[..., 0]), _ry(a[..., 1]), _rz(a[..., 2])
    h = np.pi / 2  # d/da R_k(a) = R_k(a + pi/2) with the axis row/column zeroed
    dX, dY, dZ = _rx(a[..., 0] + h), _ry(a[..., 1] + h), _rz(a[..., 2] + h)
    dX[..., 0, :] = 0.0
    dX[..., :, 0] = 0.0
    dY[..., 1, :] = 0.0
    dY[..., :, 1] = 0.0
    dZ[..., 2, :] = 0.0
    dZ[..., :, 2] = 0.0
    return np.stack([Z @ Y @ dX, Z @ dY @ X, dZ @ Y @ X], axis=-3)


def angles_of(R):
    """(..., 3, 3) -> (..., 3) (rx, ry, rz) with R = Rz Ry Rx, |ry| < 90 deg."""
    R = np.asarray(R, dtype=float)
    ry = np.arcsin(np.clip(-R[..., 2, 0], -1.0, 1.0))
    rx = np.arctan2(R[..., 2, 1], R[..., 2, 2])
    rz = np.arctan2(R[..., 1, 0], R[..., 0, 0])
    return np.stack([rx, ry, rz], axis=-1)


def geodesic_deg(R1, R2):
    """(...,) angle of R1^T R2 in degrees."""
    M = np.swapaxes(R1, -1, -2) @ R2
    s = np.linalg.norm(np.stack([M[..., 2, 1] - M[..., 1, 2], M[..., 0, 2] - M[..., 2, 0],
                                 M[..., 1, 0] - M[..., 0, 1]], axis=-1), axis=-1) / 2.0
    c = (np.trace(M, axis1=-2, axis2=-1) - 1.0) / 2.0
    return np.degrees(np.arctan2(s, c))  # atan2 keeps small angles to round-off (arccos does not)


def fit_frame(nominal, points):
    """Least-squares frame (R, p) with R @ nominal_j + p ~ points_j (Kabsch / SVD).

    nominal (k, 3) in the platform frame, points (..., k, 3) -> R (..., 3, 3), p (..., 3)."""
    t = np.asarray(nominal, dtype=float)
    y = np.asarray(points, dtype=float)
    tc, yc = t.mean(axis=0), y.mean(axis=-2)
    H = np.einsum("ki,...kj->...ij", t - tc, y - yc[..., None, :])  # sum (t - tc)(y - yc)^T
    U, _, Vt = np.linalg.svd(H)
    D = np.ones(H.shape[:-1])
    D[..., 2] = np.sign(np.linalg.det(np.swapaxes(Vt, -1, -2) @ np.swapaxes(U, -1, -2)))
    R = np.swapaxes(Vt, -1, -2) @ (D[..., :, None] * np.swapaxes(U, -1, -2))
    return R, yc - np.einsum("...ij,j->...i", R, tc)


# ---- the machine ------------------------------------------------------------------------------

#: Order of the 51 parameters of :meth:`Hexapod.params` (psu_opt's ``standard`` set, by meaning).
def parameter_names(target_names=("T1", "T2", "T3")):
    names = []
    for i in range(1, 7):
        names += [f"dB{i}_{a}" for a in "xyz"] + [f"dP{i}_{a}" for a in "xyz"] + [f"dl{i}"]
    for t in target_names:
        names += [f"lc_{t}_{a}" for a in "xyz"]
    return names


@dataclass(frozen=True)
class Hexapod:
    """A hexapod with nominal joints B, P (6, 3), targets t (k, 3) and its errors dB, dP (6, 3),
    dl (6,), dt (k, 3); the registration (Q, c) maps tracker to base coordinates."""

    B: np.ndarray
    P: np.ndarray
    targets: np.ndarray
    dB: np.ndarray
    dP: np.ndarray
    dl: np.ndarray
    dt: np.ndarray
    Q: np.ndarray
    c: np.ndarray

    @classmethod
    def nominal(cls, B, P, targets, Q=np.eye(3), c=np.zeros(3)):
        B, P, t = (np.array(v, dtype=float) for v in (B, P, targets))
        return cls(B, P, t, np.zeros((6, 3)), np.zeros((6, 3)), np.zeros(6), np.zeros_like(t),
                   np.array(Q, dtype=float), np.array(c, dtype=float))

    # the parameter vector, in the order of parameter_names()
    def params(self) -> np.ndarray:
        per_leg = np.concatenate([self.dB, self.dP, self.dl[:, None]], axis=1)
        return np.concatenate([per_leg.ravel(), self.dt.ravel()])

    def with_params(self, theta) -> "Hexapod":
        theta = np.asarray(theta, dtype=float)
        per_leg = theta[:42].reshape(6, 7)
        return replace(self, dB=per_leg[:, :3].copy(), dP=per_leg[:, 3:6].copy(), dl=per_leg[:, 6].copy(),
                       dt=theta[42:].reshape(-1, 3).copy())

    def with_random_errors(self, rng: np.random.Generator, tol_joint=0.1, tol_zero=0.5, tol_target=None):
        """Errors drawn uniformly within +/- the tolerances (mm); target offsets as the joints by default."""
        tol_target = tol_joint if tol_target is None else tol_target
        k = len(self.targets)
        return replace(self, dB=rng.uniform(-tol_joint, tol_joint, (6, 3)),
                       dP=rng.uniform(-tol_joint, tol_joint, (6, 3)), dl=rng.uniform(-tol_zero, tol_zero, 6),
                       dt=rng.uniform(-tol_target, tol_target, (k, 3)))

    # kinematics
    def legs(self, poses) -> np.ndarray:
        """(N, 6) leg vectors' lengths |p + R (P + dP) - (B + dB)| (true joint-to-joint lengths)."""
        x = np.atleast_2d(np.asarray(poses, dtype=float))
        R = rotation(x[:, 3:])
        q = x[:, None, :3] + np.einsum("nij,lj->nli", R, self.P + self.dP) - (self.B + self.dB)
        return np.linalg.norm(q, axis=2)

    def inverse(self, poses) -> np.ndarray:
        """(N, 6) encoder readings d_i = |p + R P_i - B_i| - dl_i at the platform poses."""
        return self.legs(poses) - self.dl

    def _residual_and_jacobian(self, x, d):
        R = rotation(x[:, 3:])
        dR = rotation_derivatives(x[:, 3:])  # (N, 3, 3, 3)
        Pe = self.P + self.dP
        q = x[:, None, :3] + np.einsum("nij,lj->nli", R, Pe) - (self.B + self.dB)
        L = np.linalg.norm(q, axis=2)
        n = q / L[..., None]
        J = np.empty(x.shape[:1] + (6, 6))
        J[:, :, :3] = n
        J[:, :, 3:] = np.einsum("nli,nkij,lj->nlk", n, dR, Pe)
        return L - self.dl - d, J

    def forward(self, d, seed, tol_mm=1e-12, max_iter=50) -> np.ndarray:
        """(N, 6) platform poses with the readings d (N, 6), Newton from ``seed`` (N, 6)."""
        d = np.atleast_2d(np.asarray(d, dtype=float))
        x = np.array(np.broadcast_to(seed, d.shape), dtype=float)
        for _ in range(max_iter):
            r, J = self._residual_and_jacobian(x, d)
            x = x - np.linalg.solve(J, r[..., None])[..., 0]
            if np.abs(r).max() < tol_mm:
                break
        r, _ = self._residual_and_jacobian(x, d)
        if np.abs(r).max() > 1e-9:
            raise RuntimeError(f"hexapod_truth: forward solve did not converge (residual {np.abs(r).max():.3g} mm)")
        return x

    def target_points(self, poses) -> np.ndarray:
        """(N, k, 3) true target positions in the base frame."""
        x = np.atleast_2d(np.asarray(poses, dtype=float))
        return x[:, None, :3] + np.einsum("nij,kj->nki", rotation(x[:, 3:]), self.targets + self.dt)

    def readings(self, poses, noise_mm=0.0, rng=None) -> np.ndarray:
        """(N, k, 3) tracker readings of the targets (tracker frame), plus N(0, noise^2) from ``rng``."""
        y = np.einsum("ji,nkj->nki", self.Q, self.target_points(poses) - self.c)
        if noise_mm:
            y = y + rng.normal(scale=noise_mm, size=y.shape)
        return y

    def target_frame(self, poses):
        """(R, p) of the frame fitted to the true targets against their nominal coordinates."""
        return fit_frame(self.targets, self.target_points(poses))

    def commands(self, target_poses) -> np.ndarray:
        """Exact compensation: the readings that put this machine's target frame at ``target_poses``."""
        x = np.atleast_2d(np.asarray(target_poses, dtype=float))
        R_o, p_o = fit_frame(self.targets, self.targets + self.dt)  # t + dt ~ R_o t + p_o
        R = rotation(x[:, 3:]) @ R_o.T
        p = x[:, :3] - R @ p_o
        return self.inverse(np.concatenate([p, angles_of(R)], axis=1))


def frame_errors(machine: Hexapod, d, seed, target_poses):
    """Drive ``machine`` with the commands d from ``seed``; position error (mm) of the fitted target
    frame's origin and its geodesic orientation error (deg) against ``target_poses``."""
    x = machine.forward(d, seed)
    R, p = machine.target_frame(x)
    R_t = rotation(np.asarray(target_poses)[:, 3:])
    return np.linalg.norm(p - np.asarray(target_poses)[:, :3], axis=1), geodesic_deg(R, R_t)


# ---- an independent maximum-likelihood calibration ----------------------------------------------

def reading_jacobian(machine: Hexapod, d, poses) -> np.ndarray:
    """(N, k, 3, 51) derivative of the readings w.r.t. the parameters, at the machine's poses with
    readings d: the forward solve's implicit-function derivative, then the targets' own."""
    x = np.atleast_2d(poses)
    N, k = len(x), len(machine.targets)
    R = rotation(x[:, 3:])
    Pe = machine.P + machine.dP
    q = x[:, None, :3] + np.einsum("nij,lj->nli", R, Pe) - (machine.B + machine.dB)
    n = q / np.linalg.norm(q, axis=2, keepdims=True)
    _, Jx = machine._residual_and_jacobian(x, d)
    # df_i/dtheta: dB_i -> -n_i, dP_i -> n_i^T R, dl_i -> -1
    F = np.zeros((N, 6, 51))
    nR = np.einsum("nli,nij->nlj", n, R)
    for i in range(6):
        F[:, i, 7 * i:7 * i + 3] = -n[:, i]
        F[:, i, 7 * i + 3:7 * i + 6] = nR[:, i]
        F[:, i, 7 * i + 6] = -1.0
    dx = -np.linalg.solve(Jx, F)  # (N, 6, 51): the pose's derivative
    dR = rotation_derivatives(x[:, 3:])
    te = machine.targets + machine.dt
    # target j: p + R te_j;  d/dx: [I, dR/da te_j], and R for dt_j
    G = np.zeros((N, k, 3, 51))
    for j in range(k):
        Jt = np.concatenate([np.broadcast_to(np.eye(3), (N, 3, 3)), np.einsum("naij,j->nia", dR, te[j])], axis=2)
        G[:, j] = Jt @ dx
        G[:, j, :, 42 + 3 * j:45 + 3 * j] += R
    return np.einsum("ji,nkja->nkia", machine.Q, G)


def fit(nominal: Hexapod, d, readings, seeds, iterations=20, rcond=1e-10):
    """Gauss-Newton from the nominal machine on the readings (N, k, 3) taken with encoder values d:
    the least-squares parameters (minimum-norm in the null directions) and the whitened
    Jacobian's singular values at the solution."""
    model = nominal
    theta = np.zeros(51)
    for _ in range(iterations):
        x = model.forward(d, seeds)
        r = (readings - model.readings(x)).ravel()
        J = reading_jacobian(model, d, x).reshape(-1, 51)
        step = np.linalg.lstsq(J, r, rcond=rcond)[0]
        theta = theta + step
        model = nominal.with_params(theta)
        if np.abs(step).max() < 1e-10:  # mm: the quadratic convergence's next step is round-off
            break
    x = model.forward(d, seeds)
    J = reading_jacobian(model, d, x).reshape(-1, 51)
    return model, J


# ---- the gauge: the same machine in another platform or base frame -------------------------------

def _rodrigues(w):
    t = np.linalg.norm(w)
    if t == 0.0:
        return np.eye(3)
    k = w / t
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + np.sin(t) * K + (1.0 - np.cos(t)) * K @ K


def platform_frame_moved(machine: Hexapod, S, a) -> Hexapod:
    """The same physical machine with its platform frame redefined: every platform point X
    (joints and targets, nominal plus error) gets the coordinates S X + a. Every reading at every
    encoder value is unchanged (the platform's pose changes with the frame)."""
    Pe, te = machine.P + machine.dP, machine.targets + machine.dt
    return replace(machine, dP=Pe @ S.T + a - machine.P, dt=te @ S.T + a - machine.targets)


def base_frame_moved(machine: Hexapod, b) -> Hexapod:
    """The same physical machine with its base frame translated: base coordinates X become X + b,
    the joints B + dB with them and the registration's translation c with them (readings unchanged)."""
    return replace(machine, dB=machine.dB + b, c=machine.c + b)


def in_platform_gauge(machine: Hexapod, zero_names) -> Hexapod:
    """The machine in the platform frame where the six named dP/lc components are 0 (exactly: a
    rigid motion of the platform frame, found by Newton on its six parameters)."""
    names = parameter_names([f"T{j + 1}" for j in range(len(machine.targets))])
    idx = [names.index(n) for n in zero_names]
    assert len(idx) == 6

    def residual(z):
        return platform_frame_moved(machine, _rodrigues(z[3:]), z[:3]).params()[idx]

    z = np.zeros(6)
    for _ in range(30):
        r = residual(z)
        if np.abs(r).max() < 1e-14:
            break
        J = np.column_stack([(residual(z + h) - residual(z - h)) / 2e-7 for h in np.eye(6) * 1e-7])
        z = z - np.linalg.solve(J, r)
    assert np.abs(residual(z)).max() < 1e-12, "hexapod_truth: the platform gauge did not converge"
    return platform_frame_moved(machine, _rodrigues(z[3:]), z[:3])
