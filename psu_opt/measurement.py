"""The laser-tracker measurement model and the measurement CSV (Eq. 29-30, docs/interfaces.md).

A reading of datum target t at a pose is, in the tracker frame,

    r_m = R_t^T (O' + R_P (l_t + dl_t) - r_M)                                   (Eq. 29)

where O' and R_P come from the exact chain (the mechanism's, :mod:`psu_opt.mechanisms`) for the actuator readings
and the error vector, l_t is the nominal target position in O'-uvw, dl_t its catalog offset
(``lc_<t>_<x|y|z>``) and (R_t, r_M) the registration of the config. Orientation-only data (the
paper's Table 6) report the rotation fitted to the targets; without target offsets that is R_P.

The registration is taken as given: the base frame is defined by it (the gauge), so base-frame
errors are identified relative to the tracker set-up the config states.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

import casadi as cs
import numpy as np

from psu_opt.config import Config, Registration
from psu_opt.catalog import REGISTRATION_NAMES
from psu_opt.mechanisms import exact_chain, nominal_kinematics
from psu_opt.mechanisms.interface import ExactChain
from psu_opt.exceptions import InputError, UnreachablePose
from psu_opt.io import Table, format_rows, read_header, read_table, write_text_atomic
from psu_opt.numerics import MapCache
from psu_opt.rotation import (angles_deg_for_output, angles_from_matrix_np, frame_rotation_np, matrix_from_euler_xyz, matrix_from_r9, vee_np)

JOINT_COLUMNS = ("d1_mm", "d2_mm", "d3_mm")
COMMAND_COLUMNS = ("psi_cmd_deg", "theta_cmd_deg", "phi_cmd_deg")
POINT_COLUMNS = ("x_mm", "y_mm", "z_mm")
ANGLE_COLUMNS = ("psi_deg", "theta_deg", "phi_deg")


@dataclass(frozen=True, kw_only=True)
class Measurements:
    """Tracker readings grouped by pose: what both kinds of data share.

    ``d_mm`` (P, 3) are the actuator values; ``commanded_deg`` (P, 3) the commanded angles when the
    file gave those instead (then ``d_mm`` follows from Eq. 3). The two kinds are
    :class:`PointMeasurements` and :class:`OrientationMeasurements`; ``kind`` names them in files.
    """

    kind: ClassVar[str]
    source: str
    pose_ids: tuple[str, ...]
    pose_lines: np.ndarray
    d_mm: np.ndarray
    commanded_deg: np.ndarray | None = None

    @property
    def n_poses(self) -> int:
        return len(self.pose_ids)

    def pose_where(self, k: int) -> str:
        return f"{self.source}:{int(self.pose_lines[k])} (pose {self.pose_ids[k]})"

    def _pose_fields(self, poses: np.ndarray) -> dict:
        return dict(source=self.source, pose_ids=tuple(self.pose_ids[k] for k in poses),
                    pose_lines=self.pose_lines[poses], d_mm=self.d_mm[poses],
                    commanded_deg=None if self.commanded_deg is None else self.commanded_deg[poses])


@dataclass(frozen=True, kw_only=True)
class PointMeasurements(Measurements):
    """Target readings: ``xyz_mm`` (M, 3) in the tracker frame, reading M taken at pose
    ``reading_pose[M]`` of target ``reading_target[M]`` (an index into the config's targets), from
    file line ``reading_lines[M]``."""

    kind: ClassVar[str] = "points"
    reading_pose: np.ndarray
    reading_target: np.ndarray
    xyz_mm: np.ndarray
    reading_lines: np.ndarray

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
        return dataclasses.replace(self, reading_pose=self.reading_pose[keep], reading_target=self.reading_target[keep],
                                   xyz_mm=self.xyz_mm[keep], reading_lines=self.reading_lines[keep])

    def without_lines(self, lines) -> "PointMeasurements":
        """The readings whose file lines are not in ``lines``; poses left with none are dropped."""
        keep = ~np.isin(self.reading_lines, list(lines))
        kept = dataclasses.replace(self, reading_pose=self.reading_pose[keep], reading_target=self.reading_target[keep],
                                   xyz_mm=self.xyz_mm[keep], reading_lines=self.reading_lines[keep])
        return kept.subset(np.unique(kept.reading_pose))

    def subset(self, poses: np.ndarray) -> "PointMeasurements":
        """The measurements of the listed pose indices (for held-out validation)."""
        poses = np.asarray(poses, dtype=int)
        new = -np.ones(self.n_poses, dtype=int)
        new[poses] = np.arange(len(poses))
        keep = new[self.reading_pose] >= 0
        return PointMeasurements(**self._pose_fields(poses), reading_pose=new[self.reading_pose[keep]],
                                 reading_target=self.reading_target[keep], xyz_mm=self.xyz_mm[keep],
                                 reading_lines=self.reading_lines[keep])


@dataclass(frozen=True, kw_only=True)
class OrientationMeasurements(Measurements):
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


@dataclass(frozen=True, kw_only=True)
class MixedMeasurements(PointMeasurements):
    """The paper's Eq. (35): target readings and, on the same rows, the pose's measured orientation
    ``angles_deg`` (P, 3), the same on every row of a pose."""

    kind: ClassVar[str] = "mixed"
    angles_deg: np.ndarray

    def subset(self, poses: np.ndarray) -> "MixedMeasurements":
        poses = np.asarray(poses, dtype=int)
        points = PointMeasurements.subset(self, poses)
        return MixedMeasurements(**{f.name: getattr(points, f.name) for f in dataclasses.fields(points)},
                                 angles_deg=self.angles_deg[poses])


def read_measurements(path: str | Path, config: Config) -> Measurements:
    """Read and validate a measurement CSV (docs/interfaces.md) for ``config``.

    Errors name the file and line: a missing column, a NaN, an unknown target, a duplicate
    (pose, target), a pose whose actuator values differ between rows, or an unreachable commanded
    pose.
    """
    header = read_header(path)
    joints = JOINT_COLUMNS if "d1_mm" in header or "psi_cmd_deg" not in header else COMMAND_COLUMNS
    if joints == JOINT_COLUMNS and "psi_cmd_deg" in header:
        raise InputError(f"{path}:1: give either d1_mm..d3_mm or psi_cmd_deg..phi_cmd_deg, not both")
    kind = "orientation" if "psi_deg" in header and "target" not in header else "points"
    if kind == "points" and any(c in header for c in ANGLE_COLUMNS):
        missing = [c for c in ANGLE_COLUMNS if c not in header]
        if missing:
            raise InputError(f"{path}:1: a mixed file (target readings and the pose's orientation, Eq. 35) needs all "
                             f"of {', '.join(ANGLE_COLUMNS)}; {missing[0]} is missing")
        kind = "mixed"
    if kind == "points":
        table = read_table(path, numeric=joints + POINT_COLUMNS, text=("pose", "target"))
    elif kind == "mixed":
        table = read_table(path, numeric=joints + POINT_COLUMNS + ANGLE_COLUMNS, text=("pose", "target"))
    else:
        table = read_table(path, numeric=joints + ANGLE_COLUMNS, text=("pose",))
    return _group(table, config, kind, joints)


def _group(table: Table, config: Config, kind: str, joints: tuple[str, ...]) -> Measurements:
    pose_col = table.columns["pose"]
    q = table.matrix(joints)
    order: dict[str, int] = {}
    first: list[int] = []
    for k, pid in enumerate(pose_col):
        if pid not in order:
            order[pid] = len(order)
            first.append(k)
        elif not np.array_equal(q[k], q[first[order[pid]]]):
            j = first[order[pid]]
            raise InputError(f"{table.where(k)}: pose {pid} has {', '.join(joints)} = "
                             f"{', '.join(f'{v:g}' for v in q[k])}, but line {int(table.lines[j])} gave "
                             f"{', '.join(f'{v:g}' for v in q[j])}; one pose is one actuator setting")
        elif kind == "orientation":
            raise InputError(f"{table.where(k)}: pose {pid} appears twice (line {int(table.lines[first[order[pid]]])}); "
                             "orientation-only data have one row per pose")
    first_rows = np.array(first)
    pose_q = q[first_rows]
    pose_ids = tuple(order)
    lines = table.lines[first_rows]
    commanded = None
    if joints == COMMAND_COLUMNS:
        commanded = pose_q
        kin = nominal_kinematics(config)
        labels = [f"{table.source}:{int(ln)} (pose {p})" for ln, p in zip(lines, pose_ids)]
        try:
            d = kin.inverse_angles(np.radians(commanded), labels)
        except UnreachablePose as exc:  # a row commands a pose no slider setting reaches: the file is wrong
            raise InputError(str(exc)) from None
    else:
        d = pose_q
    base = dict(source=table.source, pose_ids=pose_ids, pose_lines=lines, d_mm=d, commanded_deg=commanded)
    if kind == "orientation":
        return OrientationMeasurements(**base, angles_deg=table.matrix(ANGLE_COLUMNS))
    names = config.tracker.target_names
    tindex = {n: i for i, n in enumerate(names)}
    tgt = np.empty(len(table), dtype=int)
    seen: dict[tuple[str, str], int] = {}
    for k, t in enumerate(table.columns["target"]):
        if t not in tindex:
            raise InputError(f"{table.where(k)}: unknown target {t!r} (the config has: {', '.join(names)})")
        key = (pose_col[k], t)
        if key in seen:
            raise InputError(f"{table.where(k)}: pose {key[0]}, target {t} was already read at line "
                             f"{int(table.lines[seen[key]])}")
        seen[key] = k
        tgt[k] = tindex[t]
    points = dict(base, reading_pose=np.array([order[p] for p in pose_col]), reading_target=tgt,
                  xyz_mm=table.matrix(POINT_COLUMNS), reading_lines=table.lines)
    if kind != "mixed":
        return PointMeasurements(**points)
    ang = table.matrix(ANGLE_COLUMNS)
    for k, pid in enumerate(pose_col):
        j = first[order[pid]]
        if not np.array_equal(ang[k], ang[j]):
            raise InputError(f"{table.where(k)}: pose {pid} has {', '.join(ANGLE_COLUMNS)} = "
                             f"{', '.join(f'{v:g}' for v in ang[k])}, but line {int(table.lines[j])} gave "
                             f"{', '.join(f'{v:g}' for v in ang[j])}; a pose has one measured orientation")
    return MixedMeasurements(**points, angles_deg=ang[first_rows])


def measurements_text(meas: Measurements, target_names: tuple[str, ...]) -> str:
    """The CSV text of ``meas`` (actuator columns; commanded angles are not repeated)."""
    if isinstance(meas, OrientationMeasurements):
        rows = [(pid, *meas.d_mm[k], *meas.angles_deg[k]) for k, pid in enumerate(meas.pose_ids)]
        return format_rows(("pose",) + JOINT_COLUMNS + ANGLE_COLUMNS, rows)
    rows = [(meas.pose_ids[p], *meas.d_mm[p], target_names[t], *x)
            for p, t, x in zip(meas.reading_pose, meas.reading_target, meas.xyz_mm)]
    if isinstance(meas, MixedMeasurements):
        rows = [row + tuple(meas.angles_deg[p]) for row, p in zip(rows, meas.reading_pose)]
        return format_rows(("pose",) + JOINT_COLUMNS + ("target",) + POINT_COLUMNS + ANGLE_COLUMNS, rows)
    return format_rows(("pose",) + JOINT_COLUMNS + ("target",) + POINT_COLUMNS, rows)


def write_measurements(path: str | Path, meas: Measurements, target_names: tuple[str, ...]) -> None:
    write_text_atomic(path, measurements_text(meas, target_names))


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


def orientation_std_rad(config: Config) -> float:
    """Scalar sigma of orientation-only readings: the config's value, else the RMS of the fit's."""
    given = config.identification.orientation_noise_deg
    if given is not None:
        return math.radians(given)
    cov = orientation_noise_cov(config.tracker.targets_array(), config.tracker.noise_std_mm)
    return float(np.sqrt(np.trace(cov) / 3.0))


# ---- the model ----------------------------------------------------------------------------------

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
        #: Catalog indices of each target's offset (T, 3) and of the measured-frame rotation (3,).
        self.offset_index = np.array([[cat.index[f"lc_{t}_{ax}"] for ax in "xyz"] for t in cat.target_names])
        self.frame_index = np.array([cat.index[f"frame_{ax}"] for ax in "abg"])
        #: Catalog indices of the registration correction (x, y, z, a, b, g).
        self.registration_index = np.array([cat.index[n] for n in REGISTRATION_NAMES])
        z = cs.SX.sym("z", 18)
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
        d = cs.SX.sym("d", 3)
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
        """R_F: the measured frame is the fitted target frame turned by Rx(a) Ry(b) Rz(g)."""
        return frame_rotation_np(*np.asarray(eps, dtype=float)[self.frame_index])

    def offset_tilt(self, eps: np.ndarray) -> np.ndarray:
        """R_off: the fixed tilt that the target offsets give the fitted frame (R_fit = R_P R_off)."""
        off = np.asarray(eps, dtype=float)[self.offset_index]
        return fit_rotation_np(self.targets, (self.targets + off)[None])[0]

    def predict(self, d_mm: np.ndarray, eps: np.ndarray, z0: np.ndarray | None = None,
                labels: list[str] | None = None, check: bool = True):
        """Readings (N, T, 3) in the tracker frame, platform rotations (N, 3, 3) and joints z (N, 18).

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
        return (p - e[:3]) @ frame_rotation_np(*e[3:])

    def frame_of_readings(self, readings_mm: np.ndarray, eps: np.ndarray | None = None) -> np.ndarray:
        """(N, 3, 3) rotation fitted to (N, T, 3) tracker-frame target readings, in the base frame
        (corrected by the registration entries of ``eps``, when given)."""
        return fit_rotation_np(self.targets, self.base_from_readings(readings_mm, eps))

    def jacobians(self, z: np.ndarray, d_mm: np.ndarray, eps: np.ndarray):
        """Exact derivatives at closed poses: readings (N, 3T, n) and body rotation (N, 3, n) w.r.t. eps."""
        n = len(z)
        E = np.broadcast_to(np.asarray(eps, dtype=float), (n, self.chain.n))
        outs = self.mapped(self.sensitivities, n)(z.T, np.asarray(d_mm).T, E.T)
        m = self.chain.n
        Gz, Ge, Pz, Pe, Rz, Re, r9 = (np.asarray(o) for o in outs)
        Gz = Gz.reshape(18, n, 18).transpose(1, 0, 2)
        Ge = Ge.reshape(18, n, m).transpose(1, 0, 2)
        Pz = Pz.reshape(-1, n, 18).transpose(1, 0, 2)
        Pe = Pe.reshape(-1, n, m).transpose(1, 0, 2)
        Rz = Rz.reshape(9, n, 18).transpose(1, 0, 2)
        Re = Re.reshape(9, n, m).transpose(1, 0, 2)
        dz = -np.linalg.solve(Gz, Ge)
        J_read = Pe + Pz @ dz
        dR = (Re + Rz @ dz).reshape(n, 3, 3, m)
        R = r9.T.reshape(n, 3, 3)
        W = np.einsum("nki,nkjm->nijm", R, dR)  # R^T dR, skew for each column
        return J_read, vee_np(W)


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


# ---- simulation ---------------------------------------------------------------------------------

def simulate(config: Config, d_mm: np.ndarray, eps: np.ndarray, rng: np.random.Generator,
             kind: str = "points", noise_std_mm: float | None = None,
             pose_ids: tuple[str, ...] | None = None, source: str = "<simulated>",
             labels: list[str] | None = None) -> Measurements:
    """Synthetic tracker data from the exact chain with errors ``eps`` (full vector, internal units).

    Every coordinate of every target reading gets Gaussian noise of ``noise_std_mm`` (the config's
    by default). Orientation-only data are the frames fitted to those noisy targets, as in Sec. 6,
    turned by the measured-frame rotation (``frame_*`` entries). Mixed data (Eq. 35) are the target
    readings and, as each pose's measured orientation, the frame fitted to an independent noisy
    reading of the targets, turned the same way.
    """
    if kind not in ("points", "orientation", "mixed"):
        raise InputError(f"--kind: expected points, orientation or mixed, got {kind!r}")
    model = measurement_model(config)
    d = np.atleast_2d(np.asarray(d_mm, dtype=float))
    ids = pose_ids or tuple(str(k) for k in range(len(d)))
    sigma = config.tracker.noise_std_mm if noise_std_mm is None else noise_std_mm
    clean, _, _ = model.predict(d, eps, labels=labels or [f"pose {p}" for p in ids])
    pts = clean + sigma * rng.standard_normal(clean.shape)
    lines = np.arange(len(d)) + 2
    base = dict(source=source, pose_ids=ids, pose_lines=lines, d_mm=d)
    if kind == "orientation":
        # Orientation-only data are referred to the base frame itself (as Sec. 6 reports them).
        R = model.frame_of_readings(pts, eps) @ model.frame_rotation(eps)
        return OrientationMeasurements(**base, angles_deg=angles_deg_for_output(angles_from_matrix_np(R)))
    T = model.n_targets
    points = dict(base, reading_pose=np.repeat(np.arange(len(d)), T), reading_target=np.tile(np.arange(T), len(d)),
                  xyz_mm=pts.reshape(-1, 3), reading_lines=np.arange(len(d) * T) + 2)
    if kind == "mixed":
        other = clean + sigma * rng.standard_normal(clean.shape)
        R = model.frame_of_readings(other, eps) @ model.frame_rotation(eps)
        return MixedMeasurements(**points, angles_deg=angles_deg_for_output(angles_from_matrix_np(R)))
    return PointMeasurements(**points)
