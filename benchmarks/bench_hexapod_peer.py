"""The hexapod against the classic peer: calibration by inverse-kinematic residuals.

Run: python benchmarks/bench_hexapod_peer.py [--seeds 10] [--poses 60] [--held-out 100]

The peer (Zhuang, Yan & Masory 1998; Wampler, Hollerbach & Arai 1995), written here from the
leg equations and independent of psu_opt's internals:

1. Each calibration pose's target readings are referred to the base frame with the configured
   registration (p_base = R_tr y + t_tr), and the frame that carries the targets' *nominal*
   platform coordinates T_j onto them is fitted (Kabsch / SVD): (R_k, p_k). That frame is the pose,
   as everywhere in psu_opt.
2. The residual of leg i at pose k is the encoder reading minus the model's inverse kinematics at
   that pose, r_ki = d_ki - (|p_k + R_k (P_i + dP_i) - (B_i + dB_i)| - dl_i): 6 N residuals in the
   classic 42 parameters (dB, dP, dl), plus the registration correction (t_c, and R_c with
   ``full``) when the registration is estimated, whereupon the base joints are seen at
   R_c (B_i + dB_i) + t_c.
3. scipy.optimize.least_squares (Levenberg-Marquardt) with the exact, analytic Jacobian
   (rows -n^T R_k for dP_i, n^T R_c for dB_i, +1 for dl_i, n^T for t_c, n^T (dR_c/da) B_i' for R_c's
   angles; n the unit leg), from zero, to the step tolerance 1e-12. A solver status that is not a
   convergence is an error, never a result.

The gauge. In psu_opt's model the platform frame is the frame of the targets (their offsets lc_*
included), so the rigid motions dP_i = a + w x P_i with dT_j = a + w x T_j are six null directions,
and psu_opt fixes dependent entries. The peer has no target offsets: its pose is the frame fitted
to the nominal targets, which defines the platform frame by itself, and its dP_i are the joints in
*that* frame. So the platform-frame directions are not null for the peer, and nothing need be fixed
for them; the target offsets of the true machine are absorbed exactly (the fitted frame is a fixed
rigid transform (R_off, c_off) of the joints' frame, so the joints in it are
R_off^T (P_i + dP_i - c_off), a rigid motion of the P_i that dP represents). What the peer does
share with psu_opt is the base's gauge: with the registration estimated, a rigid motion of all B_i
cannot be told from the registration, and the peer fixes exactly psu_opt's gauge entries
(``Mechanism.gauge(config)[estimate]``: dB1 for ``translation``, three more with ``full``). With
the registration fixed the peer has no null direction at all. :func:`peer_calibrate` reports the
rank and condition of its Jacobian at the solution, and the benchmark prints them.

The case: configs/hexapod.yaml as configured (registration translation estimated, prior
``tolerance``, nonlinear fit); per seed the true machine has every ``standard`` entry (dB, dP, dl
and the target offsets lc_*) uniform within +/- its tolerance, the gauge entries at 0 and the stated
registration exact (so the true base frame is the one both fits' gauge defines); ``--poses`` uniform
workspace poses, tracker noise 0.015 mm (the config's) on every coordinate, simulated with
psu_opt's public ``simulate``. Both methods fit the same readings. psu_opt fits twice: as configured
and with ``prior: none`` (the peer has no prior).

Held-out accuracy: ``--held-out`` other workspace poses are commanded through each calibrated model
(psu_opt: ``psu_opt.compensation.commands``; the peer: its own inverse kinematics); the true machine
is driven with those commands by an independent forward solve written here (Newton on the six leg
equations of the true B_i + dB_i, P_i + dP_i, dl_i), its true targets T_j + lc_j are fitted with
their nominal coordinates, and that frame is compared with the commanded pose: the position error of
its origin (mm) and its geodesic orientation error (deg). Scored twice: in each model's own base
frame (the true targets' readings referred back with the model's registration, what a lab can check:
psu_opt.validation.measured_errors' notion), and in the true base frame (with the registration
estimated, a model's base frame is pinned by the gauge to base joint 1, whose height is the weakest
direction, so this one carries that uncertainty). The case runs with the registration as configured
and with it fixed. A diagnosis, not the classic method: the same peer with each pose's six residuals
whitened by their noise covariance through the pose fit (:func:`leg_whitening`), which tells whether
the weighting is what separates the two. Ratios peer / psu_opt per seed; the
interval is the 95 % t-interval of the mean log ratio (and a seeded bootstrap of it), exponentiated.
CPU: time.process_time of each fit (psu_opt: ``identify``; the peer: pose fits and
least_squares), after one untimed psu_opt fit that builds its CasADi functions (reported apart).

``figures()`` returns the rows of ``python -m benchmarks``.
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy import stats
from scipy.optimize import least_squares

CONFIG = Path(__file__).resolve().parents[1] / "configs" / "hexapod.yaml"
N_LEGS = 6
#: least_squares' tolerances for the peer: the step tolerance, and the cost and gradient ones at round-off.
PEER_XTOL, PEER_FTOL, PEER_GTOL = 1e-12, 1e-15, 1e-15


# ---- small geometry, NumPy, independent of psu_opt -------------------------------------------

def rot_zyx(angles: np.ndarray) -> np.ndarray:
    """(N, 3) (rx, ry, rz) rad -> (N, 3, 3) Rz(rz) Ry(ry) Rx(rx)."""
    a, b, c = np.atleast_2d(angles).T
    ca, sa, cb, sb, cc, sc = np.cos(a), np.sin(a), np.cos(b), np.sin(b), np.cos(c), np.sin(c)
    return np.stack([np.stack([cc * cb, cc * sb * sa - sc * ca, cc * sb * ca + sc * sa], -1),
                     np.stack([sc * cb, sc * sb * sa + cc * ca, sc * sb * ca - cc * sa], -1),
                     np.stack([-sb, cb * sa, cb * ca], -1)], -2)


def _rx(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def _ry(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def _rz(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


#: The generators: d/da Rx(a) = K_x Rx(a), and so on.
_KX = np.array([[0, 0, 0], [0, 0, -1], [0, 1, 0]], dtype=float)
_KY = np.array([[0, 0, 1], [0, 0, 0], [-1, 0, 0]], dtype=float)
_KZ = np.array([[0, -1, 0], [1, 0, 0], [0, 0, 0]], dtype=float)


def rot_xyz_and_derivatives(angles) -> tuple[np.ndarray, np.ndarray]:
    """R = Rx(a) Ry(b) Rz(g) (the peer's registration rotation) and (3, 3, 3) dR/d(a, b, g)."""
    a, b, g = angles
    X, Y, Z = _rx(a), _ry(b), _rz(g)
    return X @ Y @ Z, np.stack([_KX @ X @ Y @ Z, X @ _KY @ Y @ Z, X @ Y @ _KZ @ Z])


def kabsch(nominal: np.ndarray, observed: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The frames (R (N, 3, 3), p (N, 3)) that carry (T, 3) ``nominal`` points onto (N, T, 3)
    ``observed`` in the least-squares sense: observed ~ p + R nominal."""
    c_nom = nominal.mean(axis=0)
    c_obs = observed.mean(axis=1)
    H = np.einsum("nti,tj->nij", observed - c_obs[:, None], nominal - c_nom)
    U, _, Vt = np.linalg.svd(H)
    D = np.ones((len(observed), 3))
    D[:, 2] = np.sign(np.linalg.det(U @ Vt))
    R = (U * D[:, None, :]) @ Vt
    return R, c_obs - R @ c_nom


def geodesic_deg(Ra: np.ndarray, Rb: np.ndarray) -> np.ndarray:
    """(N,) angle of Ra^T Rb in degrees, from |Ra - Rb|_F = 2 sqrt(2) sin(angle / 2) (exact near 0,
    where the arccos of the trace is not)."""
    f = np.linalg.norm(Ra - Rb, axis=(1, 2)) / (2 * np.sqrt(2))
    return np.degrees(2 * np.arcsin(np.clip(f, 0.0, 1.0)))


def _rodrigues(w: np.ndarray) -> np.ndarray:
    """(N, 3) rotation vectors -> (N, 3, 3) rotations."""
    th = np.linalg.norm(w, axis=1)
    k = w / np.where(th > 0, th, 1.0)[:, None]
    K = np.zeros((len(w), 3, 3))
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -k[:, 2], k[:, 1], -k[:, 0]
    K = K - np.swapaxes(K, 1, 2)
    s, c = np.sin(th)[:, None, None], np.cos(th)[:, None, None]
    return np.eye(3) + s * K + (1 - c) * K @ K


# ---- the machines of the leg equations -------------------------------------------------------

@dataclass(frozen=True)
class LegMachine:
    """A hexapod of the leg equations: base joints B (6, 3), platform joints P (6, 3) in the
    platform frame, encoder zeros dl (6,): the true length of leg i is d_i + dl_i."""

    B: np.ndarray
    P: np.ndarray
    dl: np.ndarray

    def inverse(self, R: np.ndarray, p: np.ndarray) -> np.ndarray:
        """(N, 6) encoder commands that put the platform frame at (R (N, 3, 3), p (N, 3))."""
        u = p[:, None, :] + np.einsum("nij,lj->nli", R, self.P) - self.B
        return np.linalg.norm(u, axis=2) - self.dl

    def forward(self, d: np.ndarray, R0: np.ndarray, p0: np.ndarray, tol_mm: float = 1e-12,
                max_iter: int = 50) -> tuple[np.ndarray, np.ndarray]:
        """The platform frame reached with encoder readings d (N, 6): Newton on the six leg equations
        from (R0, p0), updating p += v and R <- exp(w) R. Not converging is an error."""
        R, p = R0.copy(), p0.copy()
        target = d + self.dl
        for _ in range(max_iter):
            arm = np.einsum("nij,lj->nli", R, self.P)
            u = p[:, None, :] + arm - self.B
            L = np.linalg.norm(u, axis=2)
            f = L - target
            if np.abs(f).max() < tol_mm:
                return R, p
            n = u / L[:, :, None]
            J = np.concatenate([n, np.cross(arm, n)], axis=2)
            step = np.linalg.solve(J, -f[:, :, None])[:, :, 0]
            p = p + step[:, :3]
            R = _rodrigues(step[:, 3:]) @ R
        raise RuntimeError(f"forward solve of the true machine did not converge (leg residual {np.abs(f).max():.3g} mm)")


# ---- the peer ------------------------------------------------------------------------------------

def peer_names(estimate: str) -> list[str]:
    """The peer's parameters in psu_opt's catalog order and names: per leg dB, dP, dl, then the
    registration correction (none, its translation, or all six)."""
    names = [n for i in range(1, N_LEGS + 1)
             for n in [f"dB{i}_x", f"dB{i}_y", f"dB{i}_z", f"dP{i}_x", f"dP{i}_y", f"dP{i}_z", f"dl{i}"]]
    reg = {"fixed": [], "translation": ["reg_x", "reg_y", "reg_z"],
           "full": ["reg_x", "reg_y", "reg_z", "reg_a", "reg_b", "reg_g"]}[estimate]
    return names + reg


@dataclass
class PeerFit:
    """The peer's calibrated machine (in the base frame its gauge defines), its estimates by name
    (mm; registration angles rad), and the solver's record."""

    machine: LegMachine
    values: dict[str, float]
    free: list[str]
    status: int
    message: str
    nfev: int
    njev: int
    cost: float
    rank: int
    condition: float
    poses: tuple[np.ndarray, np.ndarray]


def _unpack(theta: np.ndarray, free: list[str], names: list[str]) -> dict[str, float]:
    v = dict.fromkeys(names, 0.0)
    v.update(zip(free, theta.tolist()))
    return v


def measured_poses(targets_nominal: np.ndarray, readings_tracker: np.ndarray, R_tr: np.ndarray,
                   t_tr: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Step 1: (N, T, 3) tracker-frame readings -> the fitted frames (R_k, p_k) in the base frame of
    the configured registration."""
    return kabsch(targets_nominal, readings_tracker @ R_tr.T + t_tr)


def leg_whitening(B0: np.ndarray, P0: np.ndarray, targets_nominal: np.ndarray, readings_tracker: np.ndarray,
                  R_tr: np.ndarray, t_tr: np.ndarray, sigma_mm: float, h: float = 1e-4) -> np.ndarray:
    """(N, 6, 6) whitening of each pose's six leg residuals for the diagnosis ``peer, weighted``: the
    residuals' covariance from isotropic reading noise sigma through the pose fit and the nominal
    legs, C_k = sigma^2 A_k A_k^T with A_k = d lengths / d readings (central differences), and
    W_k = chol(C_k)^-1. Not the classic method: it asks what the peer loses by weighting the legs alike."""
    Y = np.asarray(readings_tracker, dtype=float)
    N, T, _ = Y.shape
    nominal = LegMachine(B0, P0, np.zeros(N_LEGS))
    A = np.zeros((N, N_LEGS, 3 * T))
    for k in range(3 * T):
        e = np.zeros((T, 3))
        e.flat[k] = h
        up = nominal.inverse(*measured_poses(targets_nominal, Y + e, R_tr, t_tr))
        dn = nominal.inverse(*measured_poses(targets_nominal, Y - e, R_tr, t_tr))
        A[:, :, k] = (up - dn) / (2 * h)
    C = sigma_mm ** 2 * A @ np.swapaxes(A, 1, 2)
    return np.linalg.inv(np.linalg.cholesky(C))


def peer_calibrate(B0: np.ndarray, P0: np.ndarray, targets_nominal: np.ndarray, readings_tracker: np.ndarray,
                   d_meas: np.ndarray, R_tr: np.ndarray, t_tr: np.ndarray, estimate: str = "fixed",
                   gauge: tuple[str, ...] = (), whiten: np.ndarray | None = None) -> PeerFit:
    """Calibrate by inverse-kinematic residuals (module docstring), holding the ``gauge`` entries at 0.

    ``readings_tracker`` (N, T, 3): every target at every pose, tracker frame; ``d_meas`` (N, 6).
    ``whiten`` (N, 6, 6), for the diagnosis only (the classic method has none): each pose's six
    residuals are multiplied by it (:func:`leg_whitening`)."""
    names = peer_names(estimate)
    free = [n for n in names if n not in gauge]
    col = {n: k for k, n in enumerate(free)}
    Rk, pk = measured_poses(targets_nominal, readings_tracker, R_tr, t_tr)
    N = len(d_meas)
    # Index arrays (6, 3) and (6,) of each leg's columns in theta (-1: held at 0).
    iB = np.array([[col.get(f"dB{i}_{ax}", -1) for ax in "xyz"] for i in range(1, N_LEGS + 1)])
    iP = np.array([[col.get(f"dP{i}_{ax}", -1) for ax in "xyz"] for i in range(1, N_LEGS + 1)])
    il = np.array([col.get(f"dl{i}", -1) for i in range(1, N_LEGS + 1)])
    it = np.array([col.get(f"reg_{ax}", -1) for ax in "xyz"])
    ia = np.array([col.get(f"reg_{ax}", -1) for ax in "abg"])

    def take(theta, idx):
        ext = np.append(theta, 0.0)
        return ext[idx]  # -1 picks the appended 0

    def parts(theta):
        B = B0 + take(theta, iB)
        P = P0 + take(theta, iP)
        dl = take(theta, il)
        Rc, dRc = rot_xyz_and_derivatives(take(theta, ia))
        tc = take(theta, it)
        Bs = B @ Rc.T + tc  # the base joints as the readings see them
        u = pk[:, None, :] + np.einsum("nij,lj->nli", Rk, P) - Bs
        L = np.linalg.norm(u, axis=2)
        return B, P, dl, Rc, dRc, u, L

    W = np.broadcast_to(np.eye(N_LEGS), (N, N_LEGS, N_LEGS)) if whiten is None else whiten

    def residual(theta):
        _, _, dl, _, _, _, L = parts(theta)
        return np.einsum("nij,nj->ni", W, d_meas - (L - dl)).ravel()

    def jacobian(theta):
        B, _, _, Rc, dRc, u, L = parts(theta)
        n = u / L[:, :, None]
        J = np.zeros((N, N_LEGS, len(free) + 1))  # the last column collects the held entries, dropped
        for i in range(N_LEGS):
            J[:, i, iP[i]] += -np.einsum("nj,nja->na", n[:, i], Rk)
            J[:, i, iB[i]] += (n[:, i] @ Rc)
            J[:, i, il[i]] += 1.0
            J[:, i, it] += n[:, i]
            J[:, i, ia] += np.einsum("nj,ajk,k->na", n[:, i], dRc, B[i])
        return (W @ J[:, :, :-1]).reshape(N * N_LEGS, len(free))

    sol = least_squares(residual, np.zeros(len(free)), jac=jacobian, method="lm", xtol=PEER_XTOL, ftol=PEER_FTOL,
                        gtol=PEER_GTOL)
    if sol.status <= 0:
        raise RuntimeError(f"peer: least_squares did not converge (status {sol.status}: {sol.message})")
    s = np.linalg.svd(jacobian(sol.x), compute_uv=False)
    B, P, dl, *_ = parts(sol.x)
    return PeerFit(LegMachine(B, P, dl), _unpack(sol.x, free, names), free, int(sol.status), str(sol.message),
                   int(sol.nfev), int(sol.njev or 0), float(2 * sol.cost), int(np.sum(s > 1e-10 * s[0])),
                   float(s[0] / s[-1]), (Rk, pk))


# ---- the case --------------------------------------------------------------------------------

def load_case():
    """(config, catalog, mechanism) of configs/hexapod.yaml."""
    from psu_opt.config import load_config
    from psu_opt.mechanisms import build_catalog, mechanism_of
    cfg = load_config(CONFIG)
    return cfg, build_catalog(cfg), mechanism_of(cfg)


def true_values(cfg, cat, mech, rng: np.random.Generator) -> dict[str, float]:
    """Every ``standard`` entry uniform within +/- its tolerance (catalog units; a target offset's is the
    catalog's identification scale), the gauge at 0."""
    gauge = set(mech.gauge(cfg)[cfg.tracker.registration_estimate])
    names = [n for n in cat.subset("standard") if n not in gauge]
    tol = np.array([cat.identification_scale(n) for n in names])
    return dict(zip(names, (tol * rng.uniform(-1.0, 1.0, len(names))).tolist()))


def true_machine(cfg, values: dict[str, float]) -> tuple[LegMachine, np.ndarray]:
    """The true machine of the leg equations and its true target positions (platform frame)."""
    B0, P0 = cfg.geometry.base_array(), cfg.geometry.platform_array()
    v = lambda n: values.get(n, 0.0)  # noqa: E731
    dB = np.array([[v(f"dB{i}_{ax}") for ax in "xyz"] for i in range(1, N_LEGS + 1)])
    dP = np.array([[v(f"dP{i}_{ax}") for ax in "xyz"] for i in range(1, N_LEGS + 1)])
    dl = np.array([v(f"dl{i}") for i in range(1, N_LEGS + 1)])
    T = cfg.tracker.targets_array() + np.array([[v(f"lc_{t}_{ax}") for ax in "xyz"] for t in cfg.tracker.target_names])
    return LegMachine(B0 + dB, P0 + dP, dl), T


def reached_targets(truth: LegMachine, T_true: np.ndarray, d: np.ndarray, R_aim: np.ndarray,
                    p_aim: np.ndarray) -> np.ndarray:
    """(N, T, 3) where the true machine's targets go with commands d, in the true base frame: the
    forward solve from the aim, then p + R (T_j + lc_j)."""
    R, p = truth.forward(d, R_aim, p_aim)
    return p[:, None, :] + np.einsum("nij,tj->nti", R, T_true)


def accuracy(R_aim, p_aim, R_got, p_got) -> dict[str, float]:
    e = np.linalg.norm(p_got - p_aim, axis=1)
    a = geodesic_deg(R_aim, R_got)
    return {"pos_rms": float(np.sqrt(np.mean(e ** 2))), "pos_max": float(e.max()),
            "rot_rms": float(np.sqrt(np.mean(a ** 2))), "rot_max": float(a.max())}


def peer_base_from_seen(fit: PeerFit, points: np.ndarray) -> np.ndarray:
    """Points of the configured registration's base frame (the readings' ``seen`` frame) in the
    peer's base frame: R_c^T (q - t_c)."""
    v = fit.values
    tc = np.array([v.get(f"reg_{ax}", 0.0) for ax in "xyz"])
    Rc = rot_xyz_and_derivatives([v.get(f"reg_{ax}", 0.0) for ax in "abg"])[0]
    return (points - tc) @ Rc


def run_seed(cfg, cat, mech, seed: int, n_poses: int, n_held: int) -> dict:
    """One seed: simulate, fit both ways and the peer, and score each on held-out poses, in the true
    base frame and in each model's own (its registration applied to the true targets' readings)."""
    from psu_opt.compensation import commands
    from psu_opt.identification import identify
    from psu_opt.manipulator import ManipulatorModel
    from psu_opt.mechanisms import nominal_kinematics
    from psu_opt.measurement import simulate

    r_truth, r_poses, r_noise, r_held = (np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(4))
    values = true_values(cfg, cat, mech, r_truth)
    x = mech.sample_poses(cfg.workspace, n_poses, r_poses)
    x_held = mech.sample_poses(cfg.workspace, n_held, r_held)
    d_cmd = nominal_kinematics(cfg).inverse_poses(x)
    meas = simulate(cfg, d_cmd, cat.vector(values), r_noise)
    readings, mask = meas.points_array(len(cfg.tracker.target_names))
    assert mask.all()

    fits, cpu = {}, {}
    none_cfg = dataclasses.replace(cfg, identification=dataclasses.replace(cfg.identification, prior="none"))
    for label, c in (("psu_opt", cfg), ("psu_opt_prior_none", none_cfg)):
        t = time.process_time()
        res = identify(c, meas)
        cpu[label] = time.process_time() - t
        if not res.solver.success:
            raise RuntimeError(f"seed {seed}: psu_opt's fit ({label}) did not converge: {res.solver.status}")
        fits[label] = res
    reg = cfg.tracker.registration
    estimate = cfg.tracker.registration_estimate
    t = time.process_time()
    peer = peer_calibrate(cfg.geometry.base_array(), cfg.geometry.platform_array(), cfg.tracker.targets_array(),
                          readings, meas.d_mm, reg.rotation_array(), reg.translation_array(), estimate,
                          tuple(mech.gauge(cfg)[estimate]))
    cpu["peer"] = time.process_time() - t
    W = leg_whitening(cfg.geometry.base_array(), cfg.geometry.platform_array(), cfg.tracker.targets_array(),
                      readings, reg.rotation_array(), reg.translation_array(), cfg.tracker.noise_std_mm)
    weighted = peer_calibrate(cfg.geometry.base_array(), cfg.geometry.platform_array(), cfg.tracker.targets_array(),
                              readings, meas.d_mm, reg.rotation_array(), reg.translation_array(), estimate,
                              tuple(mech.gauge(cfg)[estimate]), whiten=W)

    truth, T_true = true_machine(cfg, values)
    T_nom = cfg.tracker.targets_array()
    R_aim, p_aim = rot_zyx(x_held[:, 3:]), x_held[:, :3].copy()
    out = {"seed": seed, "cpu": cpu, "peer": peer, "true": {}, "own": {},
           "iterations": {k: f.solver.iterations for k, f in fits.items()}}
    # Each method's commands, and how it refers the true targets' readings to its base frame (the
    # truth's registration is the stated one, so the seen frame is the true base frame).
    runs = {"nominal": (commands(ManipulatorModel.nominal(cfg), x_held), lambda q: q),
            "peer": (peer.machine.inverse(R_aim, p_aim), lambda q: peer_base_from_seen(peer, q)),
            "peer_weighted": (weighted.machine.inverse(R_aim, p_aim), lambda q: peer_base_from_seen(weighted, q))}
    R_tr, t_tr = reg.rotation_array(), reg.translation_array()
    for k, f in fits.items():
        runs[k] = (commands(f.model, x_held),
                   lambda q, m=f.model: m.measurement.base_from_readings((q - t_tr) @ R_tr, m.eps))
    for k, (d, own_frame) in runs.items():
        q = reached_targets(truth, T_true, d, R_aim, p_aim)
        out["true"][k] = accuracy(R_aim, p_aim, *kabsch(T_nom, q))
        out["own"][k] = accuracy(R_aim, p_aim, *kabsch(T_nom, own_frame(q)))
    return out


def log_ratio_interval(ratios: np.ndarray, rng: np.random.Generator, n_boot: int = 20000) -> dict[str, float]:
    """Geometric mean of ``ratios`` with the 95 % t-interval of the mean log ratio and a bootstrap
    percentile interval of it, all exponentiated."""
    lr = np.log(ratios)
    m, se = lr.mean(), lr.std(ddof=1) / np.sqrt(len(lr))
    t = stats.t.ppf(0.975, len(lr) - 1)
    boot = lr[rng.integers(0, len(lr), (n_boot, len(lr)))].mean(axis=1)
    lo_b, hi_b = np.percentile(boot, [2.5, 97.5])
    return {"gmean": float(np.exp(m)), "t_lo": float(np.exp(m - t * se)), "t_hi": float(np.exp(m + t * se)),
            "b_lo": float(np.exp(lo_b)), "b_hi": float(np.exp(hi_b)), "above": int(np.sum(ratios > 1)),
            "n": len(ratios)}


def _compare(what: str, iv: dict[str, float]) -> str:
    """A sentence on a peer / psu_opt ratio, from its interval."""
    text = (f"{what}: peer / psu_opt {iv['gmean']:.3f} (95 % t-interval {iv['t_lo']:.3f} to {iv['t_hi']:.3f}; "
            f"bootstrap {iv['b_lo']:.3f} to {iv['b_hi']:.3f}; above 1 in {iv['above']} of {iv['n']} seeds)")
    if iv["t_lo"] > 1:
        return text + ": psu_opt is more accurate."
    if iv["t_hi"] < 1:
        return text + ": the peer is more accurate."
    return text + ": the interval contains 1, so these seeds do not tell the two apart."


WHY = {
    "peer_better": (
        "Why the peer can do as well here: it does not estimate the target offsets, but it needs not -- its pose "
        "is the frame fitted to the nominal targets, a fixed rigid transform of the joints' frame, so its dP_i "
        "absorb the offsets exactly; and with tolerance-sized errors both models are exact, so what is left "
        "between them is how each weights the same noise."),
    "weighting": (
        "psu_opt fits the target readings themselves with their noise (maximum likelihood on the exact chain); the "
        "peer treats each fitted pose as exact and fits the leg residuals unweighted, although the pose-fit noise "
        "enters all six legs of a pose together (correlated, with the leg Jacobian's spread), which costs it "
        "efficiency."),
}


FRAMES = {"own": "in each model's own base frame (its registration applied to the true targets' readings: what a "
                 "lab can check)",
          "true": "in the true base frame"}


def accuracy_lines(results: list[dict], frame: str, rng: np.random.Generator) -> tuple[list[str], dict]:
    """The accuracy lines of one scoring frame, and the intervals of the ratios."""
    lines = [f"held-out accuracy {FRAMES[frame]}:"]
    for m in ("nominal", "peer", "peer_weighted", "psu_opt", "psu_opt_prior_none"):
        a = {k: np.array([r[frame][m][k] for r in results]) for k in ("pos_rms", "pos_max", "rot_rms", "rot_max")}
        lines.append(f"  {m:18s}: O' position error RMS {np.mean(a['pos_rms']) * 1e3:.2f} um (mean over seeds; "
                     f"{a['pos_rms'].min() * 1e3:.2f} to {a['pos_rms'].max() * 1e3:.2f}), max {a['pos_max'].max() * 1e3:.2f} um; "
                     f"orientation RMS {np.mean(a['rot_rms']):.3g} deg, max {a['rot_max'].max():.3g} deg")
    ivs = {}
    for ref in ("psu_opt", "psu_opt_prior_none"):
        for key, what in (("pos_rms", "position RMS"), ("rot_rms", "orientation RMS"), ("pos_max", "position max")):
            ratios = np.array([r[frame]["peer"][key] / r[frame][ref][key] for r in results])
            ivs[ref, key] = log_ratio_interval(ratios, rng)
            lines.append("  " + _compare(f"{what}, against {ref}", ivs[ref, key]))
    for key, what in (("pos_rms", "position RMS"), ("rot_rms", "orientation RMS")):
        ratios = np.array([r[frame]["peer_weighted"][key] / r[frame]["psu_opt_prior_none"][key] for r in results])
        ivs["weighted", key] = log_ratio_interval(ratios, rng)
        lines.append("  " + _compare(f"diagnosis, {what}: the peer weighted by its legs' noise covariance, against "
                                     "psu_opt_prior_none", ivs["weighted", key]).replace("peer / psu_opt", "ratio"))
    return lines, ivs


def report(results: list[dict], cold_s: float, rng: np.random.Generator) -> list[str]:
    """The printed lines, every comparison generated from the numbers."""
    lines = []
    ivs = {}
    for frame in ("own", "true"):
        more, ivs[frame] = accuracy_lines(results, frame, rng)
        lines += more
    refs, keys = ("psu_opt", "psu_opt_prior_none"), ("pos_rms", "rot_rms")
    own = ivs["own"]
    if any(own[r, k]["t_hi"] < 1 for r in refs for k in keys) or all(
            own[r, k]["t_lo"] <= 1 <= own[r, k]["t_hi"] for r in refs for k in keys):
        lines.append(WHY["peer_better"])
    if any(own[r, k]["t_lo"] > 1 for r in refs for k in keys):
        lines.append(WHY["weighting"])
        w = [own["weighted", k] for k in keys]
        if all(iv["t_lo"] <= 1 <= iv["t_hi"] or abs(np.log(iv["gmean"])) < 0.1 for iv in w):
            lines.append(f"The diagnosis bears this out: weighted by that covariance, the same peer is within "
                         f"{max(abs(iv['gmean'] - 1) for iv in w) * 100:.1f} % of psu_opt without prior (ratios "
                         f"{w[0]['gmean']:.3f} in position, {w[1]['gmean']:.3f} in orientation).")
        else:
            lines.append(f"Weighting alone does not close the gap: weighted by that covariance the peer's ratios to "
                         f"psu_opt without prior are still {w[0]['gmean']:.3f} (position) and {w[1]['gmean']:.3f} "
                         "(orientation).")
    true, est = ivs["true"], results[0]["estimate"]
    spread = {m: np.mean([r["true"][m]["pos_rms"] / r["own"][m]["pos_rms"] for r in results])
              for m in ("peer", "psu_opt", "psu_opt_prior_none")}
    if est != "fixed" and max(spread.values()) > 2:
        worst = max(spread, key=spread.get)
        lines.append(
            f"In the true base frame the position errors are larger than in the models' own (by {spread[worst]:.3g}x "
            f"on average for {worst}): with the registration estimated ('{est}'), the base frame is pinned by the gauge "
            f"to base joint 1, whose height trades against its leg zero (the weakest direction), so a model's base frame "
            f"is itself uncertain by that; the tolerance prior narrows it"
            + (" (psu_opt as configured is the more accurate there)." if true["psu_opt", "pos_rms"]["t_lo"] > 1 else "."))
    peer = [r["peer"] for r in results]
    lines.append(f"peer: {len(peer[0].free)} free parameters, Jacobian rank at the solution "
                 f"{min(p.rank for p in peer)} to {max(p.rank for p in peer)} of {len(peer[0].free)}, condition "
                 f"{min(p.condition for p in peer):.3g} to {max(p.condition for p in peer):.3g}; least_squares status "
                 f"{sorted({p.status for p in peer})}, {np.mean([p.nfev for p in peer]):.1f} residual and "
                 f"{np.mean([p.njev for p in peer]):.1f} Jacobian evaluations per fit")
    cpu = {k: np.array([r["cpu"][k] for r in results]) for k in ("peer", "psu_opt", "psu_opt_prior_none")}
    for ref in refs:
        ratio = cpu["peer"] / cpu[ref]
        faster = "the peer is faster" if np.median(ratio) < 1 else "psu_opt is faster"
        lines.append(f"CPU per fit: peer median {np.median(cpu['peer']) * 1e3:.1f} ms, {ref} median "
                     f"{np.median(cpu[ref]) * 1e3:.1f} ms (iterations {sorted({r['iterations'][ref] for r in results})}); "
                     f"peer / {ref} median {np.median(ratio):.3f} (range {ratio.min():.3f} to {ratio.max():.3f}): {faster}")
    lines.append(f"psu_opt's first fit in this process, CasADi functions built (not in the figures above): {cold_s:.2f} s CPU")
    return lines


def with_estimate(cfg, estimate: str):
    """The config with ``tracker.registration.estimate`` replaced."""
    return dataclasses.replace(cfg, tracker=dataclasses.replace(cfg.tracker, registration_estimate=estimate))


def figures(seeds: int = 10, poses: int = 60, held_out: int = 100,
            estimates: tuple[str, ...] = ("configured", "fixed")) -> list[tuple[str, float, dict]]:
    """[(figure, ours in s, {peer: s})] for the benchmark table; prints the accuracy report, per
    registration estimate (``configured``: the config's)."""
    cfg0, cat, mech = load_case()
    rows = []
    for estimate in estimates:
        cfg = cfg0 if estimate == "configured" else with_estimate(cfg0, estimate)
        t = time.process_time()
        run_seed(cfg, cat, mech, 10_000, poses, 5)  # untimed: builds psu_opt's CasADi functions
        cold = time.process_time() - t
        results = [run_seed(cfg, cat, mech, s, poses, held_out) for s in range(seeds)]
        for r in results:
            r["estimate"] = cfg.tracker.registration_estimate
        print(f"\ncase: configs/hexapod.yaml, {poses} calibration poses x {len(cfg.tracker.target_names)} targets, "
              f"{held_out} held-out poses, noise {cfg.tracker.noise_std_mm} mm, registration estimate "
              f"'{cfg.tracker.registration_estimate}'" + (" (as configured)" if estimate == "configured" else "")
              + f", psu_opt method '{cfg.identification.method}', prior '{cfg.identification.prior}' (and 'none'), "
              f"seeds 0 to {seeds - 1}")
        for line in report(results, cold, np.random.default_rng(20260)):
            print(line)
        cpu = {k: float(np.median([r["cpu"][k] for r in results])) for k in ("peer", "psu_opt", "psu_opt_prior_none")}
        tag = f"{poses} poses, registration {cfg.tracker.registration_estimate}"
        rows += [(f"hexapod calibration ({tag}), psu_opt identify, CPU median of {seeds}", cpu["psu_opt"],
                  {"IK-residual peer, scipy lm, exact Jacobian": cpu["peer"]}),
                 (f"hexapod calibration ({tag}), psu_opt identify prior none, CPU median", cpu["psu_opt_prior_none"],
                  {"IK-residual peer, scipy lm, exact Jacobian": cpu["peer"]})]
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--poses", type=int, default=60)
    ap.add_argument("--held-out", type=int, default=100)
    ap.add_argument("--estimate", choices=("configured", "fixed", "translation", "full"), action="append",
                    help="registration estimate of the case (repeatable; default: configured and fixed)")
    args = ap.parse_args()
    from threadpoolctl import threadpool_limits
    with threadpool_limits(1):
        figures(args.seeds, args.poses, args.held_out, tuple(args.estimate or ("configured", "fixed")))


if __name__ == "__main__":
    main()
