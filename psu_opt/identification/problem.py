"""One calibration problem: the data, the parameter set, the whitened residual and its Jacobians.

Residuals are in units of sigma (whitened), so every row weighs by its noise; the measurement
kind of the data writes them (:mod:`psu_opt.measurement.kinds`), once, as a CasADi Function per
pose that is mapped over the poses here and put in the NLP by :mod:`.nonlinear`:

- target readings: r = L^-1 (predicted - measured), three rows per reading (Eq. 29-30);
- orientation-only readings: r = L^-1 vee(skew(R_meas^T R_pred)), three rows per pose, body
  axes (for small errors the rotation vector taking the measured frame to the predicted one);
- mixed data (Eq. 35): the target readings' rows, then the orientation rows of every pose;

with L L^T the covariance of the reading (sigma^2 I today). Its Jacobian is the kind's Function
differentiated in the predictions, chained with the exact derivatives of the readings and the
rotation through the closure.

Parameters are the catalog entries of the set, in internal units (mm, rad). Solvers work on
tolerance-scaled parameters x = eps / tolerance, so that the conditioning figures compare like
with like.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import casadi as cs
import numpy as np

from psu_opt.config import ESTIMATED_REGISTRATION, Config
from psu_opt.catalog import REGISTRATION_NAMES
from psu_opt.exceptions import InputError
from psu_opt.mechanisms import mechanism_of
from psu_opt.mechanisms.interface import PoseFrames
from psu_opt.rotation import skew_np
from psu_opt.measurement import MeasurementKind, MeasurementModel, Measurements, ReadingBlocks, whiten_np
from psu_opt.manipulator import ManipulatorModel



def identification_scales(cat, names: list[str]) -> np.ndarray:
    """Per-parameter scale in internal units: the tolerance, or the default of its unit
    (:meth:`psu_opt.catalog.Catalog.identification_scale`)."""
    return np.array([cat.identification_scale(n) * cat.entry(n).to_internal for n in names])


@functools.lru_cache(maxsize=16)
def error_sensitivities(kind: MeasurementKind, model: MeasurementModel) -> cs.Function:
    """The derivatives of the kind's errors of one pose (before whitening, which is linear) in the
    predicted readings, the predicted rotation's row-major entries and the error vector: the first
    links of Gauss-Newton's chain rule."""
    f = kind.error(model)
    ins = f.sx_in()
    e = f(*ins)
    g = cs.Function(f"{f.name()}_sensitivities", ins, [cs.jacobian(e, ins[0]), cs.jacobian(e, ins[1]),
                                                       cs.jacobian(e, ins[2])],
                    f.name_in(), ["e_readings", "e_R", "e_eps"])
    assert not g.has_free()
    return g


@dataclass
class Evaluation:
    """Residual (m,) in sigma units at one error vector, with the closed joints z (P, 18), the
    predicted readings (P, 3T) and platform rotations (P, 3, 3) it was computed from."""

    r: np.ndarray
    z: np.ndarray
    R: np.ndarray
    readings: np.ndarray | None = None


class CalibrationProblem:
    """Measurements + config + parameter set; evaluates residuals and Jacobians on the exact chain."""

    def __init__(self, config: Config, meas: Measurements, names: list[str] | None = None,
                 R_nominal: np.ndarray | None = None, held: ManipulatorModel | None = None,
                 nominal: PoseFrames | np.ndarray | None = None):
        self.config = config
        self.meas = meas
        #: The kind of the data: it writes the residual, and says what the data cannot see.
        self.kind = meas.kind_spec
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
        unseen = self.kind.unseen(names)
        if unseen and not isinstance(spec, str):
            raise InputError(f"{where}: {unseen[0]}: {self.kind.hidden_reason} ({meas.source}); leave it out")
        names = [n for n in names if n not in unseen]
        listed = [n for n in names if n in REGISTRATION_NAMES]
        if listed and not isinstance(spec, str):
            raise InputError(f"{where}: {listed[0]}: the registration is estimated as "
                             "tracker.registration.estimate says (fixed, translation or full); leave it out")
        #: What is estimated of the registration, and the gauge that then defines the base frame.
        self.registration_estimate = self.kind.registration_estimate(config)
        self.gauge_preference = mechanism_of(config).gauge(config)[self.registration_estimate]
        names = [n for n in names if n not in REGISTRATION_NAMES] + list(ESTIMATED_REGISTRATION[self.registration_estimate])
        self.names = names
        #: The mechanism's named null families over these names, for the identifiability report.
        self.null_families = mechanism_of(config).null_families(config, names)
        self.index = np.array([cat.index[n] for n in names], dtype=int)
        self.tol = identification_scales(cat, names)
        self.user_scale = cat.scales(names)
        #: The measured side of the residual: data, Cholesky factors, present readings per pose.
        self.data = self.kind.pose_data(config, meas, self.model.n_targets, self.start.kinematics.rotations)
        #: Target readings (P, T, 3) with their mask, and measured rotations (P, 3, 3), where the
        #: data have them (the plausibility checks of :mod:`.verdict`).
        self.Y, self.mask, self.R_meas = self.data.readings_mm, self.data.mask, self.data.R_measured
        self.rows_per_pose = 3 * self.data.present.sum(axis=1)
        self._rows = self.kind.row_order(self.data.present)
        self.m = int(self.rows_per_pose.sum())
        self.labels = [meas.pose_where(k) for k in range(meas.n_poses)]
        # Nominal poses at the readings, when the caller knows them (else a forward solve): as poses
        # ((P, k) or PoseFrames), or, where a mechanism's pose follows from its orientation, as rotations.
        self._mech = mechanism_of(config)
        if nominal is None and R_nominal is not None:
            R = np.asarray(R_nominal, dtype=float).reshape(-1, 3, 3)
            p = self._mech.platform_origin(config.geometry, R)
            nominal = PoseFrames(self._mech.poses_of(R, p), R, p)
        self._nominal = None if nominal is None else self.start.kinematics.pose_frames(nominal)
        self._blocks = None

    @property
    def blocks(self) -> ReadingBlocks:
        """The residual's three-row blocks in row order (what summaries count and flagging names)."""
        if self._blocks is None:
            self._blocks = self.kind.blocks(self.config, self.meas, self.data.present)
        return self._blocks

    # ---- parameters ---------------------------------------------------------------------------

    def full(self, eps_set: np.ndarray) -> np.ndarray:
        """Full catalog vector (internal units) with the set's entries at ``eps_set``."""
        out = np.zeros(self.chain.n) if self._eps0 is None else self._eps0.copy()
        out[self.index] = eps_set
        return out

    @property
    def nominal(self) -> PoseFrames:
        """The nominal forward solutions at the readings, as poses with their frames (the seeds of
        the closure and the poses of the linear model)."""
        if self._nominal is None:
            self._nominal = self.start.kinematics.forward_poses(self.meas.d_mm, self.labels)
        return self._nominal

    @property
    def R_nominal(self) -> np.ndarray:
        """(P, 3, 3) nominal platform rotations at the readings (:attr:`nominal`'s)."""
        return self.nominal.R

    @property
    def z_nominal(self) -> np.ndarray:
        """(P, n_joints) the chain's joints at the nominal poses: the seeds of the exact solves."""
        return self.chain.joints_from_poses(self.nominal)

    # ---- residuals ----------------------------------------------------------------------------

    def _mapped(self, f: cs.Function, readings: np.ndarray, R: np.ndarray, eps: np.ndarray,
                y: np.ndarray | None = None):
        P = len(readings)
        E = np.broadcast_to(eps, (P, len(eps)))
        data = (self.data.y.T if y is None else y.T, self.data.L.T)[: f.n_in() - 3]
        return self.model.mapped(f, P)(readings.T, R.reshape(P, 9).T, E.T, *data)

    def evaluate(self, eps_set: np.ndarray, z0: np.ndarray | None = None, check: bool = True) -> Evaluation:
        """Residual at ``eps_set``; with ``check=False`` a pose that does not close gives NaN rows."""
        eps = self.full(eps_set)
        if z0 is None:
            z0 = self.z_nominal
        pts, R, z = self.model.predict(self.meas.d_mm, eps, z0=z0, labels=self.labels, check=check)
        readings = pts.reshape(len(pts), -1)
        rows = np.asarray(self._mapped(self.kind.residual(self.model), readings, R, eps))
        return Evaluation(rows.T.ravel()[self._rows], z, R, readings)

    def _whitened(self, J_read: np.ndarray, J_R: np.ndarray, readings: np.ndarray, R: np.ndarray,
                  eps: np.ndarray, y: np.ndarray | None = None) -> np.ndarray:
        """Whitened (m, n_set) rows from per-pose derivatives of the readings (P, 3T, n) and of the
        rotation's entries (P, 9, n), at predictions ``readings`` (P, 3T), ``R`` (P, 3, 3), with
        the measured side ``y`` (P, n_y) of the errors (the data's by default)."""
        P = len(readings)
        f = error_sensitivities(self.kind, self.model)
        Jy, JR, Je = self._mapped(f, readings, R, eps, y)
        k = f.size1_out(0)
        dE = np.asarray(Jy).reshape(k, P, -1).transpose(1, 0, 2) @ J_read[:, :, self.index]
        # Kinds whose errors do not depend on the rotation or on eps directly (target readings) skip those links.
        if f.sparsity_out(1).nnz():
            dE = dE + np.asarray(JR).reshape(k, P, 9).transpose(1, 0, 2) @ J_R[:, :, self.index]
        if f.sparsity_out(2).nnz():
            dE = dE + np.asarray(Je).reshape(k, P, -1).transpose(1, 0, 2)[:, :, self.index]
        return whiten_np(self.data.L, dE).reshape(P * k, -1)[self._rows]

    def jacobian(self, eps_set: np.ndarray, ev: Evaluation) -> np.ndarray:
        """Exact whitened Jacobian (m, n_set) at ``eps_set`` (internal units), implicit through closure."""
        eps = self.full(eps_set)
        J_read, J_R = self.model.jacobians(ev.z, self.meas.d_mm, eps)
        return self._whitened(J_read, J_R, ev.readings, ev.R, eps)

    def linear_jacobian(self, design: bool = False) -> np.ndarray:
        """Whitened H (m, n_set) of the linear screw model at the nominal poses (Eq. 31-35).

        A target at R l_t moves by v + w x (R l_t) + R dl_t for the platform twist (v; w) = Jc eps;
        the platform turns by R [R^T w]x.

        The errors of orientation data (and of mixed data's orientation rows) are taken against
        the measured rotation, so their derivatives carry it: the default H is the exact
        Jacobian of the residual at zero errors, what the linear fit solves with. With ``design``
        the measured side is what noiseless readings of the nominal machine would give
        (:meth:`design_data`), and H depends on the poses' commands alone: the identifiability
        analysis (rank, base set, gauge) is done on it, so that the same poses estimate the same
        parameters whatever the noise of a campaign. Target readings enter their errors linearly,
        and there the two are the same.
        """
        nominal = self.nominal
        R = nominal.R
        Jc = self._mech.linear_model(self.chain).jc_poses(nominal)
        P = len(R)
        n = self.chain.n
        J_read = np.zeros((P, 3 * self.model.n_targets, n))
        Rt = self.model.R_tracker.T
        origin = nominal.p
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
        w_body = np.swapaxes(R, 1, 2) @ Jc[:, 3:, :]
        J_R = np.einsum("pil,plkj->pikj", R, skew_np(np.swapaxes(w_body, 1, 2)).transpose(0, 2, 3, 1)).reshape(P, 9, n)
        eps0 = self.full(np.zeros(len(self.names)))
        z0 = self.z_nominal
        readings = np.asarray(self.model.mapped(self.model.readings, P)(
            z0.T, np.broadcast_to(eps0, (P, n)).T)[0]).T
        y = self.design_data(readings, eps0) if design else None
        return self._whitened(J_read, J_R, readings, R, eps0, y)

    def design_data(self, readings: np.ndarray, eps: np.ndarray) -> np.ndarray:
        """(P, n_y) the measured side of the residual as the kind would record noiseless readings
        ``readings`` (P, 3T) of the model with errors ``eps`` (full vector): every target read,
        the orientation the frame fitted to them. It depends on the poses, not on the data."""
        P, T = len(readings), self.model.n_targets
        clean = readings.reshape(P, T, 3)
        meas = self.meas
        base = dict(source=meas.source, pose_ids=tuple(meas.pose_ids), pose_lines=np.asarray(meas.pose_lines),
                    d_mm=meas.d_mm, actuator_columns=meas.actuator_columns)
        # Zero noise: the generator is asked for nothing that counts (mixed data draw zeros times it).
        ideal = self.kind.simulate(self.model, clean, clean, eps, np.random.default_rng(0), 0.0, base)
        return self.kind.pose_data(self.config, ideal, T, self.start.kinematics.rotations).y
