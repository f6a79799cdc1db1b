"""Compare two ``results.json`` files: every number to a relative tolerance, every other value exactly.

Usage: ``python benchmarks/compare_results.py OLD/results.json NEW/results.json [--rtol 1e-9]``

Timings (keys named ``seconds`` or containing ``time``) are skipped. Exit status 0 when every number
agrees and every discrete value (names, statuses, counts, identified sets) is equal; 1 otherwise,
with each difference listed. Keys present in one file only are listed as well.
"""

from __future__ import annotations

import argparse
import json
import math
import sys

_TIMING = ("seconds", "time", "wall_s", "cpu_s")


def _is_timing(key: str) -> bool:
    return any(t in key.lower() for t in _TIMING)


def _walk(x, path=""):
    if isinstance(x, dict):
        for k, v in x.items():
            if not _is_timing(str(k)):
                yield from _walk(v, f"{path}/{k}")
    elif isinstance(x, list):
        for i, v in enumerate(x):
            yield from _walk(v, f"{path}[{i}]")
    else:
        yield path, x


def differences(old, new, rtol: float = 1e-9, atol: float = 1e-300) -> tuple[list[str], list[str], int]:
    """(numeric differences, discrete differences, numbers compared) between two parsed results."""
    a, b = dict(_walk(old)), dict(_walk(new))
    numeric, discrete, n = [], [], 0
    for key in sorted(set(a) | set(b)):
        if key not in a or key not in b:
            discrete.append(f"{key}: only in {'new' if key not in a else 'old'}")
            continue
        x, y = a[key], b[key]
        if isinstance(x, (int, float)) and isinstance(y, (int, float)) and not isinstance(x, bool) \
                and not isinstance(y, bool):
            n += 1
            if math.isnan(x) and math.isnan(y):
                continue
            if not abs(x - y) <= rtol * max(abs(x), abs(y)) + atol:
                rel = abs(x - y) / max(abs(x), abs(y), 1e-300)
                numeric.append(f"{key}: {x!r} -> {y!r} (relative {rel:.3g})")
        elif x != y:
            discrete.append(f"{key}: {x!r} -> {y!r}")
    return numeric, discrete, n


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("old")
    p.add_argument("new")
    p.add_argument("--rtol", type=float, default=1e-9)
    args = p.parse_args(argv)
    with open(args.old, encoding="utf-8") as f:
        old = json.load(f)
    with open(args.new, encoding="utf-8") as f:
        new = json.load(f)
    numeric, discrete, n = differences(old, new, args.rtol)
    for line in numeric + discrete:
        print(line)
    print(f"{n} numbers compared (timings skipped): {len(numeric)} differ beyond rtol {args.rtol:g}; "
          f"{len(discrete)} other values differ")
    return 0 if not numeric and not discrete else 1


if __name__ == "__main__":
    sys.exit(main())
