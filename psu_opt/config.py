"""Typed, frozen configuration loaded once from YAML and validated at the edge.

The contract is in docs/interfaces.md: ``geometry``, ``workspace_deg`` and ``tracker`` are required.
Every error names the file, the key path and what was expected. The records themselves live in
:mod:`psu_opt.setup_records` (no dependencies inside psu_opt) and are re-exported here.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from psu_opt.errors.catalog import REGISTRATION_NAMES, catalog_names
from psu_opt.exceptions import InputError
from psu_opt.io import load_yaml, short_repr
from psu_opt.setup_records import (METHODS, PRIORS, REGULARIZATION_RULES, ROBUST_LOSSES, Config, Geometry,
                                    Identification, Registration, SetupLimits, Tracker, Workspace)

#: Poses whose scaled Jx condition number exceeds this are refused as near-singular. Over the
#: paper's workspace it stays in 3..14 and reaches about 50 at phi = -5 deg; it passes 1e3 only
#: close to the torsion singularity (phi = 0 at zero tilt, moving with the tilt).
MAX_CONDITION = 1e3
#: Stated ranges: lengths (geometry, target and base-point coordinates, registration translation),
#: the tracker noise, errors and tolerances (mm or deg), and the identification options.
MAX_LENGTH_MM = 1e5
NOISE_RANGE_MM = (1e-6, 100.0)
MAX_ERROR = 1e3
IDENTIFICATION_RANGES = {"bound_multiple": (1e-3, 1e4), "robust_scale_sigma": (1e-3, 1e3), "flag_sigma": (1.0, 1e3),
                         "rank_rtol": (1e-16, 0.1), "orientation_noise_deg": (1e-9, 90.0)}
#: A workspace's torsion range keeps at least this far from phi = 0 (mod 360), the torsion
#: singularity at zero tilt; there the forward position's two branches meet. The paper's workspace
#: ends 15 deg from it, its Table 6 poses 20 deg.
TORSION_MARGIN_DEG = 10.0
#: What calibration estimates of the tracker registration (``tracker.registration.estimate``).
REGISTRATION_ESTIMATES = ("fixed", "translation", "full")
#: The registration parameters each choice estimates.
ESTIMATED_REGISTRATION = {"fixed": (), "translation": REGISTRATION_NAMES[:3], "full": REGISTRATION_NAMES}


def _short(value: Any) -> str:
    """A user's value for a message, cut without walking more of it than is shown."""
    return short_repr(value, 60)


def _digits(value: int) -> str:
    """How many decimal digits an integer has (str() refuses past 4300 digits: then about how many)."""
    try:
        return str(len(str(abs(value))))
    except ValueError:
        return f"about {int(value.bit_length() * math.log10(2)) + 1}"


class _Reader:
    """Validation helpers that all report ``file: key.path: what was expected``."""

    def __init__(self, source: str):
        self.source = source

    def fail(self, key: str, what: str) -> InputError:
        return InputError(f"{self.source}: {key}: {what}" if key else f"{self.source}: {what}")

    def mapping(self, value: Any, key: str, required: set[str], optional: set[str] = frozenset()):
        if not isinstance(value, Mapping):
            raise self.fail(key, f"expected a mapping, got {type(value).__name__}")
        for k in value:
            if not isinstance(k, str):
                raise self.fail(key, f"keys must be strings, got {_short(k)}")
        unknown = sorted(set(value) - required - set(optional))
        if unknown:
            allowed = ", ".join(sorted(required | set(optional)))
            raise self.fail(f"{key}.{unknown[0]}" if key else unknown[0],
                            f"unknown key (allowed here: {allowed})")
        missing = sorted(required - set(value))
        if missing:
            raise self.fail(f"{key}.{missing[0]}" if key else missing[0], "required key is missing")
        return value

    def number(self, value: Any, key: str, positive: bool = False, nonneg: bool = False,
               limits: tuple[float, float] | None = None) -> float:
        """A finite number; ``limits`` (low, high) is its stated range, both ends included."""
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self.fail(key, f"expected a number, got {type(value).__name__} {_short(value)}")
        try:
            x = float(value)
        except OverflowError:
            raise self.fail(key, f"expected a finite number, got an integer of {_digits(value)} digits") from None
        if not math.isfinite(x):
            raise self.fail(key, f"expected a finite number, got {_short(value)}")
        if positive and x <= 0:
            what = "length" if key.endswith("_mm") else "value"
            raise self.fail(key, f"expected a positive {what}, got {_short(value)}")
        if nonneg and x < 0:
            raise self.fail(key, f"expected a non-negative number, got {_short(value)}")
        if limits is not None and not limits[0] <= x <= limits[1]:
            raise self.fail(key, f"expected a value in [{limits[0]:g}, {limits[1]:g}], got {_short(value)}")
        return x

    def vector(self, value: Any, key: str, n: int, limit: float = 10 * MAX_LENGTH_MM) -> tuple[float, ...]:
        """``n`` finite numbers, each within +/- ``limit``."""
        if not isinstance(value, (list, tuple)) or len(value) != n:
            raise self.fail(key, f"expected a list of {n} numbers, got {_short(value)}")
        return tuple(self.number(v, f"{key}[{i}]", limits=(-limit, limit)) for i, v in enumerate(value))


def checked_noise_std_mm(value: Any, source: str, key: str = "tracker.noise_std_mm") -> float:
    """A target noise sigma (mm) held to NOISE_RANGE_MM: the config's, or one given elsewhere
    (``simulate --noise-mm``); an error reads ``source: key: what was expected``."""
    return _Reader(source).number(value, key, positive=True, limits=NOISE_RANGE_MM)


def _parse_geometry(r: _Reader, data: Any) -> Geometry:
    keys = {"a_mm", "b_mm", "l_mm", "h_mm", "h0_mm"}
    g = r.mapping(data, "geometry", keys)
    return Geometry(**{k: r.number(g[k], f"geometry.{k}", positive=True, limits=(0.0, MAX_LENGTH_MM))
                       for k in sorted(keys)})


def _parse_workspace(r: _Reader, data: Any) -> Workspace:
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


def _parse_tracker(r: _Reader, data: Any) -> Tracker:
    t = r.mapping(data, "tracker", {"targets_mm", "registration", "noise_std_mm"}, {"base_points_mm"})
    targets = t["targets_mm"]
    if not isinstance(targets, Mapping) or not targets:
        raise r.fail("tracker.targets_mm", "expected a mapping of target name to [u, v, w]")
    names, coords = [], []
    for name, xyz in targets.items():
        if not isinstance(name, str) or not name.strip() or "," in name:
            raise r.fail("tracker.targets_mm",
                         f"target names must be non-empty text without commas, got {_short(name)}")
        names.append(name)
        coords.append(r.vector(xyz, f"tracker.targets_mm.{name}", 3))
    pts = np.array(coords, dtype=float)
    if len(names) < 3:
        raise r.fail("tracker.targets_mm", f"expected at least three targets, got {len(names)}")
    centred = pts - pts.mean(axis=0)
    sv = np.linalg.svd(centred, compute_uv=False)
    if sv[1] <= 1e-6 * max(sv[0], 1.0):
        raise r.fail("tracker.targets_mm", "the targets are collinear; at least three non-collinear targets are needed")
    reg, estimate = _parse_registration(r, t["registration"], "tracker.registration")
    noise = checked_noise_std_mm(t["noise_std_mm"], r.source)
    return Tracker(target_names=tuple(names), targets_mm=tuple(coords),
                   registration_rotation=reg.rotation, registration_translation_mm=reg.translation_mm,
                   noise_std_mm=noise, registration_estimate=estimate,
                   base_points_mm=_parse_base_points(r, t["base_points_mm"]) if "base_points_mm" in t else ())


def _parse_base_points(r: _Reader, data: Any) -> tuple[tuple[str, tuple[float, float, float]], ...]:
    if not isinstance(data, Mapping) or not data:
        raise r.fail("tracker.base_points_mm", "expected a mapping of point name to [x, y, z]")
    out = []
    for name, xyz in data.items():
        if not isinstance(name, str) or not name.strip() or "," in name:
            raise r.fail("tracker.base_points_mm",
                         f"point names must be non-empty text without commas, got {_short(name)}")
        out.append((name, r.vector(xyz, f"tracker.base_points_mm.{name}", 3)))
    return tuple(out)


def _parse_registration(r: _Reader, data: Any, key: str) -> tuple[Registration, str]:
    reg = r.mapping(data, key, {"rotation", "translation_mm"}, {"estimate"})
    estimate = reg.get("estimate", "translation")
    if estimate not in REGISTRATION_ESTIMATES:
        raise r.fail(f"{key}.estimate", f"expected one of {', '.join(REGISTRATION_ESTIMATES)}, got {_short(estimate)}")
    rot = reg["rotation"]
    if not isinstance(rot, (list, tuple)) or len(rot) != 3:
        raise r.fail(f"{key}.rotation", "expected a 3x3 list of lists")
    rows = tuple(r.vector(row, f"{key}.rotation[{i}]", 3) for i, row in enumerate(rot))
    rmat = np.array(rows)
    orth_err = float(np.abs(rmat.T @ rmat - np.eye(3)).max())
    if orth_err > 1e-6:
        raise r.fail(f"{key}.rotation", f"not orthonormal (max |R^T R - I| = {orth_err:.3g})")
    if np.linalg.det(rmat) < 0:
        raise r.fail(f"{key}.rotation", "a reflection (det = -1), expected a proper rotation")
    return Registration(rows, r.vector(reg["translation_mm"], f"{key}.translation_mm", 3)), estimate


def registration_from_dict(data: Any, source: str, key: str = "registration") -> tuple[Registration, str]:
    """Validate a registration mapping ``{rotation, translation_mm[, estimate]}`` found at ``key``
    of ``source``; returns the transform and the estimate choice."""
    return _parse_registration(_Reader(source), data, key)


def _parse_tolerances(r: _Reader, data: Any, target_names) -> tuple[tuple[str, float], ...]:
    if not isinstance(data, Mapping):
        raise r.fail("tolerances", "expected a mapping of error name to tolerance")
    known = set(catalog_names(target_names))
    out = []
    for name, value in data.items():
        if name not in known:
            raise r.fail(f"tolerances.{name}", "unknown error name (see `psu_opt.errors.catalog`)")
        out.append((name, r.number(value, f"tolerances.{name}", positive=True, limits=(0.0, MAX_ERROR))))
    return tuple(sorted(out))


def _parse_identification(r: _Reader, data: Any) -> Identification:
    keys = {f for f in Identification.__dataclass_fields__}
    d = r.mapping(data, "identification", set(), keys)
    out: dict[str, Any] = {}
    if "parameters" in d:
        v = d["parameters"]
        if isinstance(v, str):
            out["parameters"] = v
        elif isinstance(v, list) and v and all(isinstance(x, str) for x in v):
            out["parameters"] = tuple(v)
        else:
            raise r.fail("identification.parameters", "expected a subset name or a non-empty list of error names")
    for key, choices in (("method", METHODS), ("robust_loss", ROBUST_LOSSES),
                         ("regularization", REGULARIZATION_RULES), ("prior", PRIORS)):
        if key in d:
            if d[key] not in choices:
                raise r.fail(f"identification.{key}", f"expected one of {', '.join(choices)}, got {_short(d[key])}")
            out[key] = d[key]
    for key in ("bound_multiple", "robust_scale_sigma", "flag_sigma", "rank_rtol", "orientation_noise_deg"):
        if key in d:
            out[key] = r.number(d[key], f"identification.{key}", positive=True, limits=IDENTIFICATION_RANGES[key])
    if "max_iterations" in d:
        v = d["max_iterations"]
        if isinstance(v, bool) or not isinstance(v, int) or v < 1:
            raise r.fail("identification.max_iterations", f"expected a positive integer, got {_short(v)}")
        out["max_iterations"] = v
    return Identification(**out)


def _range(r: _Reader, value: Any, key: str, limit: float) -> tuple[float, float]:
    lo, hi = r.vector(value, key, 2, limit=limit)
    if not lo < hi:
        raise r.fail(key, f"expected [low, high] with low < high, got {[lo, hi]}")
    return lo, hi


def _parse_limits(r: _Reader, data: Any, target_names) -> SetupLimits:
    d = r.mapping(data, "limits", set(), {"stroke_mm", "spherical_cone_deg", "u_joint_deg", "line_of_sight",
                                          "min_spacing_deg"})
    out: dict[str, Any] = {}
    if "stroke_mm" in d:
        v = d["stroke_mm"]
        if isinstance(v, list) and v and all(isinstance(x, list) for x in v):
            if len(v) != 3:
                raise r.fail("limits.stroke_mm", f"expected one [low, high] for every slider or three of them, one per "
                             f"slider; got {len(v)}")
            out["stroke_mm"] = tuple(_range(r, x, f"limits.stroke_mm[{i}]", MAX_LENGTH_MM) for i, x in enumerate(v))
        else:
            out["stroke_mm"] = (_range(r, v, "limits.stroke_mm", MAX_LENGTH_MM),) * 3
    if "spherical_cone_deg" in d:
        out["spherical_cone_deg"] = r.number(d["spherical_cone_deg"], "limits.spherical_cone_deg", positive=True,
                                             limits=(0.0, 180.0))
    if "u_joint_deg" in d:
        u = r.mapping(d["u_joint_deg"], "limits.u_joint_deg", set(), {"radial", "tangential"})
        for k in ("radial", "tangential"):
            if k in u:
                out[f"u_{k}_deg"] = _range(r, u[k], f"limits.u_joint_deg.{k}", 180.0)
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


def config_from_dict(data: Any, source: str = "<memory>") -> Config:
    """Validate a parsed YAML document and return a frozen :class:`Config`."""
    r = _Reader(source)
    top = r.mapping(data, "", {"geometry", "workspace_deg", "tracker"}, {"tolerances", "identification", "limits"})
    tracker = _parse_tracker(r, top["tracker"])
    return Config(
        geometry=_parse_geometry(r, top["geometry"]),
        workspace=_parse_workspace(r, top["workspace_deg"]),
        tracker=tracker,
        tolerances=(_parse_tolerances(r, top["tolerances"], tracker.target_names)
                    if "tolerances" in top else ()),
        identification=(_parse_identification(r, top["identification"])
                        if top.get("identification") is not None else Identification()),
        limits=_parse_limits(r, top["limits"], tracker.target_names) if top.get("limits") is not None else SetupLimits(),
        source=source,
    )


def load_config(path: str | Path) -> Config:
    """Load and validate a config file (docs/interfaces.md)."""
    return config_from_dict(load_yaml(path), source=str(path))


def config_to_dict(cfg: Config) -> dict:
    """The inverse of :func:`config_from_dict`: a plain mapping that reloads to an equal config."""
    g = cfg.geometry
    out = {
        "geometry": {k: getattr(g, k) for k in ("a_mm", "b_mm", "l_mm", "h_mm", "h0_mm")},
        "workspace_deg": {
            "psi": list(cfg.workspace.psi_deg),
            "theta": list(cfg.workspace.theta_deg),
            "phi": list(cfg.workspace.phi_deg),
        },
        "tracker": {
            "targets_mm": {n: list(c) for n, c in zip(cfg.tracker.target_names, cfg.tracker.targets_mm)},
            "registration": {**cfg.tracker.registration.to_dict(), "estimate": cfg.tracker.registration_estimate},
            "noise_std_mm": cfg.tracker.noise_std_mm,
            **({"base_points_mm": {n: list(p) for n, p in cfg.tracker.base_points_mm}}
               if cfg.tracker.base_points_mm else {}),
        },
    }
    if cfg.tolerances:
        out["tolerances"] = dict(cfg.tolerances)
    ident = {k: getattr(cfg.identification, k) for k in Identification.__dataclass_fields__
             if getattr(cfg.identification, k) != getattr(Identification(), k)}
    if ident:
        if isinstance(ident.get("parameters"), tuple):
            ident["parameters"] = list(ident["parameters"])
        out["identification"] = ident
    if cfg.limits.any():
        out["limits"] = limits_to_dict(cfg.limits, cfg.tracker.target_names)
    return out
