"""A tracker software's own point export, turned into a measurements file (``psu-opt import``).

Two layouts are read (docs/interfaces.md, "Importing a tracker's own export"):

- a Leica tracker CSV: a header such as ``X [mm],Y [mm],Z [mm],U(95) [mm],U(95) X [mm],...``, the
  point name in a ``Point`` or ``Name`` column where there is one (its ``Target`` column is the
  reflector type, ``RRR 1.5in``, not a name);
- a SpatialAnalyzer ASCII point export: ``Collection Group Target X Y Z``, space or comma
  separated, ``//`` comment lines, with or without a header line; ``Target`` is the point name.

The bytes are UTF-8 (with or without a byte-order mark), UTF-16 with a byte-order mark, or else
Windows-1252 or Latin-1, told apart by the bytes 0x80-0x9F (characters in Windows-1252, control
codes in Latin-1, which no export writes). Units come from the header (``[mm]``, ``[m]``,
``[in]``, ``[µm]``, per column), a ``// Units: ...`` comment, or the caller. Per-axis U(95) columns
(expanded uncertainty, coverage factor 2) become 1-sigma ``ux_mm,uy_mm,uz_mm`` = U(95)/2; a total
3-D U(95) alone gives sigma = U(95)/2.80 per axis, the 95 % radius of a 3-D normal (the square root
of the chi-square quantile with 3 degrees of freedom at 0.95, 2.7955).

Each reading gets its pose and target from its name (a regular expression with named groups
``pose`` and ``target``) or from its place (``--order``); the pose's actuator values come from the
controller's log, joined on the pose id, numeric ids as numbers (``007`` is ``7``, at most
:data:`MAX_POSE_DIGITS` ASCII digits). Nothing here imports CasADi: the caller gives the mechanism's
actuator columns and the config's target names.

The names' pattern is the user's: :mod:`psu_opt.names_pattern` checks it before it is compiled
and matches it under a time limit, so that nested repeats such as ``(a+)+`` against a long name are
one line, never a hang.
"""

from __future__ import annotations

import csv
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

from psu_opt.exceptions import InputError
from psu_opt.io import MAX_CELL, format_rows, number_problem, parse_number, read_bytes, read_table
from psu_opt.names_pattern import as_typed, fullmatch, names_pattern

#: Millimetres per unit, by the spellings a header or ``--unit`` uses.
UNITS_MM = {"mm": 1.0, "m": 1000.0, "in": 25.4, "µm": 1e-3, "μm": 1e-3, "um": 1e-3}
#: The units as a ``// Units: ...`` comment spells them out.
UNIT_WORDS = {"millimeter": "mm", "millimetre": "mm", "meter": "m", "metre": "m", "inch": "in",
              "inche": "in", "micrometer": "µm", "micrometre": "µm", "micron": "µm"}
#: U(95) of a 3-D normal over the per-axis sigma: the 95 % radius (sqrt of chi2_3's 0.95 quantile).
TOTAL_U95_PER_SIGMA = 2.80
#: Per-axis U(95) (coverage factor 2) over the 1-sigma standard uncertainty.
AXIS_U95_PER_SIGMA = 2.0
POINT_COLUMNS = ("x_mm", "y_mm", "z_mm")
UNCERTAINTY_COLUMNS = ("ux_mm", "uy_mm", "uz_mm")
#: Windows-1252 leaves these bytes undefined; a file with one is Latin-1 (a C1 control code there).
_CP1252_UNDEFINED = {0x81, 0x8D, 0x8F, 0x90, 0x9D}
_LEICA, _SA = "Leica CSV", "SpatialAnalyzer ASCII"
#: Normalised header names (lower case, no spaces, underscores or hyphens) of the columns read.
_AXES = ("x", "y", "z")
_AXIS_U95 = {a: (f"u(95){a}", f"u95{a}") for a in _AXES}
_TOTAL_U95 = ("u(95)", "u95")
_NAME_COLUMNS = ("point", "name", "pointname", "pointid")
#: SpatialAnalyzer's own columns: a header of these alone (``Target X Y Z``) is its export.
_SA_COLUMNS = {"collection", "group", "target", "x", "y", "z"}
#: A Leica ``Target`` cell that names the reflector (``RRR 1.5in``, ``CCR 0.5"``, ``TBR``).
_REFLECTOR = re.compile(r"(?i)(rrr|ccr|brr|tbr|smr|cer|trr|hrr|rfi|red ?ring|tooling ?ball|cat ?eye|glass ?prism"
                        r"|t-?probe|t-?mac|b-?probe)\b.*|.*\d(\.\d+)?\s*(in|inch|mm|\")")
#: What a ``// ... Units: ...`` comment's qualifier says the line is about (a bare ``Units:`` is length).
_LENGTH_QUALIFIERS = {"", "linear", "length", "distance", "coordinate", "coordinates", "position"}
_OTHER_QUALIFIERS = {"angular", "angle", "angles", "rotation", "rotational", "temperature", "pressure",
                     "humidity", "time", "mass", "weight", "force", "frequency"}

#: A whole-number pose id has at most this many ASCII digits (int() refuses 4,300, and no log counts
#: past 10**18 poses); a longer one is refused, naming its file and line.
MAX_POSE_DIGITS = 18


@dataclass(frozen=True)
class Reading:
    """One point of the export: its file ``line``, its ``name`` (None where the export has none),
    ``xyz_mm`` (3,) in the tracker frame and ``u_mm`` (3,) its 1-sigma uncertainties, or None."""

    line: int
    name: str | None
    xyz_mm: tuple[float, float, float]
    u_mm: tuple[float, float, float] | None


@dataclass(frozen=True)
class Export:
    """A tracker export as read: its ``layout`` (Leica CSV or SpatialAnalyzer ASCII), the
    ``encoding`` it was decoded with, the ``units`` of its coordinates (text), where its 1-sigma
    uncertainties came from (``uncertainty``, or None), whether it names its points, the readings
    in file order, and the reflector type its Target column holds where that is no name."""

    source: str
    layout: str
    encoding: str
    units: str
    uncertainty: str | None
    has_names: bool
    readings: tuple[Reading, ...]
    #: The reflector type a Target column holds instead of point names (``RRR 1.5in``), or None.
    reflector: str | None = None

    def lines(self) -> list[str]:
        """What the command prints about the file."""
        u = f"; {self.uncertainty}" if self.uncertainty else "; no uncertainty columns (the config's noise applies)"
        return [f"{self.source}: {self.layout}, encoding {self.encoding}, {len(self.readings)} readings in {self.units}{u}"]


# ---- bytes to text ------------------------------------------------------------------------------

def decode(data: bytes, source: str) -> tuple[str, str]:
    """(text with newlines as ``\\n``, the encoding's name) of an export's bytes: UTF-8 (with or
    without a byte-order mark), UTF-16 with one, else Windows-1252 or Latin-1."""
    if data.startswith((b"PK\x03\x04", b"\xd0\xcf\x11\xe0\xa1\xb1\x1a\xe1")):
        raise InputError(f"{source}: a spreadsheet workbook (Excel .xlsx or .xls), not a text export; save it as CSV "
                         "(or export the points from the tracker software as CSV)")
    if data.startswith(b"\xef\xbb\xbf"):
        text, name = _decode(data, "utf-8-sig", source, "UTF-8 (it begins with UTF-8's byte-order mark)"), "UTF-8 with byte-order mark"
    elif data.startswith((b"\xff\xfe", b"\xfe\xff")):
        order = "little" if data.startswith(b"\xff\xfe") else "big"
        text, name = _decode(data, "utf-16", source, "UTF-16 (it begins with UTF-16's byte-order mark)"), f"UTF-16 ({order}-endian, byte-order mark)"
    else:
        try:
            text, name = data.decode("utf-8"), "UTF-8"
        except UnicodeDecodeError:
            high = {b for b in data if 0x80 <= b <= 0x9F}
            if high and not high & _CP1252_UNDEFINED:
                text, name = data.decode("cp1252"), "Windows-1252"
            else:
                text, name = data.decode("latin-1"), "Latin-1 (ISO-8859-1" + (
                    ")" if high else "; with no byte in 0x80-0x9F, Windows-1252 reads it the same)")
    if "\x00" in text:
        raise InputError(f"{source}: holds NUL characters: UTF-16 without a byte-order mark? Save the export as "
                         "UTF-8, or as UTF-16 with a byte-order mark")
    return text.replace("\r\n", "\n").replace("\r", "\n"), name


def _decode(data: bytes, codec: str, source: str, what: str) -> str:
    try:
        return data.decode(codec)
    except UnicodeDecodeError as exc:
        raise InputError(f"{source}: not valid {what} at byte {exc.start}") from None


# ---- text to readings ---------------------------------------------------------------------------

def _key(cell: str) -> str:
    return re.sub(r"[\s_\-]+", "", cell.lower())


def _split_header_cell(cell: str) -> tuple[str, str | None]:
    """(name, unit or None) of a header cell: ``X [mm]`` -> ('X', 'mm'); ``U(95)`` has none."""
    m = re.fullmatch(r"(.*?)\s*[\[(]\s*([^\])]*?)\s*[\])]", cell)
    if m and m.group(1) and not re.fullmatch(r"[0-9.]+", m.group(2)):
        return m.group(1).strip(), m.group(2)
    return cell.strip(), None


def _separator(line: str) -> str | None:
    """The field separator of a line: a comma, a tab, a semicolon, else white space (None)."""
    return next((s for s in (",", "\t", ";") if s in line), None)


def _cells(line: str, sep: str | None, where: str) -> list[str]:
    try:
        if sep is None:
            row = next(csv.reader([line.replace("\t", " ").strip()], delimiter=" ", skipinitialspace=True), [])
        else:
            row = next(csv.reader([line], delimiter=sep), [])
    except csv.Error as exc:  # a field over the csv module's limit (131,072 characters)
        raise InputError(f"{where}: not a line of fields we can read ({exc})") from None
    return [c.strip() for c in row]


def _comment_unit(source: str, comments: list[tuple[int, str]]) -> str | None:
    """The length unit the comment lines state (SpatialAnalyzer writes ``// Units: Millimeters`` or
    ``// Linear Units: Millimeters``), or None. A line about another quantity (``// Angular Units:
    Degrees``, a temperature's) is read past: a point export has no angles; two lines that state
    different lengths are an error."""
    found: tuple[int, str] | None = None
    for line, text in comments:
        for m in re.finditer(r"(?:\b([^\W\d_]+)[ \t]+)?\bunits?\s*[:=]\s*([^\s,;]+)", text, re.IGNORECASE):
            found = _unit_line(source, line, m, found)
    return None if found is None else found[1]


def _unit_line(source: str, line: int, m: re.Match, found: tuple[int, str] | None) -> tuple[int, str] | None:
    """``found`` (the first length unit stated, and its line), after the unit statement ``m``."""
    qualifier, word = (m.group(1) or "").lower(), m.group(2).lower().rstrip(".")
    unit = UNIT_WORDS.get(word.rstrip("s"), word if word in UNITS_MM else None)
    if qualifier in _OTHER_QUALIFIERS or (qualifier not in _LENGTH_QUALIFIERS and unit is None):
        return found
    if unit is None:
        raise InputError(f"{source}:{line}: unit {m.group(2)[:40]!r} is not a length psu-opt knows "
                         "(mm, m, in, µm)")
    if found is not None and UNITS_MM[found[1]] != UNITS_MM[unit]:
        raise InputError(f"{source}:{line}: the units are {unit} here, but {found[1]} at line {found[0]}")
    return found or (line, unit)


def _headerless_sa(cells: list[str]) -> list[str] | None:
    """SpatialAnalyzer's columns for a data row without a header line: [Collection] [Group] Target
    X Y Z, told by the count of fields and three numbers at the end."""
    while cells and not cells[-1]:
        cells = cells[:-1]  # a point file's trailing separators (``P1;1.0;2.0;3.0;;``)
    implied = {6: ["Collection", "Group", "Target"], 5: ["Group", "Target"], 4: ["Target"]}.get(len(cells))
    if implied and all(parse_number(c) is not None for c in cells[-3:]):
        return implied + ["X", "Y", "Z"]
    return None


def read_export(path: str | Path, unit: str | None = None) -> Export:
    """Read a Leica CSV or SpatialAnalyzer ASCII export (module docstring); ``unit`` ('mm', 'm',
    'in') is the unit of the columns whose header states none. Every mistake is one line naming the
    file and line."""
    source = str(path)
    text, encoding = decode(read_bytes(path), source)
    comments: list[tuple[int, str]] = []
    rows: list[tuple[int, str]] = []
    for number, raw in enumerate(text.split("\n"), 1):
        line = raw.strip()
        if line.startswith("//"):
            if not rows:
                comments.append((number, line[2:].strip()))
        elif line:
            rows.append((number, raw))
    if not rows:
        raise InputError(f"{source}: no readings (the file is empty or holds only comments)")
    header_line, first = rows[0]
    sep = _separator(first)
    header = _cells(first, sep, f"{source}:{header_line}")
    keys = [_key(_split_header_cell(c)[0]) for c in header]
    if not all(a in keys for a in _AXES):
        # SpatialAnalyzer may give its columns in a comment, or not at all.
        width = len(_cells(first, sep, f"{source}:{header_line}"))
        named = next((c for n, t in reversed(comments) for c in [_cells(t, sep, f"{source}:{n}")]
                      if len(c) == width and all(a in [_key(_split_header_cell(x)[0]) for x in c] for a in _AXES)), None)
        implied = _headerless_sa(_cells(first, sep, f"{source}:{header_line}"))
        if named:
            header = named
        elif implied:
            header = implied
        else:
            raise InputError(f"{source}:{header_line}: neither a Leica CSV (a header with X, Y and Z columns) nor a "
                             "SpatialAnalyzer ASCII point export (Collection Group Target X Y Z); read: "
                             f"{first.strip()[:80]!r}")
        keys = [_key(_split_header_cell(c)[0]) for c in header]
        header_line = None
    return _readings(source, encoding, header, keys, header_line, rows if header_line is None else rows[1:],
                     sep, unit, _comment_unit(source, comments))


def _readings(source, encoding, header, keys, header_line, rows, sep, unit, comment_unit) -> Export:
    where = f"{source}:{header_line}" if header_line else source
    dup = next((h for h, k in zip(header, keys) if k and keys.count(k) > 1), None)
    if dup is not None:
        raise InputError(f"{where}: column '{dup}' appears twice")
    # SpatialAnalyzer's columns alone (``Target X Y Z``, no units: those are in a comment), or no
    # header line: its export.
    sa = header_line is None or "collection" in keys or "group" in keys or (
        "target" in keys and set(keys) <= _SA_COLUMNS and not any(_split_header_cell(c)[1] for c in header))
    layout = _SA if sa else _LEICA
    table = []
    for line, raw in rows:
        cells = _cells(raw, sep, f"{source}:{line}")
        if len(cells) > len(header) and not any(cells[len(header):]):
            cells = cells[:len(header)]  # a trailing separator
        if len(cells) != len(header):
            raise InputError(f"{source}:{line}: expected {len(header)} fields (as the header), got {len(cells)}")
        table.append((line, cells))
    if not table:
        raise InputError(f"{where}: no readings after the header")
    name_col, reflector = _name_column(keys, layout, [cells for _, cells in table])
    if layout == _SA and name_col is None and reflector is None:
        raise InputError(f"{where}: a SpatialAnalyzer export needs its Target column (the point names)")
    cols = [keys.index(a) for a in _AXES]
    per_axis = [next((keys.index(k) for k in _AXIS_U95[a] if k in keys), None) for a in _AXES]
    total = next((keys.index(k) for k in _TOTAL_U95 if k in keys), None)
    if any(c is not None for c in per_axis) and None in per_axis:
        missing = "XYZ"[per_axis.index(None)]
        raise InputError(f"{where}: per-axis U(95) columns need all of X, Y and Z; U(95) {missing} is missing")
    if per_axis[0] is not None:
        u_cols, u_div, what = per_axis, AXIS_U95_PER_SIGMA, "per-axis U(95) -> ux_mm,uy_mm,uz_mm = U(95)/2"
    elif total is not None:
        u_cols, u_div, what = [total] * 3, TOTAL_U95_PER_SIGMA, "a total U(95) -> ux_mm = uy_mm = uz_mm = U(95)/2.80"
    else:
        u_cols, u_div, what = [], 1.0, None
    file_unit = _file_unit(where, unit, comment_unit)
    scale = {j: _column_mm(where, header[j], unit, file_unit) for j in cols}
    units = "/".join(sorted({_unit_of(header[j], file_unit) for j in cols}))
    # An uncertainty column that states no unit is in its coordinates' unit (where they share one).
    shared = _unit_of(header[cols[0]], file_unit) if len({scale[j] for j in cols}) == 1 else None
    scale.update({j: _column_mm(where, header[j], unit, file_unit or shared) for j in u_cols})
    u_units = "/".join(sorted({_unit_of(header[j], file_unit or shared) for j in u_cols}))
    if u_cols and u_units != units:
        units += f" (U(95) in {u_units})"
    readings = []
    for line, cells in table:
        xyz = tuple(_number(source, line, header[j], cells[j]) * scale[j] for j in cols)
        u = tuple(_number(source, line, header[j], cells[j]) * scale[j] / u_div for j in u_cols) or None
        if u is not None and not all(v > 0 for v in u):
            raise InputError(f"{source}:{line}: column '{header[u_cols[0]]}': an uncertainty must be positive")
        name = cells[name_col] if name_col is not None else None
        if name_col is not None and not name:
            raise InputError(f"{source}:{line}: column '{header[name_col]}' (the point name) is empty")
        readings.append(Reading(line, name, xyz, u))
    return Export(source, layout, encoding, units, what, name_col is not None, tuple(readings), reflector)


def _name_column(keys: list[str], layout: str, table: list[list[str]]) -> tuple[int | None, str | None]:
    """(the point-name column or None, the reflector type a Target column holds or None). A Point or
    Name column is the name. A Target column is too, unless it holds the reflector type: one value
    on every row (of two or more), or in a Leica CSV, whose Target is the reflector, values that all
    read as reflectors (``RRR 1.5in``, ``CCR 0.5in``) or empty cells (SpatialAnalyzer's Target is
    its name column: an empty one is an error)."""
    name_col = next((keys.index(k) for k in _NAME_COLUMNS if k in keys), None)
    if name_col is not None or "target" not in keys:
        return name_col, None
    col = keys.index("target")
    values = [cells[col] for cells in table]
    leica_reflector = layout == _LEICA and (not all(values) or all(_REFLECTOR.fullmatch(v) for v in values))
    if (len(values) > 1 and len(set(values)) == 1) or leica_reflector:
        return None, next((v for v in values if v), "")
    return col, None


def _file_unit(where: str, unit: str | None, comment_unit: str | None) -> str | None:
    if unit is not None and unit not in UNITS_MM:
        raise InputError(f"--unit: expected one of mm, m, in, got {unit!r}")
    if unit and comment_unit and UNITS_MM[unit] != UNITS_MM[comment_unit]:
        raise InputError(f"{where}: the file states its units as {comment_unit}, --unit says {unit}; leave --unit "
                         "out for a file that states its units")
    return unit or comment_unit


def _unit_of(cell: str, file_unit: str | None) -> str:
    return _split_header_cell(cell)[1] or file_unit or "?"


def _column_mm(where: str, cell: str, unit: str | None, file_unit: str | None) -> float:
    """Millimetres per unit of the column headed ``cell``."""
    stated = _split_header_cell(cell)[1]
    if stated is None:
        if file_unit is None:
            raise InputError(f"{where}: column '{cell}' states no unit, and neither does the file; give --unit mm|m|in")
        return UNITS_MM[file_unit]
    if stated not in UNITS_MM:
        raise InputError(f"{where}: column '{cell}': unit '{stated}' is not a length psu-opt knows (mm, m, in, µm)")
    if unit is not None and UNITS_MM[unit] != UNITS_MM[stated]:
        raise InputError(f"{where}: column '{cell}' is in {stated}, --unit says {unit}; leave --unit out for a "
                         "file whose header states its units")
    return UNITS_MM[stated]


def _number(source: str, line: int, column: str, cell: str) -> float:
    if not cell:
        raise InputError(f"{source}:{line}: column '{column}' is empty")
    value = parse_number(cell)
    if value is None:
        comma = "; a decimal comma: export with a decimal point" if re.fullmatch(r"[+-]?[0-9]+,[0-9]+", cell) else ""
        raise InputError(f"{source}:{line}: column '{column}': {number_problem(cell)}{comma}")
    if abs(value) > MAX_CELL:
        raise InputError(f"{source}:{line}: column '{column}': {cell[:40]} is beyond any value psu-opt reads")
    return value


# ---- the controller's log, and each reading's pose and target -----------------------------------

def pose_key(pose: str, where: str) -> int | str:
    """How pose ids compare: a whole number (ASCII digits) as that number (``007`` is ``7``), other
    text as it is. A whole number of more than :data:`MAX_POSE_DIGITS` digits is an error naming
    ``where`` (file and line)."""
    m = re.fullmatch(r"[+-]?([0-9]+)", pose)
    if m is None:
        return pose
    if len(m.group(1)) > MAX_POSE_DIGITS:
        raise InputError(f"{where}: pose id {pose[:24]}... of {len(m.group(1))} digits; a whole-number pose id has at "
                         f"most {MAX_POSE_DIGITS} digits")
    return int(pose)


def _shown(text: str | None, limit: int = 60) -> str:
    """``text`` quoted for a message, cut at ``limit`` characters (a hostile name may have 100,000)."""
    if text is None or len(text) <= limit:
        return repr(text)
    return repr(text[:limit]) + f"... ({len(text)} characters)"


@dataclass(frozen=True)
class ActuatorLog:
    """The controller's log: ``pose_ids`` as written, ``values`` (P, A) in the mechanism's actuator
    ``columns``, and ``index`` from :func:`pose_key` to the row."""

    source: str
    columns: tuple[str, ...]
    pose_ids: tuple[str, ...]
    values: tuple[tuple[float, ...], ...]
    index: dict


def read_actuator_log(path: str | Path, columns: Sequence[str]) -> ActuatorLog:
    """``pose,d1_mm,...`` (the mechanism's ``columns``); a pose given twice (``7`` and ``007``
    included) is an error naming both lines."""
    table = read_table(path, numeric=columns, text=("pose",))
    index: dict = {}
    for k, pid in enumerate(table.columns["pose"]):
        key = pose_key(pid, table.where(k))
        if key in index:
            raise InputError(f"{table.where(k)}: pose {pid[:60]} is already at line {int(table.lines[index[key]])}")
        index[key] = k
    values = tuple(tuple(float(v) for v in row) for row in table.matrix(columns))
    return ActuatorLog(table.source, tuple(columns), tuple(table.columns["pose"]), values, index)


@dataclass(frozen=True)
class Imported:
    """The measurements as the contract writes them: ``header`` and ``rows`` (CSV cells), what the
    command prints (``lines``), and the counts."""

    header: tuple[str, ...]
    rows: tuple[tuple, ...]
    lines: tuple[str, ...]
    n_poses: int
    n_skipped: int

    def text(self) -> str:
        return format_rows(self.header, self.rows)


def _by_names(export: Export, pattern: str, targets: Sequence[str], log: ActuatorLog,
              skip_unmatched: bool) -> tuple[list[tuple[int, str, Reading]], int]:
    rx = names_pattern(pattern)
    if not export.has_names:
        if export.reflector:
            target = f"; its Target column is the reflector type): {_shown(export.reflector, 30)}"
        elif export.reflector is not None:
            target = "; its Target column is empty)"
        else:
            target = "; its Target column is the reflector type)" if export.layout == _LEICA else ")"
        raise InputError(f"{export.source}: this {export.layout} has no point-name column (Point or Name{target}; "
                         "give --order T1,T2,... to take the rows in order")
    out, skipped, spent = [], 0, [0.0]
    for r in export.readings:
        where = f"{export.source}:{r.line}"
        m = fullmatch(rx, r.name, where, spent)
        if m is None:
            if skip_unmatched:
                skipped += 1
                continue
            raise InputError(f"{where}: point name {_shown(r.name)} does not match --names {as_typed(pattern)} "
                             "(the whole name must match; --skip-unmatched reads past such points)")
        pose, target = m.group("pose"), m.group("target")
        idle = next((g for g, v in (("target", target), ("pose", pose)) if v is None), None)
        if idle is not None:
            raise InputError(f"{where}: point {_shown(r.name)}: --names' group {idle} took no part in the match "
                             f"(a group in an alternative not taken); each name needs a {idle}")
        if target not in targets:
            raise InputError(f"{where}: point {_shown(r.name)}: unknown target {_shown(target, 30)} (the config has: "
                             f"{', '.join(targets)})")
        key = None if not pose else pose_key(pose, f"{where}: point {_shown(r.name, 30)}")
        if key not in log.index:
            raise InputError(f"{where}: point {_shown(r.name)}: pose {pose[:40] or repr(pose)} has no "
                             f"actuator values in {log.source}")
        out.append((log.index[key], target, r))
    if not out:
        raise InputError(f"{export.source}: no point name matches --names {as_typed(pattern)} ({skipped} skipped)")
    return out, skipped


def _by_order(export: Export, order: Sequence[str], targets: Sequence[str], log: ActuatorLog) -> list:
    unknown = next((t for t in order if t not in targets), None)
    if unknown is not None:
        raise InputError(f"--order: unknown target {unknown!r} (the config has: {', '.join(targets)})")
    twice = next((t for t in order if order.count(t) > 1), None)
    if twice is not None:
        raise InputError(f"--order: target {twice} is listed twice")
    n, need = len(export.readings), len(log.pose_ids) * len(order)
    if n != need:
        diff = abs(n - need)
        raise InputError(f"{export.source}: {n} readings, but the {len(log.pose_ids)} poses of {log.source} times the "
                         f"{len(order)} targets of --order make {need}: {diff} reading{'s' * (diff != 1)} "
                         + ("too many" if n > need else "missing"))
    return [(k // len(order), order[k % len(order)], r) for k, r in enumerate(export.readings)]


def import_export(export: Export, log: ActuatorLog, targets: Sequence[str], names: str | None = None,
                  order: Sequence[str] | None = None, station: str | None = None,
                  skip_unmatched: bool = False) -> Imported:
    """The measurements of ``export``: each reading's pose and target by ``names`` (a regular
    expression with groups ``pose`` and ``target``, matched against the whole point name) or by
    ``order`` (the rows are the log's poses in order, each reading the targets ``order``); the
    actuator values from ``log``. Rows in the log's pose order, then the export's."""
    if (names is None) == (order is None):
        raise InputError("give one of --names and --order")
    if skip_unmatched and names is None:
        raise InputError("--skip-unmatched goes with --names (with --order every row is a reading)")
    if station is not None and (not station.strip() or station != station.strip() or not station.isprintable()):
        raise InputError(f"--station: expected a name (printable, no leading or trailing spaces), got {station!r}")
    if names is not None:
        assigned, skipped = _by_names(export, names, targets, log, skip_unmatched)
    else:
        assigned, skipped = _by_order(export, order, targets, log), 0
    seen: dict[tuple[int, str], int] = {}
    for p, t, r in assigned:
        if (p, t) in seen:
            raise InputError(f"{export.source}:{r.line}: pose {log.pose_ids[p]}, target {t} was already read at line "
                             f"{seen[p, t]}")
        seen[p, t] = r.line
    assigned.sort(key=lambda a: (a[0], a[2].line))
    has_u = export.uncertainty is not None
    header = ("pose",) + log.columns + ("target",) + POINT_COLUMNS + (UNCERTAINTY_COLUMNS if has_u else ()) \
        + (("station",) if station is not None else ())
    rows = tuple((log.pose_ids[p], *log.values[p], t, *r.xyz_mm, *(r.u_mm if has_u else ()),
                  *((station,) if station is not None else ())) for p, t, r in assigned)
    poses = sorted({p for p, _, _ in assigned})
    lines = export.lines()
    if skipped:
        lines.append(f"skipped {skipped} point{'s' * (skipped != 1)} whose name does not match --names")
    read = set(poses)
    unread = [log.pose_ids[k] for k in range(len(log.pose_ids)) if k not in read]
    if unread:
        lines.append(f"{len(unread)} pose{'s' * (len(unread) != 1)} of {log.source} without readings: "
                     + ", ".join(unread[:10]) + (", ..." if len(unread) > 10 else ""))
    return Imported(header, rows, tuple(lines), len(poses), skipped)
