"""The hostile-input campaign: every case of every ``cases_*.py`` here, run and tabled.

Run from the repository root: python -m benchmarks.hostile [--jobs 2] [--area AREA ...] [--match TEXT]
[--out FILE.json]

Each case runs psu-opt as a user would (a subprocess, in a fresh folder of its own) and is judged
by benchmarks/hostile/framework.py: ``refused`` and ``valid`` are the good outcomes, every other
is a row of the failure table (security, crash, hang, traceback, data loss, wrong answer, refused
wrongly, partial). The table by area and outcome is printed, and every case's verdict written to
``--out`` (JSON). The exit status is 1 where any case failed.
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import platform
import shutil
import sys
import tempfile
import time
import traceback
from concurrent.futures import ThreadPoolExecutor, as_completed
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent.parent))

from benchmarks.hostile.framework import FAILURES, GOOD, Case, Verdict, ensure  # noqa: E402


def all_cases() -> list[Case]:
    cases: list[Case] = []
    for path in sorted(HERE.glob("cases_*.py")):
        module = importlib.import_module(f"benchmarks.hostile.{path.stem}")
        cases.extend(module.cases())
    return ensure(cases)


def run_case(case: Case, root: Path) -> tuple[Case, Verdict, float]:
    tmp = Path(tempfile.mkdtemp(prefix=f"{case.area}-", dir=root))
    t0 = time.monotonic()
    try:
        verdict = case.fn(tmp)
    except Exception as exc:  # the case's own harness failed: shown, never counted as good
        verdict = Verdict("traceback", f"harness: {type(exc).__name__}: {exc}"[:300])
        traceback.print_exc()
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return case, verdict, time.monotonic() - t0


def table(rows: list[tuple[Case, Verdict, float]]) -> str:
    areas = sorted({c.area for c, _, _ in rows})
    cols = GOOD + FAILURES
    lines = ["| area | runs | " + " | ".join(cols) + " |", "|---|---:|" + "---:|" * len(cols)]
    for area in [*areas, "all"]:
        mine = [v for c, v, _ in rows if area == "all" or c.area == area]
        counts = [sum(v.outcome == o for v in mine) for o in cols]
        lines.append(f"| {area} | {len(mine)} | " + " | ".join(map(str, counts)) + " |")
    return "\n".join(lines)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--area", action="append", help="only these areas (repeatable)")
    ap.add_argument("--match", help="only cases whose name contains this text")
    ap.add_argument("--out", type=Path, help="write every verdict here (JSON)")
    ap.add_argument("--list", action="store_true", help="list the cases and stop")
    args = ap.parse_args()
    cases = [c for c in all_cases() if (not args.area or c.area in args.area)
             and (not args.match or args.match in c.name)]
    if args.list:
        for c in cases:
            print(f"{c.area}/{c.name}" + (f"  [{c.probes}]" if c.probes else ""))
        print(f"{len(cases)} cases")
        return 0
    root = Path(tempfile.mkdtemp(prefix="psu_opt_hostile_"))
    # One cache for the whole campaign (the cases that probe the cache make their own).
    os.environ.setdefault("PSU_OPT_CACHE", str(root / "cache"))
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    t0 = time.monotonic()
    rows = []
    with ThreadPoolExecutor(max_workers=args.jobs) as pool:
        futures = [pool.submit(run_case, c, root) for c in cases]
        for k, fut in enumerate(as_completed(futures), 1):
            case, verdict, seconds = fut.result()
            rows.append((case, verdict, seconds))
            mark = "ok " if verdict.outcome in GOOD else "BAD"
            print(f"[{k}/{len(cases)}] {mark} {case.area}/{case.name}: {verdict.outcome}"
                  + (f" ({verdict.detail[:150]})" if verdict.detail and verdict.outcome not in GOOD else ""),
                  flush=True)
    shutil.rmtree(root, ignore_errors=True)
    rows.sort(key=lambda r: (r[0].area, r[0].name))
    print()
    print(table(rows))
    bad = [(c, v) for c, v, _ in rows if v.outcome not in GOOD]
    print(f"\n{len(rows)} runs in {time.monotonic() - t0:.0f} s, {len(bad)} failures "
          f"({platform.node()}, {os.cpu_count()} cores, Python {platform.python_version()})")
    for c, v in bad:
        print(f"  {v.outcome}: {c.area}/{c.name}: {v.detail[:200]}")
    if args.out:
        args.out.write_text(json.dumps({
            "runs": len(rows), "failures": len(bad), "table": table(rows),
            "cases": [{"area": c.area, "name": c.name, "probes": c.probes, "outcome": v.outcome,
                       "detail": v.detail, "seconds": round(s, 2)} for c, v, s in rows]}, indent=1))
    return 1 if bad else 0


if __name__ == "__main__":
    raise SystemExit(main())
