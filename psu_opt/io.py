"""CSV tables in and out, validated at the edge, and atomic file writes.

Every reading error names the file, the line (the header is line 1) and the column.
"""

from __future__ import annotations

import contextlib
import csv
import io
import math
import os
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Iterator, Sequence

import numpy as np
import yaml

from psu_opt.exceptions import InputError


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


def load_yaml(path: str | Path) -> Any:
    """Read a YAML file with ``safe_load``; a missing or malformed file is an :class:`InputError`."""
    p = Path(path)
    try:
        text = p.read_text()
    except OSError as exc:
        raise InputError(f"{p}: cannot read file ({exc.strerror})") from None
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        problem = getattr(exc, "problem", None) or "malformed YAML"
        raise InputError(f"{p}: malformed YAML{where}: {problem}") from None


def read_header(path: str | Path) -> list[str]:
    """The column names of a CSV's first non-blank line, to choose among a contract's layouts
    before :func:`read_table` validates the file."""
    p = Path(path)
    try:
        with p.open() as fh:
            for line in fh:
                if line.strip():
                    return [c.strip() for c in next(csv.reader([line]))]
    except OSError as exc:
        raise InputError(f"{p}: cannot read file ({exc.strerror})") from None
    raise InputError(f"{p}: empty file, expected a header")


def read_table(path: str | Path, numeric: Sequence[str], text: Sequence[str] = (),
               optional: Sequence[str] = ()) -> Table:
    """Read a CSV with the given required numeric and text columns.

    ``optional`` columns may appear and are ignored; any other column is an error, and so is a
    missing column, an empty file, a cell that is not a finite number, or a short row.
    """
    p = Path(path)
    try:
        raw = p.read_text()
    except OSError as exc:
        raise InputError(f"{p}: cannot read file ({exc.strerror})") from None
    rows = list(csv.reader(io.StringIO(raw)))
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
    for name in header:
        if name not in wanted and name not in optional:
            raise InputError(f"{p}:{header_line}: unknown column '{name}' (expected: {', '.join(wanted)})")
    if len(set(header)) != len(header):
        dup = next(h for h in header if header.count(h) > 1)
        raise InputError(f"{p}:{header_line}: column '{dup}' appears twice")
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
            try:
                value = float(cell)
            except ValueError:
                raise InputError(f"{p}:{line}: column '{name}': '{cell}' is not a number") from None
            if not math.isfinite(value):
                raise InputError(f"{p}:{line}: column '{name}': '{cell}' is not a finite number")
            cols[name].append(value)
    columns = {n: np.array(cols[n], dtype=float) for n in numeric}
    columns.update({n: np.array(cols[n], dtype=object) for n in text})
    return Table(source=str(p), columns=columns, lines=np.array([ln for ln, _ in data]))


def plain_data(x: Any, nonfinite_as_text: bool = False) -> Any:
    """NumPy scalars and arrays (nested in dicts, lists, tuples) as plain Python, for YAML and JSON.

    With ``nonfinite_as_text`` an infinite or NaN float becomes its text ('inf', 'nan'), since
    JSON has no such numbers.
    """
    if isinstance(x, dict):
        return {str(k): plain_data(v, nonfinite_as_text) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [plain_data(v, nonfinite_as_text) for v in x]
    if isinstance(x, np.ndarray):
        return plain_data(x.tolist(), nonfinite_as_text)
    if isinstance(x, np.generic):
        x = x.item()
    if nonfinite_as_text and isinstance(x, float) and not math.isfinite(x):
        return str(x)
    return x


def format_rows(header: Sequence[str], rows: Iterable[Sequence], digits: int = 9) -> str:
    """CSV text with floats written to ``digits`` decimals (enough for 1e-9 round trips)."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(header)
    for row in rows:
        w.writerow([f"{v:.{digits}f}" if isinstance(v, (float, np.floating)) else v for v in row])
    return buf.getvalue()


def write_text_atomic(path: str | Path, text: str) -> None:
    """Write ``text`` to ``path`` whole or not at all (temporary file, then rename)."""
    p = Path(path)
    parent = p.parent if str(p.parent) else Path(".")
    try:
        parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".tmp", dir=parent)
    except OSError as exc:
        raise InputError(f"{p}: cannot write file ({exc.strerror})") from None
    try:
        with os.fdopen(fd, "w") as fh:
            fh.write(text)
        os.replace(tmp, p)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def write_csv_atomic(path: str | Path, header: Sequence[str], rows: Iterable[Sequence]) -> None:
    write_text_atomic(path, format_rows(header, rows))


@contextlib.contextmanager
def atomic_directory(path: str | Path) -> Iterator[Path]:
    """Yield a temporary directory that replaces ``path`` only if the block succeeds."""
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{target.name}.", dir=target.parent))
    try:
        yield tmp
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    if target.exists():
        old = Path(tempfile.mkdtemp(prefix=f".{target.name}.old.", dir=target.parent))
        os.replace(target, old / "x")
        os.replace(tmp, target)
        shutil.rmtree(old, ignore_errors=True)
    else:
        os.replace(tmp, target)
