"""The 3-PSU&S's set-up records and their config sections: geometry, workspace_deg and limits.

The records are frozen dataclasses read and checked from YAML with :class:`psu_opt.reader.Reader`,
so every message reads ``file: key.path: what was expected``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from psu_opt.reader import MAX_LENGTH_MM, Reader, checked_range

#: Poses whose scaled Jx condition number exceeds this are refused as near-singular. Over the
#: paper's workspace it stays in 3..14 and reaches about 50 at phi = -5 deg; it passes 1e3 only
#: close to the torsion singularity (phi = 0 at zero tilt, moving with the tilt).
MAX_CONDITION = 1e3
#: A workspace's torsion range keeps at least this far from phi = 0 (mod 360), the torsion
#: singularity at zero tilt; there the forward position's two branches meet. The paper's workspace
#: ends 15 deg from it, its Table 6 poses 20 deg.
TORSION_MARGIN_DEG = 10.0


@dataclass(frozen=True)
class Geometry:
    """Nominal dimensions of the 3-PSU&S manipulator (paper Table 3), mm."""

    a_mm: float
    b_mm: float
    l_mm: float
    h_mm: float
    h0_mm: float


@dataclass(frozen=True)
class Workspace:
    """Prescribed workspace as closed ranges of the tilt-and-torsion angles, degrees."""

    psi_deg: tuple[float, float]
    theta_deg: tuple[float, float]
    phi_deg: tuple[float, float]

    def bounds_rad(self, margin_deg: float = 0.0) -> np.ndarray:
        """(3, 2) array of [low, high] in rad for (psi, theta, phi), widened by ``margin_deg``.

        theta is never widened below 0, since the tilt is non-negative by definition.
        """
        out = np.radians(np.array([self.psi_deg, self.theta_deg, self.phi_deg], dtype=float))
        out[:, 0] -= math.radians(margin_deg)
        out[:, 1] += math.radians(margin_deg)
        out[1, 0] = max(out[1, 0], 0.0)
        return out

    def outside(self, angles_rad: np.ndarray) -> np.ndarray:
        """(N,) bool: targets outside the configured workspace (psi and phi taken modulo 360 deg)."""
        lo, hi = self.bounds_rad().T
        a = np.atleast_2d(angles_rad)
        out = (a[:, 1] < lo[1] - 1e-12) | (a[:, 1] > hi[1] + 1e-12)
        for k in (0, 2):
            if hi[k] - lo[k] < 2 * np.pi - 1e-12:
                wrapped = lo[k] + np.mod(a[:, k] - lo[k], 2 * np.pi)
                out |= wrapped > hi[k] + 1e-12
        return out

    def describe(self) -> str:
        """The ranges, for messages: ``psi [0.0, 360.0], theta [0.0, 30.0], phi [-80.0, -15.0] deg``."""
        return f"psi {list(self.psi_deg)}, theta {list(self.theta_deg)}, phi {list(self.phi_deg)} deg"


@dataclass(frozen=True)
class SetupLimits:
    """What the set-up can measure (all optional; ``None`` is no limit). Pose planning drops the
    candidates that break one, and a target out of the tracker's sight from its candidate."""

    #: Slider stroke per limb, [low, high] mm.
    stroke_mm: tuple[tuple[float, float], ...] | None = None
    #: Half-angle of the central spherical joint's cone: the platform axis w from the base z axis.
    spherical_cone_deg: float | None = None
    #: U-joint ranges: the leg's angle from the platform normal, in the radial and in the
    #: tangential plane of its limb (platform axes), [low, high] deg.
    u_radial_deg: tuple[float, float] | None = None
    u_tangential_deg: tuple[float, float] | None = None
    #: Line of sight: a target counts where the beam to the tracker meets its nest within this
    #: angle of the nest's normal (platform axes, one per target).
    acceptance_deg: float | None = None
    target_normals: tuple[tuple[float, float, float], ...] = ()
    #: The least angle (geodesic) between two planned poses.
    min_spacing_deg: float | None = None

    def any(self) -> bool:
        return self != SetupLimits()



def read_geometry(r: Reader, data: Any) -> Geometry:
    keys = {"a_mm", "b_mm", "l_mm", "h_mm", "h0_mm"}
    g = r.mapping(data, "geometry", keys)
    return Geometry(**{k: r.number(g[k], f"geometry.{k}", positive=True, limits=(0.0, MAX_LENGTH_MM))
                       for k in sorted(keys)})


def read_workspace(r: Reader, data: Any) -> Workspace:
    w = r.mapping(data, "workspace_deg", {"psi", "theta", "phi"})
    ranges = {}
    for k in ("psi", "theta", "phi"):
        lo, hi = r.vector(w[k], f"workspace_deg.{k}", 2)
        if not lo < hi:
            raise r.fail(f"workspace_deg.{k}", f"expected [low, high] with low < high, got {[lo, hi]}")
        ranges[k] = (lo, hi)
    th_lo, th_hi = ranges["theta"]
    if th_lo < 0 or th_hi >= 90:
        raise r.fail("workspace_deg.theta", f"the tilt must lie in [0, 90) deg, got {[th_lo, th_hi]}")
    if ranges["psi"][1] - ranges["psi"][0] > 360 or ranges["phi"][1] - ranges["phi"][0] > 360:
        raise r.fail("workspace_deg", "a range of psi or phi wider than 360 deg")
    lo, hi = ranges["phi"]
    # The nearest multiple of 360 deg to the range: the torsion singularity (phi = 0 at zero tilt).
    k = math.floor((lo + hi) / 720.0 + 0.5) * 360.0
    gap = 0.0 if lo <= k <= hi else min(abs(lo - k), abs(hi - k))
    if gap < TORSION_MARGIN_DEG:
        raise r.fail("workspace_deg.phi", f"{[lo, hi]} comes within {gap:g} deg of the torsion singularity at phi = "
                     f"{k:g} deg (at zero tilt; errors move it); keep phi at least {TORSION_MARGIN_DEG:g} deg from it, or "
                     "split the workspace into one config on each side")
    return Workspace(psi_deg=ranges["psi"], theta_deg=ranges["theta"], phi_deg=ranges["phi"])



def read_limits(r: Reader, data: Any, target_names) -> SetupLimits:
    d = r.mapping(data, "limits", set(), {"stroke_mm", "spherical_cone_deg", "u_joint_deg", "line_of_sight",
                                          "min_spacing_deg"})
    out: dict[str, Any] = {}
    if "stroke_mm" in d:
        v = d["stroke_mm"]
        if isinstance(v, list) and v and all(isinstance(x, list) for x in v):
            if len(v) != 3:
                raise r.fail("limits.stroke_mm", f"expected one [low, high] for every slider or three of them, one per "
                             f"slider; got {len(v)}")
            out["stroke_mm"] = tuple(checked_range(r, x, f"limits.stroke_mm[{i}]", MAX_LENGTH_MM) for i, x in enumerate(v))
        else:
            out["stroke_mm"] = (checked_range(r, v, "limits.stroke_mm", MAX_LENGTH_MM),) * 3
    if "spherical_cone_deg" in d:
        out["spherical_cone_deg"] = r.number(d["spherical_cone_deg"], "limits.spherical_cone_deg", positive=True,
                                             limits=(0.0, 180.0))
    if "u_joint_deg" in d:
        u = r.mapping(d["u_joint_deg"], "limits.u_joint_deg", set(), {"radial", "tangential"})
        for k in ("radial", "tangential"):
            if k in u:
                out[f"u_{k}_deg"] = checked_range(r, u[k], f"limits.u_joint_deg.{k}", 180.0)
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
            vecs.append(tuple(float(x) for x in v / np.linalg.norm(v)))
        out["target_normals"] = tuple(vecs)
    if "min_spacing_deg" in d:
        out["min_spacing_deg"] = r.number(d["min_spacing_deg"], "limits.min_spacing_deg", positive=True,
                                          limits=(0.0, 180.0))
    return SetupLimits(**out)


def limits_to_dict(lim: SetupLimits, target_names) -> dict:
    """The ``limits`` section that reloads to ``lim`` (empty when there are none)."""
    out: dict[str, Any] = {}
    if lim.stroke_mm is not None:
        out["stroke_mm"] = [list(x) for x in lim.stroke_mm]
    if lim.spherical_cone_deg is not None:
        out["spherical_cone_deg"] = lim.spherical_cone_deg
    u = {k: list(v) for k, v in (("radial", lim.u_radial_deg), ("tangential", lim.u_tangential_deg)) if v is not None}
    if u:
        out["u_joint_deg"] = u
    if lim.acceptance_deg is not None:
        out["line_of_sight"] = {"acceptance_deg": lim.acceptance_deg,
                                "normals": {n: list(v) for n, v in zip(target_names, lim.target_normals)}}
    if lim.min_spacing_deg is not None:
        out["min_spacing_deg"] = lim.min_spacing_deg
    return out


def setup_to_dict(geometry: Geometry, workspace: Workspace) -> dict:
    """The ``geometry`` and ``workspace_deg`` sections that reload to these records."""
    return {
        "geometry": {k: getattr(geometry, k) for k in ("a_mm", "b_mm", "l_mm", "h_mm", "h0_mm")},
        "workspace_deg": {
            "psi": list(workspace.psi_deg),
            "theta": list(workspace.theta_deg),
            "phi": list(workspace.phi_deg),
        },
    }
