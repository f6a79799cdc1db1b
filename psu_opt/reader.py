"""Reading a parsed YAML document into records: every error reads ``file: key.path: what was expected``.

The reader is shared by the config (:mod:`psu_opt.config`) and by each mechanism's own sections
(its geometry, workspace and limits), so every section's messages take one form.
"""

from __future__ import annotations

import math
from typing import Any, Mapping

from psu_opt.exceptions import InputError
from psu_opt.io import short_repr

#: Stated ranges of lengths (geometry, target and base-point coordinates, registration translation), mm.
MAX_LENGTH_MM = 1e5


def short(value: Any) -> str:
    """A user's value for a message, cut without walking more of it than is shown."""
    return short_repr(value, 60)


def digits(value: int) -> str:
    """How many decimal digits an integer has (str() refuses past 4300 digits: then about how many)."""
    try:
        return str(len(str(abs(value))))
    except ValueError:
        return f"about {int(value.bit_length() * math.log10(2)) + 1}"


class Reader:
    """Validation helpers that all report ``file: key.path: what was expected``."""

    def __init__(self, source: str):
        self.source = source

    def fail(self, key: str, what: str) -> InputError:
        return InputError(f"{self.source}: {key}: {what}" if key else f"{self.source}: {what}")

    def mapping(self, value: Any, key: str, required: set[str], optional: set[str] = frozenset()):
        if not isinstance(value, Mapping):
            raise self.fail(key, f"expected a mapping, got {type(value).__name__}")
        for k in value:
            if not isinstance(k, str):
                raise self.fail(key, f"keys must be strings, got {short(k)}")
        unknown = sorted(set(value) - required - set(optional))
        if unknown:
            allowed = ", ".join(sorted(required | set(optional)))
            raise self.fail(f"{key}.{unknown[0]}" if key else unknown[0],
                            f"unknown key (allowed here: {allowed})")
        missing = sorted(required - set(value))
        if missing:
            raise self.fail(f"{key}.{missing[0]}" if key else missing[0], "required key is missing")
        return value

    def number(self, value: Any, key: str, positive: bool = False, nonneg: bool = False,
               limits: tuple[float, float] | None = None) -> float:
        """A finite number; ``limits`` (low, high) is its stated range, both ends included."""
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self.fail(key, f"expected a number, got {type(value).__name__} {short(value)}")
        try:
            x = float(value)
        except OverflowError:
            raise self.fail(key, f"expected a finite number, got an integer of {digits(value)} digits") from None
        if not math.isfinite(x):
            raise self.fail(key, f"expected a finite number, got {short(value)}")
        if positive and x <= 0:
            what = "length" if key.endswith("_mm") else "value"
            raise self.fail(key, f"expected a positive {what}, got {short(value)}")
        if nonneg and x < 0:
            raise self.fail(key, f"expected a non-negative number, got {short(value)}")
        if limits is not None and not limits[0] <= x <= limits[1]:
            raise self.fail(key, f"expected a value in [{limits[0]:g}, {limits[1]:g}], got {short(value)}")
        return x

    def vector(self, value: Any, key: str, n: int, limit: float = 10 * MAX_LENGTH_MM) -> tuple[float, ...]:
        """``n`` finite numbers, each within +/- ``limit``."""
        if not isinstance(value, (list, tuple)) or len(value) != n:
            raise self.fail(key, f"expected a list of {n} numbers, got {short(value)}")
        return tuple(self.number(v, f"{key}[{i}]", limits=(-limit, limit)) for i, v in enumerate(value))


def checked_range(r: Reader, value: Any, key: str, limit: float) -> tuple[float, float]:
    lo, hi = r.vector(value, key, 2, limit=limit)
    if not lo < hi:
        raise r.fail(key, f"expected [low, high] with low < high, got {[lo, hi]}")
    return lo, hi
