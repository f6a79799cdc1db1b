"""One calibration problem: the data, the parameter set, the whitened residual and its Jacobians.

Residuals are in units of sigma (whitened), so every row weighs by its noise; the measurement
kind of the data writes them (:mod:`psu_opt.measurement.kind_specs`), once, as a CasADi Function per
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
import logging
from dataclasses import dataclass

import casadi as cs
import numpy as np

from psu_opt.config import ESTIMATED_REGISTRATION, Config, Registration
from psu_opt.catalog import REGISTRATION_NAMES
from psu_opt.exceptions import InputError
from psu_opt.mechanisms import mechanism_of
from psu_opt.mechanisms.interface import PoseFrames
from psu_opt.rotation import numeric
from psu_opt.measurement import (MeasurementKind, MeasurementModel, Measurements, ReadingBlocks, fit_rotation_np,
                                  measurement_model, whiten_np)
from psu_opt.manipulator import ManipulatorModel

#: The identification scales of another station's registration correction (mm, deg): it starts
#: from a rough registration (``register``'s, or a rigid fit of its readings to the nominal
#: model), a few mm and tenths of a degree off, so its scale is wider than the base station's
#: (1 mm, 0.05 deg); the tolerance prior then weighs a 5 mm, 0.3 deg correction as about one
#: geometric error, and the data fix it to microns whatever the prior.
STATION_SCALE_MM, STATION_SCALE_DEG = 10.0, 1.0
log = logging.getLogger(__name__)

#: Readings a station needs for its six registration parameters: at least this many, not collinear.
MIN_STATION_READINGS = 3


def station_parameter(name: str, station: str) -> str:
    """The name of another station's registration entry: ``reg_x@B`` for station B."""
    return f"{name}@{station}"


@dataclass(frozen=True, eq=False)
class Stations:
    """The tracker stations of a problem beside the base station: their names (data order), their
    starting registrations and where each came from, each pose's station (-1: the base station)
    and the measurement model of each (its registration the start)."""

    base: str
    names: tuple[str, ...]
    start: tuple[Registration, ...]
    started_from: tuple[str, ...]
    pose_station: np.ndarray
    models: tuple[MeasurementModel, ...]

    @property
    def parameters(self) -> list[str]:
        return [station_parameter(n, s) for s in self.names for n in REGISTRATION_NAMES]

    @functools.cached_property
    def poses(self) -> tuple[np.ndarray, ...]:
        """The poses read from each station (indices), in :attr:`names` order."""
        return tuple(np.flatnonzero(self.pose_station == j) for j in range(len(self.names)))


def station_layout(config: Config, meas: Measurements, model: MeasurementModel, eps0: np.ndarray) -> Stations | None:
    """The stations of ``meas`` beside the base station (docs/interfaces.md, "Several tracker
    stations"); None for one-station data, whose problem is as it always was."""
    names = getattr(meas, "stations", ())
    if getattr(meas, "pose_station", None) is None or not names:
        return None
    tracker = config.tracker
    base = tracker.base_station if tracker.base_station is not None else names[0]
    if base not in names:
        raise InputError(f"{config.source}: tracker.base_station: {base} is not a station of the data "
                         f"({meas.source} has: {', '.join(names)})")
    given = dict(tracker.stations)
    if base in given:
        raise InputError(f"{config.source}: tracker.stations.{base}: {base} is the base station (the first station in "
                         f"{meas.source}); its registration is tracker.registration: name another station as "
                         "tracker.base_station, or leave this one out of tracker.stations")
    unused = [n for n in given if n not in names]
    if unused:
        log.warning("%s: tracker.stations names %s, which no reading of the data (%s) comes from: %s not used",
                    config.source, ", ".join(unused), meas.source,
                    "its registration is" if len(unused) == 1 else "their registrations are")
    others = tuple(n for n in names if n != base)
    if not others:
        return None
    per_pose = np.asarray(meas.pose_station)
    pose_station = np.full(meas.n_poses, -1)
    starts, sources, models = [], [], []
    pts = None
    for j, name in enumerate(others):
        poses = np.flatnonzero(per_pose == names.index(name))
        pose_station[poses] = j
        at = np.isin(meas.reading_pose, poses)
        y = meas.xyz_mm[at]
        centred = y - y.mean(axis=0) if len(y) else y
        sv = np.linalg.svd(centred, compute_uv=False) if len(y) >= MIN_STATION_READINGS else np.zeros(2)
        if len(y) < MIN_STATION_READINGS or sv[1] <= 1e-6 * max(sv[0], 1.0):
            raise InputError(f"{meas.source}: station {name}: {len(y)} reading(s){' on a line' if len(y) >= 3 else ''}; "
                             f"a station's registration (six parameters) needs at least {MIN_STATION_READINGS} readings "
                             "of points not on one line")
        if name in given:
            reg, source = given[name], f"tracker.stations.{name}"
        else:
            if pts is None:  # the nominal model's readings in the base frame, at every pose
                labels = [meas.pose_where(k) for k in range(meas.n_poses)]
                pts = model.base_from_readings(model.predict(meas.d_mm, eps0, labels=labels)[0])
            p_base = pts[meas.reading_pose[at], meas.reading_target[at]]
            R = fit_rotation_np(y, p_base[None])[0]
            t = p_base.mean(axis=0) - R @ y.mean(axis=0)
            reg, source = Registration(tuple(map(tuple, R.tolist())), tuple(t.tolist())), "a rigid fit of its readings"
        starts.append(reg)
        sources.append(source)
        models.append(measurement_model(config, reg))
    return Stations(base, others, tuple(starts), tuple(sources), pose_station, tuple(models))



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
        #: The other tracker stations, each with its registration's six entries after the set's
        #: (``reg_x@B``...; None for one station): they index past the catalog vector.
        self.stations = station_layout(config, meas, self.model, self.full(np.zeros(len(names)), names))
        own = names
        if self.stations is not None:
            if held is not None:
                raise InputError(f"{meas.source}: data of several stations with the model's errors held: give one "
                                 "station's data")
            names = names + self.stations.parameters
        self.names = names
        #: The mechanism's named null families over these names, for the identifiability report.
        self.null_families = mechanism_of(config).null_families(config, names)
        self.index = np.array([cat.index[n] for n in own], dtype=int)
        self.tol = identification_scales(cat, own)
        self.user_scale = cat.scales(own)
        if self.stations is not None:
            k = len(self.stations.names)
            self.index = np.concatenate([self.index, self.chain.n + np.arange(6 * k)])
            self.tol = np.concatenate([self.tol, np.tile([STATION_SCALE_MM] * 3 + [np.radians(STATION_SCALE_DEG)] * 3, k)])
            self.user_scale = np.concatenate([self.user_scale, np.tile([1.0] * 3 + [np.radians(1.0)] * 3, k)])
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

    def prior_mask(self, base: np.ndarray) -> np.ndarray | None:
        """Which of the estimated entries ``base`` (indices into :attr:`names`) the tolerance prior
        weighs: 1 for the catalog's, 0 for the other stations' registrations, which have no
        tolerance (a flat prior: the readings alone fix them, whatever their start); None for one
        station, where the prior weighs every entry."""
        if self.stations is None:
            return None
        own = len(self.names) - len(self.stations.parameters)
        return (np.asarray(base) < own).astype(float)

    def full(self, eps_set: np.ndarray, names: list[str] | None = None) -> np.ndarray:
        """Full catalog vector (internal units) with the set's entries at ``eps_set``; with other
        stations, their registration entries follow the catalog's (``chain.n`` on)."""
        if names is not None:  # the set's own entries, before the stations are known
            out = np.zeros(self.chain.n) if self._eps0 is None else self._eps0.copy()
            out[[self.start.catalog.index[n] for n in names]] = eps_set
            return out
        if self.stations is not None:
            out = np.zeros(self.chain.n + 6 * len(self.stations.names))
        else:
            out = np.zeros(self.chain.n) if self._eps0 is None else self._eps0.copy()
        out[self.index] = eps_set
        return out

    def pose_eps(self, eps: np.ndarray) -> np.ndarray:
        """(P, n) each pose's catalog vector: ``eps`` (a :meth:`full` vector), with the registration
        entries of a pose read from another station that station's own."""
        n = self.chain.n
        E = np.tile(eps[:n], (self.meas.n_poses, 1))
        reg = self.model.registration_index
        for j, rows in enumerate(self.stations.poses):
            E[np.ix_(rows, reg)] = eps[n + 6 * j: n + 6 * j + 6]
        return E

    def _station_readings(self, readings: np.ndarray, z: np.ndarray, E: np.ndarray) -> np.ndarray:
        """(P, 3T) predicted readings with each other station's poses read through its registration."""
        out = readings.copy()
        for model, rows in zip(self.stations.models, self.stations.poses):
            if len(rows):
                out[rows] = np.asarray(model.mapped(model.readings, len(rows))(z[rows].T, E[rows].T)[0]).T
        return out

    def _station_columns(self, J_read: np.ndarray, J_R: np.ndarray, z: np.ndarray, E: np.ndarray):
        """The readings' and rotation's derivatives (P, ., n) extended by the other stations'
        registration columns: a pose read from station j has its reading derivatives from that
        station's model, whose registration columns are station j's entries."""
        n, S = self.chain.n, len(self.stations.names)
        reg = self.model.registration_index
        out = np.zeros(J_read.shape[:2] + (n + 6 * S,))
        out[:, :, :n] = J_read
        for j, (model, rows) in enumerate(zip(self.stations.models, self.stations.poses)):
            if not len(rows):
                continue
            Jj = model.jacobians(z[rows], self.meas.d_mm[rows], E[rows[0]])[0]
            out[rows, :, n + 6 * j: n + 6 * j + 6] = Jj[:, :, reg]
            Jj[:, :, reg] = 0.0
            out[rows, :, :n] = Jj
        JR = np.zeros(J_R.shape[:2] + (n + 6 * S,))
        JR[:, :, :n] = J_R
        return out, JR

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
        E = eps if np.ndim(eps) == 2 else np.broadcast_to(eps, (P, len(eps)))
        data = (self.data.y.T if y is None else y.T, self.data.L.T)[: f.n_in() - 3]
        return self.model.mapped(f, P)(readings.T, R.reshape(P, 9).T, E.T, *data)

    def evaluate(self, eps_set: np.ndarray, z0: np.ndarray | None = None, check: bool = True) -> Evaluation:
        """Residual at ``eps_set``; with ``check=False`` a pose that does not close gives NaN rows."""
        eps = self.full(eps_set)
        if z0 is None:
            z0 = self.z_nominal
        if self.stations is not None:
            E = self.pose_eps(eps)
            pts, R, z = self.model.predict(self.meas.d_mm, eps[: self.chain.n], z0=z0, labels=self.labels, check=check)
            readings = self._station_readings(pts.reshape(len(pts), -1), z, E)
            rows = np.asarray(self._mapped(self.kind.residual(self.model), readings, R, E))
            return Evaluation(rows.T.ravel()[self._rows], z, R, readings)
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
            Je = np.asarray(Je).reshape(k, P, -1).transpose(1, 0, 2)
            if J_read.shape[2] > Je.shape[2]:  # other stations' entries: the kind's errors do not take them
                Je = np.concatenate([Je, np.zeros((P, k, J_read.shape[2] - Je.shape[2]))], axis=2)
            dE = dE + Je[:, :, self.index]
        return whiten_np(self.data.L, dE).reshape(P * k, -1)[self._rows]

    def jacobian(self, eps_set: np.ndarray, ev: Evaluation) -> np.ndarray:
        """Exact whitened Jacobian (m, n_set) at ``eps_set`` (internal units), implicit through closure."""
        eps = self.full(eps_set)
        if self.stations is not None:
            E = self.pose_eps(eps)
            J_read, J_R = self.model.jacobians(ev.z, self.meas.d_mm, eps[: self.chain.n])
            J_read, J_R = self._station_columns(J_read, J_R, ev.z, E)
            return self._whitened(J_read, J_R, ev.readings, ev.R, E)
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
        if self.stations is not None:
            return self._linear_jacobian_stations(design)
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
            dp[:, :, reg_r] += -numeric.skew(origin + arm)
            J_read[:, 3 * t: 3 * t + 3, :] = Rt @ dp
        w_body = np.swapaxes(R, 1, 2) @ Jc[:, 3:, :]
        J_R = np.einsum("pil,plkj->pikj", R, numeric.skew(np.swapaxes(w_body, 1, 2)).transpose(0, 2, 3, 1)).reshape(P, 9, n)
        eps0 = self.full(np.zeros(len(self.names)))
        z0 = self.z_nominal
        readings = np.asarray(self.model.mapped(self.model.readings, P)(
            z0.T, np.broadcast_to(eps0, (P, n)).T)[0]).T
        y = self.design_data(readings, eps0) if design else None
        return self._whitened(J_read, J_R, readings, R, eps0, y)

    def _linear_jacobian_stations(self, design: bool) -> np.ndarray:
        """:meth:`linear_jacobian` with other stations: a pose read from station j is read through
        its registration, whose correction is station j's entries (the same screw model)."""
        nominal = self.nominal
        R = nominal.R
        Jc = self._mech.linear_model(self.chain).jc_poses(nominal)
        P = len(R)
        n, S = self.chain.n, len(self.stations.names)
        J_read = np.zeros((P, 3 * self.model.n_targets, n + 6 * S))
        Rt = np.broadcast_to(self.model.R_tracker.T, (P, 3, 3)).copy()
        # Each pose's registration columns: the base station's, or its station's own entries.
        cols = np.tile(self.model.registration_index, (P, 1))
        for j, (model, rows) in enumerate(zip(self.stations.models, self.stations.poses)):
            Rt[rows] = model.R_tracker.T
            cols[rows] = n + 6 * j + np.arange(6)
        origin = nominal.p
        at = np.arange(P)[:, None]
        for t in range(self.model.n_targets):
            arm = R @ self.model.targets[t]
            cross = np.cross(arm[:, :, None], Jc[:, 3:, :], axis=1)
            dp = np.zeros((P, 3, n + 6 * S))
            dp[:, :, :n] = Jc[:, :3, :] - cross
            dp[:, :, self.model.offset_index[t]] += R
            move = np.zeros((P, 3, 6))
            move[:, :, :3] = np.eye(3)
            move[:, :, 3:] = -numeric.skew(origin + arm)
            for k in range(6):
                dp[at[:, 0], :, cols[:, k]] += move[:, :, k]
            J_read[:, 3 * t: 3 * t + 3, :] = Rt @ dp
        w_body = np.swapaxes(R, 1, 2) @ Jc[:, 3:, :]
        J_R = np.zeros((P, 9, n + 6 * S))
        J_R[:, :, :n] = np.einsum("pil,plkj->pikj", R, numeric.skew(np.swapaxes(w_body, 1, 2)).transpose(0, 2, 3, 1)).reshape(P, 9, n)
        eps0 = self.full(np.zeros(len(self.names)))
        E0 = self.pose_eps(eps0)
        z0 = self.z_nominal
        readings = np.asarray(self.model.mapped(self.model.readings, P)(z0.T, E0.T)[0]).T
        readings = self._station_readings(readings, z0, E0)
        y = self.design_data(readings, eps0[:n]) if design else None
        return self._whitened(J_read, J_R, readings, R, E0, y)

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
