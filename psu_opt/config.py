"""Typed, frozen configuration loaded once from YAML and validated at the edge.

The contract is in docs/interfaces.md: ``tracker`` and the mechanism's own sections (for the
3-PSU&S ``geometry`` and ``workspace_deg``) are required; ``mechanism:`` names the machine
(:mod:`psu_opt.mechanisms`, the 3-PSU&S when absent), which reads its own sections. Every error
names the file, the key path and what was expected. The shared records live in
:mod:`psu_opt.setup_records` (no dependencies inside psu_opt), a mechanism's in its package.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping

import numpy as np

from psu_opt.catalog import REGISTRATION_NAMES, catalog_names
from psu_opt.io import load_yaml
from psu_opt.mechanisms import DEFAULT_MECHANISM, MECHANISMS, mechanism_of
from psu_opt.reader import Reader, short as _short
from psu_opt.setup_records import (METHODS, PRIORS, REGISTRATION_ESTIMATES, REGULARIZATION_RULES, ROBUST_LOSSES, Config,
                                    Identification,
                                    Registration, Tracker, TrackerNoise, representative_noise_mm)

#: Stated ranges: the tracker noise, errors and tolerances (mm or deg), and the identification options.
NOISE_RANGE_MM = (1e-6, 100.0)
MAX_ERROR = 1e3
IDENTIFICATION_RANGES = {"bound_multiple": (1e-3, 1e4), "robust_scale_sigma": (1e-3, 1e3), "flag_sigma": (1.0, 1e3),
                         "rank_rtol": (1e-16, 0.1), "orientation_noise_deg": (1e-9, 90.0)}
#: The registration parameters each choice estimates.
ESTIMATED_REGISTRATION = {"fixed": (), "translation": REGISTRATION_NAMES[:3], "full": REGISTRATION_NAMES}


def checked_noise_std_mm(value: Any, source: str, key: str = "tracker.noise_std_mm") -> float:
    """A target noise sigma (mm) held to NOISE_RANGE_MM: the config's, or one given elsewhere
    (``simulate --noise-mm``); an error reads ``source: key: what was expected``."""
    return Reader(source).number(value, key, positive=True, limits=NOISE_RANGE_MM)


def _parse_noise(r: Reader, data: Any) -> TrackerNoise:
    """``tracker.noise``: the tracker's own error model (docs/interfaces.md)."""
    key = "tracker.noise"
    n = r.mapping(data, key, {"radial_mm", "transverse_mm", "transverse_per_m_mm"}, {"radial_per_m_mm", "origin_mm"})
    per_m = (0.0, NOISE_RANGE_MM[1])
    return TrackerNoise(radial_mm=checked_noise_std_mm(n["radial_mm"], r.source, f"{key}.radial_mm"),
                        transverse_mm=checked_noise_std_mm(n["transverse_mm"], r.source, f"{key}.transverse_mm"),
                        transverse_per_m_mm=r.number(n["transverse_per_m_mm"], f"{key}.transverse_per_m_mm",
                                                     nonneg=True, limits=per_m),
                        radial_per_m_mm=r.number(n.get("radial_per_m_mm", 0.0), f"{key}.radial_per_m_mm",
                                                 nonneg=True, limits=per_m),
                        origin_mm=r.vector(n["origin_mm"], f"{key}.origin_mm", 3) if "origin_mm" in n else (0.0, 0.0, 0.0))


def _parse_tracker(r: Reader, data: Any) -> Tracker:
    t = r.mapping(data, "tracker", {"targets_mm", "registration"},
                  {"noise_std_mm", "noise", "base_points_mm", "stations", "base_station"})
    given = [k for k in ("noise_std_mm", "noise") if k in t]
    if len(given) != 1:
        raise r.fail("tracker.noise_std_mm", "give exactly one of tracker.noise_std_mm (one isotropic sigma) and "
                     "tracker.noise (the tracker's error model), " + ("not both" if given else "neither is given"))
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
    model = _parse_noise(r, t["noise"]) if "noise" in t else None
    noise = (checked_noise_std_mm(t["noise_std_mm"], r.source) if model is None
             else representative_noise_mm(model, reg.rotation, reg.translation_mm))
    return Tracker(target_names=tuple(names), targets_mm=tuple(coords),
                   registration_rotation=reg.rotation, registration_translation_mm=reg.translation_mm,
                   noise_std_mm=noise, registration_estimate=estimate, noise=model,
                   base_points_mm=_parse_base_points(r, t["base_points_mm"]) if "base_points_mm" in t else (),
                   **_parse_stations(r, t))


def _parse_stations(r: Reader, t: Mapping) -> dict:
    """``tracker.base_station`` and ``tracker.stations`` (docs/interfaces.md, "Several tracker stations")."""
    base = t.get("base_station")
    if "base_station" in t and (not isinstance(base, str) or not base.strip() or "," in base):
        raise r.fail("tracker.base_station", f"expected a station name (text without commas), got {_short(base)}")
    data = t.get("stations")
    if data is None:
        return {"base_station": base}
    if not isinstance(data, Mapping):
        raise r.fail("tracker.stations", "expected a mapping of station name to {rotation, translation_mm}")
    out = []
    for name, entry in data.items():
        key = f"tracker.stations.{name}"
        if not isinstance(name, str) or not name.strip() or "," in name:
            raise r.fail("tracker.stations", f"station names must be non-empty text without commas, got {_short(name)}")
        if name == base:
            raise r.fail(key, f"{name} is the base station (tracker.base_station), whose registration is "
                         "tracker.registration; name it in one place only")
        if isinstance(entry, Mapping) and "estimate" in entry:
            raise r.fail(f"{key}.estimate", "another station's registration is always estimated in full (all six); "
                         "tracker.registration.estimate applies to the base station only")
        out.append((name, _parse_registration(r, entry, key)[0]))
    return {"base_station": base, "stations": tuple(out)}


def _parse_base_points(r: Reader, data: Any) -> tuple[tuple[str, tuple[float, float, float]], ...]:
    if not isinstance(data, Mapping) or not data:
        raise r.fail("tracker.base_points_mm", "expected a mapping of point name to [x, y, z]")
    out = []
    for name, xyz in data.items():
        if not isinstance(name, str) or not name.strip() or "," in name:
            raise r.fail("tracker.base_points_mm",
                         f"point names must be non-empty text without commas, got {_short(name)}")
        out.append((name, r.vector(xyz, f"tracker.base_points_mm.{name}", 3)))
    return tuple(out)


def _parse_registration(r: Reader, data: Any, key: str) -> tuple[Registration, str]:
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
    return _parse_registration(Reader(source), data, key)


def _parse_tolerances(r: Reader, data: Any, spec, target_names) -> tuple[tuple[str, float], ...]:
    if not isinstance(data, Mapping):
        raise r.fail("tolerances", "expected a mapping of error name to tolerance")
    known = set(catalog_names(spec, target_names))
    out = []
    for name, value in data.items():
        if name not in known:
            raise r.fail(f"tolerances.{name}", "unknown error name (see `psu_opt.catalog`)")
        out.append((name, r.number(value, f"tolerances.{name}", positive=True, limits=(0.0, MAX_ERROR))))
    return tuple(sorted(out))


def _parse_identification(r: Reader, data: Any, default_parameters: str) -> Identification:
    """The ``identification`` section; without ``parameters``, the mechanism's default error set."""
    keys = {f for f in Identification.__dataclass_fields__}
    d = r.mapping(data, "identification", set(), keys)
    out: dict[str, Any] = {"parameters": default_parameters}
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


def config_from_dict(data: Any, source: str = "<memory>") -> Config:
    """Validate a parsed YAML document and return a frozen :class:`Config`."""
    r = Reader(source)
    if isinstance(data, Mapping) and "mechanism" in data:
        name = data["mechanism"]
        if not isinstance(name, str) or name not in MECHANISMS:
            raise r.fail("mechanism", f"unknown mechanism {_short(name)} (known: {', '.join(MECHANISMS)})")
    else:
        name = DEFAULT_MECHANISM
    mech = MECHANISMS[name]
    required, optional = mech.setup_keys
    top = r.mapping(data, "", {"tracker"} | required, {"mechanism", "tolerances", "identification"} | optional)
    tracker = _parse_tracker(r, top["tracker"])
    own = mech.read_setup(r, top, tracker.target_names)
    return Config(
        geometry=own["geometry"],
        workspace=own["workspace"],
        tracker=tracker,
        tolerances=(_parse_tolerances(r, top["tolerances"], mech.catalog, tracker.target_names)
                    if "tolerances" in top else ()),
        identification=_parse_identification(r, top["identification"] if top.get("identification") is not None else {},
                                             mech.default_parameters),
        limits=own["limits"],
        source=source,
        mechanism=name,
    )


def load_config(path: str | Path) -> Config:
    """Load and validate a config file (docs/interfaces.md)."""
    return config_from_dict(load_yaml(path), source=str(path))


def config_to_dict(cfg: Config) -> dict:
    """The inverse of :func:`config_from_dict`: a plain mapping that reloads to an equal config.

    The 3-PSU&S, the default, writes no ``mechanism:`` key, so its configs read as they always have.
    """
    own = mechanism_of(cfg).setup_to_dict(cfg)
    limits = own.pop("limits", None)
    out = {
        **({"mechanism": cfg.mechanism} if cfg.mechanism != DEFAULT_MECHANISM else {}),
        **own,
        "tracker": {
            "targets_mm": {n: list(c) for n, c in zip(cfg.tracker.target_names, cfg.tracker.targets_mm)},
            "registration": {**cfg.tracker.registration.to_dict(), "estimate": cfg.tracker.registration_estimate},
            **({"noise_std_mm": cfg.tracker.noise_std_mm} if cfg.tracker.noise is None
               else {"noise": cfg.tracker.noise.to_dict()}),
            **({"base_points_mm": {n: list(p) for n, p in cfg.tracker.base_points_mm}}
               if cfg.tracker.base_points_mm else {}),
            **({"base_station": cfg.tracker.base_station} if cfg.tracker.base_station is not None else {}),
            **({"stations": {n: reg.to_dict() for n, reg in cfg.tracker.stations}} if cfg.tracker.stations else {}),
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
    if limits:
        out["limits"] = limits
    return out
