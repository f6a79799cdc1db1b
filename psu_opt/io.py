"""CSV tables in and out, validated at the edge, and atomic file writes.

Every reading error names the file, the line (the header is line 1) and the column.
"""

from __future__ import annotations

import contextlib
import csv
import io
import logging
import math
import os
import re
import shutil
import stat
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Iterator, Sequence

import numpy as np
import yaml

from psu_opt.exceptions import InputError, OptionError, option_names

log = logging.getLogger(__name__)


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


#: An alias may add at most this many nodes to a document, all aliases together. A config a person
#: writes adds a few dozen; a "billion laughs" file adds 10**9 (and every repr or walk of the value
#: would then never return).
MAX_YAML_ALIAS_NODES = 100_000
#: The YAML 1.2 booleans; YAML 1.1 also reads yes/no/on/off (in three cases) as booleans.
_YAML_BOOLEANS = ("true", "True", "TRUE", "false", "False", "FALSE")


class _Refusal(yaml.YAMLError):
    """A well-formed YAML document that psu-opt refuses: the problem and where (``problem_mark``)."""

    def __init__(self, problem: str, mark):
        super().__init__(problem)
        self.problem, self.problem_mark = problem, mark


class _Loader(yaml.SafeLoader):
    """``yaml.SafeLoader`` that refuses duplicate keys, aliases that expand past
    :data:`MAX_YAML_ALIAS_NODES` nodes or into themselves, and the YAML 1.1 forms that YAML 1.2 reads
    otherwise (octal ``0240``, base-60 ``2:40``, ``1_60``, ``0x1F``, ``0b101``, booleans ``yes``/``no``/
    ``on``/``off``); it reads 1.6e2 as a number (YAML 1.2)."""

    def compose_document(self):
        self._expanded_size: dict[int, int] = {}  # id(node) -> nodes once every alias is expanded
        self._open_anchors: set[str] = set()  # anchors of the collections being composed
        self._alias_nodes = 0
        return super().compose_document()

    def compose_node(self, parent, index):
        event = self.peek_event()
        if isinstance(event, yaml.AliasEvent):
            target = self.anchors.get(event.anchor)
            if target is not None:  # an undefined alias is the composer's own error
                if event.anchor in self._open_anchors:
                    raise _Refusal(f"alias *{event.anchor} refers to the node that contains it (a recursive "
                                   "YAML structure, which no psu-opt file has)", event.start_mark)
                self._alias_nodes += self._expanded_size[id(target)]
                if self._alias_nodes > MAX_YAML_ALIAS_NODES:
                    raise _Refusal(f"alias *{event.anchor} expands the document past {MAX_YAML_ALIAS_NODES:,} "
                                   "nodes (a YAML alias bomb?); write the values out instead", event.start_mark)
            return super().compose_node(parent, index)
        anchor = getattr(event, "anchor", None)
        if anchor is not None:
            self._open_anchors.add(anchor)
        node = super().compose_node(parent, index)
        self._open_anchors.discard(anchor)
        if isinstance(node, yaml.MappingNode):
            size = 1 + sum(self._expanded_size[id(k)] + self._expanded_size[id(v)] for k, v in node.value)
        elif isinstance(node, yaml.SequenceNode):
            size = 1 + sum(self._expanded_size[id(v)] for v in node.value)
        else:
            size = 1
        self._expanded_size[id(node)] = size
        return node

    def construct_mapping(self, node, deep=False):
        seen = set()
        for key_node, _ in node.value:
            if key_node.tag == "tag:yaml.org,2002:merge":
                raise _Refusal("'<<' merge keys are YAML 1.1 only and psu-opt does not read them; write the keys out",
                               key_node.start_mark)
            key = self.construct_object(key_node, deep=deep)
            if isinstance(key, (str, int, float, bool)) and key in seen:
                raise yaml.constructor.ConstructorError(None, None, f"duplicate key {key!r}", key_node.start_mark)
            seen.add(key) if isinstance(key, (str, int, float, bool)) else None
        return super().construct_mapping(node, deep=deep)

    def construct_yaml_bool(self, node):
        text = node.value
        if text in _YAML_BOOLEANS:
            return text.lower() == "true"
        meaning = str(text.lower() in ("yes", "on")).lower()
        raise _Refusal(f"'{text}' is read as the boolean {meaning} by YAML 1.1 and as text by YAML 1.2; "
                       f"write {meaning} for the boolean, or quote it ('{text}') for text", node.start_mark)

    def construct_yaml_int(self, node):
        text = node.value
        if re.fullmatch(r"[-+]?(?:0|[1-9][0-9]*)", text):
            digits = len(text.lstrip("+-"))
            if digits > 4000:  # int() refuses past 4300 digits; the readers say why a long one is wrong
                raise _Refusal(f"an integer of {digits} digits is beyond any value psu-opt reads", node.start_mark)
            return int(text)
        raise _Refusal(_yaml11_number(text), node.start_mark)

    def construct_yaml_float(self, node):
        text = node.value
        if "_" in text or ":" in text or re.match(r"[-+]?0[0-9]+(?:[eE]|$)", text):
            raise _Refusal(_yaml11_number(text), node.start_mark)
        return super().construct_yaml_float(node)


_Loader.add_constructor("tag:yaml.org,2002:bool", _Loader.construct_yaml_bool)
_Loader.add_constructor("tag:yaml.org,2002:int", _Loader.construct_yaml_int)
_Loader.add_constructor("tag:yaml.org,2002:float", _Loader.construct_yaml_float)
# YAML 1.1 wants a dot in a float ("1.6e2" stays a string); YAML 1.2 and users do not.
_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)(?:[eE][-+]?[0-9]+)?$"), list("-+0123456789."))


def _yaml11_value(text: str) -> int | float | None:
    """What YAML 1.1 makes of a plain number ``text`` (as PyYAML reads it), or None."""
    body = text.lstrip("+-").replace("_", "")
    sign = -1 if text.startswith("-") else 1
    try:
        if ":" in body:
            value = 0.0 if "." in body else 0
            for part in body.split(":"):
                value = 60 * value + (float(part) if "." in part else int(part))
            return sign * value
        if body[:2] in ("0x", "0X", "0b", "0B"):
            return sign * int(body[2:], 16 if body[1] in "xX" else 2)
        if body[:1] == "0" and len(body) > 1 and body.isdigit():
            return sign * int(body, 8)
        return sign * (float(body) if "." in body or "e" in body.lower() else int(body))
    except ValueError:
        return None


def _yaml11_number(text: str) -> str:
    """Why a plain scalar that YAML 1.1 reads as a number is refused: what YAML 1.1 and YAML 1.2 make
    of it, and what to write instead."""
    shown = text if len(text) <= 40 else text[:40] + "..."
    body = text.lstrip("+-")
    value = _yaml11_value(text)
    as_11 = "" if value is None else f", {value:g}" if isinstance(value, float) else f", {value}"
    write = "" if value is None else f"write {value:g}, or " if isinstance(value, float) else f"write {value}, or "
    if body[:2] in ("0x", "0X"):
        return f"'{shown}' is a hexadecimal integer{as_11}; {write}quote it for text (psu-opt reads decimal numbers)"
    if "_" in body:
        return (f"'{shown}' is read as {text.replace('_', '')} by YAML 1.1, which drops underscores, and as text "
                f"by YAML 1.2; {write}quote it for text")
    if ":" in body:
        return (f"'{shown}' is a YAML 1.1 base-60 number{as_11}, and text in YAML 1.2; {write}quote it ('{shown}') "
                "for text")
    if body[:2] in ("0b", "0B"):
        return f"'{shown}' is a YAML 1.1 binary integer{as_11}, and text in YAML 1.2; {write}quote it for text"
    if body[:1] == "0" and body.isdigit() and set(body) <= set("01234567"):
        decimal = int(text, 10)
        return (f"'{shown}' is a YAML 1.1 octal integer{as_11}, and YAML 1.2 reads it as {decimal}; write {decimal} "
                f"(or {value}) without the leading zero, or quote it for text")
    decimal = f"as {int(text, 10)}; write {int(text, 10)}" if body.isdigit() else "as a number; write the number"
    return (f"'{shown}' has a leading zero: YAML 1.1 reads it as text and YAML 1.2 {decimal} without the "
            "leading zero, or quote it for text")


#: Nesting deeper than this is no config a person wrote.
MAX_YAML_DEPTH = 100


#: The most bytes psu-opt reads of one input: a CSV of millions of readings is far below it, and
#: a file past it (or /dev/zero, a 2 GB line) would only fill memory. A YAML file (config, model,
#: errors, experiment) is a few KB; PyYAML reads about 1 MB in 5-10 s, so past MAX_YAML_BYTES it
#: would seem to hang.
MAX_INPUT_BYTES = 256 * 2**20
MAX_YAML_BYTES = 2 * 2**20
#: The longest line of a CSV psu-opt reads (characters); a line of a psu-opt CSV is under 200.
MAX_LINE_CHARS = 2**20


def _size_text(n_bytes: int) -> str:
    return f"{n_bytes / 2**20:g} MiB" if n_bytes >= 2**20 else f"{n_bytes} bytes"


def read_text(path: str | Path, limit: int = MAX_INPUT_BYTES) -> str:
    """The text of a file, UTF-8 (a byte-order mark is allowed); anything else is an InputError,
    as for :func:`read_bytes`."""
    p = Path(path)
    data = read_bytes(p, limit)
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise InputError(f"{p}: not UTF-8 text (byte {exc.start}); save it as UTF-8") from None
    return text.replace("\r\n", "\n").replace("\r", "\n")  # universal newlines, as text mode reads


def read_bytes(path: str | Path, limit: int = MAX_INPUT_BYTES) -> bytes:
    """The bytes of a file; anything else is an InputError: a directory, something that is not a
    regular file (a FIFO, which would wait for a writer, or a device such as /dev/zero, which never
    ends), or more than ``limit`` bytes (only that much is read)."""
    import stat

    p = Path(path)
    try:
        # O_NONBLOCK: opening a FIFO does not wait for a writer; it is refused below.
        fd = os.open(p, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
    except OSError as exc:
        raise InputError(f"{p}: cannot read file ({exc.strerror})") from None
    try:
        mode = os.fstat(fd).st_mode
        if stat.S_ISDIR(mode) or not stat.S_ISREG(mode):
            os.close(fd)
            raise InputError(f"{p}: is a directory; give a file" if stat.S_ISDIR(mode) else
                             f"{p}: not a regular file (a FIFO, a device or a socket); psu-opt reads files: save the "
                             "data to a file and give that")
        with os.fdopen(fd, "rb") as fh:
            # In chunks: read(limit + 1) would allocate the whole limit (256 MB) for every small file.
            chunks, total = [], 0
            while total <= limit:
                chunk = fh.read(min(limit + 1 - total, 1 << 20))
                if not chunk:
                    break
                chunks.append(chunk)
                total += len(chunk)
            data = b"".join(chunks)
    except OSError as exc:
        raise InputError(f"{p}: cannot read file ({exc.strerror})") from None
    if len(data) > limit:
        raise InputError(f"{p}: larger than {_size_text(limit)}, more than any input psu-opt reads of this kind "
                         "(only that much was read)")
    return data


def load_yaml(path: str | Path) -> Any:
    """Read a YAML file safely; a missing, malformed, duplicate-keyed or absurdly nested file is an
    :class:`InputError`."""
    p = Path(path)
    text = read_text(p, MAX_YAML_BYTES)
    depth = max((len(m) for m in re.findall(r"[\[{]+", text)), default=0)
    if depth > MAX_YAML_DEPTH:
        raise InputError(f"{p}: nested more than {MAX_YAML_DEPTH} levels deep")
    try:
        return yaml.load(text, Loader=_Loader)  # noqa: S506 - _Loader is a SafeLoader
    except _Refusal as exc:
        raise InputError(f"{p}:{exc.problem_mark.line + 1}: {exc.problem}") from None
    except yaml.reader.ReaderError as exc:  # a NUL or other control character: it has no mark, only a position
        line = text.count("\n", 0, exc.position) + 1
        char = exc.character
        code = ord(char) if isinstance(char, str) else char
        raise InputError(f"{p}:{line}: a character YAML does not allow ({char!r}, code {code}); remove it") from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        problem = getattr(exc, "problem", None) or "malformed YAML"
        raise InputError(f"{p}: malformed YAML{where}: {problem}") from None
    except RecursionError:
        raise InputError(f"{p}: nested too deeply to be a psu-opt file") from None


def short_repr(value: Any, limit: int = 60) -> str:
    """``repr(value)`` cut to about ``limit`` characters, for error messages: it never walks more of
    a nested value than the characters it shows, so no value (however large, or aliased into itself)
    can make a message slow."""
    out, size = [], 0
    for piece in _repr_pieces(value, limit):
        out.append(piece)
        size += len(piece)
        if size > limit:
            return "".join(out)[:limit] + "..."
    return "".join(out)


def short_key(key: Any, limit: int = 60) -> str:
    """A mapping key as a message's ``file: key: ...`` shows it: text as it is (cut), else its repr."""
    if isinstance(key, str):
        return key if len(key) <= limit else key[:limit] + "..."
    return short_repr(key, limit)


def _repr_pieces(value: Any, limit: int) -> Iterator[str]:
    if isinstance(value, dict):
        yield "{"
        for k, (key, item) in enumerate(value.items()):
            yield ", " if k else ""
            yield from _repr_pieces(key, limit)
            yield ": "
            yield from _repr_pieces(item, limit)
        yield "}"
    elif isinstance(value, (list, tuple, set, frozenset)):
        brackets = "[]" if isinstance(value, list) else "()" if isinstance(value, tuple) else "{}"
        yield brackets[0] if value or brackets != "{}" else "set("
        for k, item in enumerate(value):
            yield ", " if k else ""
            yield from _repr_pieces(item, limit)
        if isinstance(value, tuple) and len(value) == 1:
            yield ",)"
        else:
            yield brackets[1] if value or brackets != "{}" else ")"
    elif isinstance(value, (str, bytes)):
        yield repr(value[:limit + 1])
    elif isinstance(value, int) and not isinstance(value, bool) and value.bit_length() > 4 * limit:
        yield f"<an integer of about {int(value.bit_length() * 0.30103) + 1} digits>"
    elif isinstance(value, np.ndarray):
        yield f"<array of shape {value.shape}>" if value.size > limit else repr(value)
    else:
        yield repr(value)[:limit + 1]


class _Dumper(getattr(yaml, "CSafeDumper", yaml.SafeDumper)):
    """``yaml.SafeDumper`` that quotes every text :func:`load_yaml` would read as something else
    ("1.6e2", "08"), so that what psu-opt writes it reads back the same.

    It emits through libyaml where PyYAML has it (5x faster on a model file's covariance; the
    representer and resolver, which decide what is written, are the same Python classes); only
    where long quoted strings fold differs from the pure-Python emitter."""


_Dumper.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)(?:[eE][-+]?[0-9]+)?$"), list("-+0123456789."))


def dump_yaml(data: Any) -> str:
    """YAML text of plain data (keys in their order) that :func:`load_yaml` reads back the same."""
    return yaml.dump(data, Dumper=_Dumper, sort_keys=False, allow_unicode=False)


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


#: Suffix of write_text_atomic's temporary files (removed by the next write of the same output).
FILE_TEMP_SUFFIX = ".psu_opt.tmp"


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def glob_escape(name: str) -> str:
    """``name`` with glob's special characters taken literally."""
    return re.sub(r"([*?\[])", r"[\1]", name)


#: The options that io's messages name as ``{name}`` (:class:`~psu_opt.exceptions.OptionError`):
#: the output, the permission to replace a directory, a report folder.
OPTIONS = ("out", "force", "report")


def _refusal(text: str) -> InputError:
    """The refusal ``text``: an :class:`OptionError` where it names any of :data:`OPTIONS` as
    ``{name}`` (the CLI writes them as its flags), else an :class:`InputError`."""
    names = option_names(text, OPTIONS)
    return OptionError(text, names) if names else InputError(text)


def _output_path(path: str | Path, what: str = "{out}") -> Path:
    """``path`` checked as a file to write: a name, not a directory, a device or a FIFO, and
    short enough for the file system together with the temporary name it is written under.
    ``what`` names the output in the messages (``{out}``: the option ``out``, see :func:`_refusal`)."""
    text = str(path)
    if not text.strip() or text.strip() in (".", "..") or text.endswith(("/", "\\")):
        raise _refusal(f"{what}: expected a file name, got {text!r}")
    p = Path(path)
    _check_name_lengths(p, what)  # first: asking about a name too long is an OSError
    if p.exists() and not p.is_file():
        kind = "a directory" if p.is_dir() else "not a regular file (a device or a FIFO?)"
        raise _refusal(f"{p}: {kind}; give a file name to write")
    return p


#: The longest name of one path component (bytes) on common file systems, and of a whole path.
NAME_MAX, PATH_MAX = 255, 4096
#: What a temporary name adds to an output file's name (".NAME.<8 random>.psu_opt.tmp"), with room
#: to spare; and what psu-opt adds to an output directory's name for the folders and files beside
#: it (".NAME.old.<8 random>.psu_opt_tmp", ".NAME.psu_opt_trials", ".NAME.psu_opt_lock").
TEMP_NAME_EXTRA, _NAME_DECORATION = 30, 32


def _check_name_lengths(p: Path, what: str) -> None:
    """Refuse, before any work, a name the file system would refuse after it: the output's own name
    (with its temporary's additions), a folder still to be created, or the whole path."""
    full = Path(os.path.abspath(p))
    if len(os.fsencode(str(full))) + TEMP_NAME_EXTRA > PATH_MAX:
        raise _refusal(f"{what}: the path is {len(os.fsencode(str(full)))} bytes long; at most "
                       f"{PATH_MAX - TEMP_NAME_EXTRA} can be written")
    name = len(os.fsencode(full.name))
    if name + TEMP_NAME_EXTRA > NAME_MAX:
        raise _refusal(f"{what}: the name {_shown(full.name)} is {name} bytes long; at most "
                       f"{NAME_MAX - TEMP_NAME_EXTRA} bytes can be written (the file system takes {NAME_MAX}, and "
                       "psu-opt writes under a temporary name first)")
    for part in full.parents:
        if os.path.lexists(part):
            break
        if len(os.fsencode(part.name)) > NAME_MAX:
            raise _refusal(f"{what}: the folder name {_shown(part.name)} is {len(os.fsencode(part.name))} bytes "
                           f"long; the file system takes at most {NAME_MAX}")


def _shown(name: str) -> str:
    return repr(name if len(name) <= 40 else name[:40] + "...")


def same_file(a: str | Path, b: str | Path) -> bool:
    """Whether two paths name one file: the same inode (a symlink or a hard link), or the same
    path once links and ``..`` are resolved (for a path not yet there, or a dangling link)."""
    with contextlib.suppress(OSError, ValueError):
        if os.path.samefile(a, b):
            return True
    return os.path.realpath(a) == os.path.realpath(b)


def _inside_resolved(path: str | Path, folder: str | Path) -> bool:
    """Whether ``path`` is ``folder`` or lies somewhere below it (through links, ``..`` and an
    absolute or relative spelling too). Not :func:`_path_within`, which compares paths as written."""
    real = Path(os.path.realpath(path))
    return any(same_file(p, folder) for p in (real, *real.parents))


def _writable_folder(p: Path, what: str) -> None:
    """The folder ``p`` goes into, or the nearest existing folder above it, must be one that can
    be written (the missing ones are created when it is written)."""
    folder = Path(os.path.abspath(p)).parent
    while not os.path.lexists(folder):
        folder = folder.parent
    if not folder.is_dir():
        raise _refusal(f"{p}: {folder} is not a directory, so {what} cannot be written there")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise _refusal(f"{p}: cannot write there ({folder} is not writable); give another {what}")


def check_outputs(inputs: dict[str, str | Path | None], files: dict[str, str | Path | None] | None = None,
                  directories: dict[str, str | Path | None] | None = None) -> None:
    """Refuse, before any work and writing nothing, outputs that could not be written whole or would
    destroy an input.

    ``inputs``, ``files`` and ``directories`` map what the user gave (the caller's names for them:
    ``CONFIG``, an option's flag) to the path (None: not given). A file output must be a writable
    file name; a directory output is replaced whole (:func:`atomic_directory`). No output may be the same file
    as an input (through a symbolic or hard link as well) or as another output, and no directory
    output may equal or hold an input or a file output.
    """
    given = {k: Path(v) for k, v in inputs.items() if v is not None}
    outs = {k: Path(v) for k, v in (files or {}).items() if v is not None}
    dirs = {k: Path(v) for k, v in (directories or {}).items() if v is not None}
    for what, p in outs.items():
        _output_path(p, what)
        _writable_folder(p, what)
    for what, d in dirs.items():
        check_output_directory(d, force_hint=f"give another {what}", what=what)
    seen: dict[str, Path] = {}
    for what, p in {**outs, **dirs}.items():
        for role, q in given.items():
            if same_file(p, q):
                raise _refusal(f"{p}: {what} is the same file as the {role} input ({q}); writing it would "
                               f"replace the input, so nothing was written; give another {what}")
        for other, q in seen.items():
            if same_file(p, q):
                raise _refusal(f"{p}: {what} and {other} name the same path; give another {what}")
        seen[what] = p
    for what, d in dirs.items():
        for role, q in {**{f"the {r} input": v for r, v in given.items()},
                        **{f"the {w} output": v for w, v in outs.items()}}.items():
            if _inside_resolved(q, d):
                raise _refusal(f"{d}: {what} holds {role} ({q}), which replacing the directory would delete; "
                               f"give another {what}")


#: How old (seconds) an unlocked temporary file of another write must be before it is taken for a
#: killed write's and removed: a live writer locks its temporary file from the moment it makes it,
#: and this covers the instant between the two.
STALE_TEMP_AGE_S = 10.0


def _lock_exclusive(fd: int, wait: bool) -> bool:
    """flock ``fd`` exclusively (``wait``: blocking); True where it is held, and where the system
    has no flock (not POSIX: nothing is locked)."""
    try:
        import fcntl
    except ImportError:  # pragma: no cover - Windows
        return True
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | (0 if wait else fcntl.LOCK_NB))
    except OSError:
        return False
    return True


def _remove_stale_temps(parent: Path, name: str) -> None:
    """Remove the temporary files that killed writes of ``parent/name`` left: those no live writer
    holds (its flock) that are older than :data:`STALE_TEMP_AGE_S`. Another process's write in
    progress is never touched."""
    for stale in parent.glob(f".{glob_escape(name)}.*{FILE_TEMP_SUFFIX}"):
        try:
            fd = os.open(stale, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_NOFOLLOW", 0))
        except OSError:
            continue
        try:
            st = os.fstat(fd)
            if (stat.S_ISREG(st.st_mode) and time.time() - st.st_mtime > STALE_TEMP_AGE_S
                    and _lock_exclusive(fd, wait=False)
                    and os.path.samestat(st, os.stat(stale, follow_symlinks=False))):
                os.unlink(stale)
        except OSError:
            pass
        finally:
            os.close(fd)


def write_text_atomic(path: str | Path, text: str) -> None:
    """Write ``text`` to ``path`` whole or not at all (temporary file, then rename).

    ``path`` must name a file: an empty name, ``.``, a directory, a device or a FIFO is refused.
    The temporary file is locked (flock) from its creation to its rename, so that another psu-opt
    writing the same output at once never removes it (:func:`_remove_stale_temps`): each writer's
    file is whole, and the output is the last rename's.
    """
    p = _output_path(path)
    parent = p.parent if str(p.parent) else Path(".")
    try:
        parent.mkdir(parents=True, exist_ok=True)
        _remove_stale_temps(parent, p.name)
        fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", suffix=FILE_TEMP_SUFFIX, dir=parent)
    except OSError as exc:
        raise _refusal(f"{p}: cannot write file ({exc.strerror})") from None
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            _lock_exclusive(fd, wait=True)
            os.chmod(tmp, 0o666 & ~_umask())  # as an ordinary file would be, not mkstemp's 0600
            fh.write(text)
            fh.flush()
            os.replace(tmp, p)  # while the lock is held: until then the name is this write's
    except OSError as exc:  # a full disk, a folder made read-only, a directory put in its place
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise _refusal(f"{p}: cannot write file ({exc.strerror or exc})") from None
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def text_digest(text: str) -> str:
    """SHA-256 (hex) of ``text`` as written (UTF-8): what a report names a file it comes with by."""
    import hashlib

    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def write_csv_atomic(path: str | Path, header: Sequence[str], rows: Iterable[Sequence]) -> None:
    write_text_atomic(path, format_rows(header, rows))


#: The file psu-opt writes into every output directory it creates; a directory without it is
#: the user's, and ``atomic_directory`` does not replace it unless forced.
OUTPUT_MARKER = ".psu_opt_output"
#: Suffix of the temporary directories of ``atomic_directory``, removed at the next run.
TEMP_SUFFIX = ".psu_opt_tmp"


def _exchange(a: Path, b: Path) -> bool:
    """Swap two paths in one step (Linux renameat2 with RENAME_EXCHANGE); False where unsupported."""
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        renameat2 = libc.renameat2
    except (OSError, AttributeError):
        return False
    at_fdcwd, rename_exchange = -100, 2
    ok = renameat2(at_fdcwd, os.fsencode(str(a)), at_fdcwd, os.fsencode(str(b)), rename_exchange) == 0
    return ok


#: Written into a temporary output directory once it is complete, just before it is moved into place.
COMPLETE_MARKER = ".psu_opt_complete"


def _remove_stale(target: Path) -> None:
    """Clean up after a killed run: a complete new output that did not reach ``target`` (only
    possible with the two-rename fallback) is moved there; other temporary folders are removed."""
    stale = [p for p in target.parent.glob(f".{glob_escape(target.name)}.*{TEMP_SUFFIX}")
             if p.is_dir() and ((p / OUTPUT_MARKER).exists() or not any(p.iterdir()))]
    if not target.exists():
        for p in stale:
            if (p / COMPLETE_MARKER).exists():
                os.replace(p, target)
                stale.remove(p)
                break
    for p in stale:
        shutil.rmtree(p, ignore_errors=True)


@contextlib.contextmanager
def atomic_directory(path: str | Path, force: bool = False, force_hint: str = "give {force} to replace it, "
                     "or another {out}", inputs: Iterable[str | Path] = ()) -> Iterator[Path]:
    """Yield a temporary directory that replaces ``path`` only if the block succeeds.

    - ``path`` is checked first (:func:`check_output_directory`): a non-empty directory that
      psu-opt did not write (no OUTPUT_MARKER in it) is refused unless ``force``, and so is one
      that holds any of ``inputs``, a file, a symbolic link, a name too long or a read-only place.
    - ``path`` is locked for the block (:func:`directory_lock`): a second psu-opt writing it is
      refused, and never touches this one's temporary folder.
    - The replacement is one atomic exchange where the system offers it (Linux), so ``path`` is
      always either the old complete output or the new one. Elsewhere it is two renames: a kill
      between them leaves the complete new output in a temporary folder beside ``path``
      (``.NAME.*.psu_opt_tmp``) and nothing at ``path``; the next run moves it into place.
    - Other temporary folders left by a killed run are removed at the next one.
    """
    target = check_output_directory(path, force, force_hint, inputs)
    with directory_lock(target):
        check_output_directory(target, force, force_hint, inputs)  # as it is now that it is ours
        try:
            target.parent.mkdir(parents=True, exist_ok=True)
            _remove_stale(target)
            tmp = Path(tempfile.mkdtemp(prefix=f".{target.name}.", suffix=TEMP_SUFFIX, dir=target.parent))
            os.chmod(tmp, 0o777 & ~_umask())  # as an ordinary directory would be, not mkdtemp's 0700
            (tmp / OUTPUT_MARKER).write_text("written by psu-opt; psu-opt may replace this directory\n")
        except OSError as exc:
            raise _refusal(f"{target}: cannot write there ({exc.strerror})") from None
        try:
            yield tmp
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        (tmp / COMPLETE_MARKER).write_text("")
        if target.exists():
            if _exchange(tmp, target):
                shutil.rmtree(tmp, ignore_errors=True)  # now the old output
                return
            old = Path(tempfile.mkdtemp(prefix=f".{target.name}.old.", suffix=TEMP_SUFFIX, dir=target.parent))
            (old / OUTPUT_MARKER).write_text("")
            os.replace(target, old / "previous")
            os.replace(tmp, target)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, target)


#: Beside an output directory NAME, the lock file of the psu-opt process writing it (its pid inside).
LOCK_SUFFIX = ".psu_opt_lock"
def _name_max(folder: Path) -> int:
    try:
        return os.pathconf(folder, "PC_NAME_MAX")
    except (OSError, ValueError, AttributeError):
        return 255


def _existing_ancestor(p: Path) -> Path:
    p = Path(os.path.abspath(p))
    while not os.path.lexists(p) and p != p.parent:
        p = p.parent
    return p


def _path_within(child: Path, folder: Path) -> bool:
    """Whether ``child`` is ``folder`` or below it, as paths (no link is followed)."""
    return child == folder or folder in child.parents


def check_output_directory(path: str | Path, force: bool = False, force_hint: str = "give {force} to replace it, "
                           "or another {out}", inputs: Iterable[str | Path] = (), what: str = "{out}") -> Path:
    """``path`` checked as an output directory to replace whole, before any work; the Path.

    Refused, each in one line: an empty name, ``.`` or ``..``; a name (or a folder on the way)
    longer than the system takes with psu-opt's temporary names beside it; a file where a
    directory is wanted, at ``path`` or on the way to it; a symbolic link; a folder where nothing
    can be written; a non-empty directory psu-opt did not write, unless ``force``; and, forced
    or not, a directory that is, or holds, any of ``inputs`` (literally or through symbolic links),
    since replacing it would delete what the run reads. Nothing is created. ``what`` names the
    option in the messages.
    """
    text = str(path)
    if not text.strip() or text.strip() in (".", ".."):
        raise _refusal(f"{what}: expected a directory name other than {text!r}")
    target = Path(path)
    if target.name in ("", ".", ".."):
        raise _refusal(f"{what}: expected a directory name, got {text!r} (it ends in {target.name or '/'!r})")
    anchor = _existing_ancestor(target)
    limit = _name_max(anchor if anchor.is_dir() else anchor.parent)
    for part in Path(os.path.abspath(target)).parts:
        size = len(os.fsencode(part))
        if size > limit:
            raise _refusal(f"{target}: the name {part[:40]!r}... is {size} bytes long; the system takes at most {limit}")
    if len(os.fsencode(target.name)) > limit - _NAME_DECORATION:
        raise _refusal(f"{target}: the name is {len(os.fsencode(target.name))} bytes long; psu-opt needs it at "
                       f"most {limit - _NAME_DECORATION} bytes, to keep its temporary folders beside it")
    if target.is_symlink():
        raise _refusal(f"{target}: is a symbolic link; give the directory it points to, or another {what}")
    if os.path.lexists(target) and not target.is_dir():
        raise _refusal(f"{target}: exists and is not a directory; give another {what}")
    absolute = Path(os.path.abspath(target))
    # The folder psu-opt writes in: DIR's own, or the nearest one that exists on the way to it.
    where = absolute.parent if anchor == absolute else anchor
    if not where.is_dir():
        raise _refusal(f"{where}: is not a folder, where {target} needs one; give another {what}")
    if not os.access(where, os.W_OK | os.X_OK):
        raise _refusal(f"{where}: cannot write there (permission denied); give another {what}")
    if target.is_dir():
        real = Path(os.path.realpath(target))
        for given in inputs:
            for form in (Path(os.path.abspath(given)), Path(os.path.realpath(given))):
                if _path_within(form, absolute) or _path_within(form, real):
                    raise _refusal(f"{target}: holds {given}, which this run reads; psu-opt replaces the "
                                   f"directory whole, so give another {what}")
        try:
            empty = not any(target.iterdir())
        except OSError as exc:
            raise _refusal(f"{target}: cannot read the directory ({exc.strerror}); give another {what}") from None
        if not empty and not (target / OUTPUT_MARKER).exists() and not force:
            raise _refusal(f"{target}: a non-empty directory that psu-opt did not write; {force_hint}")
    return target


def check_private_folder(folder: Path, pattern: str = "*") -> None:
    """``folder``, a folder psu-opt keeps for itself beside an output, checked before any work:
    it may be absent; if present it must be a real folder (not a symbolic link, not a file) that
    psu-opt can read and write, and every entry matching ``pattern`` a regular file it can read
    and write. Each problem is one line."""
    if folder.is_symlink():
        raise _refusal(f"{folder}: is a symbolic link; psu-opt keeps its own files there, so it must be a "
                       "folder of psu-opt's (remove the link, or give another {out})")
    if not os.path.lexists(folder):
        return
    if not folder.is_dir():
        raise _refusal(f"{folder}: exists and is not a folder; psu-opt keeps its own files there (remove it, "
                       "or give another {out})")
    if not os.access(folder, os.R_OK | os.W_OK | os.X_OK):
        raise _refusal(f"{folder}: cannot read and write there (permission denied); psu-opt keeps its own "
                       "files there")
    for entry in folder.glob(pattern):
        if entry.is_symlink() or not entry.is_file():
            raise _refusal(f"{entry}: is not a regular file; psu-opt keeps its own files there (remove it, "
                           "or give another {out})")
        if not os.access(entry, os.R_OK | os.W_OK):
            raise _refusal(f"{entry}: cannot read and write it (permission denied)")


def _lock_holder(fd: int) -> int | None:
    try:
        text = os.pread(fd, 32, 0).decode("ascii", "replace").strip()
    except OSError:
        return None
    return int(text) if text.isdigit() else None


@contextlib.contextmanager
def directory_lock(target: Path) -> Iterator[None]:
    """Hold ``.NAME.psu_opt_lock`` beside ``target`` (flock) for the block: a second psu-opt
    process that writes ``target`` meanwhile is refused in one line naming this one's pid. The
    same process may take it again inside the block. The lock file is removed at the end.
    Where the system has no flock (not POSIX) the block runs unlocked."""
    try:
        import fcntl
    except ImportError:  # pragma: no cover - Windows
        yield
        return
    lock = target.parent / f".{target.name}{LOCK_SUFFIX}"
    fd = None
    while fd is None:
        try:
            target.parent.mkdir(parents=True, exist_ok=True)
            fd = os.open(lock, os.O_RDWR | os.O_CREAT | getattr(os, "O_NOFOLLOW", 0), 0o666 & ~_umask())
        except OSError as exc:
            raise _refusal(f"{target}: cannot write beside it ({exc.strerror})") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            holder = _lock_holder(fd)
            os.close(fd)
            if holder != os.getpid():
                who = f"pid {holder}" if holder is not None else "its pid not yet written"
                raise _refusal(f"{target}: is being written by another psu-opt run ({who}); wait for it to "
                               "finish, or give another {out}") from None
            fd = -1  # this process holds it further up
            break
        # A holder that finished removed the file between our open and our lock: take a fresh one.
        try:
            same = os.path.samestat(os.fstat(fd), os.stat(lock, follow_symlinks=False))
        except OSError:
            same = False
        if not same:
            os.close(fd)
            fd = None
    if fd == -1:
        yield
        return
    try:
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        yield
    finally:
        with contextlib.suppress(OSError):
            os.unlink(lock)
        os.close(fd)
