"""CSV tables in and out: the table reader, validated at the edge, numbers as a person writes them,
and the CSV text psu-opt writes.

Every reading error names the file, the line (the header is line 1) and the column.
"""

from __future__ import annotations

import csv
import io
import logging
import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np

from psu_opt.exceptions import InputError
from psu_opt.io.reading import read_text

# The logger of psu_opt.io, as before the package was split: the CLI shows its name with each warning.
log = logging.getLogger("psu_opt.io")


@dataclass(frozen=True)
class Table:
    """A parsed CSV: numeric and text columns by name, plus the file line of every row."""

    source: str
    columns: dict[str, np.ndarray]
    lines: np.ndarray

    def __len__(self) -> int:
        return len(self.lines)

    def matrix(self, names: Sequence[str]) -> np.ndarray:
        """(N, len(names)) float array of the named numeric columns."""
        return np.column_stack([self.columns[n] for n in names]).astype(float)

    def where(self, k: int) -> str:
        """``file:line`` of row ``k``, for error messages."""
        return f"{self.source}:{int(self.lines[k])}"

    def row_labels(self) -> list[str]:
        """``file:line`` of every row, in order: how a row is named in messages."""
        return [self.where(k) for k in range(len(self))]


#: The longest line of a CSV psu-opt reads (characters); a line of a psu-opt CSV is under 200.
MAX_LINE_CHARS = 2**20


#: A number as a person writes it: ASCII digits, an optional sign, point and exponent. float()
#: also takes "1_0", non-ASCII digits, "inf" and "nan", none of which a user means here.
_NUMBER = re.compile(r"^[+-]?(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)(?:[eE][+-]?[0-9]+)?$")


def parse_number(cell: str) -> float | None:
    """The finite value of an ASCII decimal number, or None for anything else (including a
    nonzero number so small that it reads as 0)."""
    if not _NUMBER.match(cell):
        return None
    value = float(cell)
    if not math.isfinite(value):
        return None
    if value == 0.0 and re.search(r"[1-9]", cell.split("e")[0].split("E")[0]):
        return None
    return value


def number_problem(cell: str) -> str:
    """Why ``cell`` is not a number :func:`parse_number` takes, for an error message."""
    shown = cell if len(cell) <= 40 else cell[:40] + "..."
    try:
        value = float(cell)
    except ValueError:
        return f"'{shown}' is not a number"
    if not math.isfinite(value):
        return f"'{shown}' is not a finite number"
    if not _NUMBER.match(cell):
        return f"'{shown}' is not a plain decimal number (ASCII digits, no underscores)"
    return f"'{shown}' is too small to be told from 0"


def _csv_rows(p: Path, text: str) -> list[list[str]]:
    def lines():
        for number, line in enumerate(io.StringIO(text), 1):
            if len(line) > MAX_LINE_CHARS:
                raise InputError(f"{p}:{number}: a line of {len(line):,} characters; psu-opt reads lines of at most "
                                 f"{MAX_LINE_CHARS:,} (a CSV of its has a few dozen columns)")
            yield line

    reader = csv.reader(lines())
    try:
        return list(reader)
    except csv.Error as exc:
        raise InputError(f"{p}:{reader.line_num}: not a CSV line we can read ({exc})") from None


def read_header(path: str | Path) -> list[str]:
    """The column names of a CSV's first non-blank line, to choose among a contract's layouts
    before :func:`read_table` validates the file."""
    p = Path(path)
    for row in _csv_rows(p, read_text(p)):
        if any(c.strip() for c in row):
            return [c.strip() for c in row]
    raise InputError(f"{p}: empty file, expected a header")


#: No number in a psu-opt CSV (mm or deg) is larger than this in magnitude: 1000 km, or a
#: million degrees; beyond it arithmetic overflows before any check could speak.
MAX_CELL = 1e9


def read_table(path: str | Path, numeric: Sequence[str], text: Sequence[str] = (),
               optional: Sequence[str] = ()) -> Table:
    """Read a CSV with the given required numeric and text columns.

    ``optional`` columns may appear and are ignored; any other column is an error, and so is a
    missing column, an empty file, a cell that is not a finite number (or beyond MAX_CELL in
    magnitude), or a short row.
    """
    p = Path(path)
    rows = _csv_rows(p, read_text(p))
    # Blank lines carry no data; keep their numbers right for the rest.
    numbered = [(i + 1, r) for i, r in enumerate(rows) if any(c.strip() for c in r)]
    if not numbered:
        raise InputError(f"{p}: empty file, expected a header with columns {', '.join(list(text) + list(numeric))}")
    header_line, header = numbered[0]
    header = [h.strip() for h in header]
    wanted = list(text) + list(numeric)
    for name in wanted:
        if name not in header:
            raise InputError(f"{p}:{header_line}: missing column '{name}' (header has: {', '.join(header)})")
    if len(set(header)) != len(header):
        dup = next(h for h in header if header.count(h) > 1)
        raise InputError(f"{p}:{header_line}: column '{dup}' appears twice")
    extra = [h for h in header if h not in wanted and h not in optional]
    if extra:
        # A lab's files carry timestamps and notes; they are read past, and said so once.
        log.warning("%s:%d: ignoring column(s) %s (this file needs: %s)", p, header_line,
                    ", ".join(f"'{h}'" for h in extra), ", ".join(wanted))
    data = numbered[1:]
    if not data:
        raise InputError(f"{p}: no data rows after the header")
    idx = {name: header.index(name) for name in wanted}
    cols: dict[str, list] = {name: [] for name in wanted}
    for line, row in data:
        if len(row) != len(header):
            raise InputError(f"{p}:{line}: expected {len(header)} fields, got {len(row)}")
        for name in text:
            cell = row[idx[name]].strip()
            if not cell:
                raise InputError(f"{p}:{line}: column '{name}' is empty")
            cols[name].append(cell)
        for name in numeric:
            cell = row[idx[name]].strip()
            value = parse_number(cell)
            if value is None:
                raise InputError(f"{p}:{line}: column '{name}': {number_problem(cell)}")
            if abs(value) > MAX_CELL:
                raise InputError(f"{p}:{line}: column '{name}': {cell[:40]} is beyond any value psu-opt reads "
                                 f"(at most {MAX_CELL:g} in magnitude)")
            cols[name].append(value)
    columns = {n: np.array(cols[n], dtype=float) for n in numeric}
    columns.update({n: np.array(cols[n], dtype=object) for n in text})
    return Table(source=str(p), columns=columns, lines=np.array([ln for ln, _ in data]))


def format_rows(header: Sequence[str], rows: Iterable[Sequence], digits: int = 9) -> str:
    """CSV text with floats written to ``digits`` decimals (enough for 1e-9 round trips)."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(header)
    for row in rows:
        w.writerow([f"{v:.{digits}f}" if isinstance(v, (float, np.floating)) else v for v in row])
    return buf.getvalue()
