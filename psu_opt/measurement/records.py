"""The records of tracker data, one class per kind: what a file of that kind holds, grouped by
pose (:class:`PointMeasurements`, :class:`OrientationMeasurements`, :class:`MixedMeasurements`),
their CSV columns, and what a kind hands the solvers and the summaries (:class:`PoseData`,
:class:`ReadingBlocks`, :class:`ValidationResiduals`).

A record knows its kind by its type: :attr:`Measurements.kind_spec` is a class attribute that
:mod:`psu_opt.measurement.kind_specs` binds to each record class; ``kind`` is that kind's name, as
files and results write it.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

POINT_COLUMNS = ("x_mm", "y_mm", "z_mm")
#: Per-reading standard uncertainties (1 sigma, tracker-frame axes, uncorrelated), optional.
UNCERTAINTY_COLUMNS = ("ux_mm", "uy_mm", "uz_mm")
ANGLE_COLUMNS = ("psi_deg", "theta_deg", "phi_deg")
#: Mixed data: where each pose's orientation came from (docs/interfaces.md, "Measurements (CSV)").
ORIENTATION_SOURCE_COLUMN = "orientation_source"
ORIENTATION_SOURCES = ("independent", "targets")
#: The column naming each reading's tracker station (docs/interfaces.md, "Several tracker stations").
STATION_COLUMN = "station"


# ---- the data records ---------------------------------------------------------------------------

class Measurements:
    """Tracker readings grouped by pose: what every kind's record offers.

    ``source`` names the file, ``pose_ids`` (P,) the poses and ``pose_lines`` (P,) their first
    file lines; ``d_mm`` (P, 3) are the actuator values and ``commanded_deg`` (P, 3) the commanded
    angles where the file gave those instead (``d_mm`` then follows from Eq. 3). ``kind`` names the
    kind in files; :attr:`kind_spec` is its :class:`MeasurementKind`.
    """

    #: The kind of these data (:class:`psu_opt.measurement.kind_specs.MeasurementKind`), one per
    #: record class: bound to each class by :mod:`.kind_specs`, which knows the records (they do not
    #: know it), so that a record finds its kind by its type.
    kind_spec: ClassVar["MeasurementKind"]
    source: str
    pose_ids: tuple[str, ...]
    pose_lines: np.ndarray
    d_mm: np.ndarray
    commanded_deg: np.ndarray | None

    @property
    def kind(self) -> str:
        """The kind's name, as files and results write it (``points``, ``orientation``, ``mixed``)."""
        return self.kind_spec.name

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
