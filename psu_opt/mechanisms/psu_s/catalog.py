"""The 3-PSU&S's geometric source errors (Eq. 13, 17): the entries of its catalog and its named subsets.

Errors are addressed by stable machine names everywhere (config, CSV, YAML, reports), never by
bare index. Values at the edges are in the entry's unit (mm or deg); inside, mm and rad.

Conventions (the virtual prototype, :mod:`psu_opt.mechanisms.psu_s.chain`):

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

from psu_opt.catalog import CatalogSpec, ErrorEntry
from psu_opt.exceptions import InputError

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
NEGATED = frozenset({"dh0"})

#: The paper's 18 error types (Sec. 4): per-limb types 1-12 then S-limb types 13-18.
PAPER_TYPES = tuple(k for k, *_, t, _, _ in _PSU if t is not None) + tuple(k for k, *_, t, _, _ in _S if t is not None)



def psu_entries() -> list[ErrorEntry]:
    out = []
    for i in (1, 2, 3):
        for key, tr, comp, sym, unit, no, t1, tol in _PSU:
            frame = "home" if tr == "d" else f"{tr[0]}->{tr[1]}"
            out.append(ErrorEntry(f"{key}_{i}", sym.format(i=i), unit, i, frame, tr, comp, key, no, t1, tol))
    return out


def s_entries() -> list[ErrorEntry]:
    return [ErrorEntry(key, sym, unit, 4, f"{tr[0]}->{tr[1]}", tr, comp, key, no, t1, tol,
                       -1.0 if key in NEGATED else 1.0)
            for key, tr, comp, sym, unit, no, t1, tol in _S]


def paper_26(catalog) -> list[str]:
    """Table 5's vector: per limb dd, dx01, dy01, da01, db01, dl, dz76, then dh, dh0, then the offset
    of the first datum target (the paper's single point P)."""
    per = ("dd", "dx01", "dy01", "da01", "db01", "dl", "dz76")
    names = [f"{k}_{i}" for i in (1, 2, 3) for k in per] + ["dh", "dh0"]
    if not catalog.target_names:
        raise InputError("paper-26 needs at least one datum target")
    return names + [f"lc_{catalog.target_names[0]}_{ax}" for ax in "xyz"]


def paper_18_types(catalog) -> list[str]:
    """The 12 per-limb types of every PSU limb and the 6 S-limb types (Sec. 4)."""
    return [e.name for e in catalog.entries if e.type_no is not None]


#: The 3-PSU&S's part of every catalog: its geometric entries and its named subsets.
SPEC = CatalogSpec(entries=tuple(psu_entries() + s_entries()),
                   subsets={"paper-26": paper_26, "paper-18-types": paper_18_types},
                   measured_frame=True, types=PAPER_TYPES)
