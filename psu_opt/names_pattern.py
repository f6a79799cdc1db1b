"""The ``--names`` pattern of ``psu-opt import``: checked, compiled and matched under limits.

A user's regular expression is Python's syntax (the ``regex`` package's own extensions refused),
checked before it is compiled (its length, how deep its groups nest, its counted repeats and the
copies they spell out), compiled with ``regex`` and matched under a time limit per point name and
for all of them (:data:`MATCH_TIMEOUT_S`, :data:`TOTAL_MATCH_S`). Every problem is one line naming
``--names``. The standard ``re`` cannot be interrupted, hence ``regex``, which keeps its syntax;
the copies are counted because ``regex`` builds them at compile time.
"""

from __future__ import annotations

import re
import time
import warnings

import regex

from psu_opt.exceptions import InputError


#: Limits on a ``--names`` pattern, checked before it is compiled: its length, how deep its groups
#: nest, any counted repeat (``{n}``, ``{n,m}``), and the copies of one atom its counted repeats
#: spell out together (``(?:a{100}){100}`` is 10,000: ``regex`` builds them at compile time).
MAX_PATTERN_CHARS = 1000


MAX_GROUP_DEPTH = 20


MAX_REPEAT = 1000


MAX_REPEAT_COPIES = 10_000


#: Seconds a match of one point name may take, and all the matches together.
MATCH_TIMEOUT_S = 1.0


TOTAL_MATCH_S = 5.0


def as_typed(pattern: str, limit: int = 80) -> str:
    """``pattern`` in quotes as the user typed it (backslashes single), control characters escaped
    so that the message stays one line, cut at ``limit`` characters."""
    shown = "".join(c if c.isprintable() else repr(c)[1:-1] for c in pattern[:limit])
    return f"'{shown}'" + (f"... ({len(pattern)} characters)" if len(pattern) > limit else "")


def names_pattern(pattern: str) -> "regex.Pattern":
    """``--names`` compiled with ``regex`` (Python's syntax), after the limits on its length, nesting
    and counted repeats (module docstring); it must have the named groups ``pose`` and ``target``.
    Every problem is one line naming --names."""
    problem = _pattern_problem(pattern)
    if problem:
        raise InputError(f"--names: {problem}")
    try:
        with warnings.catch_warnings():  # re's FutureWarning on a possible nested set, say
            warnings.simplefilter("ignore")
            re.compile(pattern)  # Python's syntax, without regex's own (recursion, fuzzy matches)
        rx = regex.compile(pattern)
    except (re.error, regex.error) as exc:
        raise InputError(f"--names: not a regular expression ({exc})") from None
    except (OverflowError, RecursionError, MemoryError, ValueError) as exc:
        raise InputError(f"--names: a regular expression too large to use ({type(exc).__name__})") from None
    missing = [g for g in ("pose", "target") if g not in rx.groupindex]
    if missing:
        raise InputError(f"--names: needs the named groups pose and target, e.g. P(?P<pose>\\d+)_(?P<target>T\\d); "
                         f"{as_typed(pattern)} has no group {missing[0]!r}")
    return rx


def _pattern_problem(pattern: str) -> str | None:
    """Why ``pattern`` is beyond the limits, or None: a scan that knows escapes, sets, groups and
    counted repeats (the compiler finds every other mistake). The copies are counted as ``regex``
    builds them: the atom a counted repeat applies to, times its count, within each group."""
    if len(pattern) > 10 * MAX_PATTERN_CHARS:  # past any scan's interest
        return f"the pattern has {len(pattern)} characters, more than {MAX_PATTERN_CHARS}" + _SIMPLER
    frames = [[0, 0]]  # per open group: [copies so far, copies of its last atom]
    i, n = 0, len(pattern)
    while i < n:
        c, size = pattern[i], 1
        if c == "\\":
            m = _ESCAPE.match(pattern, i)
            i += len(m.group(0)) if m else 1
        elif c == "[":
            m = _SET.match(pattern, i)
            if m and _POSIX_CLASS.search(m.group(0), 1):
                return (f"{_POSIX_CLASS.search(m.group(0), 1).group(0)} in a set is a POSIX class to the regex package "
                        "and the characters themselves to Python's re: write the characters (a-z) or escape the [")
            i += len(m.group(0)) if m else n  # a set never closed: the compiler says so
        elif c == "(":
            if pattern.startswith("(?#", i):
                end = pattern.find(")", i)
                i = n if end < 0 else end + 1
                continue
            frames.append([0, 0])
            if len(frames) - 1 > MAX_GROUP_DEPTH:
                return f"its groups nest deeper than {MAX_GROUP_DEPTH}" + _SIMPLER
            m = _GROUP_OPEN.match(pattern, i)
            i += len(m.group(0))
            continue
        elif c == ")" and len(frames) > 1:
            size = max(frames.pop()[0], 1)
            i += 1
        elif c == "{" and (m := _COUNTED.match(pattern, i)) and (m.group(1) or m.group(2)):
            counts = [g for g in m.groups() if g]
            big = next((g for g in counts if len(g) > 9 or int(g) > MAX_REPEAT), None)
            if big is not None:
                shown = big if len(big) <= 12 else f"{big[:12]}... ({len(big)} digits)"
                return f"a repeat count of {shown}, more than {MAX_REPEAT}" + _SIMPLER
            low = int(m.group(1) or 0)  # regex builds the required copies; the optional ones are a loop
            frame = frames[-1]
            frame[0] += frame[1] * (low - 1)
            frame[1] *= low
            if frame[0] > MAX_REPEAT_COPIES:
                return f"its counted repeats spell out {frame[0]:,} copies, more than {MAX_REPEAT_COPIES:,}" + _SIMPLER
            i += len(m.group(0))
            continue
        elif c == "{" and (m := _FUZZY.match(pattern, i)):
            return (f"{m.group(0)[:20]} is a fuzzy match to the regex package and text to Python's re: escape "
                    "the brace (\\{) for text")
        else:
            i += 1
        if c in "*+?":
            continue  # a loop, no copies (and a quantifier's own ? or +)
        frames[-1][0] += size
        frames[-1][1] = size
        if frames[-1][0] > MAX_REPEAT_COPIES:
            return f"its counted repeats spell out {frames[-1][0]:,} copies, more than {MAX_REPEAT_COPIES:,}" + _SIMPLER
    if len(pattern) > MAX_PATTERN_CHARS:
        return f"the pattern has {len(pattern)} characters, more than {MAX_PATTERN_CHARS}" + _SIMPLER
    return None


#: The pieces of a pattern :func:`_pattern_problem` steps over whole: an escape (``\\N{...}``,
#: ``\\p{...}`` included), a set, a group's opening, a counted repeat.
_ESCAPE = re.compile(r"\\(?:[NpPxuUgk][{<][^}>]{0,100}[}>]|.)", re.DOTALL)


_SET = re.compile(r"\[\^?\]?(?:\\.|\[:[a-z]{1,20}:\]|[^\]])*+\]", re.DOTALL)


_GROUP_OPEN = re.compile(r"\((?:\?(?:P?<[^>=!]{0,100}>|P=[^)]{0,100}|[:=!>|]|<[=!]|[a-zA-Z-]{1,20}:?))?")


_COUNTED = re.compile(r"\{([0-9]*)(?:,([0-9]*))?\}")


#: What ``regex`` reads otherwise than ``re``: a POSIX class in a set, a fuzzy constraint (``{e<=1}``).
_POSIX_CLASS = re.compile(r"(?<!\\)\[:\^?[a-z]{1,20}:\]")


_SIMPLER = "; write a simpler pattern, e.g. P(?P<pose>\\d+)_(?P<target>T\\d)"


_FUZZY = re.compile(r"\{[^{}]{0,100}\b[eids]\b[^{}]{0,100}\}")


def fullmatch(rx: "regex.Pattern", name: str, where: str, spent: list[float]):
    """``rx.fullmatch(name)`` within :data:`MATCH_TIMEOUT_S`, and all the matches within
    :data:`TOTAL_MATCH_S` together (``spent[0]``: their seconds so far, updated here; the time
    spent matching, not reading, so that a large export of ordinary names never runs out)."""
    left = TOTAL_MATCH_S - spent[0]
    if left <= 0:
        raise InputError(f"--names: matching the point names took more than {TOTAL_MATCH_S:g} s in all (at {where}); "
                         "a pattern whose repeats nest, such as (a+)+, backtracks without end: write a simpler one")
    t0 = time.monotonic()
    try:
        return rx.fullmatch(name, timeout=min(MATCH_TIMEOUT_S, left))
    except (MemoryError, RecursionError):
        raise InputError(f"--names: matching the point name at {where} ({len(name)} characters) ran out of memory; "
                         "write a simpler pattern") from None
    except TimeoutError:
        raise InputError(f"--names: matching the point name at {where} ({len(name)} characters) took more than "
                         f"{MATCH_TIMEOUT_S:g} s; a pattern whose repeats nest, such as (a+)+, backtracks without "
                         "end: write a simpler one") from None
    finally:
        spent[0] += time.monotonic() - t0
