"""The single source of truth for every geometric source error (Eq. 13, 17) and target offset.

Errors are addressed by stable machine names everywhere (config, CSV, YAML, reports), never by
bare index. Values at the edges are in the entry's unit (mm or deg); inside, mm and rad.

Conventions (the virtual prototype, :mod:`psu_opt.errors.chain`):

- An error of frame j relative to frame j-1 is a small rigid displacement in frame j-1's axes,
  about frame j's origin: the actual frame j has rotation Rx(da) Ry(db) Rz(dg) R and origin
  r + (dx, dy, dz), where (R, r) is the nominal transform. To first order this is Eq. (11).
- ``*76_i`` entries are the paper's 7Delta6,i: frame 6 (the U joint) relative to the platform
  frame R7,i, i.e. the U-joint centre A_i offset in platform axes turned by beta_i (x radial,
  y tangential, z along the platform normal).
- ``dd_i`` is the slider's home offset: the actual slider position is the reading plus dd_i.
- ``dl_i`` is the leg length error (4delta x5,i), ``dh`` the height error of the S-joint centre
  (0delta z1,4), and ``dh0`` the error of |C4 O'|; since frame 4,4 sits at -h0 along y3, dh0
  enters as 3delta y4,4 = -dh0, so that positive dh0 lengthens C4 O'.
- ``dx01_i`` is the paper's 0delta x2,i = 0delta x1,i + 1delta x2,i, applied as the x offset of
  frame 1. The separate 1delta x2,i is ``dx12_i`` in the full set; to first order it is the same
  column, which the identifiability analysis reports.
- ``lc_<target>_<axis>`` is the offset of a datum target from its nominal position, O'-uvw.
- ``frame_a``, ``frame_b``, ``frame_g`` rotate the *measured* frame relative to the frame fitted
  to the targets, Rx(a) Ry(b) Rz(g) in body axes: how a Sec. 6 style measurement (platform plane
  from three points, u from datum holes) may differ from the kinematic platform frame. They act
  on orientation-only data only; target readings cannot see them.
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
from typing import Sequence

import numpy as np

from psu_opt.exceptions import InputError
from psu_opt.io import load_yaml, short_key, short_repr

# Per PSU limb: (key, transform, component, symbol, unit, type no., Table 1 value, Table 4 tol.).
# transform: "01", "12", "23", "34", "45", "56" (frame j relative to j-1) or "76"; "d" for home.
# component: 0..5 = dx, dy, dz, dalpha, dbeta, dgamma.
_PSU = [
    ("dd", "d", -1, "Δd{i}", "mm", None, None, None),
    ("dx01", "01", 0, "⁰δx2,{i}", "mm", 1, 0.700, 0.200),
    ("dy01", "01", 1, "⁰δy1,{i}", "mm", 2, 0.500, 0.400),
    ("da01", "01", 3, "⁰δα1,{i}", "deg", 3, 0.100, 0.050),
    ("db01", "01", 4, "⁰δβ1,{i}", "deg", 4, 0.100, 0.050),
    ("dx12", "12", 0, "¹δx2,{i}", "mm", None, None, None),
    ("da12", "12", 3, "¹δα2,{i}", "deg", None, None, None),
    ("db12", "12", 4, "¹δβ2,{i}", "deg", None, None, None),
    ("dx23", "23", 0, "²δx3,{i}", "mm", 5, 0.400, 0.022),
    ("da23", "23", 3, "²δα3,{i}", "deg", None, None, None),
    ("dx34", "34", 0, "³δx4,{i}", "mm", 6, 0.300, 0.022),
    ("dz34", "34", 2, "³δz4,{i}", "mm", 7, 0.600, 0.100),
    ("da34", "34", 3, "³δα4,{i}", "deg", None, None, None),
    ("dl", "45", 0, "Δl{i}", "mm", 8, 0.800, 0.200),
    ("dz45", "45", 2, "⁴δz5,{i}", "mm", None, None, None),
    ("da45", "45", 3, "⁴δα5,{i}", "deg", None, None, None),
    ("dx56", "56", 0, "⁵δx6,{i}", "mm", 9, 0.500, 0.022),
    ("dz56", "56", 2, "⁵δz6,{i}", "mm", None, None, None),
    ("da56", "56", 3, "⁵δα6,{i}", "deg", None, None, None),
    ("dx76", "76", 0, "⁷δx6,{i}", "mm", 10, 0.500, 0.100),
    ("dy76", "76", 1, "⁷δy6,{i}", "mm", 11, 0.400, 0.039),
    ("dz76", "76", 2, "⁷δz6,{i}", "mm", 12, 0.600, 0.200),
    ("db76", "76", 4, "⁷δβ6,{i}", "deg", None, None, None),
    ("dg76", "76", 5, "⁷δγ6,{i}", "deg", None, None, None),
]
# S limb (limb 4): transform "01", "12", "23", "34".
_S = [
    ("dh", "01", 2, "Δh", "mm", 13, 1.000, 0.100),
    ("dx12_s", "12", 0, "¹δx2,4", "mm", 14, 0.600, 0.022),
    ("da12_s", "12", 3, "¹δα2,4", "deg", None, None, None),
    ("dx23_s", "23", 0, "²δx3,4", "mm", 15, 0.400, 0.022),
    ("dz23_s", "23", 2, "²δz3,4", "mm", 16, 0.700, 0.100),
    ("da23_s", "23", 3, "²δα3,4", "deg", None, None, None),
    ("dh0", "34", 1, "Δh0", "mm", 17, 0.800, 0.100),
    ("da34_s", "34", 3, "³δα4,4", "deg", 18, 0.100, 0.020),
    ("db34_s", "34", 4, "³δβ4,4", "deg", None, None, None),
]
#: Entries whose value is the opposite of the displacement component they act on: frame 4,4 sits
#: at -h0 along y3, so dh0 enters as 3delta y4,4 = -dh0 (a positive dh0 lengthens C4 O').
_NEGATED = frozenset({"dh0"})
#: Scale of entries without a Table 4 tolerance (home errors, target offsets, ...), unless the
#: config's ``tolerances`` give one, in the entry's unit: mm entries, and deg entries.
DEFAULT_SCALE_MM = 0.1
DEFAULT_SCALE_DEG = 0.05
#: Scale of the registration correction: what a careful base-frame measurement leaves, about.
REGISTRATION_SCALE_MM = 1.0
REGISTRATION_SCALE_DEG = 0.05
#: No error value (mm or deg) is larger than this in magnitude.
MAX_ERROR_VALUE = 1e3
#: The registration correction: translation (mm) then rotation (deg) of the base frame.
REGISTRATION_NAMES = ("reg_x", "reg_y", "reg_z", "reg_a", "reg_b", "reg_g")
#: The paper's 18 error types (Sec. 4): per-limb types 1-12 then S-limb types 13-18.
PAPER_TYPES = tuple(k for k, *_, t, _, _ in _PSU if t is not None) + tuple(k for k, *_, t, _, _ in _S if t is not None)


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


def _psu_entries() -> list[ErrorEntry]:
    out = []
    for i in (1, 2, 3):
        for key, tr, comp, sym, unit, no, t1, tol in _PSU:
            frame = "home" if tr == "d" else f"{tr[0]}->{tr[1]}"
            out.append(ErrorEntry(f"{key}_{i}", sym.format(i=i), unit, i, frame, tr, comp, key, no, t1, tol))
    return out


def _s_entries() -> list[ErrorEntry]:
    return [ErrorEntry(key, sym, unit, 4, f"{tr[0]}->{tr[1]}", tr, comp, key, no, t1, tol,
                       -1.0 if key in _NEGATED else 1.0)
            for key, tr, comp, sym, unit, no, t1, tol in _S]


def catalog_names(target_names: Sequence[str] = ()) -> list[str]:
    """All entry names for a tracker with ``target_names`` (geometric entries first)."""
    return [e.name for e in _psu_entries() + _s_entries()] + [
        f"lc_{t}_{ax}" for t in target_names for ax in "xyz"] + [f"frame_{ax}" for ax in "abg"] + list(REGISTRATION_NAMES)


class Catalog:
    """The full catalog for one tracker set-up, with named subsets and tolerance overrides."""

    def __init__(self, target_names: Sequence[str], tolerances: dict[str, float] | None = None):
        entries = _psu_entries() + _s_entries()
        for t in target_names:
            for k, ax in enumerate("xyz"):
                entries.append(ErrorEntry(f"lc_{t}_{ax}", f"Δl_c,{ax} ({t})", "mm", 0, f"target {t}",
                                          f"target:{t}", k, None, None, None, None))
        for k, ax in enumerate("abg"):
            entries.append(ErrorEntry(f"frame_{ax}", f"δ{'αβγ'[k]} (measured frame)", "deg", 0, "measured frame",
                                      "frame", 3 + k, None, None, None, None))
        for k, name in enumerate(REGISTRATION_NAMES):
            entries.append(ErrorEntry(name, f"δ{'xyzαβγ'[k]} (registration)", "mm" if k < 3 else "deg", 0,
                                      "registration", "registration", k, None, None, None, None))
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
        """Names of a named subset or a user list. Named subsets:

        - ``paper-26``: Table 5's vector: per limb dd, dx01, dy01, da01, db01, dl, dz76, then dh, dh0,
          then the offset of the first datum target (the paper's single point P).
        - ``paper-18-types``: the 12 per-limb types of every PSU limb and the 6 S-limb types (Sec. 4).
        - ``full``: every entry but the registration correction ``reg_*``, which the config's
          ``tracker.registration.estimate`` adds.
        """
        if isinstance(spec, str):
            if spec == "full":
                return [n for n in self.names if n not in REGISTRATION_NAMES]
            if spec == "paper-18-types":
                return [e.name for e in self.entries if e.type_no is not None]
            if spec == "paper-26":
                per = ("dd", "dx01", "dy01", "da01", "db01", "dl", "dz76")
                names = [f"{k}_{i}" for i in (1, 2, 3) for k in per] + ["dh", "dh0"]
                if not self.target_names:
                    raise InputError(f"{where}: paper-26 needs at least one datum target")
                return names + [f"lc_{self.target_names[0]}_{ax}" for ax in "xyz"]
            raise InputError(f"{where}: unknown error set {short_repr(spec)} (known: paper-26, paper-18-types, full, "
                             "or a list of names)")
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
        ``tolerances``), ``Table 4``, or ``default`` (no tolerance known: the prior's default scale)."""
        if name in self.overridden:
            return "config"
        return "default" if self.entry(name).tolerance is None else "Table 4"

    def tolerances_internal(self, names: Sequence[str]) -> np.ndarray:
        """Tolerances in internal units; an entry without one raises :class:`InputError`."""
        out = []
        for n in names:
            e = self.entry(n)
            if e.tolerance is None:
                raise InputError(f"tolerances.{n}: no tolerance known for {e.symbol}; give one in the config")
            out.append(e.tolerance * e.to_internal)
        return np.array(out)


def build_catalog(config) -> Catalog:
    """The catalog of a :class:`~psu_opt.config.Config` (its targets and tolerance overrides)."""
    return Catalog(config.tracker.target_names, config.tolerance_overrides())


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
            raise InputError(f"{where}: {name}: a registration error acts on target readings only, and orientation-"
                             "only data are referred to the base frame, so --kind orientation cannot show it; "
                             "simulate --kind points or mixed, or leave it out")
        if kind == "points" and name.startswith("frame_"):
            raise InputError(f"{where}: {name}: the measured-frame rotation acts on orientation data only, which "
                             "--kind points does not give; simulate --kind orientation or mixed, or leave it out")
