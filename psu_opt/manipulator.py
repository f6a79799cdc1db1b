"""The manipulator model: one object for the nominal and the calibrated machine.

A :class:`ManipulatorModel` is what identification returns and what compensation, prediction,
validation, design and the command line consume. It owns:

- the config's geometry, workspace and tracker set-up, and through them the exact chain
  (its mechanism's, :mod:`psu_opt.mechanisms`) and the nominal kinematics;
- the identified errors by catalog name (catalog units), with their standard deviations; the
  nominal machine is the same object with no errors;
- the measured-frame rotation and the tilt that target offsets give the fitted frame;
- the tracker registration, by default the config's;
- the measurement model of that set-up (:mod:`psu_opt.measurement`);
- the record of how it was obtained, written with it and never used for predictions;
- save and load.

Model file (YAML), schema 2::

    psu_opt_model: 2
    config: {...}                 # the nominal config it was identified for (reloads exactly)
    registration: {rotation, translation_mm}
    identified: {name: {value, std, unit}}   # base parameters (catalog units)
    method, data, parameters, fixed, identifiability, residuals, solver, ...   # the record

Only ``config``, ``registration`` and the values under ``identified`` determine predictions.
Floats are written with ``repr`` precision, so a reloaded model gives bit-identical predictions.
Schema 1 files (before the registration was part of the model) load with the config's
registration, which is what they were identified with.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from psu_opt.config import Config, Registration, config_from_dict, config_to_dict, registration_from_dict
from psu_opt.catalog import Catalog
from psu_opt.mechanisms import build_catalog, exact_chain, nominal_kinematics
from psu_opt.exceptions import InputError
from psu_opt.io import dump_yaml, load_yaml, plain_data, short_key, short_repr, write_text_atomic
from psu_opt.mechanisms.interface import ExactChain, NominalKinematics
from psu_opt.measurement import MeasurementModel, measurement_model

MODEL_SCHEMA = 2
#: Schemas this version reads; older files are converted on load.
READABLE_SCHEMAS = (1, 2)
#: Top-level keys of a model file that determine predictions; everything else is the record.
_MODEL_KEYS = ("psu_opt_model", "config", "registration", "identified", "base_station", "stations")
#: The record's keys, as calibrate writes them (schema 1 files have a subset).
RECORD_KEYS = ("method", "data", "parameters", "fixed", "poorly_determined_sigma_in_tolerances", "std_without_prior",
               "std_estimated_scale",
               "identifiability", "residuals", "solver", "rejected", "gross_test", "verdict", "linearisation_bias",
               "predicted_accuracy", "station_fit")


@dataclass(frozen=True, eq=False)
class ManipulatorModel:
    """A manipulator: the config's nominal set-up plus identified ``errors`` ((name, value) in
    catalog units); no errors is the nominal machine."""

    config: Config
    errors: tuple[tuple[str, float], ...] = ()
    std: tuple[tuple[str, float], ...] = ()
    registration: Registration | None = None
    source: str = "<memory>"
    record: Mapping[str, Any] = field(default_factory=dict)
    #: The other tracker stations a calibration estimated (name, registration in this model's base
    #: frame), and the base station's name (that of ``registration``); () and None for one station.
    stations: tuple[tuple[str, Registration], ...] = ()
    base_station: str | None = None

    def at_station(self, name: str | None) -> "ManipulatorModel":
        """This model as seen from station ``name``: the base station's (or None) is the model
        itself; another's reads through that station's estimated registration, the base station's
        registration correction (``reg_*``) not applying there. Unknown stations are an error."""
        if name is None or name == self.base_station:
            return self
        known = dict(self.stations)
        if name not in known:
            have = ", ".join(([self.base_station] if self.base_station else []) + list(known)) or "none (one station)"
            raise InputError(f"{self.source}: unknown station {name} (the model knows: {have}); give its registration "
                             "(validate --registration) or estimate it (--estimate-registration)")
        from psu_opt.catalog import REGISTRATION_NAMES

        keep = lambda pairs: tuple(e for e in pairs if e[0] not in REGISTRATION_NAMES)
        return ManipulatorModel(self.config, keep(self.errors), keep(self.std), known[name],
                                f"{self.source} at station {name}", self.record)

    @classmethod
    def nominal(cls, config: Config) -> "ManipulatorModel":
        return cls(config, source=config.source)

    @property
    def is_nominal(self) -> bool:
        return not self.errors

    @property
    def tracker_registration(self) -> Registration:
        """The registration of this model's tracker readings (the config's unless set)."""
        return self.config.tracker.registration if self.registration is None else self.registration

    @functools.cached_property
    def catalog(self) -> Catalog:
        """The config's catalog, tolerance overrides included."""
        return build_catalog(self.config)

    @functools.cached_property
    def eps(self) -> np.ndarray:
        """Full catalog vector, internal units (the same arithmetic in memory and after reload)."""
        return self.catalog.vector(dict(self.errors), where=f"{self.source}: errors")

    @property
    def chain(self) -> ExactChain:
        return exact_chain(self.config)

    @property
    def kinematics(self) -> NominalKinematics:
        """The nominal kinematics, seeding forward solves over the config's workspace."""
        return nominal_kinematics(self.config)

    @property
    def measurement(self) -> MeasurementModel:
        return measurement_model(self.config, self.tracker_registration)

    @functools.cached_property
    def measured_frame(self) -> np.ndarray:
        """R_F of the frame_* entries: the measured frame is the fitted target frame times R_F."""
        return self.measurement.frame_rotation(self.eps)

    @functools.cached_property
    def frame_offset(self) -> np.ndarray:
        """R_off R_F: the measured orientation is R_P R_off R_F (identity without offsets).

        R_off is the fixed tilt that identified target offsets give the fitted frame.
        """
        return self.measurement.offset_tilt(self.eps) @ self.measured_frame

    def describe(self) -> str:
        if self.is_nominal:
            return f"nominal model of {self.config.source}"
        return f"calibrated model {self.source} ({len(self.errors)} identified errors)"

    # ---- save and load ----------------------------------------------------------------------

    def to_dict(self) -> dict:
        cat = self.catalog
        std = dict(self.std)
        identified = {n: {"value": v, **({"std": std[n]} if n in std else {}), "unit": cat.entry(n).unit}
                      for n, v in self.errors}
        return plain_data({"psu_opt_model": MODEL_SCHEMA, "config": config_to_dict(self.config),
                           "registration": {**self.tracker_registration.to_dict(),
                                            "estimate": self.config.tracker.registration_estimate},
                           "identified": identified,
                           **({"base_station": self.base_station} if self.base_station is not None else {}),
                           **({"stations": {n: reg.to_dict() for n, reg in self.stations}} if self.stations else {}),
                           **{k: v for k, v in self.record.items() if k not in _MODEL_KEYS}})

    def save(self, path: str | Path) -> None:
        """Write the model file whole or not at all."""
        write_text_atomic(path, dump_yaml(self.to_dict()))


def load_model(path: str | Path) -> ManipulatorModel:
    """A model file (``psu-opt calibrate``), or a plain config meaning the nominal model."""
    data = load_yaml(path)
    if isinstance(data, dict) and "psu_opt_model" in data:
        return model_from_dict(data, str(path))
    if isinstance(data, dict) and "geometry" in data:
        return ManipulatorModel.nominal(config_from_dict(data, source=str(path)))
    raise InputError(f"{path}: neither a calibrated model (no 'psu_opt_model' key) nor a config (no 'geometry' section)")


def model_from_dict(data: dict, source: str) -> ManipulatorModel:
    """Rebuild a model from a parsed model file, validating what predictions use."""
    schema = data.get("psu_opt_model")
    if isinstance(schema, bool) or schema not in READABLE_SCHEMAS:
        raise InputError(f"{source}: psu_opt_model: unsupported model schema {short_repr(schema)} (this version reads "
                         f"{', '.join(map(str, READABLE_SCHEMAS))}); recalibrate from the data with this version")
    if "config" not in data:
        raise InputError(f"{source}: config: missing (the nominal config the model was identified for)")
    unknown = sorted(set(data) - set(_MODEL_KEYS) - set(RECORD_KEYS), key=str)
    if unknown:
        raise InputError(f"{source}: {short_key(unknown[0])}: unknown key in a model file (known: "
                         f"{', '.join(_MODEL_KEYS + RECORD_KEYS)})")
    config = config_from_dict(data["config"], source=f"{source}: config")
    registration = registration_from_dict(data["registration"], source)[0] if "registration" in data else None
    ident = data.get("identified")
    if not isinstance(ident, dict):
        raise InputError(f"{source}: identified: expected a mapping of error name to {{value, std, unit}}")
    cat = build_catalog(config)
    errors, std = [], []
    for name, entry in ident.items():
        if name not in cat.index:
            raise InputError(f"{source}: identified.{short_key(name)}: unknown error name")
        if not isinstance(entry, dict) or "value" not in entry:
            raise InputError(f"{source}: identified.{name}: expected a mapping with 'value'")
        value = _finite(entry["value"], f"{source}: identified.{name}.value")
        bound = config.identification.bound_multiple * cat.identification_scale(name)
        if abs(value) > bound * (1 + 1e-9):
            raise InputError(f"{source}: identified.{name}.value: {value:g} {cat.entry(name).unit} is beyond the "
                             f"model's bounds (+/-{bound:g} {cat.entry(name).unit}, {config.identification.bound_multiple:g} "
                             "tolerances); a calibration cannot have given it")
        errors.append((name, value))
        if "std" in entry:
            sd = _finite(entry["std"], f"{source}: identified.{name}.std", allow_inf=True)
            if sd < 0:  # inf is an unidentified error's; a negative one is no standard deviation
                raise InputError(f"{source}: identified.{name}.std: expected a standard deviation (0 or more, or "
                                 f".inf), got {short_repr(entry['std'], 40)}")
            std.append((name, sd))
        unit = entry.get("unit", cat.entry(name).unit)
        if unit != cat.entry(name).unit:
            raise InputError(f"{source}: identified.{name}.unit: expected {cat.entry(name).unit}, "
                             f"got {short_repr(unit)}")
    record = {k: v for k, v in data.items() if k not in _MODEL_KEYS}
    stations = data.get("stations") or {}
    if not isinstance(stations, dict):
        raise InputError(f"{source}: stations: expected a mapping of station name to {{rotation, translation_mm}}")
    regs = tuple((str(n), registration_from_dict(r, source, f"stations.{n}")[0]) for n, r in stations.items())
    base = data.get("base_station")
    if base is not None and not isinstance(base, str):
        raise InputError(f"{source}: base_station: expected a station name, got {short_repr(base)}")
    return ManipulatorModel(config, tuple(errors), tuple(std), registration, source, record, regs, base)


def _finite(v: Any, where: str, allow_inf: bool = False) -> float:
    try:
        x = float(v) if not isinstance(v, bool) and isinstance(v, (int, float)) else math.nan
    except OverflowError:
        x = math.nan
    if math.isnan(x) or (math.isinf(x) and not allow_inf):
        raise InputError(f"{where}: expected a finite number, got {short_repr(v, 40)}")
    return x
