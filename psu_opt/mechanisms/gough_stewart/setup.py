"""The Gough-Stewart hexapod's set-up records and their config sections: geometry, workspace, limits.

The records are frozen dataclasses read and checked from YAML with :class:`psu_opt.reader.Reader`,
so every message reads ``file: key.path: what was expected``. Section layout: the "Mechanisms"
section of docs/interfaces.md.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from psu_opt.reader import MAX_LENGTH_MM, Reader, checked_range

#: Number of legs (and of joints on each side).
N_LEGS = 6
#: Poses whose scaled leg-Jacobian condition number exceeds this are refused as near-singular. Over
#: the example's workspace (configs/hexapod.yaml) it stays in 4.5..6.
MAX_CONDITION = 1e3
#: Two joints closer than this (mm) are one joint: the geometry is degenerate.
MIN_JOINT_SPACING_MM = 1.0
#: The joints of one side must span a plane: the second singular value of their centred
#: coordinates at least this fraction of the first (collinear joints leave the platform free to turn).
MIN_SPREAD_RATIO = 1e-3
#: rx and ry keep this far from +/-90 deg, where Rz Ry Rx loses a degree of freedom.
EULER_MARGIN_DEG = 5.0
POSE_KEYS = ("px_mm", "py_mm", "pz_mm", "rx_deg", "ry_deg", "rz_deg")


@dataclass(frozen=True)
class Geometry:
    """Nominal joint centres of the hexapod, mm: B_i in the base frame, P_i in the platform frame
    (origin O', the platform's reference point); optional joint axes (unit vectors, as given)."""

    base_joints_mm: tuple[tuple[float, float, float], ...]
    platform_joints_mm: tuple[tuple[float, float, float], ...]
    base_axes: tuple[tuple[float, float, float], ...] | None = None
    platform_axes: tuple[tuple[float, float, float], ...] | None = None

    def base_array(self) -> np.ndarray:
        """(6, 3) B_i, base frame, mm."""
        return np.array(self.base_joints_mm, dtype=float)

    def platform_array(self) -> np.ndarray:
        """(6, 3) P_i, platform frame, mm."""
        return np.array(self.platform_joints_mm, dtype=float)

    def base_axes_array(self) -> np.ndarray:
        """(6, 3) unit axes of the base joints' cones (default the base's +z)."""
        a = np.tile([0.0, 0.0, 1.0], (N_LEGS, 1)) if self.base_axes is None else np.array(self.base_axes, dtype=float)
        return a / np.linalg.norm(a, axis=1, keepdims=True)

    def platform_axes_array(self) -> np.ndarray:
        """(6, 3) unit axes of the platform joints' cones, platform frame (default the platform's -z)."""
        a = (np.tile([0.0, 0.0, -1.0], (N_LEGS, 1)) if self.platform_axes is None
             else np.array(self.platform_axes, dtype=float))
        return a / np.linalg.norm(a, axis=1, keepdims=True)

    @property
    def platform_radius_mm(self) -> float:
        """RMS distance of the P_i from O': the length that makes angular Jacobian columns mm."""
        return float(np.sqrt(np.mean(np.sum(self.platform_array() ** 2, axis=1))))


@dataclass(frozen=True)
class Workspace:
    """Prescribed workspace: closed ranges of O' in the base frame (mm) and of the angles of
    R = Rz(rz) Ry(ry) Rx(rx) (deg)."""

    px_mm: tuple[float, float]
    py_mm: tuple[float, float]
    pz_mm: tuple[float, float]
    rx_deg: tuple[float, float]
    ry_deg: tuple[float, float]
    rz_deg: tuple[float, float]

    def ranges(self) -> np.ndarray:
        """(6, 2) [low, high] in the config's units, in pose-column order."""
        return np.array([getattr(self, k) for k in POSE_KEYS], dtype=float)

    def bounds(self, margin_deg: float = 0.0, margin_mm: float = 0.0) -> np.ndarray:
        """(6, 2) [low, high] in internal units (mm, rad) for (px, py, pz, rx, ry, rz), the positions
        widened by ``margin_mm`` and the angles by ``margin_deg``."""
        out = self.ranges()
        out[:3, 0] -= margin_mm
        out[:3, 1] += margin_mm
        out[3:, 0] -= margin_deg
        out[3:, 1] += margin_deg
        out[3:] = np.radians(out[3:])
        return out

    @property
    def center(self) -> np.ndarray:
        """(6,) the box's centre, internal units."""
        return self.bounds().mean(axis=1)

    def outside(self, poses: np.ndarray) -> np.ndarray:
        """(N,) bool: poses (N, 6), internal units, outside the configured box (rz modulo 360 deg)."""
        x = np.atleast_2d(np.asarray(poses, dtype=float))
        lo, hi = self.bounds().T
        tol = np.array([1e-9] * 3 + [1e-12] * 3)
        out = np.any((x[:, :5] < lo[:5] - tol[:5]) | (x[:, :5] > hi[:5] + tol[:5]), axis=1)
        if hi[5] - lo[5] < 2 * np.pi - 1e-12:
            base = lo[5] - tol[5]
            out |= base + np.mod(x[:, 5] - base, 2 * np.pi) > hi[5] + tol[5]
        return out

    def describe(self) -> str:
        """The ranges, for messages: ``px [-40.0, 40.0], ..., pz [...] mm; rx [...], ... deg``."""
        pos = ", ".join(f"{k[:2]} {list(getattr(self, k))}" for k in POSE_KEYS[:3])
        ang = ", ".join(f"{k[:2]} {list(getattr(self, k))}" for k in POSE_KEYS[3:])
        return f"{pos} mm; {ang} deg"


@dataclass(frozen=True)
class SetupLimits:
    """What the set-up can measure (all optional; ``None`` is no limit). Pose planning drops the
    candidates that break one, and a target out of the tracker's sight from its candidate."""

    #: Leg length (encoder reading) range per leg, [low, high] mm.
    stroke_mm: tuple[tuple[float, float], ...] | None = None
    #: Each leg's largest angle from its base joint's axis, and from its platform joint's axis, deg.
    base_cone_deg: float | None = None
    platform_cone_deg: float | None = None
    #: Line of sight: a target counts where the beam to the tracker meets its nest within this
    #: angle of the nest's normal (platform axes, one per target).
    acceptance_deg: float | None = None
    target_normals: tuple[tuple[float, float, float], ...] = ()
    #: The least angle (geodesic) between two planned poses.
    min_spacing_deg: float | None = None

    def any(self) -> bool:
        return self != SetupLimits()


# ---- readers ---------------------------------------------------------------------------------

def _points(r: Reader, data: Any, key: str) -> tuple[tuple[float, float, float], ...]:
    if not isinstance(data, (list, tuple)):
        raise r.fail(key, f"expected a list of {N_LEGS} points [x, y, z], got {type(data).__name__}")
    if len(data) != N_LEGS:
        raise r.fail(key, f"expected {N_LEGS} points [x, y, z], one per leg; got {len(data)}")
    return tuple(r.vector(p, f"{key}[{i}]", 3, limit=MAX_LENGTH_MM) for i, p in enumerate(data))


def _check_spread(r: Reader, pts: np.ndarray, key: str) -> None:
    dist = np.linalg.norm(pts[:, None] - pts[None], axis=2) + np.eye(N_LEGS) * 1e300
    i, j = np.unravel_index(np.argmin(dist), dist.shape)
    if dist[i, j] < MIN_JOINT_SPACING_MM:
        raise r.fail(key, f"joints {min(i, j) + 1} and {max(i, j) + 1} are {dist[i, j]:.3g} mm apart (at least "
                     f"{MIN_JOINT_SPACING_MM:g} mm): two legs on one joint make a degenerate hexapod")
    s = np.linalg.svd(pts - pts.mean(axis=0), compute_uv=False)
    if s[1] < MIN_SPREAD_RATIO * s[0]:
        raise r.fail(key, "the six joints are collinear: the legs cannot hold the platform's rotation about "
                     "their line")


def _axes(r: Reader, data: Any, key: str):
    pts = _points(r, data, key)
    for i, v in enumerate(pts):
        if np.linalg.norm(v) < 1e-9:
            raise r.fail(f"{key}[{i}]", "expected a non-zero direction")
    return pts


def read_geometry(r: Reader, data: Any) -> Geometry:
    g = r.mapping(data, "geometry", {"base_joints_mm", "platform_joints_mm"}, {"base_axes", "platform_axes"})
    base = _points(r, g["base_joints_mm"], "geometry.base_joints_mm")
    plat = _points(r, g["platform_joints_mm"], "geometry.platform_joints_mm")
    _check_spread(r, np.array(base), "geometry.base_joints_mm")
    _check_spread(r, np.array(plat), "geometry.platform_joints_mm")
    return Geometry(base, plat,
                    _axes(r, g["base_axes"], "geometry.base_axes") if g.get("base_axes") is not None else None,
                    _axes(r, g["platform_axes"], "geometry.platform_axes") if g.get("platform_axes") is not None
                    else None)


def read_workspace(r: Reader, data: Any) -> Workspace:
    w = r.mapping(data, "workspace", set(POSE_KEYS))
    ranges = {}
    for k in POSE_KEYS:
        limit = MAX_LENGTH_MM if k.endswith("_mm") else 360.0
        ranges[k] = checked_range(r, w[k], f"workspace.{k}", limit)
    for k in ("rx_deg", "ry_deg"):
        lo, hi = ranges[k]
        if max(abs(lo), abs(hi)) > 90.0 - EULER_MARGIN_DEG:
            raise r.fail(f"workspace.{k}", f"{[lo, hi]} comes within {EULER_MARGIN_DEG:g} deg of +/-90 deg, where "
                         "R = Rz(rz) Ry(ry) Rx(rx) loses a degree of freedom")
    lo, hi = ranges["rz_deg"]
    if hi - lo > 360.0:
        raise r.fail("workspace.rz_deg", f"a range wider than 360 deg, got {[lo, hi]}")
    return Workspace(**ranges)


def read_limits(r: Reader, data: Any, target_names) -> SetupLimits:
    d = r.mapping(data, "limits", set(), {"stroke_mm", "joint_cone_deg", "line_of_sight", "min_spacing_deg"})
    out: dict[str, Any] = {}
    if "stroke_mm" in d:
        v = d["stroke_mm"]
        if isinstance(v, list) and v and all(isinstance(x, list) for x in v):
            if len(v) != N_LEGS:
                raise r.fail("limits.stroke_mm", f"expected one [low, high] for every leg or {N_LEGS} of them, one per "
                             f"leg; got {len(v)}")
            out["stroke_mm"] = tuple(checked_range(r, x, f"limits.stroke_mm[{i}]", MAX_LENGTH_MM)
                                     for i, x in enumerate(v))
        else:
            out["stroke_mm"] = (checked_range(r, v, "limits.stroke_mm", MAX_LENGTH_MM),) * N_LEGS
    if "joint_cone_deg" in d:
        c = r.mapping(d["joint_cone_deg"], "limits.joint_cone_deg", set(), {"base", "platform"})
        for k in ("base", "platform"):
            if k in c:
                out[f"{k}_cone_deg"] = r.number(c[k], f"limits.joint_cone_deg.{k}", positive=True, limits=(0.0, 180.0))
    if "line_of_sight" in d:
        los = r.mapping(d["line_of_sight"], "limits.line_of_sight", {"acceptance_deg", "normals"})
        out["acceptance_deg"] = r.number(los["acceptance_deg"], "limits.line_of_sight.acceptance_deg", positive=True,
                                         limits=(0.0, 90.0))
        normals = r.mapping(los["normals"], "limits.line_of_sight.normals", set(target_names))
        vecs = []
        for name in target_names:
            v = np.array(r.vector(normals[name], f"limits.line_of_sight.normals.{name}", 3))
            if np.linalg.norm(v) < 1e-9:
                raise r.fail(f"limits.line_of_sight.normals.{name}", "expected a non-zero direction")
            vecs.append(tuple(float(x) for x in v))
        out["target_normals"] = tuple(vecs)
    if "min_spacing_deg" in d:
        out["min_spacing_deg"] = r.number(d["min_spacing_deg"], "limits.min_spacing_deg", positive=True,
                                          limits=(0.0, 180.0))
    return SetupLimits(**out)


def leg_lengths_np(geometry: Geometry, R: np.ndarray, p_mm: np.ndarray) -> np.ndarray:
    """(N, 6) nominal leg lengths |p + R P_i - B_i| at frames (N, 3, 3), (N, 3) (the closed form in NumPy)."""
    q = p_mm[:, None, :] + np.einsum("nij,lj->nli", R, geometry.platform_array()) - geometry.base_array()
    return np.linalg.norm(q, axis=2)


def box_corners(workspace: Workspace) -> np.ndarray:
    """(65, 6) the 64 corners of the workspace box and its centre, internal units."""
    lo, hi = workspace.bounds().T
    bits = (np.arange(64)[:, None] >> np.arange(6)) & 1
    return np.vstack([lo + bits * (hi - lo), workspace.center])


def check_workspace(r: Reader, geometry: Geometry, workspace: Workspace, limits: SetupLimits, frames,
                    condition) -> None:
    """Refuse a workspace the nominal hexapod cannot reach: a corner or the centre where a leg
    would have no length or the legs are near-singular, or (with ``limits.stroke_mm``) a centre
    whose leg lengths are all outside the stroke. ``frames(poses) -> (R, p)`` and
    ``condition(poses) -> (N,)`` come from the kinematics."""
    poses = box_corners(workspace)
    R, p = frames(poses)
    d = leg_lengths_np(geometry, R, p)
    cond = condition(poses)
    bad = np.flatnonzero(~(np.min(d, axis=1) > MIN_JOINT_SPACING_MM) | ~(cond < MAX_CONDITION))
    if bad.size:
        k = int(bad[0])
        where = "the centre" if k == len(poses) - 1 else f"corner {k + 1}"
        x = np.concatenate([poses[k, :3], np.degrees(poses[k, 3:])])
        raise r.fail("workspace", f"the nominal inverse is unreachable at {where} of the box (px, py, pz {x[:3].round(3).tolist()} "
                     f"mm, rx, ry, rz {x[3:].round(3).tolist()} deg): " + (
                         f"the legs are near-singular (condition {cond[k]:.3g})" if np.min(d[k]) > MIN_JOINT_SPACING_MM
                         else "a leg has no length"))
    if limits.stroke_mm is not None:
        lo, hi = np.array(limits.stroke_mm).T
        c = d[-1]
        out = np.flatnonzero((c < lo) | (c > hi))
        if out.size:
            i = int(out[0])
            raise r.fail("limits.stroke_mm", f"leg {i + 1} needs {c[i]:.3f} mm at the workspace's centre, outside its "
                         f"stroke [{lo[i]:g}, {hi[i]:g}] mm")


# ---- writers ---------------------------------------------------------------------------------

def limits_to_dict(lim: SetupLimits, target_names) -> dict:
    """The ``limits`` section that reloads to ``lim`` (empty when there are none)."""
    out: dict[str, Any] = {}
    if lim.stroke_mm is not None:
        out["stroke_mm"] = [list(x) for x in lim.stroke_mm]
    cone = {k: v for k, v in (("base", lim.base_cone_deg), ("platform", lim.platform_cone_deg)) if v is not None}
    if cone:
        out["joint_cone_deg"] = cone
    if lim.acceptance_deg is not None:
        out["line_of_sight"] = {"acceptance_deg": lim.acceptance_deg,
                                "normals": {n: list(v) for n, v in zip(target_names, lim.target_normals)}}
    if lim.min_spacing_deg is not None:
        out["min_spacing_deg"] = lim.min_spacing_deg
    return out


def setup_to_dict(geometry: Geometry, workspace: Workspace) -> dict:
    """The ``geometry`` and ``workspace`` sections that reload to these records."""
    g: dict[str, Any] = {"base_joints_mm": [list(p) for p in geometry.base_joints_mm],
                         "platform_joints_mm": [list(p) for p in geometry.platform_joints_mm]}
    if geometry.base_axes is not None:
        g["base_axes"] = [list(a) for a in geometry.base_axes]
    if geometry.platform_axes is not None:
        g["platform_axes"] = [list(a) for a in geometry.platform_axes]
    return {"geometry": g, "workspace": {k: list(getattr(workspace, k)) for k in POSE_KEYS}}
