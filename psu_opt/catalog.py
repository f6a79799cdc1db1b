"""The error catalog: every geometric source error, target offset and registration correction, by name.

Errors are addressed by stable machine names everywhere (config, CSV, YAML, reports), never by
bare index. Values at the edges are in the entry's unit (mm or deg); inside, mm and rad.

A catalog is a mechanism's geometric entries (its :class:`CatalogSpec`, e.g.
:mod:`psu_opt.mechanisms.psu_s.catalog`) followed by what every laser-tracker set-up adds:

- ``lc_<target>_<axis>`` is the offset of a datum target from its nominal position, platform axes.
- ``frame_a``, ``frame_b``, ``frame_g`` (mechanisms that take orientation data) rotate the *measured*
  frame relative to the frame fitted to the targets, Rx(a) Ry(b) Rz(g) in body axes: how a Sec. 6
  style measurement (platform plane from three points, u from datum holes) may differ from the
  kinematic platform frame. They act on orientation-only data only; target readings cannot see them.
- ``reg_x``, ``reg_y``, ``reg_z`` (mm) and ``reg_a``, ``reg_b``, ``reg_g`` (deg) correct the tracker
  registration: the base frame that the readings are referred to is the stated one displaced by
  Rx(a) Ry(b) Rz(g) about the base origin and then by (x, y, z), so a point p of the base frame reads
  R_t^T (Rx Ry Rz p + (x, y, z) - r_t). Whether they are estimated is the config's
  ``tracker.registration.estimate``; they act on target readings only.
"""

from __future__ import annotations

import difflib
import math
from dataclasses import dataclass
from typing import Callable, Mapping, Sequence

import numpy as np

from psu_opt.exceptions import InputError, OptionError
from psu_opt.io import load_yaml, short_key, short_repr

#: Scale of entries without a Table 4 tolerance (home errors, target offsets, ...), unless the
#: config's ``tolerances`` give one, in the entry's unit: mm entries, and deg entries.
DEFAULT_SCALE_MM = 0.1
DEFAULT_SCALE_DEG = 0.05
#: Scale of the registration correction: what a careful base-frame measurement leaves, about.
REGISTRATION_SCALE_MM = 1.0
REGISTRATION_SCALE_DEG = 0.05
#: No error value (mm or deg) is larger than this in magnitude.
MAX_ERROR_VALUE = 1e3
#: The most tolerances a geometric error's estimate may be before the readings are taken for no
#: errors of a set-up (calibrate's refusal of a linear estimate further out, and the most a model
#: file of an unbounded fit, iterated or linear, may hold).
FAR_TOLERANCES = 1000.0
#: The registration correction: translation (mm) then rotation (deg) of the base frame.
REGISTRATION_NAMES = ("reg_x", "reg_y", "reg_z", "reg_a", "reg_b", "reg_g")


@dataclass(frozen=True)
class ErrorEntry:
    """One geometric source error or measurement parameter."""

    name: str
    symbol: str
    unit: str  # "mm" or "deg"
    limb: int  # 1..3 PSU limbs, 4 the S limb, 0 measurement side
    frame: str  # e.g. "0->1", "7->6", "home", "target T1"
    transform: str
    component: int
    type_key: str | None  # the per-limb type, e.g. "dx23"; None for target offsets
    type_no: int | None
    table1: float | None
    tolerance: float | None  # Table 4, in the entry's unit
    #: The displacement component (``component`` of ``transform``) is ``sign`` times the value.
    sign: float = 1.0

    @property
    def to_internal(self) -> float:
        """Factor from the entry's unit to the internal one (mm or rad)."""
        return math.pi / 180.0 if self.unit == "deg" else 1.0


@dataclass(frozen=True)
class CatalogSpec:
    """A mechanism's part of the catalog: its geometric entries, in order, and its named subsets
    (``{name: function(catalog) -> entry names}``; ``full`` is every catalog's). ``measured_frame``
    adds the ``frame_*`` entries, for mechanisms that take orientation data."""

    entries: tuple[ErrorEntry, ...]
    subsets: Mapping[str, Callable[["Catalog"], list[str]]]
    measured_frame: bool = True
    #: The error types (``ErrorEntry.type_key``) that sensitivity studies rank, in order.
    types: tuple[str, ...] = ()
    #: Where the entries' own tolerances come from, in the catalog listing (the 3-PSU&S's: the paper's Table 4).
    tolerance_source: str = "Table 4"


def tracker_entries(target_names: Sequence[str], measured_frame: bool = True) -> list[ErrorEntry]:
    """The entries every tracker set-up adds: target offsets, the measured frame, the registration."""
    out = []
    for t in target_names:
        for k, ax in enumerate("xyz"):
            out.append(ErrorEntry(f"lc_{t}_{ax}", f"Δl_c,{ax} ({t})", "mm", 0, f"target {t}",
                                  f"target:{t}", k, None, None, None, None))
    if measured_frame:
        for k, ax in enumerate("abg"):
            out.append(ErrorEntry(f"frame_{ax}", f"δ{'αβγ'[k]} (measured frame)", "deg", 0, "measured frame",
                                  "frame", 3 + k, None, None, None, None))
    for k, name in enumerate(REGISTRATION_NAMES):
        out.append(ErrorEntry(name, f"δ{'xyzαβγ'[k]} (registration)", "mm" if k < 3 else "deg", 0,
                              "registration", "registration", k, None, None, None, None))
    return out


def catalog_names(spec: CatalogSpec, target_names: Sequence[str] = ()) -> list[str]:
    """All entry names of a mechanism's catalog for a tracker with ``target_names`` (geometric first)."""
    return [e.name for e in spec.entries] + [e.name for e in tracker_entries(target_names, spec.measured_frame)]


class Catalog:
    """The full catalog of one mechanism and tracker set-up, with named subsets and tolerance overrides."""

    def __init__(self, spec: CatalogSpec, target_names: Sequence[str], tolerances: dict[str, float] | None = None):
        entries = list(spec.entries) + tracker_entries(target_names, spec.measured_frame)
        self.spec = spec
        over = dict(tolerances or {})
        unknown = sorted(set(over) - {e.name for e in entries})
        if unknown:
            raise InputError(f"tolerances.{unknown[0]}: unknown error name")
        # A tolerance given for a type's limb-1 name applies to that entry only; per-entry names rule.
        self.entries: tuple[ErrorEntry, ...] = tuple(
            ErrorEntry(**{**e.__dict__, "tolerance": over.get(e.name, e.tolerance)}) for e in entries)
        self.target_names = tuple(target_names)
        self.index = {e.name: k for k, e in enumerate(self.entries)}
        #: The names whose tolerance the config gives (the rest are Table 4's, or have none).
        self.overridden = frozenset(over)

    def __len__(self) -> int:
        return len(self.entries)

    def suggest(self, name: str) -> str:
        """'; did you mean ...?' with the closest catalog names, or nothing."""
        if len(name) > 100:  # no catalog name is near it, and comparing costs its length squared
            return ""
        close = difflib.get_close_matches(name, self.names, n=3, cutoff=0.6)
        return f" (did you mean {', '.join(close)}?)" if close else ""

    @property
    def names(self) -> list[str]:
        return [e.name for e in self.entries]

    def entry(self, name: str) -> ErrorEntry:
        return self.entries[self.index[name]]

    def subset(self, spec: str | Sequence[str], where: str = "error set") -> list[str]:
        """Names of a named subset or a user list. ``full`` is every entry but the registration
        correction ``reg_*``, which the config's ``tracker.registration.estimate`` adds; the
        mechanism names its own subsets (for the 3-PSU&S ``paper-26`` and ``paper-18-types``)."""
        if isinstance(spec, str):
            if spec == "full":
                return [n for n in self.names if n not in REGISTRATION_NAMES]
            if spec in self.spec.subsets:
                try:
                    return self.spec.subsets[spec](self)
                except InputError as exc:
                    raise InputError(f"{where}: {exc}") from None
            known = ", ".join([*self.spec.subsets, "full"])
            raise InputError(f"{where}: unknown error set {short_repr(spec)} (known: {known}, or a list of names)")
        names = list(spec)
        for n in names:
            if not isinstance(n, str):
                raise InputError(f"{where}: expected error names (text), got {short_repr(n)}")
            if n not in self.index:
                raise InputError(f"{where}: unknown error name {short_repr(n)}{self.suggest(n)}")
        if len(set(names)) != len(names):
            dup = next(n for n in names if names.count(n) > 1)
            raise InputError(f"{where}: error name {short_repr(dup)} listed twice")
        return names

    def vector(self, values: dict[str, float], where: str = "errors") -> np.ndarray:
        """Full-length internal-unit vector from ``{name: value in the entry's unit}``."""
        out = np.zeros(len(self.entries))
        for name, v in values.items():
            if name not in self.index:
                raise InputError(f"{where}: {short_key(name)}: unknown error name{self.suggest(str(name))}")
            try:
                finite = not isinstance(v, bool) and isinstance(v, (int, float)) and math.isfinite(float(v))
            except OverflowError:
                finite = False
            if not finite:
                raise InputError(f"{where}: {name}: expected a finite number, got {short_repr(v, 40)}")
            if abs(float(v)) > MAX_ERROR_VALUE:
                raise InputError(f"{where}: {name}: {float(v):g} {self.entry(name).unit} is beyond any geometric error "
                                 f"(at most {MAX_ERROR_VALUE:g} in magnitude)")
            e = self.entry(name)
            out[self.index[name]] = float(v) * e.to_internal
        return out

    def values(self, vec: np.ndarray, names: Sequence[str] | None = None) -> dict[str, float]:
        """``{name: value in the entry's unit}`` from a full internal-unit vector."""
        names = self.names if names is None else names
        return {n: float(vec[self.index[n]] / self.entry(n).to_internal) for n in names}

    def scales(self, names: Sequence[str]) -> np.ndarray:
        """Internal-unit factors of the named entries (deg -> rad, mm -> mm)."""
        return np.array([self.entry(n).to_internal for n in names])

    def identification_scale(self, name: str) -> float:
        """The entry's scale for identification, in its own unit: its tolerance, else the default."""
        e = self.entry(name)
        if e.tolerance is not None:
            return float(e.tolerance)
        if name in REGISTRATION_NAMES:
            return REGISTRATION_SCALE_DEG if e.unit == "deg" else REGISTRATION_SCALE_MM
        return DEFAULT_SCALE_DEG if e.unit == "deg" else DEFAULT_SCALE_MM

    def scale_source(self, name: str) -> str:
        """Where :meth:`identification_scale` takes the entry's scale from: ``config`` (the config's
        ``tolerances``), the mechanism's own (:attr:`CatalogSpec.tolerance_source`: ``Table 4`` for the
        3-PSU&S), or ``default`` (no tolerance known: the prior's default scale)."""
        if name in self.overridden:
            return "config"
        return "default" if self.entry(name).tolerance is None else self.spec.tolerance_source

    def tolerances_internal(self, names: Sequence[str]) -> np.ndarray:
        """Tolerances in internal units; an entry without one raises :class:`InputError`."""
        out = []
        for n in names:
            e = self.entry(n)
            if e.tolerance is None:
                raise InputError(f"tolerances.{n}: no tolerance known for {e.symbol}; give one in the config")
            out.append(e.tolerance * e.to_internal)
        return np.array(out)


def load_errors(path, catalog: Catalog) -> dict[str, float]:
    """Read an errors YAML file: ``errors: {name: value in the entry's unit}`` (catalog names)."""
    data = load_yaml(path)
    if not isinstance(data, dict) or "errors" not in data:
        raise InputError(f"{path}: expected a mapping with an 'errors' section of catalog name: value")
    unknown = sorted(set(data) - {"errors", "description"}, key=str)
    if unknown:
        raise InputError(f"{path}: {short_key(unknown[0])}: unknown key (expected: errors, description)")
    errs = data["errors"]
    if not isinstance(errs, dict) or not errs:
        raise InputError(f"{path}: errors: expected a non-empty mapping of catalog name to value")
    catalog.vector(errs, where=f"{path}: errors")  # validates names and numbers
    return {str(k): float(v) for k, v in errs.items()}


def check_simulated(errors: dict[str, float], kind: str, where: str) -> None:
    """Refuse a given error that the ``kind`` of data simulated cannot show, rather than drop it
    silently: the registration ``reg_*`` acts on target readings only (orientation-only data are
    referred to the base frame itself), the measured frame ``frame_*`` on orientations only."""
    for name, value in errors.items():
        if not value:
            continue
        if kind == "orientation" and name in REGISTRATION_NAMES:
            raise OptionError(f"{where}: {name}: a registration error acts on target readings only, and orientation-"
                              "only data are referred to the base frame, so {kind} orientation cannot show it; "
                              "simulate {kind} points or mixed, or leave it out", ("kind",))
        if kind == "points" and name.startswith("frame_"):
            raise OptionError(f"{where}: {name}: the measured-frame rotation acts on orientation data only, which "
                              "{kind} points does not give; simulate {kind} orientation or mixed, or leave it out",
                              ("kind",))
