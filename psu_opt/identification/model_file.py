"""The calibrated model file (YAML) that ``calibrate`` writes and ``compensate``/``predict`` read.

Layout::

    psu_opt_model: 1
    config: {...}                 # the nominal config it was identified for (reloads exactly)
    method: nonlinear
    data: {source, kind, poses, readings}
    parameters: [names]           # the identified set
    identified: {name: {value, std, unit}}   # base parameters (catalog units)
    fixed: {name: statement}      # dependent parameters, fixed at 0, with their combination
    identifiability: {...}
    residuals: {...}
    solver: {...}

Only ``config`` and the values under ``identified`` determine predictions; the rest is the record
of how they were obtained. Floats are written with ``repr`` precision, so a reloaded model gives
bit-identical predictions.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import yaml

from psu_opt.compensation import CalibratedManipulator
from psu_opt.config import config_from_dict, config_to_dict
from psu_opt.errors.catalog import build_catalog
from psu_opt.exceptions import InputError
from psu_opt.identification.calibrate import CalibrationResult
from psu_opt.io import write_text_atomic
from psu_opt.measurement import Measurements

FORMAT_VERSION = 1


def _plain(x):
    """numpy scalars and arrays -> plain Python for YAML."""
    if isinstance(x, dict):
        return {str(k): _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    if isinstance(x, np.ndarray):
        return [_plain(v) for v in x.tolist()]
    if isinstance(x, np.generic):
        return x.item()
    return x


def manipulator_from_result(result: CalibrationResult, source: str = "<memory>") -> CalibratedManipulator:
    """The calibrated manipulator of an identification (base values; dependent ones stay 0)."""
    errors = tuple((n, result.values[n]) for n in result.identifiability.base)
    return CalibratedManipulator(result.config, errors, source)


def model_dict(result: CalibrationResult, meas: Measurements) -> dict:
    cat = build_catalog(result.config)
    idf = result.identifiability
    statements = {d: idf.statement(d) for d in idf.dependent}
    return _plain({
        "psu_opt_model": FORMAT_VERSION,
        "config": config_to_dict(result.config),
        "method": result.method,
        "data": {"source": meas.source, "kind": meas.kind, "poses": meas.n_poses, "readings": meas.n_readings},
        "parameters": list(result.names),
        "identified": {n: {"value": result.values[n], "std": result.std[n], "unit": cat.entry(n).unit}
                       for n in idf.base},
        "fixed": statements,
        "poorly_determined_sigma_in_tolerances": result.poorly_determined,
        "identifiability": idf.to_dict(),
        "residuals": {**result.residuals, "flagged": result.flagged},
        "solver": result.solver,
        **({"linearisation_bias": result.linearisation_bias} if result.linearisation_bias else {}),
    })


def save_model(path: str | Path, result: CalibrationResult, meas: Measurements) -> None:
    """Write the model file whole or not at all."""
    write_text_atomic(path, yaml.safe_dump(model_dict(result, meas), sort_keys=False))


def manipulator_from_dict(data: dict, source: str) -> CalibratedManipulator:
    """Rebuild the calibrated manipulator from a parsed model file, validating what predictions use."""
    if data.get("psu_opt_model") != FORMAT_VERSION:
        raise InputError(f"{source}: psu_opt_model: unsupported model format {data.get('psu_opt_model')!r} "
                         f"(this version reads {FORMAT_VERSION})")
    if "config" not in data:
        raise InputError(f"{source}: config: missing (the nominal config the model was identified for)")
    config = config_from_dict(data["config"], source=f"{source}: config")
    ident = data.get("identified")
    if not isinstance(ident, dict):
        raise InputError(f"{source}: identified: expected a mapping of error name to {{value, std, unit}}")
    cat = build_catalog(config)
    errors = []
    for name, entry in ident.items():
        if name not in cat.index:
            raise InputError(f"{source}: identified.{name}: unknown error name")
        if not isinstance(entry, dict) or "value" not in entry:
            raise InputError(f"{source}: identified.{name}: expected a mapping with 'value'")
        v = entry["value"]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v):
            raise InputError(f"{source}: identified.{name}.value: expected a finite number, got {v!r}")
        unit = entry.get("unit", cat.entry(name).unit)
        if unit != cat.entry(name).unit:
            raise InputError(f"{source}: identified.{name}.unit: expected {cat.entry(name).unit}, got {unit!r}")
        errors.append((name, float(v)))
    return CalibratedManipulator(config, tuple(errors), source)
