"""Values for files and messages: NumPy data as plain Python (for YAML and JSON), and short reprs
that never walk more of a value than they show."""

from __future__ import annotations

import math
from typing import Any, Iterator

import numpy as np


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
