"""The hexapod's geometric source errors: the classic 42-parameter model, plus optional encoder scales.

Per leg i (1..6), in catalog order (names as docs/interfaces.md, "Mechanisms"):

- ``dB{i}_x``, ``dB{i}_y``, ``dB{i}_z`` (mm): the base joint's centre is B_i + dB_i, base frame;
- ``dP{i}_x``, ``dP{i}_y``, ``dP{i}_z`` (mm): the platform joint's centre is P_i + dP_i, platform frame;
- ``dl{i}`` (mm): the leg encoder's zero error, the true length is d_i + dl_i;
- ``dk{i}`` (ppm): the leg encoder's scale error, the true length is (1 + 1e-6 dk_i) d_i + dl_i.
  Internally a ppm stays a ppm (its :attr:`~psu_opt.catalog.ErrorEntry.to_internal` is 1); the chain
  applies the 1e-6.

Default tolerances: 0.1 mm (dB, dP), 0.5 mm (dl), 100 ppm (dk). The named subsets: ``standard``
(dB, dP, dl and the target offsets: the classic model) and ``full`` (every catalog's: dk too).
"""

from __future__ import annotations

from psu_opt.catalog import CatalogSpec, ErrorEntry
from psu_opt.mechanisms.gough_stewart.setup import N_LEGS

#: (key, transform, component, symbol, unit, tolerance) per leg; transform names the quantity the
#: error displaces: "B" the base joint, "P" the platform joint, "l" the leg zero, "k" its scale.
_LEG = [
    ("dB{i}_x", "B", 0, "δB{i},x", "mm", 0.1),
    ("dB{i}_y", "B", 1, "δB{i},y", "mm", 0.1),
    ("dB{i}_z", "B", 2, "δB{i},z", "mm", 0.1),
    ("dP{i}_x", "P", 0, "δP{i},x", "mm", 0.1),
    ("dP{i}_y", "P", 1, "δP{i},y", "mm", 0.1),
    ("dP{i}_z", "P", 2, "δP{i},z", "mm", 0.1),
    ("dl{i}", "l", 0, "Δl{i}", "mm", 0.5),
    ("dk{i}", "k", 0, "Δk{i}", "ppm", 100.0),
]
_FRAME = {"B": "base joint", "P": "platform joint", "l": "leg zero", "k": "leg scale"}


def _type_key(key: str) -> str:
    return key.replace("{i}", "")


#: The error types, in catalog order within a leg: dB_x .. dP_z, dl, dk.
TYPES = tuple(_type_key(k) for k, *_ in _LEG)


def leg_entries() -> list[ErrorEntry]:
    out = []
    for i in range(1, N_LEGS + 1):
        for key, tr, comp, sym, unit, tol in _LEG:
            out.append(ErrorEntry(key.format(i=i), sym.format(i=i), unit, i, _FRAME[tr], tr, comp, _type_key(key),
                                  None, None, tol))
    return out


def standard(catalog) -> list[str]:
    """The classic model: every joint position and leg zero, and the target offsets (no encoder scales)."""
    return [e.name for e in catalog.entries
            if (e.limb and e.transform != "k") or e.transform.startswith("target:")]


#: The hexapod's part of every catalog. Target readings only, so no measured-frame entries.
SPEC = CatalogSpec(entries=tuple(leg_entries()), subsets={"standard": standard}, measured_frame=False, types=TYPES)
