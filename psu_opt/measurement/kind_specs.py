"""The kinds of tracker data, one object each: what a file of that kind holds, and what it sees.

Three kinds, registered in :data:`KINDS` by the name files and ``simulate`` give them:

- :data:`TARGETS` (``points``): target readings (x, y, z) in the tracker frame, Eq. (29-30);
- :data:`ORIENTATIONS` (``orientation``): one measured orientation per pose (Table 6), the frame
  fitted to the targets, turned by the measured-frame rotation (``frame_*``);
- :data:`MIXED` (``mixed``): Eq. (35), both on the same rows; the record holds a part of each kind.

A kind (:class:`MeasurementKind`) owns its CSV columns, the catalog parameters it cannot see, its
whitened residual, its reading blocks (what summaries count and gross-reading flagging names) and
its simulation. Nothing outside this module asks which kind a record is.

The residual is written once, per pose, as a CasADi Function of the predicted readings and
platform rotation, the error vector, the measured data and the whitening factors; Gauss-Newton
(:mod:`psu_opt.identification.problem`) maps it over the poses and IPOPT
(:mod:`psu_opt.identification.nonlinear`) puts the same expression in its NLP. Every reading is a
block of three rows whitened by its covariance C = L L^T:

- a target reading: r = L^-1 (predicted - measured), in the tracker frame;
- a measured orientation: r = L^-1 vee(skew(R_meas^T R_P R_F)), body axes (for small errors the
  rotation vector taking the measured frame to the predicted one).

A target reading's covariance is, in the tracker frame (where its residual is formed), the
file's own per-reading uncertainties ``ux_mm,uy_mm,uz_mm`` (diagonal) where it has them, else the
tracker's error model (``tracker.noise``: radial and transverse sigma about the beam, see
:class:`psu_opt.setup_records.TrackerNoise`), else sigma^2 I with the config's ``noise_std_mm``.
A measured orientation's covariance is, in its body axes, that of the frame fitted to the config's
targets under the tracker's noise (:func:`psu_opt.measurement.tracker.orientation_covariances`:
sigma^2 (sum_t [c_t]x^T [c_t]x)^-1 for isotropic noise, 1.095 and 0.775 times the RMS sigma about
x/y and z for the paper's three targets), or sigma^2 I where ``identification.orientation_noise_deg``
states sigma. Mixed data whose orientation is that of the pose's own readings
(``orientation_source`` ``targets``) add no orientation rows: the readings count once.
"""


from __future__ import annotations

import abc
import dataclasses
import functools
import logging
from typing import ClassVar

import casadi as cs
import numpy as np

from psu_opt.config import NOISE_RANGE_MM, Config
from psu_opt.exceptions import InputError, OptionError
from psu_opt.io import Table, format_rows, short_repr
from psu_opt.rotation import angles_deg_for_output, matrix_from_euler_xyz, matrix_from_r9, vee, numeric
from psu_opt.measurement.records import (ANGLE_COLUMNS, ORIENTATION_SOURCE_COLUMN, ORIENTATION_SOURCES, POINT_COLUMNS,
                                         UNCERTAINTY_COLUMNS, Measurements, MixedMeasurements, OrientationMeasurements,
                                         PointMeasurements, PoseData, ReadingBlocks, ValidationResiduals)
from psu_opt.measurement.tracker import (MeasurementModel, fit_rotation_np, orientation_covariances, orientation_std_rad)
from psu_opt.measurement.whitening import _cholesky_rows, _isotropic, _stated_sigma, _whiten, draw_noise, reading_covariances

log = logging.getLogger(__name__)


class MeasurementKind(abc.ABC):
    """One kind of tracker data (see the module docstring). Kinds are stateless singletons."""

    #: The kind's name in files, ``simulate`` and the model file's record.
    name: ClassVar[str]
    #: The record class of these data (:mod:`.records`); its ``kind_spec`` is this kind.
    record: ClassVar[type[Measurements]]
    #: What a whitened residual of these data is in user units.
    unit: ClassVar[str]
    #: Whether these data see the tracker registration (only then can it be estimated from them).
    sees_registration: ClassVar[bool]
    #: The catalog entries (by prefix) that these data cannot see, and why (None: they see all).
    hidden_prefix: ClassVar[str | None] = None
    hidden_reason: ClassVar[str] = ""
    #: The kind's own CSV columns beside pose and the actuator columns, and its text columns.
    numeric_columns: ClassVar[tuple[str, ...]]
    text_columns: ClassVar[tuple[str, ...]]
    #: Orientation-only files have one row per pose; target readings one per (pose, target).
    one_row_per_pose: ClassVar[bool] = False
    #: Text columns a file of this kind may carry (read where present, else their default).
    optional_text_columns: ClassVar[tuple[str, ...]] = ()

    def __repr__(self) -> str:
        return f"<measurement kind {self.name}>"

    # ---- parameters ---------------------------------------------------------------------------

    def unseen(self, names: list[str]) -> list[str]:
        """The entries of ``names`` these data cannot see."""
        return [n for n in names if self.hidden_prefix is not None and n.startswith(self.hidden_prefix)]

    def registration_estimate(self, config: Config) -> str:
        """What is estimated of the registration from these data: the config's choice, or
        ``fixed`` where the data do not see the registration."""
        return config.tracker.registration_estimate if self.sees_registration else "fixed"

    # ---- statistics and the residual ----------------------------------------------------------

    @abc.abstractmethod
    def covariances(self, config: Config, meas, n_targets: int) -> np.ndarray:
        """(P, G, 3, 3) covariance of every reading block of every pose, internal units (mm^2, rad^2)."""

    @abc.abstractmethod
    def pose_data(self, config: Config, meas, n_targets: int, rotations) -> PoseData:
        """The measured side of the residual; ``rotations`` turns (P, 3) angles (rad) into (P, 3, 3)."""

    @abc.abstractmethod
    def n_blocks(self, n_targets: int) -> int:
        """G: the reading blocks (three rows each) of one pose."""

    @abc.abstractmethod
    def n_data(self, n_targets: int) -> int:
        """n_y: the measured numbers of one pose the residual takes."""

    def error(self, model: MeasurementModel) -> cs.Function:
        """The errors of one pose before whitening, (readings_mm (3T), R_rowmajor (9), eps (n), y)
        -> e (3 G), in mm and rad: named, cached per measurement model."""
        return _functions(self, model)[0]

    def residual(self, model: MeasurementModel) -> cs.Function:
        """The whitened residual of one pose, (readings_mm, R_rowmajor, eps, y, L) -> rows (3 G):
        L^-1 e per reading, L (9 G) the row-major Cholesky factors; named, cached per model."""
        return _functions(self, model)[1]

    @abc.abstractmethod
    def _errors(self, model: MeasurementModel, readings, r9, eps, y):
        """The symbolic errors of one pose, (3 G) in mm and rad, for :meth:`error` and :meth:`residual`."""

    def row_order(self, present: np.ndarray) -> np.ndarray:
        """Flat indices into the (P, 3 G) per-pose rows of the present blocks, in the problem's order."""
        return np.flatnonzero(np.repeat(present, 3, axis=1).ravel())

    @abc.abstractmethod
    def blocks(self, config: Config, meas, present: np.ndarray) -> ReadingBlocks:
        """The present reading blocks of ``meas``: where each is in the file, its group, its unit."""

    # ---- the parts, for the checks that need one --------------------------------------------

    def target_readings(self, meas) -> PointMeasurements | None:
        """The target readings of ``meas``, where it has them."""
        return None

    def orientations(self, meas) -> OrientationMeasurements | None:
        """The measured orientations of ``meas``, where it has them."""
        return None

    def measured_angles_deg(self, meas) -> np.ndarray | None:
        """(P, 3) the measured angles where they are what the data are (orientation-only data); None
        where a pose's orientation is the frame fitted to its target readings."""
        return None

    @abc.abstractmethod
    def reading_keys(self, meas) -> list[tuple]:
        """One key per reading of ``meas``: what it measured, as parsed (its pose's actuator values,
        the target and x, y, z with any uncertainties; an orientation's angles), without the pose
        id, the line or the station, so a copy of a file (another station name, other line endings
        or number spellings) has the same keys (:mod:`.stations` refuses the same readings twice)."""

    # ---- validation and simulation ------------------------------------------------------------

    @abc.abstractmethod
    def measured_rotations(self, meas, model) -> np.ndarray:
        """(P, 3, 3) measured orientations: the frames fitted to each pose's target readings,
        referred to the base through ``model``'s registration, or the orientation-only angles."""

    @abc.abstractmethod
    def validation_residuals(self, meas, model, labels: list[str], R_predicted: np.ndarray) -> ValidationResiduals:
        """The readings of ``meas`` against ``model``, whose predicted orientations are ``R_predicted``."""

    @abc.abstractmethod
    def simulate(self, model: MeasurementModel, clean: np.ndarray, noisy: np.ndarray, eps: np.ndarray,
                 rng: np.random.Generator, sigma, base: dict):
        """The record of noise-free (N, T, 3) target readings ``clean`` read with noise as ``noisy``;
        ``sigma`` is the noise they were drawn with (as :func:`draw_noise` takes it)."""

    def orientation_from_targets(self, model: MeasurementModel, meas, noisy: np.ndarray, eps: np.ndarray, base: dict):
        """``meas`` (simulated) with each pose's orientation the frame fitted to its own readings
        ``noisy`` (``orientation_source`` ``targets``); only mixed data have such a choice."""
        raise OptionError("{orientation_source}: targets applies to mixed data only (Eq. 35), not to "
                          f"{self.name} data", ("orientation_source",))

    # ---- files --------------------------------------------------------------------------------

    @abc.abstractmethod
    def from_table(self, table: Table, config: Config, base: dict, order: dict[str, int], first: list[int]):
        """The record of a read table: ``base`` holds the pose fields, ``order`` each pose's index and
        ``first`` each pose's first row."""


    @abc.abstractmethod
    def text(self, meas, target_names: tuple[str, ...]) -> str:
        """The CSV text of ``meas``, in this kind's columns."""


class TargetReadings(MeasurementKind):
    name = "points"
    record = PointMeasurements
    unit = "mm"
    sees_registration = True
    hidden_prefix = "frame_"
    hidden_reason = "the measured-frame rotation acts on orientation-only data only, not on target readings"
    numeric_columns = POINT_COLUMNS
    text_columns = ("pose", "target")

    def n_blocks(self, n_targets):
        return n_targets

    def n_data(self, n_targets):
        return 3 * n_targets

    def covariances(self, config, meas, n_targets):
        cov = _isotropic(config.tracker.noise_std_mm, meas.n_poses, n_targets)
        own = reading_covariances(config, meas.xyz_mm, meas.u_mm)
        if own is not None:  # a missing reading keeps sigma^2 I: its rows are not in the residual
            cov[meas.reading_pose, meas.reading_target] = own
        return cov

    def pose_data(self, config, meas, n_targets, rotations):
        Y, mask = meas.points_array(n_targets)
        return PoseData(Y.reshape(meas.n_poses, -1), _cholesky_rows(self.covariances(config, meas, n_targets)),
                        mask, readings_mm=Y, mask=mask)

    def _errors(self, model, readings, r9, eps, y):
        return readings - y

    def blocks(self, config, meas, present):
        P, T = present.shape
        pose_of = np.repeat(np.arange(P)[:, None], T, axis=1)[present]
        target_of = np.repeat(np.arange(T)[None, :], P, axis=0)[present]
        names = config.tracker.target_names
        line = {(int(p), int(t)): int(ln) for p, t, ln in zip(meas.reading_pose, meas.reading_target, meas.reading_lines)}
        lines = np.array([line[(int(p), int(t))] for p, t in zip(pose_of, target_of)], dtype=int)
        where = tuple(f"{meas.line_where(ln)} (pose {meas.pose_ids[p]}, target {names[t]})"
                      for p, t, ln in zip(pose_of, target_of, lines))
        return ReadingBlocks(pose=pose_of, where=where, target=tuple(names[t] for t in target_of), line=lines,
                             main=np.ones(len(pose_of), dtype=bool), unit=self.unit,
                             sigma=_stated_sigma(config, meas))

    def target_readings(self, meas):
        return meas

    def reading_keys(self, meas):
        cols = [meas.d_mm[meas.reading_pose], meas.reading_target[:, None].astype(float), meas.xyz_mm]
        return list(map(tuple, np.hstack(cols + ([] if meas.u_mm is None else [meas.u_mm])).tolist()))

    def measured_rotations(self, meas, model):
        tracker = model.measurement
        Y, mask = meas.points_array(tracker.n_targets)
        return fit_rotation_np(tracker.targets, tracker.base_from_readings(Y, model.eps), mask)

    def validation_residuals(self, meas, model, labels, R_predicted):
        pts, _, _ = model.measurement.predict(meas.d_mm, model.eps, labels=labels)
        Y, mask = meas.points_array(model.measurement.n_targets)
        filled = np.where(mask[:, :, None], Y, pts)
        tracker = model.measurement
        R_meas = tracker.frame_of_readings(filled, model.eps)
        # A pose with three readings or more is fitted to its own readings alone, so that what is
        # "measured" does not depend on the model checked; one with fewer borrows the model's
        # prediction for the missing targets (one point alone fixes no frame).
        own = (mask.sum(axis=1) >= 3) & ~mask.all(axis=1)
        if own.any():
            R_meas[own] = fit_rotation_np(tracker.targets, tracker.base_from_readings(Y[own], model.eps), mask[own])
        names = model.config.tracker.target_names
        lines = {(int(p), int(t)): int(ln) for p, t, ln in zip(meas.reading_pose, meas.reading_target, meas.reading_lines)}
        P, T = mask.shape
        where = [f"{meas.line_where(lines[(p, t)])} (pose {meas.pose_ids[p]}, target {names[t]})"
                 for p in range(P) for t in range(T) if mask[p, t]]
        groups = tuple(names[t] for p in range(P) for t in range(T) if mask[p, t])
        origin = tracker.origin_of_readings(filled, R_meas, model.eps)
        if own.any():
            origin[own] = tracker.origin_of_readings(Y[own], R_meas[own], model.eps, mask[own])
        own = reading_covariances(model.config, meas.xyz_mm, meas.u_mm)
        return ValidationResiduals(R_meas, (Y - pts)[mask], where, groups, self.unit,
                                   _stated_sigma(model.config, meas), origin,
                                   None if own is None else self.covariances(model.config, meas, T)[mask])

    def simulate(self, model, clean, noisy, eps, rng, sigma, base):
        N, T = noisy.shape[:2]
        return PointMeasurements(**base, reading_pose=np.repeat(np.arange(N), T), reading_target=np.tile(np.arange(T), N),
                                 xyz_mm=noisy.reshape(-1, 3), reading_lines=np.arange(N * T) + 2)

    def from_table(self, table, config, base, order, first, keys=None):
        names = config.tracker.target_names
        tindex = {n: i for i, n in enumerate(names)}
        # A pose is a (pose, station) pair where the file has a station column (``keys``).
        pose_col = table.columns["pose"] if keys is None else keys
        tgt = np.empty(len(table), dtype=int)
        seen: dict[tuple[str, str], int] = {}
        for k, t in enumerate(table.columns["target"]):
            if t not in tindex:
                raise InputError(f"{table.where(k)}: unknown target {t!r} (the config has: {', '.join(names)})")
            key = (pose_col[k], t)
            if key in seen:
                at = "" if keys is None else f" from station {keys[k][1]}"
                raise InputError(f"{table.where(k)}: pose {table.columns['pose'][k]}, target {t} was already read{at} at line "
                                 f"{int(table.lines[seen[key]])}")
            seen[key] = k
            tgt[k] = tindex[t]
        u = None
        if all(c in table.columns for c in UNCERTAINTY_COLUMNS):
            u = table.matrix(UNCERTAINTY_COLUMNS)
            for k in range(len(table)):
                bad = next((c for c, v in zip(UNCERTAINTY_COLUMNS, u[k]) if not v > 0), None)
                if bad is not None:
                    raise InputError(f"{table.where(k)}: column '{bad}': a reading's standard uncertainty must be "
                                     f"positive, got {table.columns[bad][k]:g}")
                # The config's noise range: a sigma of 1e-200 mm squares to zero (no covariance to whiten by).
                bad = next((c for c, v in zip(UNCERTAINTY_COLUMNS, u[k])
                            if not NOISE_RANGE_MM[0] <= v <= NOISE_RANGE_MM[1]), None)
                if bad is not None:
                    raise InputError(f"{table.where(k)}: column '{bad}': a reading's standard uncertainty must lie in "
                                     f"[{NOISE_RANGE_MM[0]:g}, {NOISE_RANGE_MM[1]:g}] mm, got {table.columns[bad][k]:g}")
        return PointMeasurements(**base, reading_pose=np.array([order[p] for p in pose_col]), reading_target=tgt,
                                 xyz_mm=table.matrix(POINT_COLUMNS), reading_lines=table.lines, u_mm=u)

    def _columns(self, meas):
        """The reading columns of ``meas``: the point, and its uncertainties where it has them."""
        return POINT_COLUMNS + (UNCERTAINTY_COLUMNS if meas.u_mm is not None else ())

    def _row_cells(self, meas, target_names):
        u = meas.u_mm if meas.u_mm is not None else np.zeros((meas.n_readings, 0))
        return [(meas.pose_ids[p], *meas.d_mm[p], target_names[t], *x, *e)
                for p, t, x, e in zip(meas.reading_pose, meas.reading_target, meas.xyz_mm, u)]

    def text(self, meas, target_names):
        rows = self._row_cells(meas, target_names)
        if meas.pose_station is None:
            return format_rows(("pose",) + meas.actuator_columns + ("target",) + self._columns(meas), rows)
        # The station, last, on every row.
        return format_rows(("pose",) + meas.actuator_columns + ("target",) + self._columns(meas) + ("station",),
                           [row + (meas.stations[int(meas.pose_station[p])],)
                            for row, p in zip(rows, meas.reading_pose)])


class OrientationReadings(MeasurementKind):
    name = "orientation"
    record = OrientationMeasurements
    unit = "deg"
    sees_registration = False
    hidden_prefix = "lc_"
    hidden_reason = "target offsets cannot be seen in orientation-only data"
    numeric_columns = ANGLE_COLUMNS
    text_columns = ("pose",)
    one_row_per_pose = True

    def n_blocks(self, n_targets):
        return 1

    def n_data(self, n_targets):
        return 9

    def covariances(self, config, meas, n_targets):
        return orientation_covariances(config, meas.d_mm)[:, None]

    def pose_data(self, config, meas, n_targets, rotations):
        R = rotations(np.radians(meas.angles_deg))
        return PoseData(R.reshape(meas.n_poses, 9), _cholesky_rows(self.covariances(config, meas, n_targets)),
                        np.ones((meas.n_poses, 1), dtype=bool), R_measured=R)

    def _errors(self, model, readings, r9, eps, y):
        a, b, g = (eps[int(k)] for k in model.frame_index)
        # What orientation-only data see: the platform frame turned by the measured-frame rotation.
        seen = matrix_from_r9(r9) @ matrix_from_euler_xyz(a, b, g)
        return vee(matrix_from_r9(y).T @ seen)

    def blocks(self, config, meas, present):
        P = meas.n_poses
        return ReadingBlocks(pose=np.arange(P), where=tuple(meas.pose_where(k) for k in range(P)), target=(None,) * P,
                             line=np.asarray(meas.pose_lines, dtype=int), main=np.ones(P, dtype=bool), unit=self.unit,
                             sigma=float(np.degrees(orientation_std_rad(config))))

    def orientations(self, meas):
        return meas

    def measured_angles_deg(self, meas):
        return meas.angles_deg

    def reading_keys(self, meas):
        return list(map(tuple, np.hstack([meas.d_mm, meas.angles_deg]).tolist()))

    def measured_rotations(self, meas, model):
        return model.kinematics.rotations(np.radians(meas.angles_deg))

    def validation_residuals(self, meas, model, labels, R_predicted):
        R_meas = self.measured_rotations(meas, model)
        return ValidationResiduals(R_meas, np.degrees(numeric.vee(np.swapaxes(R_meas, 1, 2) @ R_predicted)), list(labels),
                                   ("pose",) * len(labels), self.unit, float(np.degrees(orientation_std_rad(model.config))),
                                   covariances=np.degrees(1.0) ** 2 * self.covariances(model.config, meas, 1)[:, 0])

    def simulate(self, model, clean, noisy, eps, rng, sigma, base):
        # Orientation-only data are referred to the base frame itself (as Sec. 6 reports them).
        R = model.frame_of_readings(noisy, eps) @ model.frame_rotation(eps)
        return OrientationMeasurements(**base, angles_deg=angles_deg_for_output(numeric.angles_from_matrix(R)))

    def from_table(self, table, config, base, order, first):
        return OrientationMeasurements(**base, angles_deg=table.matrix(ANGLE_COLUMNS))

    def text(self, meas, target_names):
        rows = [(pid, *meas.d_mm[k], *meas.angles_deg[k]) for k, pid in enumerate(meas.pose_ids)]
        return format_rows(("pose",) + meas.actuator_columns + ANGLE_COLUMNS, rows)


class MixedReadings(MeasurementKind):
    """Eq. (35): a target-readings part and an orientation part; their residual blocks are the
    readings' (every pose) and then the orientations' (every pose), and both parts' parameters are
    seen."""

    name = "mixed"
    record = MixedMeasurements
    unit = "mm"
    sees_registration = True
    numeric_columns = POINT_COLUMNS + ANGLE_COLUMNS
    text_columns = ("pose", "target")
    optional_text_columns = (ORIENTATION_SOURCE_COLUMN,)

    def n_blocks(self, n_targets):
        return TARGETS.n_blocks(n_targets) + ORIENTATIONS.n_blocks(n_targets)

    def n_data(self, n_targets):
        return TARGETS.n_data(n_targets) + ORIENTATIONS.n_data(n_targets)

    def covariances(self, config, meas, n_targets):
        return np.concatenate([TARGETS.covariances(config, meas.points, n_targets),
                               ORIENTATIONS.covariances(config, meas.orientation, n_targets)], axis=1)

    def pose_data(self, config, meas, n_targets, rotations):
        a = TARGETS.pose_data(config, meas.points, n_targets, rotations)
        b = ORIENTATIONS.pose_data(config, meas.orientation, n_targets, rotations)
        # An orientation fitted to the pose's own readings is a function of them: its rows would
        # count the readings twice, so they are not in the residual (the readings count once).
        own = np.zeros(meas.n_poses, dtype=bool) if meas.from_targets is None else np.asarray(meas.from_targets, dtype=bool)
        return PoseData(np.hstack([a.y, b.y]), np.hstack([a.L, b.L]), np.hstack([a.present, b.present & ~own[:, None]]),
                        readings_mm=a.readings_mm, mask=a.mask, R_measured=b.R_measured)

    def _errors(self, model, readings, r9, eps, y):
        n = TARGETS.n_data(model.n_targets)
        return cs.vertcat(TARGETS._errors(model, readings, r9, eps, y[:n]),
                          ORIENTATIONS._errors(model, readings, r9, eps, y[n:]))

    def row_order(self, present):
        P, G = present.shape
        flat = np.arange(3 * P * G).reshape(P, 3 * G)
        n = 3 * (G - 1)
        # Every pose's target rows first, then every pose's orientation rows (Eq. 35's stacking).
        return np.concatenate([flat[:, :n].ravel()[TARGETS.row_order(present[:, :-1])],
                               flat[:, n:].ravel()[ORIENTATIONS.row_order(present[:, -1:])]])

    def blocks(self, config, meas, present):
        a = TARGETS.blocks(config, meas.points, present[:, :-1])
        b = ORIENTATIONS.blocks(config, meas.orientation, present[:, -1:])
        kept = np.asarray(present[:, -1], dtype=bool)  # the orientation blocks in the residual
        b = dataclasses.replace(b, pose=b.pose[kept], where=tuple(w for w, k in zip(b.where, kept) if k),
                                target=tuple(t for t, k in zip(b.target, kept) if k), line=b.line[kept], main=b.main[kept])
        return ReadingBlocks(pose=np.concatenate([a.pose, b.pose]), where=a.where + b.where, target=a.target + b.target,
                             line=np.concatenate([a.line, b.line]),
                             main=np.concatenate([a.main, np.zeros(len(b.main), dtype=bool)]), unit=a.unit,
                             sigma=a.sigma, aside_sigma_deg=b.sigma)

    def target_readings(self, meas):
        return meas.points

    def orientations(self, meas):
        return meas.orientation

    def reading_keys(self, meas):
        angles = meas.orientation.angles_deg[meas.points.reading_pose]
        return [k + tuple(a) for k, a in zip(TARGETS.reading_keys(meas.points), angles.tolist())]

    def measured_rotations(self, meas, model):
        return TARGETS.measured_rotations(meas.points, model)

    def validation_residuals(self, meas, model, labels, R_predicted):
        return TARGETS.validation_residuals(meas.points, model, labels, R_predicted)

    def simulate(self, model, clean, noisy, eps, rng, sigma, base):
        points = TARGETS.simulate(model, clean, noisy, eps, rng, sigma, base)
        # Each pose's measured orientation: the frame fitted to an independent noisy reading of the targets.
        other = clean + draw_noise(sigma, clean.shape, rng)
        return MixedMeasurements(points, ORIENTATIONS.simulate(model, clean, other, eps, rng, sigma, base))

    def orientation_from_targets(self, model, meas, noisy, eps, base):
        # The frame fitted to the pose's own noisy readings: no second draw (ORIENTATIONS.simulate draws nothing).
        return MixedMeasurements(meas.points, ORIENTATIONS.simulate(model, None, noisy, eps, None, None, base),
                                 np.ones(meas.n_poses, dtype=bool))

    def from_table(self, table, config, base, order, first):
        points = TARGETS.from_table(table, config, base, order, first)
        ang = table.matrix(ANGLE_COLUMNS)
        for k, pid in enumerate(table.columns["pose"]):
            j = first[order[pid]]
            if not np.array_equal(ang[k], ang[j]):
                raise InputError(f"{table.where(k)}: pose {pid} has {', '.join(ANGLE_COLUMNS)} = "
                                 f"{', '.join(f'{v:g}' for v in ang[k])}, but line {int(table.lines[j])} gave "
                                 f"{', '.join(f'{v:g}' for v in ang[j])}; a pose has one measured orientation")
        return MixedMeasurements(points, OrientationMeasurements(**base, angles_deg=ang[np.array(first)]),
                                 self._sources_of(table, order, first))

    def _sources_of(self, table, order, first) -> np.ndarray | None:
        """(P,) whether each pose's orientation is the frame fitted to its own readings, from the
        optional ``orientation_source`` column (None without it: all independent)."""
        col = table.columns.get(ORIENTATION_SOURCE_COLUMN)
        if col is None:
            return None
        for k, v in enumerate(col):
            if v not in ORIENTATION_SOURCES:
                raise InputError(f"{table.where(k)}: column '{ORIENTATION_SOURCE_COLUMN}': expected one of "
                                 f"{', '.join(ORIENTATION_SOURCES)}, got {short_repr(v)}")
            j = first[order[table.columns['pose'][k]]]
            if v != col[j]:
                raise InputError(f"{table.where(k)}: pose {table.columns['pose'][k]} has {ORIENTATION_SOURCE_COLUMN} {v}, "
                                 f"but line {int(table.lines[j])} gave {col[j]}; a pose has one measured orientation")
        own = np.array([col[j] == "targets" for j in first], dtype=bool)
        if own.any():
            log.warning("%s: %d of %d pose(s) have %s targets (the frame fitted to their own readings): their "
                        "orientation rows add no information and are left out of the fit, so the readings count once",
                        table.source, int(own.sum()), len(own), ORIENTATION_SOURCE_COLUMN)
        return own

    def text(self, meas, target_names):
        angles = meas.orientation.angles_deg
        source = (() if meas.from_targets is None else
                  tuple((ORIENTATION_SOURCES[1] if own else ORIENTATION_SOURCES[0],) for own in meas.from_targets))
        rows = [row + tuple(angles[p]) + (source[p] if source else ())
                for row, p in zip(TARGETS._row_cells(meas.points, target_names), meas.points.reading_pose)]
        return format_rows(("pose",) + meas.actuator_columns + ("target",) + TARGETS._columns(meas.points) + ANGLE_COLUMNS
                           + ((ORIENTATION_SOURCE_COLUMN,) if source else ()), rows)


TARGETS, ORIENTATIONS, MIXED = TargetReadings(), OrientationReadings(), MixedReadings()
#: The kinds by their name in files (and ``simulate``'s choices), in that order.
KINDS: dict[str, MeasurementKind] = {k.name: k for k in (TARGETS, ORIENTATIONS, MIXED)}
KIND_NAMES = tuple(KINDS)

# The join of the two hierarchies, by type: each record class holds its kind.
for _kind in KINDS.values():
    _kind.record.kind_spec = _kind
del _kind


@functools.lru_cache(maxsize=16)
def _functions(kind: MeasurementKind, model: MeasurementModel) -> tuple[cs.Function, cs.Function]:
    """A kind's error and whitened-residual Functions for one measurement model."""
    name = kind.name
    T, n, G = model.n_targets, model.chain.n, kind.n_blocks(model.n_targets)
    readings, r9, eps = cs.SX.sym("readings_mm", 3 * T), cs.SX.sym("R_rowmajor", 9), cs.SX.sym("eps", n)
    y, L = cs.SX.sym("y", kind.n_data(T)), cs.SX.sym("L", 9 * G)
    e = kind._errors(model, readings, r9, eps, y)
    rows = cs.vertcat(*(_whiten(L[9 * k: 9 * k + 9], e[3 * k: 3 * k + 3]) for k in range(G)))
    error = cs.Function(f"{name}_error", [readings, r9, eps, y], [e], ["readings_mm", "R_rowmajor", "eps", "y"], ["e"])
    residual = cs.Function(f"{name}_residual", [readings, r9, eps, y, L], [rows],
                           ["readings_mm", "R_rowmajor", "eps", "y", "L"], ["rows"])
    assert not error.has_free() and not residual.has_free()
    return error, residual
