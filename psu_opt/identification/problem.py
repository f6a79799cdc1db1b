"""One calibration problem: the data, the parameter set, the whitened residual and its Jacobians.

Residuals are in units of sigma (whitened), so every row weighs by its noise:

- target readings: r = (predicted - measured) / sigma_mm, three rows per reading (Eq. 29-30);
- orientation-only readings: r = vee(skew(R_meas^T R_pred)) / sigma_rad, three rows per pose, body
  axes (for small errors the rotation vector taking the measured frame to the predicted one);
- mixed data (Eq. 35): the target readings' rows, then the orientation rows of every pose.

Parameters are the catalog entries of the set, in internal units (mm, rad). Solvers work on
tolerance-scaled parameters x = eps / tolerance, so that the conditioning figures compare like
with like.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from psu_opt.config import Config
from psu_opt.exceptions import InputError
from psu_opt.config import ESTIMATED_REGISTRATION
from psu_opt.catalog import REGISTRATION_NAMES
from psu_opt.mechanisms import mechanism_of
from psu_opt.rotation import rot_np, skew_np, vee_np
from psu_opt.measurement import MixedMeasurements, Measurements, OrientationMeasurements, orientation_std_rad
from psu_opt.manipulator import ManipulatorModel


#: Gauge: the parameters fixed at 0, in this order and only where the data cannot tell them from
#: the registration, so that the base frame is defined. With ``translation``: C4 at its nominal
#: height (dh = 0), so the registration's z takes up the S joint's height; with ``full`` also the
#: first limb's rail, tangential position (dy01_1) and direction (da01_1, db01_1), which fix the
#: base frame's yaw and tilt.
GAUGE = {"fixed": (), "translation": ("dh",), "full": ("dh", "dy01_1", "da01_1", "db01_1")}


def identification_scales(cat, names: list[str]) -> np.ndarray:
    """Per-parameter scale in internal units: the tolerance, or the default of its unit
    (:meth:`psu_opt.catalog.Catalog.identification_scale`)."""
    return np.array([cat.identification_scale(n) * cat.entry(n).to_internal for n in names])


@dataclass
class Evaluation:
    """Residual (m,) in sigma units at one error vector, with the closed joints z (P, 18)."""

    r: np.ndarray
    z: np.ndarray
    R: np.ndarray


class CalibrationProblem:
    """Measurements + config + parameter set; evaluates residuals and Jacobians on the exact chain."""

    def __init__(self, config: Config, meas: Measurements, names: list[str] | None = None,
                 R_nominal: np.ndarray | None = None, held: ManipulatorModel | None = None):
        self.config = config
        self.meas = meas
        self.orientation = isinstance(meas, OrientationMeasurements)
        #: Eq. (35): target readings and each pose's measured orientation; both parts are seen.
        self.mixed = isinstance(meas, MixedMeasurements)
        #: The model the set's entries are identified against: the nominal one, or ``held``, whose
        #: errors stay as they are while the set is estimated on top (a new tracker station).
        self.start = ManipulatorModel.nominal(config) if held is None else held
        self._eps0 = None if held is None else held.eps
        self.model = self.start.measurement
        self.chain = self.model.chain
        cat = self.start.catalog
        spec = config.identification.parameters if names is None else names
        where = f"{config.source}: identification.parameters"
        names = cat.subset(spec, where=where)
        hidden = "lc_" if self.orientation else ("<none>" if self.mixed else "frame_")
        unseen = [n for n in names if n.startswith(hidden)]
        if unseen and not isinstance(spec, str):
            what = ("target offsets cannot be seen in orientation-only data" if hidden == "lc_" else
                    "the measured-frame rotation acts on orientation-only data only, not on target readings")
            raise InputError(f"{where}: {unseen[0]}: {what} ({meas.source}); leave it out")
        names = [n for n in names if not n.startswith(hidden)]
        listed = [n for n in names if n in REGISTRATION_NAMES]
        if listed and not isinstance(spec, str):
            raise InputError(f"{where}: {listed[0]}: the registration is estimated as "
                             "tracker.registration.estimate says (fixed, translation or full); leave it out")
        #: What is estimated of the registration, and the gauge that then defines the base frame.
        self.registration_estimate = "fixed" if self.orientation else config.tracker.registration_estimate
        self.gauge_preference = GAUGE[self.registration_estimate]
        names = [n for n in names if n not in REGISTRATION_NAMES] + list(ESTIMATED_REGISTRATION[self.registration_estimate])
        self.names = names
        self.index = np.array([cat.index[n] for n in names], dtype=int)
        self.tol = identification_scales(cat, names)
        self.user_scale = cat.scales(names)
        if not self.orientation:
            self.sigma = config.tracker.noise_std_mm
            Y, mask = meas.points_array(self.model.n_targets)
            self.Y, self.mask = Y, mask
            self.rows_per_pose = 3 * mask.sum(axis=1)
        else:
            self.sigma = orientation_std_rad(config)
            self.R_meas = self.start.kinematics.rotations(np.radians(meas.angles_deg))
            self.rows_per_pose = np.full(meas.n_poses, 3)
        if self.mixed:
            self.sigma_orientation = orientation_std_rad(config)
            self.R_meas = self.start.kinematics.rotations(np.radians(meas.angles_deg))
            self.rows_per_pose = self.rows_per_pose + 3
        self.m = int(self.rows_per_pose.sum())
        self.labels = [meas.pose_where(k) for k in range(meas.n_poses)]
        # Nominal rotations at the poses, when the caller knows them (else a forward solve).
        self._R_nominal = R_nominal

    # ---- parameters ---------------------------------------------------------------------------

    def full(self, eps_set: np.ndarray) -> np.ndarray:
        """Full catalog vector (internal units) with the set's entries at ``eps_set``."""
        out = np.zeros(self.chain.n) if self._eps0 is None else self._eps0.copy()
        out[self.index] = eps_set
        return out

    @property
    def R_nominal(self) -> np.ndarray:
        """(P, 3, 3) nominal forward solutions at the readings (seeds and the linear model)."""
        if self._R_nominal is None:
            self._R_nominal = self.start.kinematics.forward(self.meas.d_mm, self.labels)
        return self._R_nominal

    # ---- residuals ----------------------------------------------------------------------------

    def evaluate(self, eps_set: np.ndarray, z0: np.ndarray | None = None, check: bool = True) -> Evaluation:
        """Residual at ``eps_set``; with ``check=False`` a pose that does not close gives NaN rows."""
        eps = self.full(eps_set)
        if z0 is None:
            z0 = self.chain.nominal_joints(self.R_nominal)
        pts, R, z = self.model.predict(self.meas.d_mm, eps, z0=z0, labels=self.labels, check=check)
        # What orientation-only data see: the platform frame turned by the measured-frame rotation.
        R_seen = R @ self._frame(eps_set)[0] if self.orientation or self.mixed else R
        return Evaluation(self._residual(pts, R_seen), z, R_seen)

    def _frame(self, eps_set: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Measured-frame rotation R_F (Eq. in the catalog) and its body Jacobian (3, n_set)."""
        eps = self.full(eps_set)
        _, b, g = eps[self.model.frame_index]
        RF = self.model.frame_rotation(eps)
        J = np.zeros((3, len(self.names)))
        axes = {"frame_a": rot_np("z", g).T @ rot_np("y", b).T @ np.array([1.0, 0, 0]),
                "frame_b": rot_np("z", g).T @ np.array([0, 1.0, 0]), "frame_g": np.array([0, 0, 1.0])}
        for k, n in enumerate(self.names):
            if n in axes:
                J[:, k] = axes[n]
        return RF, J

    def _residual(self, pts: np.ndarray, R: np.ndarray) -> np.ndarray:
        if not self.orientation:
            r = ((pts - self.Y)[self.mask] / self.sigma).ravel()
            if not self.mixed:
                return r
            return np.concatenate([r, (vee_np(np.swapaxes(self.R_meas, 1, 2) @ R) / self.sigma_orientation).ravel()])
        M = np.swapaxes(self.R_meas, 1, 2) @ R
        return (vee_np(M) / self.sigma).ravel()

    def _orientation_rows(self, J_rot: np.ndarray, R: np.ndarray, sigma: float) -> np.ndarray:
        # vee(skew(R_meas^T R exp(w))) changes by sym(R_meas^T R) w to first order; at the solution
        # R_meas ~ R, so this is w itself up to the (tiny) residual rotation.
        M = np.swapaxes(self.R_meas, 1, 2) @ R
        A = 0.5 * (np.trace(M, axis1=1, axis2=2)[:, None, None] * np.eye(3) - np.swapaxes(M, 1, 2))
        return (A @ J_rot[:, :, self.index]).reshape(-1, len(self.index)) / sigma

    def _stack(self, J_read: np.ndarray, J_rot: np.ndarray, R: np.ndarray) -> np.ndarray:
        """Whitened (m, n_set) rows from per-pose reading (P, 3T, n) and body-rotation (P, 3, n) derivatives."""
        if not self.orientation:
            P, T = self.mask.shape
            J = J_read[:, :, self.index].reshape(P, T, 3, -1)
            rows = J[self.mask].reshape(-1, len(self.index)) / self.sigma
            if not self.mixed:
                return rows
            return np.vstack([rows, self._orientation_rows(J_rot, R, self.sigma_orientation)])
        return self._orientation_rows(J_rot, R, self.sigma)

    def jacobian(self, eps_set: np.ndarray, ev: Evaluation) -> np.ndarray:
        """Exact whitened Jacobian (m, n_set) at ``eps_set`` (internal units), implicit through closure."""
        J_read, J_rot = self.model.jacobians(ev.z, self.meas.d_mm, self.full(eps_set))
        if self.orientation or self.mixed:
            RF, JF = self._frame(eps_set)
            # Body rate of R_P R_F: R_F^T w_P + w_F.
            J_rot = RF.T @ J_rot
            J_rot[:, :, self.index] += JF
        return self._stack(J_read, J_rot, ev.R)

    def linear_jacobian(self) -> np.ndarray:
        """Whitened H (m, n_set) of the linear screw model at the nominal poses (Eq. 31-35).

        A target at R l_t moves by v + w x (R l_t) + R dl_t for the platform twist (v; w) = Jc eps.
        """
        R = self.R_nominal
        mech = mechanism_of(self.config)
        Jc = mech.linear_model(self.chain).jc(R)
        P = len(R)
        n = self.chain.n
        J_read = np.zeros((P, 3 * self.model.n_targets, n))
        Rt = self.model.R_tracker.T
        origin = mech.platform_origin(self.config.geometry, R)
        reg_t, reg_r = self.model.registration_index[:3], self.model.registration_index[3:]
        for t in range(self.model.n_targets):
            arm = R @ self.model.targets[t]
            cross = np.cross(arm[:, :, None], Jc[:, 3:, :], axis=1)
            dp = Jc[:, :3, :] - cross
            dp[:, :, self.model.offset_index[t]] += R
            # The registration moves the base frame: by (x, y, z), and by a small rotation w about
            # its origin, which moves a base point p by w x p.
            dp[:, :, reg_t] += np.eye(3)
            dp[:, :, reg_r] += -skew_np(origin + arm)
            J_read[:, 3 * t: 3 * t + 3, :] = Rt @ dp
        J_rot = np.swapaxes(R, 1, 2) @ Jc[:, 3:, :]
        J_rot[:, :, self.index] += self._frame(np.zeros(len(self.names)))[1]
        return self._stack(J_read, J_rot, R)
