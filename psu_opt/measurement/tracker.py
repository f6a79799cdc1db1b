"""The laser tracker's measurement model: predicted target readings on the exact chain (Eq. 29-30).

A reading of datum target t at a pose is, in the tracker frame,

    r_m = R_t^T (O' + R_P (l_t + dl_t) - r_M)                                   (Eq. 29)

where O' and R_P come from the exact chain (the mechanism's, :mod:`psu_opt.mechanisms`) for the actuator readings
and the error vector, l_t is the nominal target position in O'-uvw, dl_t its catalog offset
(``lc_<t>_<x|y|z>``) and (R_t, r_M) the registration of the config. Orientation-only data (the
paper's Table 6) report the rotation fitted to the targets; without target offsets that is R_P.

The registration is taken as given: the base frame is defined by it (the gauge), so base-frame
errors are identified relative to the tracker set-up the config states. What each kind of data
makes of these predictions is :mod:`psu_opt.measurement.kinds`.
"""

from __future__ import annotations

import functools
import math

import casadi as cs
import numpy as np

from psu_opt.config import Config, Registration
from psu_opt.catalog import REGISTRATION_NAMES
from psu_opt.mechanisms import exact_chain
from psu_opt.mechanisms.interface import ExactChain
from psu_opt.numerics import MapCache
from psu_opt.rotation import matrix_from_euler_xyz, matrix_from_r9, numeric

# ---- frame fits ---------------------------------------------------------------------------------

def fit_rotation_np(nominal: np.ndarray, observed: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
    """Least-squares rotation (Kabsch) carrying (T, 3) ``nominal`` onto (N, T, 3) ``observed``.

    ``mask`` (N, T) drops missing points; each fit needs three non-collinear points. Returns
    (N, 3, 3).
    """
    obs = np.asarray(observed, dtype=float)
    m = np.ones(obs.shape[:2], dtype=bool) if mask is None else np.asarray(mask, dtype=bool)
    w = m[:, :, None].astype(float)
    cnt = w.sum(axis=1)
    c_obs = (obs * w).sum(axis=1) / cnt
    c_nom = (nominal[None] * w).sum(axis=1) / cnt
    A = np.einsum("nti,ntj->nij", (obs - c_obs[:, None]) * w, (nominal[None] - c_nom[:, None]) * w)
    U, _, Vt = np.linalg.svd(A)
    D = np.ones((len(obs), 3))
    D[:, 2] = np.sign(np.linalg.det(U @ Vt))
    return (U * D[:, None, :]) @ Vt


def orientation_noise_cov(targets_mm: np.ndarray, noise_std_mm: float) -> np.ndarray:
    """3x3 covariance (rad^2) of the fitted platform rotation, body axes, for isotropic target noise.

    To first order the fit's rotation error is (sum_t [c_t]x^T [c_t]x)^-1 sum_t c_t x n_t with c_t
    the targets about their centroid, so its covariance is sigma^2 (sum_t |c_t|^2 I - c_t c_t^T)^-1.
    """
    c = targets_mm - targets_mm.mean(axis=0)
    M = sum(np.dot(v, v) * np.eye(3) - np.outer(v, v) for v in c)
    return noise_std_mm ** 2 * np.linalg.inv(M)


def frame_fit_covariance(targets_mm: np.ndarray, reading_cov: np.ndarray) -> np.ndarray:
    """(..., 3, 3) covariance (rad^2, body axes) of the rotation that the least-squares frame fit
    (:func:`fit_rotation_np`, unweighted) finds from target readings whose (..., T, 3, 3)
    covariances ``reading_cov`` are given in the platform's body axes.

    To first order the fit's rotation error is delta = -A^-1 sum_t [c_t]x^T n_t, A = sum_t
    [c_t]x^T [c_t]x, c_t the targets about their centroid (the centroid's noise drops out), so its
    covariance is the sandwich A^-1 (sum_t [c_t]x^T C_t [c_t]x) A^-1; for C_t = sigma^2 I it is
    sigma^2 A^-1 (:func:`orientation_noise_cov`)."""
    c = targets_mm - targets_mm.mean(axis=0)
    X = np.array([[[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]] for v in c])
    A_inv = np.linalg.inv(np.einsum("tji,tjk->ik", X, X))
    middle = np.einsum("tji,...tjk,tkl->...il", X, np.asarray(reading_cov, dtype=float), X)
    return A_inv @ middle @ A_inv


def orientation_covariances(config: Config, d_mm: np.ndarray) -> np.ndarray:
    """(P, 3, 3) covariance (rad^2, body axes of the fitted frame) of the measured orientations of
    orientation-only data at actuator values ``d_mm`` (P, a): the frame fitted to the config's
    targets read with the tracker's noise (Sec. 6).

    - ``identification.orientation_noise_deg`` stated: sigma^2 I with that sigma (one number per
      axis: the orientations of another instrument, or the user's own figure);
    - else ``tracker.noise_std_mm``: sigma^2 A^-1 (:func:`orientation_noise_cov`), the same at every pose;
    - else the tracker's error model (``tracker.noise``): each target's covariance at the nominal
      machine's reading of it, turned into the fitted frame's axes, through :func:`frame_fit_covariance`.

    The measured-frame rotation (``frame_*``, small) is not applied to the axes."""
    P = len(np.atleast_2d(d_mm))
    given = config.identification.orientation_noise_deg
    if given is not None:
        return np.broadcast_to(math.radians(given) ** 2 * np.eye(3), (P, 3, 3)).copy()
    targets = config.tracker.targets_array()
    if config.tracker.noise is None:
        return np.broadcast_to(orientation_noise_cov(targets, config.tracker.noise_std_mm), (P, 3, 3)).copy()
    model = measurement_model(config)
    clean = model.predict(np.atleast_2d(d_mm), np.zeros(model.chain.n))[0]
    # A reading's noise n (tracker axes) is R_fit^T R_t n in the fitted frame's body axes; R = (R_fit^T R_t)^T.
    R = model.R_tracker.T @ model.frame_of_readings(clean)
    body = np.einsum("pji,ptjk,pkl->ptil", R, config.tracker.noise.covariances(clean), R)
    return frame_fit_covariance(targets, body)


def orientation_std_rad(config: Config) -> float:
    """The one sigma (rad, per axis) stated for orientation readings: the config's value, else the
    RMS per axis of the frame fit's covariance (sqrt(tr C / 3)) under ``tracker.noise_std_mm``.
    Orientation-only rows are whitened by :func:`orientation_covariances`, whose RMS per axis this
    is where the noise is isotropic."""
    given = config.identification.orientation_noise_deg
    if given is not None:
        return math.radians(given)
    cov = orientation_noise_cov(config.tracker.targets_array(), config.tracker.noise_std_mm)
    return float(np.sqrt(np.trace(cov) / 3.0))


# ---- the model ----------------------------------------------------------------------------------

#: Poses whose exact Jacobians are evaluated at once (:meth:`MeasurementModel.jacobians`).
JACOBIAN_CHUNK = 1024

class MeasurementModel:
    """Predicted tracker readings of one set-up, from the exact chain (Eq. 29).

    The set-up is the chain, the datum targets (nominal coordinates in O'-uvw, in the order of the
    chain's catalog) and the tracker registration.
    """

    def __init__(self, chain: ExactChain, targets_mm: np.ndarray, registration: Registration):
        self.chain = chain
        self.registration = registration
        cat = chain.catalog
        self.targets = np.asarray(targets_mm, dtype=float)
        self.n_targets = len(self.targets)
        self.R_tracker = registration.rotation_array()
        self.t_tracker = registration.translation_array()
        self.mapped = MapCache()
        #: Catalog indices of each target's offset (T, 3) and of the measured-frame rotation (3,; None
        #: where the mechanism's catalog has no measured frame, its data being target readings only).
        self.offset_index = np.array([[cat.index[f"lc_{t}_{ax}"] for ax in "xyz"] for t in cat.target_names])
        self.frame_index = (np.array([cat.index[f"frame_{ax}"] for ax in "abg"]) if "frame_a" in cat.index else None)
        #: Catalog indices of the registration correction (x, y, z, a, b, g).
        self.registration_index = np.array([cat.index[n] for n in REGISTRATION_NAMES])
        z = cs.SX.sym("z", chain.n_joints)
        eps = cs.SX.sym("eps", chain.n)
        r9, origin = chain.platform(z, eps)
        R = matrix_from_r9(r9)
        rx, ry, rz, ra, rb, rg = (eps[int(k)] for k in self.registration_index)
        R_reg, t_reg = matrix_from_euler_xyz(ra, rb, rg), cs.vertcat(rx, ry, rz)
        pts = []
        for t in range(self.n_targets):
            p_base = origin + R @ (cs.DM(self.targets[t]) + eps[self.offset_index[t].tolist()])
            # The base frame the readings refer to: the stated one, corrected by the registration entries.
            p_seen = R_reg @ p_base + t_reg
            pts.append(cs.DM(self.R_tracker.T) @ (p_seen - cs.DM(self.t_tracker)))
        readings = cs.vertcat(*pts)
        self.readings = cs.Function("target_readings", [z, eps], [readings, r9], ["z", "eps"],
                                    ["readings_mm", "R_rowmajor"])
        d = cs.SX.sym("d", chain.n_actuators)
        g = chain.residual(z, d, eps)
        # Implicit-function derivative of the readings: d(read)/d(eps) = P_e - P_z G_z^-1 G_e.
        self.sensitivities = cs.Function(
            "reading_sensitivities", [z, d, eps],
            [cs.jacobian(g, z), cs.jacobian(g, eps), cs.jacobian(readings, z), cs.jacobian(readings, eps),
             cs.jacobian(r9, z), cs.jacobian(r9, eps), r9],
            ["z", "d_mm", "eps"], ["G_z", "G_eps", "P_z", "P_eps", "R_z", "R_eps", "R_rowmajor"])
        for f in (self.readings, self.sensitivities):
            assert not f.has_free()

    def frame_rotation(self, eps: np.ndarray) -> np.ndarray:
        """R_F: the measured frame is the fitted target frame turned by Rx(a) Ry(b) Rz(g) (the identity
        for a catalog without a measured frame)."""
        if self.frame_index is None:
            return np.eye(3)
        return numeric.matrix_from_euler_xyz(*np.asarray(eps, dtype=float)[self.frame_index])

    def offset_tilt(self, eps: np.ndarray) -> np.ndarray:
        """R_off: the fixed tilt that the target offsets give the fitted frame (R_fit = R_P R_off)."""
        off = np.asarray(eps, dtype=float)[self.offset_index]
        return fit_rotation_np(self.targets, (self.targets + off)[None])[0]

    def predict(self, d_mm: np.ndarray, eps: np.ndarray, z0: np.ndarray | None = None,
                labels: list[str] | None = None, check: bool = True):
        """Readings (N, T, 3) in the tracker frame, platform rotations (N, 3, 3) and joints z (N, n_joints).

        A pose the exact chain cannot close raises :class:`InputError` (NaN rows with ``check=False``).
        """
        R, _, z = self.chain.pose(d_mm, eps, z0=z0, labels=labels, check=check)
        n = len(z)
        E = np.broadcast_to(np.asarray(eps, dtype=float), (n, self.chain.n))
        out = self.mapped(self.readings, n)(z.T, E.T)
        return np.asarray(out[0]).T.reshape(n, self.n_targets, 3), R, z

    def fitted_rotation(self, d_mm: np.ndarray, eps: np.ndarray, z0: np.ndarray | None = None,
                        labels: list[str] | None = None) -> np.ndarray:
        """(N, 3, 3) platform orientation as the tracker sees it: the frame fitted to the targets."""
        return self.frame_of_readings(self.predict(d_mm, eps, z0, labels)[0], eps)

    def base_from_readings(self, readings_mm: np.ndarray, eps: np.ndarray | None = None) -> np.ndarray:
        """(..., 3) tracker-frame points in the base frame: the stated registration, then the
        registration correction of ``eps`` undone (none without ``eps``)."""
        p = readings_mm @ self.R_tracker.T + self.t_tracker
        if eps is None:
            return p
        e = np.asarray(eps, dtype=float)[self.registration_index]
        if not np.any(e):
            return p
        return (p - e[:3]) @ numeric.matrix_from_euler_xyz(*e[3:])

    def frame_of_readings(self, readings_mm: np.ndarray, eps: np.ndarray | None = None) -> np.ndarray:
        """(N, 3, 3) rotation fitted to (N, T, 3) tracker-frame target readings, in the base frame
        (corrected by the registration entries of ``eps``, when given)."""
        return fit_rotation_np(self.targets, self.base_from_readings(readings_mm, eps))

    def origin_of_readings(self, readings_mm: np.ndarray, R_fitted: np.ndarray, eps: np.ndarray | None = None,
                           mask: np.ndarray | None = None) -> np.ndarray:
        """(N, 3) origin of the frame fitted to (N, T, 3) tracker-frame target readings, in the base
        frame: with the fit's rotation ``R_fitted`` (:meth:`frame_of_readings`), the point p with
        readings ~ p + R_fitted l_t (the centroids' difference; ``mask`` (N, T) drops missing ones)."""
        obs = self.base_from_readings(readings_mm, eps)
        m = np.ones(obs.shape[:2], dtype=bool) if mask is None else np.asarray(mask, dtype=bool)
        w = m[:, :, None].astype(float)
        cnt = w.sum(axis=1)
        c_obs = (obs * w).sum(axis=1) / cnt
        c_nom = (self.targets[None] * w).sum(axis=1) / cnt
        return c_obs - np.einsum("nij,nj->ni", np.asarray(R_fitted, dtype=float), c_nom)

    def offset_origin(self, eps: np.ndarray) -> np.ndarray:
        """c_off (3,) mm, platform frame: the origin of the frame fitted to the offset targets, whose
        rotation is :meth:`offset_tilt` (the fitted frame is (R_P R_off, O' + R_P c_off))."""
        off = np.asarray(eps, dtype=float)[self.offset_index]
        moved = self.targets + off
        return moved.mean(axis=0) - self.offset_tilt(eps) @ self.targets.mean(axis=0)

    def jacobians(self, z: np.ndarray, d_mm: np.ndarray, eps: np.ndarray):
        """Exact derivatives at closed poses w.r.t. eps: of the readings (N, 3T, n) and of the
        platform rotation's row-major entries (N, 9, n), implicit through the closure.

        In chunks of :data:`JACOBIAN_CHUNK` poses: the closure's own derivatives (joints by
        errors) are several times the result's size, and need not exist for every pose at once."""
        z, d_mm = np.asarray(z), np.asarray(d_mm)
        if len(z) <= JACOBIAN_CHUNK:
            return self._jacobians(z, d_mm, eps)
        parts = [self._jacobians(z[s:s + JACOBIAN_CHUNK], d_mm[s:s + JACOBIAN_CHUNK], eps)
                 for s in range(0, len(z), JACOBIAN_CHUNK)]
        return np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])

    def _jacobians(self, z: np.ndarray, d_mm: np.ndarray, eps: np.ndarray):
        n = len(z)
        E = np.broadcast_to(np.asarray(eps, dtype=float), (n, self.chain.n))
        outs = self.mapped(self.sensitivities, n)(z.T, np.asarray(d_mm).T, E.T)
        m = self.chain.n
        Gz, Ge, Pz, Pe, Rz, Re, _ = (np.asarray(o) for o in outs)
        j = self.chain.n_joints
        Gz = Gz.reshape(j, n, j).transpose(1, 0, 2)
        Ge = Ge.reshape(j, n, m).transpose(1, 0, 2)
        Pz = Pz.reshape(-1, n, j).transpose(1, 0, 2)
        Pe = Pe.reshape(-1, n, m).transpose(1, 0, 2)
        Rz = Rz.reshape(9, n, j).transpose(1, 0, 2)
        Re = Re.reshape(9, n, m).transpose(1, 0, 2)
        dz = -np.linalg.solve(Gz, Ge)
        return Pe + Pz @ dz, Re + Rz @ dz


@functools.lru_cache(maxsize=8)
def _model(chain: ExactChain, targets_mm: tuple, registration: Registration) -> MeasurementModel:
    return MeasurementModel(chain, np.array(targets_mm), registration)


def measurement_model(config: Config, registration: Registration | None = None) -> MeasurementModel:
    """The measurement model of a config's set-up, with ``registration`` in place of the config's.

    Cached on what it depends on: the chain (geometry, targets, workspace seeds), the target
    coordinates and the registration; never on noise or identification options.
    """
    reg = config.tracker.registration if registration is None else registration
    return _model(exact_chain(config), config.tracker.targets_mm, reg)
