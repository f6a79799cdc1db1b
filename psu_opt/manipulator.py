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
    registration: {rotation, translation_mm, estimate}
    method, data, parameters, fixed          # the record: how it was obtained, the set identified
    base_station, stations: {NAME: {rotation, translation_mm}}   # several tracker stations only
    identified: {name: {value, std, unit}}   # base parameters (catalog units)
    identifiability, residuals, solver, ..., predicted_accuracy   # the rest of the record

Written in that order, so that a file cut short anywhere before the end of ``identified`` is
refused (``identified`` missing, or fewer names than ``parameters`` less ``fixed``). Files written
in another order (earlier versions wrote ``identified`` before the record) load the same.

Only ``config``, ``registration``, ``stations`` and the values under ``identified`` determine
predictions, and ``predicted_accuracy``'s covariance the predicted errors; loading checks them as
inputs, each refusal naming the key (:func:`model_from_dict`). Floats are written with ``repr`` precision, so a reloaded model gives bit-identical predictions.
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
from psu_opt.catalog import FAR_TOLERANCES, REGISTRATION_NAMES, Catalog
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
#: The record's keys written before ``identified``: how it was obtained, and the set identified.
_RECORD_HEAD = ("method", "data", "parameters", "fixed")
#: The record field that keeps the parameter covariance (:mod:`psu_opt.accuracy`).
_ACCURACY_KEY = "predicted_accuracy"
#: Tolerance of the checks on a model file's covariance, relative to its scale: symmetric to this
#: fraction of its largest variance, positive semi-definite down to this fraction of its largest
#: eigenvalue, and its diagonal the identified sigma squared to this fraction of each sigma.
COVARIANCE_RTOL = 1e-6
#: Slack of the bounds check (relative): IPOPT meets a bound to within its relaxation (1e-8).
BOUND_RTOL = 1e-6
#: The most tolerances a value of an unbounded fit (iterated, linear) can be: calibrate refuses
#: readings whose linear estimate puts a parameter further out.
UNBOUNDED_MULTIPLE = FAR_TOLERANCES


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
        record = {k: v for k, v in self.record.items() if k not in _MODEL_KEYS}
        # Everything predictions use comes before ``identified``, and the record's identified set
        # too: a file cut short anywhere up to the end of ``identified`` lacks it or is told from a
        # model of fewer errors (model_from_dict checks one against the other).
        head = {k: record.pop(k) for k in _RECORD_HEAD if k in record}
        return plain_data({"psu_opt_model": MODEL_SCHEMA, "config": config_to_dict(self.config),
                           "registration": {**self.tracker_registration.to_dict(),
                                            "estimate": self.config.tracker.registration_estimate},
                           **head,
                           **({"base_station": self.base_station} if self.base_station is not None else {}),
                           **({"stations": {n: reg.to_dict() for n, reg in self.stations}} if self.stations else {}),
                           "identified": identified, **record})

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
    """Rebuild a model from a parsed model file, validating it as an input: what predictions use
    (config, registration, the identified values and their sigma, the stations), and the record
    where it says something they depend on (the identified set, the bounds, the covariance, each
    station's fit). Each refusal names the file and the key."""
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
    registration = None
    if "registration" in data:
        registration, estimate = registration_from_dict(data["registration"], source)
        if isinstance(data["registration"], dict) and "estimate" in data["registration"] \
                and estimate != config.tracker.registration_estimate:
            raise InputError(f"{source}: registration.estimate: {estimate}, but the model's config says "
                             f"{config.tracker.registration_estimate} (config.tracker.registration.estimate)")
    ident = data.get("identified")
    if not isinstance(ident, dict):
        raise InputError(f"{source}: identified: expected a mapping of error name to {{value, std, unit}}")
    cat = build_catalog(config)
    stations = data.get("stations") or {}
    if not isinstance(stations, dict):
        raise InputError(f"{source}: stations: expected a mapping of station name to {{rotation, translation_mm}}")
    listed = _identified_set(data, cat, source, stations)
    bound_multiple, why = _bound_multiple(data, config, source)
    errors, std = [], []
    for name, entry in ident.items():
        if name not in cat.index:
            raise InputError(f"{source}: identified.{short_key(name)}: unknown error name{cat.suggest(str(name))}")
        if not isinstance(entry, dict) or "value" not in entry:
            raise InputError(f"{source}: identified.{name}: expected a mapping with 'value'")
        unit = cat.entry(name).unit
        value = _finite(entry["value"], f"{source}: identified.{name}.value")
        bound = bound_multiple * cat.identification_scale(name)
        if abs(value) > bound * (1 + BOUND_RTOL):
            raise InputError(f"{source}: identified.{name}.value: {value:g} {unit} is beyond the model's bounds "
                             f"(+/-{bound:g} {unit}, {bound_multiple:g} tolerances{why}); a calibration cannot have "
                             "given it")
        errors.append((name, value))
        if listed is not None:  # calibrate writes both; a file cut inside the entry lacks them
            for key in ("std", "unit"):
                if key not in entry:
                    raise InputError(f"{source}: identified.{name}.{key}: missing (calibrate writes it for every "
                                     "identified error; is the file cut short?)")
        if "std" in entry:
            sd = _number(entry["std"])
            if not (math.isfinite(sd) and sd >= 0):  # calibrate writes a finite sigma for every identified error
                raise InputError(f"{source}: identified.{name}.std: expected a standard deviation (finite, 0 or "
                                 f"more), got {short_repr(entry['std'], 40)}")
            std.append((name, sd))
        if entry.get("unit", unit) != unit:
            raise InputError(f"{source}: identified.{name}.unit: expected {unit}, got {short_repr(entry.get('unit'))}")
    # identified is a mapping, whose order carries nothing (YAML tools may sort it); the record's
    # list orders the covariance.
    what = "the record's parameters less those under fixed"
    if listed is not None:
        _same_names(list(ident), listed, f"{source}: identified", what, ordered=False)
    _check_covariance(data.get(_ACCURACY_KEY), (listed, what) if listed is not None else ([n for n, _ in errors], None),
                      dict(std), f"{source}: {_ACCURACY_KEY}")
    record = {k: v for k, v in data.items() if k not in _MODEL_KEYS}
    regs = tuple((str(n), registration_from_dict(r, source, f"stations.{n}")[0]) for n, r in stations.items())
    base = _base_station(data, stations, source)
    return ManipulatorModel(config, tuple(errors), tuple(std), registration, source, record, regs, base)


def _base_station(data: dict, stations: dict, source: str) -> str | None:
    """The model's ``base_station``, checked against its other ``stations`` and against the
    record's ``station_fit`` (the calibration's estimate of each station, which calibrate writes
    beside them: ``stations`` holds the same registrations)."""
    base = data.get("base_station")
    if base is not None and not isinstance(base, str):
        raise InputError(f"{source}: base_station: expected a station name, got {short_repr(base)}")
    if stations and base is None:
        raise InputError(f"{source}: base_station: missing (the model has other stations, "
                         f"{', '.join(map(str, stations))}, so it names the base station)")
    if base is not None and base in stations:
        raise InputError(f"{source}: stations.{base}: the base station (base_station), whose registration is "
                         "the model's registration; it is not another station")
    fit = data.get("station_fit")
    if fit is None and not stations:
        return base
    if fit is None:
        raise InputError(f"{source}: station_fit: missing (calibrate writes it beside stations: the fit of each "
                         "station, whose registration stations holds)")
    others = fit.get("others") if isinstance(fit, dict) else None
    if not isinstance(others, dict) or fit.get("base") != base:
        raise InputError(f"{source}: station_fit: expected the base station ({short_repr(base)}) and the others' fit "
                         f"(others: {{NAME: ...}}), as calibrate writes it beside base_station and stations")
    for name in list(stations) + [n for n in others if n not in stations]:
        entry = others.get(name)
        if name not in others or not isinstance(entry, dict) or entry.get("registration") != stations.get(name):
            raise InputError(f"{source}: stations.{short_key(name)}: not the registration the calibration estimated "
                             f"for that station (station_fit.others.{short_key(name)}.registration)")
    return base


def _name_list(value: Any, where: str) -> list[str]:
    """``value`` as a list of error names, none twice; else an InputError at ``where`` (or its entry)."""
    if not isinstance(value, list) or not all(isinstance(n, str) for n in value):
        raise InputError(f"{where}: expected a list of error names, got {short_repr(value)}")
    seen: set[str] = set()
    for k, name in enumerate(value):
        if name in seen:
            raise InputError(f"{where}[{k}]: {short_repr(name)} is listed twice")
        seen.add(name)
    return value


def _identified_set(data: dict, cat: Catalog, source: str, stations: dict) -> list[str] | None:
    """The names ``identified`` must hold, in order, by the record: its ``parameters`` less those
    under ``fixed`` and other stations' registrations (``reg_x@B``); None without a record."""
    if "parameters" not in data:
        return None
    params = _name_list(data["parameters"], f"{source}: parameters")
    seen = set(params)
    for k, name in enumerate(params):
        own, _, station = name.partition("@")
        if station:
            if own not in REGISTRATION_NAMES or station not in stations:
                raise InputError(f"{source}: parameters[{k}]: {short_repr(name)} is no other station's registration "
                                 f"entry (reg_x@NAME ... reg_g@NAME, NAME under stations: "
                                 f"{', '.join(map(str, stations)) or 'none'})")
        elif name not in cat.index:
            raise InputError(f"{source}: parameters[{k}]: unknown error name {short_repr(name)}{cat.suggest(name)}")
    read_from = {name.partition("@")[2] for name in params if "@" in name}
    missing = [str(n) for n in stations if n not in read_from]
    if missing:
        raise InputError(f"{source}: stations.{missing[0]}: no registration entries of this station in the record's "
                         f"parameters (reg_x@{missing[0]} ...): not a station the calibration estimated")
    fixed = data.get("fixed", {})
    if not isinstance(fixed, dict):
        raise InputError(f"{source}: fixed: expected a mapping of error name to statement, got {short_repr(fixed)}")
    for name in fixed:
        if name not in seen:
            raise InputError(f"{source}: fixed.{short_key(name)}: not among the record's parameters")
    return [n for n in params if n in cat.index and n not in fixed]


def _same_names(have: list[str], want: list[str], where: str, what: str, ordered: bool = True) -> None:
    """Refuse ``have`` unless it holds the names of ``want`` (in the same order where ``ordered``):
    a name missing, extra or out of place."""
    if have == want or (not ordered and sorted(have) == sorted(want)):
        return
    have_set, want_set = set(have), set(want)
    extra = [n for n in have if n not in want_set]
    if extra:
        raise InputError(f"{where}.{short_key(extra[0])}: not in {what}")
    missing = [n for n in want if n not in have_set]
    if missing:
        raise InputError(f"{where}: {missing[0]} is missing ({len(missing)} of the {len(want)} names of {what}; "
                         "is the file cut short?)")
    k = next(i for i, (a, b) in enumerate(zip(have, want)) if a != b)
    raise InputError(f"{where}: {have[k]} is in place {k + 1}, where {what} have {want[k]}: the order differs")


def _bound_multiple(data: dict, config: Config, source: str) -> tuple[float, str]:
    """How many tolerances a value of this model can be, and why: the bounds of the nonlinear fit
    (its record's ``solver.bound_multiple``, which must be the config's, or the config's where the
    record does not state them); for the unbounded methods (iterated, linear), the most calibrate
    takes from the linear estimate (:data:`UNBOUNDED_MULTIPLE`, or 10 bounds); the config's bounds
    for a file without a record."""
    solver = data.get("solver")
    bm = config.identification.bound_multiple
    if isinstance(solver, dict) and solver.get("bound_multiple") is not None:
        recorded = _finite(solver["bound_multiple"], f"{source}: solver.bound_multiple")
        if recorded != bm:
            raise InputError(f"{source}: solver.bound_multiple: {recorded:g}, but the model's config says {bm:g} "
                             "(config.identification.bound_multiple), the bounds the fit was solved within")
    elif data.get("method") in ("iterated", "linear"):
        return max(UNBOUNDED_MULTIPLE, 10 * bm), f", the most calibrate takes from a {data['method']} fit"
    return bm, ""


def _check_covariance(rec: Any, order: tuple[list[str], str | None], std: dict[str, float], where: str) -> None:
    """The record's parameter covariance (``predicted_accuracy``: ``parameters``, ``covariance``),
    where there is one: over the identified names (in the order of ``order``'s list, which its
    text names; without one, in any order), a finite symmetric positive semi-definite matrix (to
    :data:`COVARIANCE_RTOL` of its scale) whose diagonal is their sigma squared."""
    if rec is None:
        return
    if not isinstance(rec, dict):
        raise InputError(f"{where}: expected a mapping with parameters and covariance, got {short_repr(rec)}")
    for key in ("parameters", "covariance"):
        if key not in rec:
            raise InputError(f"{where}.{key}: missing (calibrate writes parameters and covariance; is the file cut "
                             "short?)")
    given = _name_list(rec["parameters"], f"{where}.parameters")
    want, what = order
    _same_names(given, want, f"{where}.parameters", what or "identified", ordered=what is not None)
    names = given
    n = len(names)
    raw = rec["covariance"]
    ok = isinstance(raw, list) and len(raw) == n and all(
        isinstance(row, list) and len(row) == n and all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                                        for v in row) for row in raw)
    C = None
    if ok:
        try:
            C = np.array(raw, dtype=float)
        except OverflowError:
            C = None
    if C is None or not np.all(np.isfinite(C)):
        raise InputError(f"{where}.covariance: expected a {n} x {n} matrix of finite numbers (one row and column per "
                         f"name of {where.rpartition(': ')[2]}.parameters), got {short_repr(raw)}")
    if n == 0:
        return
    scale = float(np.max(np.abs(np.diag(C))))
    asym = np.abs(C - C.T)
    i, j = np.unravel_index(int(np.argmax(asym)), asym.shape)
    if asym[i, j] > COVARIANCE_RTOL * scale:
        raise InputError(f"{where}.covariance: not symmetric ({names[i]}, {names[j]}: {C[i, j]:.3g} against "
                         f"{C[j, i]:.3g}, beyond {COVARIANCE_RTOL:g} of its largest variance {scale:.3g})")
    eig = np.linalg.eigvalsh((C + C.T) / 2)
    if eig[0] < -COVARIANCE_RTOL * max(eig[-1], 0.0) or eig[-1] < 0:
        raise InputError(f"{where}.covariance: not positive semi-definite (smallest eigenvalue {eig[0]:.2g} of "
                         f"{eig[-1]:.2g}, beyond {COVARIANCE_RTOL:g} of the largest)")
    for k, name in enumerate(names):
        if name in std:
            sd = float(np.sqrt(max(C[k, k], 0.0)))
            if abs(sd - std[name]) > COVARIANCE_RTOL * max(sd, std[name]):
                raise InputError(f"{where}.covariance: its diagonal is not the identified sigma squared ({name}: "
                                 f"sqrt {sd:.6g} against identified.{name}.std {std[name]:.6g})")


def _number(v: Any) -> float:
    """``v`` as a float; NaN for what is no number (a bool, a string, an integer beyond floats)."""
    try:
        return float(v) if not isinstance(v, bool) and isinstance(v, (int, float)) else math.nan
    except OverflowError:
        return math.nan


def _finite(v: Any, where: str) -> float:
    x = _number(v)
    if not math.isfinite(x):
        raise InputError(f"{where}: expected a finite number, got {short_repr(v, 40)}")
    return x
