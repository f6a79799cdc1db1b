"""Experiment options: one frozen record per experiment kind, read once from the experiment file.

Each experiment module declares its options as a frozen dataclass whose fields carry their type
(the annotation), their default and, through :func:`option`, their stated range and meaning.
:func:`read_options` turns the ``options:`` mapping of an experiment file into that record; every
mistake becomes one line, ``file: options.key.path: what was expected``:

- an unknown key: ``unknown option (allowed: ...)``;
- a value of the wrong type: ``expected int like 5000, got 'many'`` (the default shows the form);
- a number outside its range, or an element of a list outside it: ``expected numbers in [lo, hi]``;
- an empty list where the option has a range: ``expected a non-empty list``.

A record may add checks that need no config in a ``check(fail)`` method, called after it is
built; ``fail(key, what)`` returns the error to raise. Checks that need the config (catalog names,
target names) stay with the experiment.

Annotations the reader understands: ``bool``, ``int``, ``float``, ``str``, ``tuple[T, ...]`` (a
YAML list; its elements are checked as numbers, text or lists and kept as given, lists frozen to
tuples), a nested options record (a YAML mapping), and a union, which takes any value and leaves
the check to the record's ``check`` or the experiment. :func:`options_dict` gives the record back
as plain data (lists, dicts), as the resolved experiment records it.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from typing import Any, Callable

from psu_opt.exceptions import InputError
from psu_opt.io import short_key, short_repr

#: What a record's ``check`` gets: ``fail(key, what)`` returns the one-line error to raise.
Fail = Callable[[str, str], InputError]
#: A value the experiment works out itself unless given (a size, e.g. pose planning's ``poses``).
AUTO = "auto"


def option(default: Any, lo: float | None = None, hi: float | None = None, doc: str = "",
           column: tuple[int, str, int] | None = None, expected: str | None = None) -> Any:
    """A record field: its ``default``, the stated range ``[lo, hi]`` of a number (of every element
    of a list option, which must then not be empty), and what it means.

    ``column`` = (index, name, width): the range holds for element ``index`` of each row of that
    width (the theta of each ``[psi, theta, phi]``), and the message names the column.
    ``expected``: the message for a list whose elements are of the wrong kind, in place of
    ``expected list like D, got V``.
    """
    meta: dict[str, Any] = {"doc": doc}
    if lo is not None:
        meta["range"] = (lo, hi)
    if column is not None:
        meta["column"] = column
    if expected is not None:
        meta["expected"] = expected
    if dataclasses.is_dataclass(default):
        return dataclasses.field(default_factory=lambda: default, metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def options_dict(record: Any) -> dict[str, Any]:
    """The record as plain data: nested records as dicts, tuples as lists, in field order."""
    return _plain(dataclasses.asdict(record))


def _plain(x: Any) -> Any:
    if isinstance(x, dict):
        return {k: _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    return x


def _frozen(x: Any) -> Any:
    return tuple(_frozen(v) for v in x) if isinstance(x, (list, tuple)) else x


def _is_union(hint: Any) -> bool:
    return typing.get_origin(hint) in (typing.Union, types.UnionType)


def _element(hint: Any) -> Any:
    """The element type of ``tuple[T, ...]``, or None when ``hint`` is no such tuple."""
    if typing.get_origin(hint) is tuple:
        args = typing.get_args(hint)
        return args[0] if args else Any
    return None


def _finite_number(v: Any) -> bool:
    return not isinstance(v, bool) and isinstance(v, (int, float)) and math.isfinite(v)


def _like(v: Any, hint: Any) -> bool:
    """Whether a list element ``v`` is of the kind ``hint`` names: a number, text, or a list of either."""
    inner = _element(hint)
    if inner is not None:
        return isinstance(v, (list, tuple)) and all(_like(x, inner) for x in v)
    if hint is str:
        return isinstance(v, str)
    if hint in (int, float):
        return _finite_number(v)
    return True


def _type_name(hint: Any) -> str:
    return "list" if _element(hint) is not None else getattr(hint, "__name__", str(hint))


class _Reader:
    """Reads one experiment file's options; every mistake reads ``source: key.path: what``."""

    def __init__(self, source: str):
        self.source = source

    def fail(self, key: str, what: str) -> InputError:
        return InputError(f"{self.source}: {key}: {what}")

    def record(self, cls: type, given: Any, key: str) -> Any:
        if given is None:
            given = {}
        if not isinstance(given, dict):
            raise self.fail(key, f"expected a mapping, got {type(given).__name__}")
        fields = {f.name: f for f in dataclasses.fields(cls)}
        hints = typing.get_type_hints(cls)
        values = {}
        for k, v in given.items():
            if k not in fields:
                raise self.fail(f"{key}.{short_key(k)}", f"unknown option (allowed: {', '.join(sorted(fields))})")
            values[k] = self.value(fields[k], hints[k], v, f"{key}.{k}")
        out = cls(**values)
        for f in fields.values():
            if "range" in f.metadata:
                self.in_range(f, getattr(out, f.name), f"{key}.{f.name}")
        check = getattr(out, "check", None)
        if check is not None:
            check(lambda k, what: self.fail(f"{key}.{k}", what))
        return out

    def value(self, f: dataclasses.Field, hint: Any, v: Any, key: str) -> Any:
        """``v`` checked against the field's type, numbers converted to it, lists frozen. Nothing
        walks deeper into ``v`` than the type reaches, so no value (however nested, or aliased
        into itself) makes the check slow."""
        if dataclasses.is_dataclass(hint):
            return self.record(hint, v, key)
        if _is_union(hint):  # the range, the record's check or the experiment decides
            return tuple(v) if isinstance(v, list) else v
        if hint is bool:
            ok = isinstance(v, bool)
        elif hint in (int, float):
            ok = isinstance(v, (int, float)) and not isinstance(v, bool)
            try:
                ok = ok and math.isfinite(float(v)) and not (hint is int and float(v) != int(v))
            except OverflowError:
                ok = False
            if ok:
                v = hint(v)
        elif hint is str:
            ok = isinstance(v, str)
        elif _element(hint) is not None:
            ok = isinstance(v, (list, tuple)) and all(_like(x, _element(hint)) for x in v)
            if ok:
                v = _frozen(v)
            elif "expected" in f.metadata and isinstance(v, (list, tuple)):  # elements of the wrong kind
                raise self.fail(key, f.metadata["expected"])
        else:
            ok = isinstance(v, hint)
        if not ok:
            d = f.default if f.default is not dataclasses.MISSING else f.default_factory()
            raise self.fail(key, f"expected {_type_name(hint)} like {short_repr(_plain(d))}, got {short_repr(v)}")
        return v

    def in_range(self, f: dataclasses.Field, value: Any, key: str) -> None:
        """Hold a number, or every element of a list (one column of each row), to the field's range."""
        lo, hi = f.metadata["range"]
        if value == AUTO:
            return
        if isinstance(value, (list, tuple)):
            if not value:
                raise self.fail(key, "expected a non-empty list")
            column = f.metadata.get("column")
            if column is not None:
                index, name, width = column
                values = [row[index] if isinstance(row, (list, tuple)) and len(row) == width else row
                          for row in value]
                key = f"{key} ({name})"
            else:
                values = list(value)
        else:
            values = [value]
        for v in values:
            if not (_finite_number(v) and lo <= v <= hi):
                shown = list(v) if isinstance(v, tuple) else v  # a row, as the file wrote it
                raise self.fail(key, f"expected numbers in [{lo:g}, {hi:g}], got {str(shown)[:40]}")


def read_options(source: str, cls: type, given: Any, key: str = "options") -> Any:
    """The record ``cls`` from an experiment file's ``options`` mapping (None: every default)."""
    return _Reader(source).record(cls, given, key)


def describe(cls: type) -> list[tuple[str, Any, tuple[float, float] | None, str]]:
    """(name, default, range or None, meaning) of each option of ``cls``, for documentation."""
    out = []
    for f in dataclasses.fields(cls):
        d = f.default if f.default is not dataclasses.MISSING else f.default_factory()
        out.append((f.name, _plain(dataclasses.asdict(d)) if dataclasses.is_dataclass(d) else _plain(d),
                    f.metadata.get("range"), f.metadata.get("doc", "")))
    return out
