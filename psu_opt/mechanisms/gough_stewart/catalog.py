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

import numpy as np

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
SPEC = CatalogSpec(entries=tuple(leg_entries()), subsets={"standard": standard}, measured_frame=False, types=TYPES,
                   tolerance_source="catalog")


#: A joint serves the third component of the ``full`` gauge when it is off the line B_1B_2 by at
#: least this fraction of |B_2 - B_1| (in the determinant below).
OFF_LINE = 1e-6


def gauge(geometry) -> dict[str, tuple[str, ...]]:
    """Per ``tracker.registration.estimate``, the base-joint entries fixed at 0 (the interface's
    :meth:`~psu_opt.mechanisms.interface.Mechanism.gauge`).

    A rigid motion of all six base joints moves the whole machine, platform and targets with it:
    target readings cannot tell it from the registration. ``translation`` (the registration's
    translation estimated) keeps base joint 1 at its nominal place (dB1 = 0), which removes the common
    translation dB_i = c. ``full`` also removes the rotations about B_1, dB_i = w x u_i with
    u_i = B_i - B_1, whose component c is w . (u_i x e_c): joint 2's two components most across
    B_1B_2 (there w x u_2 has no part along u_2), and the component of the first joint from 3 on off
    that line that best completes them (the largest |det| of the three rows u_i x e_c). For the
    example's geometry (B_1B_2 along y) that is dB2_x, dB2_z and dB3_z. tests/test_gough_stewart.py
    checks with the linear model that each removes exactly the registration's null directions.
    """
    B = geometry.base_array()
    u = B[1] - B[0]
    across = sorted(int(c) for c in np.argsort(np.abs(u), kind="stable")[:2])
    rows = [np.cross(u, np.eye(3)[c]) for c in across]
    third = None
    for j in range(2, N_LEGS):
        v = B[j] - B[0]
        det = [abs(np.linalg.det(np.array(rows + [np.cross(v, np.eye(3)[c])]))) for c in range(3)]
        c = int(np.argmax(det))
        if det[c] > OFF_LINE * np.dot(u, u) * np.linalg.norm(v):
            third = (j, c)
            break
    if third is None:  # the reader refuses collinear joints; kept for a geometry built in code
        raise ValueError("gauge: the base joints are collinear, so no joint fixes the turn about B_1B_2")
    first = tuple(f"dB1_{ax}" for ax in "xyz")
    return {"fixed": (), "translation": first,
            "full": first + tuple(f"dB2_{'xyz'[c]}" for c in across) + (f"dB{third[0] + 1}_{'xyz'[third[1]]}",)}


def gauge_text(names: tuple[str, ...]) -> str:
    """The gauge in words, per joint: ``base joint 1 at its nominal place, joint 2 at its nominal x and z``."""
    by_joint: dict[int, list[str]] = {}
    for n in names:
        by_joint.setdefault(int(n[2:n.index("_")]), []).append(n[n.index("_") + 1:])
    parts = [f"joint {j} at its nominal " + ("place" if len(ax) == 3 else " and ".join(ax))
             for j, ax in by_joint.items()]
    return "base " + ", ".join(parts[:-1]) + (" and " if len(parts) > 1 else "") + parts[-1]


def _rigid_motions(points: np.ndarray) -> np.ndarray:
    """(6, len(points), 3) the displacements a + w x q of ``points`` q for unit a (3) and unit w (3)."""
    out = np.zeros((6, len(points), 3))
    for c in range(3):
        out[c] = np.eye(3)[c]
        out[3 + c] = np.cross(np.eye(3)[c], points)
    return out


def null_families(geometry, targets: np.ndarray, target_names: tuple[str, ...], names: list[str]) -> tuple:
    """The interface's :meth:`~psu_opt.mechanisms.interface.Mechanism.null_families` over ``names``:
    the platform frame's rigid motions (its joints with the target offsets) and the base joints'
    (free to go with the registration entries)."""
    col = {n: k for k, n in enumerate(names)}

    def vectors(groups) -> np.ndarray:
        v = np.zeros((6, len(names)))
        for prefix, moves in groups:
            for i, label in enumerate(prefix):
                for a, ax in enumerate("xyz"):
                    k = col.get(f"{label}_{ax}")
                    if k is not None:
                        v[:, k] = moves[:, i, a]
        return v

    P = vectors([([f"dP{i + 1}" for i in range(N_LEGS)], _rigid_motions(geometry.platform_array())),
                 ([f"lc_{t}" for t in target_names], _rigid_motions(np.asarray(targets, dtype=float)))])
    B = vectors([([f"dB{i + 1}" for i in range(N_LEGS)], _rigid_motions(geometry.base_array()))])
    free = [n for n in names if n.startswith("reg_")]
    return (("rigid motions of the platform frame's definition (dP_i = a + w x P_i with dT_j = a + w x T_j: "
             "the targets define the platform frame)", P, ()),
            ("rigid motions of the base joints (dB_i = a + w x B_i), which the registration estimated absorbs",
             B, tuple(free)))
