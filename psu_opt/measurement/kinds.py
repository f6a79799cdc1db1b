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
import os
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

import casadi as cs
import numpy as np

from psu_opt.config import NOISE_RANGE_MM, Config
from psu_opt.exceptions import InputError, OptionError, UnreachablePose
from psu_opt.io import Table, format_rows, read_header, read_table, short_repr, write_text_atomic
from psu_opt.mechanisms import mechanism_of, nominal_kinematics
from psu_opt.rotation import (angles_deg_for_output, angles_from_matrix_np, matrix_from_euler_xyz, matrix_from_r9, vee, vee_np)
from psu_opt.measurement.tracker import (MeasurementModel, fit_rotation_np, measurement_model, orientation_covariances,
                                         orientation_std_rad)

POINT_COLUMNS = ("x_mm", "y_mm", "z_mm")
#: Per-reading standard uncertainties (1 sigma, tracker-frame axes, uncorrelated), optional.
UNCERTAINTY_COLUMNS = ("ux_mm", "uy_mm", "uz_mm")
ANGLE_COLUMNS = ("psi_deg", "theta_deg", "phi_deg")
#: Mixed data: where each pose's orientation came from (docs/interfaces.md, "Measurements (CSV)").
ORIENTATION_SOURCE_COLUMN = "orientation_source"
ORIENTATION_SOURCES = ("independent", "targets")

log = logging.getLogger(__name__)


# ---- the data records ---------------------------------------------------------------------------

class Measurements:
    """Tracker readings grouped by pose: what every kind's record offers.

    ``source`` names the file, ``pose_ids`` (P,) the poses and ``pose_lines`` (P,) their first
    file lines; ``d_mm`` (P, 3) are the actuator values and ``commanded_deg`` (P, 3) the commanded
    angles where the file gave those instead (``d_mm`` then follows from Eq. 3). ``kind`` names the
    kind in files; :attr:`kind_spec` is its :class:`MeasurementKind`.
    """

    kind: ClassVar[str]
    source: str
    pose_ids: tuple[str, ...]
    pose_lines: np.ndarray
    d_mm: np.ndarray
    commanded_deg: np.ndarray | None

    @property
    def kind_spec(self) -> "MeasurementKind":
        return KINDS[self.kind]

    @property
    def n_poses(self) -> int:
        return len(self.pose_ids)

    def pose_where(self, k: int) -> str:
        return f"{self.line_where(self.pose_lines[k])} (pose {self.pose_ids[k]})"

    def line_where(self, line) -> str:
        """``file:line`` of a line number of this record (several files' records map it back)."""
        return f"{self.source}:{int(line)}"

    #: Tracker stations (:class:`PointMeasurements` with a ``station`` column or of several files):
    #: their names in data order, and each pose's station index; () and None for one station.
    stations: tuple[str, ...] = ()
    pose_station: np.ndarray | None = None


@dataclass(frozen=True, kw_only=True)
class _Poses(Measurements):
    source: str
    pose_ids: tuple[str, ...]
    pose_lines: np.ndarray
    d_mm: np.ndarray
    commanded_deg: np.ndarray | None = None
    #: The mechanism's actuator columns that ``d_mm`` holds (files are written with them).
    actuator_columns: tuple[str, ...] = ()

    def _pose_fields(self, poses: np.ndarray) -> dict:
        return dict(source=self.source, pose_ids=tuple(self.pose_ids[k] for k in poses),
                    pose_lines=self.pose_lines[poses], d_mm=self.d_mm[poses],
                    commanded_deg=None if self.commanded_deg is None else self.commanded_deg[poses],
                    actuator_columns=self.actuator_columns)


@dataclass(frozen=True, kw_only=True)
class PointMeasurements(_Poses):
    """Target readings: ``xyz_mm`` (M, 3) in the tracker frame, reading M taken at pose
    ``reading_pose[M]`` of target ``reading_target[M]`` (an index into the config's targets), from
    file line ``reading_lines[M]``."""

    kind: ClassVar[str] = "points"
    reading_pose: np.ndarray
    reading_target: np.ndarray
    xyz_mm: np.ndarray
    reading_lines: np.ndarray
    #: (M, 3) each reading's own 1-sigma uncertainties along the tracker's axes (``ux_mm,uy_mm,uz_mm``),
    #: or None where the file has none (the config's noise then applies).
    u_mm: np.ndarray | None = None
    #: The tracker stations (the ``station`` column, or one per file of several): their names in
    #: data order and each pose's station (an index into ``stations``); a pose is read from one
    #: station (a file's pose read from two is two poses). () and None: one station, the config's.
    stations: tuple[str, ...] = ()
    pose_station: np.ndarray | None = None
    #: Several files in one record: (file, line offset) each, in order; a line number of the record
    #: is the file's own plus its offset (:meth:`line_where` maps it back). () for one file.
    parts: tuple[tuple[str, int], ...] = ()

    def line_where(self, line) -> str:
        line = int(line)
        for source, offset in reversed(self.parts):
            if line > offset:
                return f"{source}:{line - offset}"
        return f"{self.source}:{line}"

    def station_of(self, k: int) -> str | None:
        """The station of pose ``k`` (None for one-station data)."""
        return None if self.pose_station is None else self.stations[int(self.pose_station[k])]

    def at_station(self, name: str) -> "PointMeasurements":
        """The poses read from station ``name``, as one-station data."""
        station = np.asarray(self.pose_station)
        poses = np.flatnonzero(station == self.stations.index(name))
        # Named by the file(s) its poses came from, and by the station where a file holds several.
        if self.parts:
            offsets = np.array([off for _, off in self.parts])
            file_of = np.searchsorted(offsets, np.asarray(self.pose_lines), side="left") - 1  # line > its offset
            files = np.unique(file_of[poses])
            source = ", ".join(self.parts[i][0] for i in files)
            shared = bool(np.any(np.isin(file_of, files) & (station != station[poses[0]])))
        else:
            source, shared = self.source, len(self.stations) > 1
        source += f" (station {name})" if shared else ""
        return dataclasses.replace(self.subset(poses), source=source, stations=(), pose_station=None)

    def _readings(self, keep: np.ndarray, **fields) -> dict:
        """The reading fields of the readings ``keep`` (a mask or indices)."""
        return dict(reading_target=self.reading_target[keep], xyz_mm=self.xyz_mm[keep],
                    reading_lines=self.reading_lines[keep], u_mm=None if self.u_mm is None else self.u_mm[keep],
                    **fields)

    @property
    def n_readings(self) -> int:
        return len(self.xyz_mm)

    def points_array(self, n_targets: int) -> tuple[np.ndarray, np.ndarray]:
        """((P, T, 3) readings with zeros where missing, (P, T) bool mask of present readings)."""
        P = np.zeros((self.n_poses, n_targets, 3))
        mask = np.zeros((self.n_poses, n_targets), dtype=bool)
        P[self.reading_pose, self.reading_target] = self.xyz_mm
        mask[self.reading_pose, self.reading_target] = True
        return P, mask

    def with_targets(self, targets: list[int]) -> "PointMeasurements":
        """Only the readings of the listed target indices (e.g. the paper's single point P)."""
        keep = np.isin(self.reading_target, targets)
        return dataclasses.replace(self, **self._readings(keep, reading_pose=self.reading_pose[keep]))

    def without_lines(self, lines) -> "PointMeasurements":
        """The readings whose file lines are not in ``lines``; poses left with none are dropped."""
        keep = ~np.isin(self.reading_lines, list(lines))
        kept = dataclasses.replace(self, **self._readings(keep, reading_pose=self.reading_pose[keep]))
        return kept.subset(np.unique(kept.reading_pose))

    def subset(self, poses: np.ndarray) -> "PointMeasurements":
        """The measurements of the listed pose indices (for held-out validation)."""
        poses = np.asarray(poses, dtype=int)
        new = -np.ones(self.n_poses, dtype=int)
        new[poses] = np.arange(len(poses))
        keep = new[self.reading_pose] >= 0
        stations = ({} if self.pose_station is None else
                    dict(stations=self.stations, pose_station=self.pose_station[poses], parts=self.parts))
        return PointMeasurements(**self._pose_fields(poses), **self._readings(keep, reading_pose=new[self.reading_pose[keep]]),
                                 **stations)


@dataclass(frozen=True, kw_only=True)
class OrientationMeasurements(_Poses):
    """Orientation-only data, one row per pose: ``angles_deg`` (P, 3) measured tilt-and-torsion angles."""

    kind: ClassVar[str] = "orientation"
    angles_deg: np.ndarray

    @property
    def n_readings(self) -> int:
        return self.n_poses

    def without_lines(self, lines) -> "OrientationMeasurements":
        """The poses whose file lines are not in ``lines``."""
        return self.subset(np.flatnonzero(~np.isin(self.pose_lines, list(lines))))

    def subset(self, poses: np.ndarray) -> "OrientationMeasurements":
        """The measurements of the listed pose indices (for held-out validation)."""
        poses = np.asarray(poses, dtype=int)
        return OrientationMeasurements(**self._pose_fields(poses), angles_deg=self.angles_deg[poses])


@dataclass(frozen=True)
class MixedMeasurements(Measurements):
    """The paper's Eq. (35): the target readings ``points`` and, at the same poses, each pose's
    measured orientation ``orientation`` (in the file, on every row of the pose). The poses,
    their lines and actuator values are the target readings'."""

    kind: ClassVar[str] = "mixed"
    points: PointMeasurements
    orientation: OrientationMeasurements
    #: (P,) bool: the poses whose orientation is the frame fitted to their own target readings
    #: (``orientation_source`` ``targets``), which adds no information; None: every pose's is
    #: independent (another instrument), as in a file without the column.
    from_targets: np.ndarray | None = None

    def __post_init__(self):
        if self.points.pose_ids != self.orientation.pose_ids:
            raise ValueError("the two parts of mixed data must hold the same poses, in the same order")
        if self.from_targets is not None and len(self.from_targets) != len(self.points.pose_ids):
            raise ValueError("orientation sources must be given per pose")

    def _sources(self, poses: np.ndarray) -> np.ndarray | None:
        return None if self.from_targets is None else np.asarray(self.from_targets, dtype=bool)[poses]

    source = property(lambda self: self.points.source)
    pose_ids = property(lambda self: self.points.pose_ids)
    pose_lines = property(lambda self: self.points.pose_lines)
    d_mm = property(lambda self: self.points.d_mm)
    commanded_deg = property(lambda self: self.points.commanded_deg)
    actuator_columns = property(lambda self: self.points.actuator_columns)

    @property
    def n_readings(self) -> int:
        """The target readings (a pose's orientation is not counted apart)."""
        return self.points.n_readings

    def without_lines(self, lines) -> "MixedMeasurements":
        """Without the target readings of ``lines`` (orientations are never rejected on their own);
        poses left with no reading are dropped from both parts."""
        keep = ~np.isin(self.points.reading_lines, list(lines))
        poses = np.unique(self.points.reading_pose[keep])
        return MixedMeasurements(self.points.without_lines(lines), self.orientation.subset(poses), self._sources(poses))

    def subset(self, poses: np.ndarray) -> "MixedMeasurements":
        poses = np.asarray(poses, dtype=int)
        return MixedMeasurements(self.points.subset(poses), self.orientation.subset(poses), self._sources(poses))


# ---- what a kind hands the solvers and the summaries --------------------------------------------

@dataclass(frozen=True)
class PoseData:
    """The measured side of the residual Function, per pose: ``y`` (P, n_y) the measured data,
    ``L`` (P, 9 G) the Cholesky factors (row-major, lower) of the covariances of the pose's G
    readings, ``present`` (P, G) which of them the pose has. The target readings (P, T, 3) with
    their mask (P, T), and the measured rotations (P, 3, 3), where the data have them."""

    y: np.ndarray
    L: np.ndarray
    present: np.ndarray
    readings_mm: np.ndarray | None = None
    mask: np.ndarray | None = None
    R_measured: np.ndarray | None = None


@dataclass(frozen=True)
class ReadingBlocks:
    """The three-row blocks of a problem's residual, in row order: the pose of each, where it is
    in the file (``where``, ``line``), its target (None for an orientation). ``main`` blocks are
    the ones the summary counts, in ``unit`` with the stated noise ``sigma``, and gross-reading
    flagging may reject; the others (the orientations of mixed data) are summarised apart, in deg
    with the stated noise ``aside_sigma_deg``."""

    pose: np.ndarray
    where: tuple[str, ...]
    target: tuple[str | None, ...]
    line: np.ndarray
    main: np.ndarray
    unit: str
    sigma: float
    aside_sigma_deg: float | None = None


@dataclass(frozen=True)
class ValidationResiduals:
    """A record checked against a model (``psu-opt validate``): the measured orientations (P, 3, 3),
    the residual of every reading (n, 3) in ``unit`` (measured against predicted), where each is,
    its group (a target, or "pose"), and the stated noise ``sigma`` in ``unit``; the measured
    frames' origins (P, 3) mm where the data give them (target readings)."""

    R_measured: np.ndarray
    residuals: np.ndarray
    where: list[str]
    groups: tuple[str, ...]
    unit: str
    sigma: float
    p_measured: np.ndarray | None = None
    #: (n, 3, 3) each residual's covariance in ``unit`` squared (tracker frame; an orientation's in its
    #: body axes), where the readings carry their own (the tracker's error model, or ux/uy/uz columns;
    #: the frame fit's covariance); None where ``sigma`` is all.
    covariances: np.ndarray | None = None


def _whiten(l9, v):
    """L^-1 v for a lower-triangular L (row-major 9-vector), by forward substitution: for an
    isotropic L = sigma I it is v / sigma to the last bit."""
    r0 = v[0] / l9[0]
    r1 = (v[1] - l9[3] * r0) / l9[4]
    r2 = (v[2] - l9[6] * r0 - l9[7] * r1) / l9[8]
    return cs.vertcat(r0, r1, r2)


def whiten_np(L: np.ndarray, E: np.ndarray) -> np.ndarray:
    """The numeric twin of the residual's whitening: L^-1 per reading block of (P, 3 G, ...) ``E``
    (errors or their derivatives), by the same forward substitution, for (P, 9 G) factors ``L``."""
    P, G = L.shape[0], L.shape[1] // 9
    l = L.reshape((P, G, 9) + (1,) * (E.ndim - 2))
    e = E.reshape((P, G, 3) + E.shape[2:])
    r0 = e[:, :, 0] / l[:, :, 0]
    r1 = (e[:, :, 1] - l[:, :, 3] * r0) / l[:, :, 4]
    r2 = (e[:, :, 2] - l[:, :, 6] * r0 - l[:, :, 7] * r1) / l[:, :, 8]
    return np.stack([r0, r1, r2], axis=2).reshape(E.shape)


def _cholesky_rows(cov: np.ndarray) -> np.ndarray:
    """(P, G, 3, 3) covariances -> (P, 9 G) row-major Cholesky factors."""
    P = cov.shape[0]
    return np.linalg.cholesky(cov).reshape(P, -1)


def _isotropic(sigma: float, P: int, G: int) -> np.ndarray:
    return np.broadcast_to(sigma ** 2 * np.eye(3), (P, G, 3, 3)).copy()


def reading_covariances(config: Config, xyz_mm: np.ndarray, u_mm: np.ndarray | None = None) -> np.ndarray | None:
    """(M, 3, 3) covariance (mm^2, tracker frame) of target readings ``xyz_mm`` (M, 3): their own
    uncertainties ``u_mm`` (M, 3) where given (diagonal), else the tracker's error model; None
    where neither is given (the isotropic ``noise_std_mm`` then applies, to the last bit as before)."""
    if u_mm is not None:
        return np.einsum("mi,ij->mij", np.asarray(u_mm, dtype=float) ** 2, np.eye(3))
    if config.tracker.noise is not None:
        return config.tracker.noise.covariances(xyz_mm)
    return None


def draw_noise(sigma, shape: tuple[int, ...], rng: np.random.Generator) -> np.ndarray:
    """Reading noise of ``shape`` (..., 3): ``sigma`` one isotropic sigma (mm), or (..., 3, 3) lower
    Cholesky factors of each reading's covariance."""
    z = rng.standard_normal(shape)
    if np.ndim(sigma) == 0:
        return sigma * z
    return np.einsum("...ij,...j->...i", sigma, z)


def _stated_sigma(config: Config, meas: PointMeasurements) -> float:
    """The one sigma (mm) a summary states for target readings: the config's ``noise_std_mm``, or,
    where readings carry their own covariance, its RMS per coordinate over the readings."""
    cov = reading_covariances(config, meas.xyz_mm, meas.u_mm)
    if cov is None or not len(cov):
        return float(config.tracker.noise_std_mm)
    return float(np.sqrt(np.mean(np.trace(cov, axis1=1, axis2=2)) / 3.0))


class MeasurementKind(abc.ABC):
    """One kind of tracker data (see the module docstring). Kinds are stateless singletons."""

    #: The kind's name in files, ``simulate`` and the model file's record.
    name: ClassVar[str]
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
        return _functions(self.name, model)[0]

    def residual(self, model: MeasurementModel) -> cs.Function:
        """The whitened residual of one pose, (readings_mm, R_rowmajor, eps, y, L) -> rows (3 G):
        L^-1 e per reading, L (9 G) the row-major Cholesky factors; named, cached per model."""
        return _functions(self.name, model)[1]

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

    def measured_rotations(self, meas, model):
        return model.kinematics.rotations(np.radians(meas.angles_deg))

    def validation_residuals(self, meas, model, labels, R_predicted):
        R_meas = self.measured_rotations(meas, model)
        return ValidationResiduals(R_meas, np.degrees(vee_np(np.swapaxes(R_meas, 1, 2) @ R_predicted)), list(labels),
                                   ("pose",) * len(labels), self.unit, float(np.degrees(orientation_std_rad(model.config))),
                                   covariances=np.degrees(1.0) ** 2 * self.covariances(model.config, meas, 1)[:, 0])

    def simulate(self, model, clean, noisy, eps, rng, sigma, base):
        # Orientation-only data are referred to the base frame itself (as Sec. 6 reports them).
        R = model.frame_of_readings(noisy, eps) @ model.frame_rotation(eps)
        return OrientationMeasurements(**base, angles_deg=angles_deg_for_output(angles_from_matrix_np(R)))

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


@functools.lru_cache(maxsize=16)
def _functions(name: str, model: MeasurementModel) -> tuple[cs.Function, cs.Function]:
    """A kind's error and whitened-residual Functions for one measurement model."""
    kind = KINDS[name]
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


# ---- files --------------------------------------------------------------------------------------

def _kind_of_header(path, header: list[str]) -> MeasurementKind:
    if "psi_deg" in header and "target" not in header:
        return ORIENTATIONS
    if any(c in header for c in ANGLE_COLUMNS):
        missing = [c for c in ANGLE_COLUMNS if c not in header]
        if missing:
            raise InputError(f"{path}:1: a mixed file (target readings and the pose's orientation, Eq. 35) needs all "
                             f"of {', '.join(ANGLE_COLUMNS)}; {missing[0]} is missing")
        return MIXED
    return TARGETS


def read_measurements(path: str | Path, config: Config) -> Measurements:
    """Read and validate a measurement CSV (docs/interfaces.md) for ``config``; the header tells
    the kind.

    Errors name the file and line: a missing column, a NaN, an unknown target, a duplicate
    (pose, target), a pose whose actuator values differ between rows, or an unreachable commanded
    pose.
    """
    header = read_header(path)
    mech = mechanism_of(config)
    actuators, commands = mech.actuator_columns, mech.command_columns
    joints = actuators if actuators[0] in header or commands[0] not in header else commands
    if joints == actuators and commands[0] in header:
        raise InputError(f"{path}:1: give either {actuators[0]}..{actuators[-1]} or {commands[0]}..{commands[-1]}, "
                         "not both")
    kind = _kind_of_header(path, header)
    if kind.name not in mech.measurement_kinds:
        raise InputError(f"{path}:1: {kind.name} data are not taken for the {mech.title} (it takes "
                         f"{', '.join(mech.measurement_kinds)})" + (f": {mech.measurement_reason}" if mech.measurement_reason else ""))
    own = [c for c in UNCERTAINTY_COLUMNS if c in header]
    if own and kind is not ORIENTATIONS:
        missing = [c for c in UNCERTAINTY_COLUMNS if c not in header]
        if missing:
            raise InputError(f"{path}:1: per-reading uncertainties need all of {', '.join(UNCERTAINTY_COLUMNS)}; "
                             f"{missing[0]} is missing")
    extra = UNCERTAINTY_COLUMNS if own and kind is not ORIENTATIONS else ()
    station = ()
    if STATION_COLUMN in header:
        if kind is not TARGETS:
            raise InputError(f"{path}:1: a '{STATION_COLUMN}' column is taken for target readings only: {kind.name} "
                             "data from several tracker stations are not supported (an orientation does not see the "
                             "registration it was measured through); give one station's data without the column")
        station = (STATION_COLUMN,)
    table = read_table(path, numeric=joints + kind.numeric_columns + extra,
                       text=kind.text_columns + tuple(c for c in kind.optional_text_columns if c in header) + station)
    return _group(table, config, kind, joints)


#: The column naming each reading's tracker station (docs/interfaces.md, "Several tracker stations").
STATION_COLUMN = "station"


def read_station_files(paths, config: Config) -> Measurements:
    """The measurements of one or several files (``calibrate CONFIG DATA [DATA ...]``): one file as
    :func:`read_measurements` reads it; several, one record of their target readings, each file's
    poses read from its own stations (its ``station`` column, or one station named after the
    file's stem). The same readings twice (one file under two names, a file whose readings are
    all another's, a station whose readings are all another station's) are refused, naming both."""
    paths = [paths] if isinstance(paths, (str, Path)) else list(paths)
    _refuse_same_file(paths)
    records = [read_measurements(p, config) for p in paths]
    _refuse_same_readings(records)
    return records[0] if len(records) == 1 else combine_stations(records)


# ---- the same readings twice ----------------------------------------------------------------------

_TWICE = "those readings would count twice in one fit (every sigma too small by up to sqrt 2)"


def _refuse_same_file(paths) -> None:
    """Refuse two of ``paths`` that name one file: the same path twice, or another name (a
    symbolic or hard link) of it."""
    seen: dict[tuple[int, int], object] = {}
    for p in paths:
        try:
            st = os.stat(p)
        except (OSError, ValueError):
            continue  # read_measurements says what is wrong with it
        first = seen.get((st.st_dev, st.st_ino))
        if first is not None:
            how = "given twice" if str(first) == str(p) else "another path to it"
            raise InputError(f"{p}: the same file as {first} ({how}): {_TWICE}; give each data file once")
        seen[(st.st_dev, st.st_ino)] = p


def _reading_keys(meas: Measurements) -> list[tuple]:
    """One key per reading of ``meas``: what it measured, as parsed (its pose's actuator values,
    the target and x, y, z with any uncertainties; an orientation's angles), without the pose
    id, the line or the station, so a copy of a file (another station name, other line endings
    or number spellings) has the same keys."""
    if isinstance(meas, MixedMeasurements):
        angles = meas.orientation.angles_deg[meas.points.reading_pose]
        return [k + tuple(a) for k, a in zip(_reading_keys(meas.points), angles.tolist())]
    if isinstance(meas, PointMeasurements):
        cols = [meas.d_mm[meas.reading_pose], meas.reading_target[:, None].astype(float), meas.xyz_mm]
        return list(map(tuple, np.hstack(cols + ([] if meas.u_mm is None else [meas.u_mm])).tolist()))
    return list(map(tuple, np.hstack([meas.d_mm, meas.angles_deg]).tolist()))


def _refuse_same_readings(records) -> None:
    """Refuse a file whose readings are all another file's too (the same file again under another
    name or with another layout; a file with a station column given twice), and, within a file, a
    station whose readings are all another station's. Files that share some readings, and a pose
    measured twice, are kept."""
    keys = [_reading_keys(m) for m in records]
    pair = _contained([set(k) for k in keys])
    if pair is not None:
        (a, b), same = pair
        na, nb = len(set(keys[a])), len(set(keys[b]))
        what = (f"the same {nb} readings as {records[a].source}" if same else
                f"each of its {nb} readings is also one of the {na} of {records[a].source}")
        raise InputError(f"{records[b].source}: {what}: {_TWICE}; give each reading once")
    for meas, k in zip(records, keys):
        if not isinstance(meas, PointMeasurements) or meas.pose_station is None or len(meas.stations) < 2:
            continue
        of = np.asarray(meas.pose_station)[meas.reading_pose].tolist()
        pair = _contained([{key for key, s in zip(k, of) if s == n} for n in range(len(meas.stations))])
        if pair is not None:
            (a, b), _ = pair
            raise InputError(f"{meas.source}: station {meas.stations[b]}'s readings are all station "
                             f"{meas.stations[a]}'s too: {_TWICE}; give each reading once")


def _contained(sets: list[set]) -> tuple[tuple[int, int], bool] | None:
    """The first pair (a, b) of non-empty ``sets`` with b within a (b after a where they are
    equal), and whether they are equal; None where there is none."""
    for j in range(len(sets)):
        for i in range(j):
            a, b = (i, j) if len(sets[j]) <= len(sets[i]) else (j, i)
            if sets[b] and sets[b] <= sets[a]:
                return (a, b), sets[a] == sets[b]
    return None


def combine_stations(records) -> PointMeasurements:
    """One record of several files' target readings: a file without a ``station`` column is one
    station named after its stem; lines are offset so that each maps back to its file."""
    parts, names, stations, fields = [], [], [], []
    offset = 0
    for meas in records:
        if meas.kind_spec is not TARGETS:
            raise InputError(f"{meas.source}:1: several data files are taken for target readings only ({meas.kind} "
                             "data from several tracker stations are not supported); give one file")
        own = meas.stations if meas.pose_station is not None else (Path(meas.source).stem,)
        if meas.pose_station is None and own[0] in names:
            raise InputError(f"{meas.source}: its station is named after the file's stem, {own[0]}, which another "
                             "data file already names; give the files a station column or distinct names")
        index = np.array([names.index(n) if n in names else names.append(n) or len(names) - 1 for n in own])
        per_pose = np.zeros(meas.n_poses, dtype=int) if meas.pose_station is None else np.asarray(meas.pose_station)
        stations.append(index[per_pose])
        parts.append((meas.source, offset))
        fields.append((meas, offset))
        offset += int(max(np.max(meas.reading_lines), np.max(meas.pose_lines))) + 1
    first = records[0]
    cols = {tuple(m.actuator_columns) for m in records}
    P0 = np.cumsum([0] + [m.n_poses for m in records])
    u = [m.u_mm for m in records]
    if any(x is None for x in u) and not all(x is None for x in u):
        raise InputError(f"{next(m.source for m in records if m.u_mm is None)}:1: no {', '.join(UNCERTAINTY_COLUMNS)} "
                         "columns, which other data files have; give them to every file or to none")
    assert len(cols) == 1
    commanded = [m.commanded_deg for m in records]
    return PointMeasurements(
        source=", ".join(m.source for m in records), pose_ids=sum((tuple(m.pose_ids) for m in records), ()),
        pose_lines=np.concatenate([m.pose_lines + off for m, off in fields]),
        d_mm=np.concatenate([m.d_mm for m in records]),
        commanded_deg=None if any(c is None for c in commanded) else np.concatenate(commanded),
        actuator_columns=first.actuator_columns,
        reading_pose=np.concatenate([m.reading_pose + P0[k] for k, m in enumerate(records)]),
        reading_target=np.concatenate([m.reading_target for m in records]),
        xyz_mm=np.concatenate([m.xyz_mm for m in records]),
        reading_lines=np.concatenate([m.reading_lines + off for m, off in fields]),
        u_mm=None if u[0] is None else np.concatenate(u),
        stations=tuple(names), pose_station=np.concatenate(stations), parts=tuple(parts))


def _group(table: Table, config: Config, kind: MeasurementKind, joints: tuple[str, ...]) -> Measurements:
    # With a station column, a pose is a (pose, station) pair: each station's readings of a pose
    # are referred to the base through that station's registration.
    station = table.columns.get(STATION_COLUMN)
    keys = None if station is None else list(zip(table.columns["pose"], station))
    pose_col = table.columns["pose"] if keys is None else keys
    q = table.matrix(joints)
    order: dict = {}
    first: list[int] = []
    for k, pid in enumerate(pose_col):
        pid_text = pid if keys is None else pid[0]
        if pid not in order:
            order[pid] = len(order)
            first.append(k)
        elif not np.array_equal(q[k], q[first[order[pid]]]):
            j = first[order[pid]]
            raise InputError(f"{table.where(k)}: pose {pid_text} has {', '.join(joints)} = "
                             f"{', '.join(f'{v:g}' for v in q[k])}, but line {int(table.lines[j])} gave "
                             f"{', '.join(f'{v:g}' for v in q[j])}; one pose is one actuator setting")
        elif kind.one_row_per_pose:
            raise InputError(f"{table.where(k)}: pose {pid} appears twice (line {int(table.lines[first[order[pid]]])}); "
                             "orientation-only data have one row per pose")
    first_rows = np.array(first)
    pose_q = q[first_rows]
    pose_ids = tuple(order) if keys is None else tuple(key[0] for key in order)
    lines = table.lines[first_rows]
    commanded = None
    mech = mechanism_of(config)
    if joints == mech.command_columns:
        commanded = pose_q
        kin = nominal_kinematics(config)
        labels = [f"{table.source}:{int(ln)} (pose {p})" for ln, p in zip(lines, pose_ids)]
        try:
            d = kin.inverse_poses(mech.poses_from_output(commanded), labels)
        except UnreachablePose as exc:  # a row commands a pose no slider setting reaches: the file is wrong
            raise InputError(str(exc)) from None
    else:
        d = pose_q
    base = dict(source=table.source, pose_ids=pose_ids, pose_lines=lines, d_mm=d, commanded_deg=commanded,
                actuator_columns=mech.actuator_columns)
    if keys is None:
        return kind.from_table(table, config, base, order, first)
    names = tuple(dict.fromkeys(station))
    meas = kind.from_table(table, config, base, order, first, keys=keys)
    return dataclasses.replace(meas, stations=names, pose_station=np.array([names.index(key[1]) for key in order]))


def measurements_text(meas: Measurements, target_names: tuple[str, ...]) -> str:
    """The CSV text of ``meas`` (actuator columns; commanded angles are not repeated)."""
    return meas.kind_spec.text(meas, target_names)


def write_measurements(path: str | Path, meas: Measurements, target_names: tuple[str, ...]) -> None:
    write_text_atomic(path, measurements_text(meas, target_names))


# ---- simulation ---------------------------------------------------------------------------------

def simulate(config: Config, d_mm: np.ndarray, eps: np.ndarray, rng: np.random.Generator,
             kind: str = "points", noise_std_mm: float | None = None,
             pose_ids: tuple[str, ...] | None = None, source: str = "<simulated>",
             labels: list[str] | None = None, orientation_source: str = "independent") -> Measurements:
    """Synthetic tracker data of ``kind`` (a name in :data:`KINDS`) from the exact chain with
    errors ``eps`` (full vector, internal units).

    Every coordinate of every target reading gets Gaussian noise of ``noise_std_mm`` where it is
    given; otherwise the config's noise: its isotropic ``noise_std_mm``, or, with ``tracker.noise``,
    a draw from each reading's covariance under the tracker's error model (at its noise-free
    reading). Orientation-only data are the frames fitted to those noisy targets, as in Sec. 6,
    turned by the measured-frame rotation (``frame_*`` entries). Mixed data (Eq. 35) are the target
    readings and, as each pose's measured orientation, the frame fitted to an independent noisy
    reading of the targets, turned the same way; with ``orientation_source="targets"``, the frame
    fitted to the pose's own simulated readings (written in the ``orientation_source`` column).
    """
    if kind not in KINDS:
        raise OptionError("{kind}: expected one of " + ", ".join(KINDS) + f", got {short_repr(kind)}", ("kind",))
    if orientation_source not in ORIENTATION_SOURCES:
        raise OptionError("{orientation_source}: expected one of " + ", ".join(ORIENTATION_SOURCES)
                          + f", got {short_repr(orientation_source)}", ("orientation_source",))
    model = measurement_model(config)
    d = np.atleast_2d(np.asarray(d_mm, dtype=float))
    ids = pose_ids or tuple(str(k) for k in range(len(d)))
    sigma = config.tracker.noise_std_mm if noise_std_mm is None else noise_std_mm
    clean, _, _ = model.predict(d, eps, labels=labels or [f"pose {p}" for p in ids])
    if noise_std_mm is None and config.tracker.noise is not None:
        sigma = np.linalg.cholesky(config.tracker.noise.covariances(clean))
        pts = clean + draw_noise(sigma, clean.shape, rng)
    else:  # one isotropic sigma: the draw as it always was
        pts = clean + sigma * rng.standard_normal(clean.shape)
    base = dict(source=source, pose_ids=ids, pose_lines=np.arange(len(d)) + 2, d_mm=d,
                actuator_columns=mechanism_of(config).actuator_columns)
    meas = KINDS[kind].simulate(model, clean, pts, eps, rng, sigma, base)
    if orientation_source == "targets":
        meas = KINDS[kind].orientation_from_targets(model, meas, pts, eps, base)
    return meas
