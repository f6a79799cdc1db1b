"""Two checkouts timed against each other, interleaved: calibrate's CPU and the main job's wall time.

    python benchmarks/interleaved.py OLD_TREE NEW_TREE [--runs 5] [--what both|calibrate|job]

Each checkout runs from its own tree (PYTHONPATH set to it). Each round runs the old and the new once
each, in alternating order; the figure is the best of the rounds, and the ratio new/old is what to
quote (the machines are shared and noisy). calibrate runs on 54 poses simulated once with the old
tree (`experiments/poses_54.csv`, Table 5 errors, seed 1); its CPU is the child's user + system time.
"""

from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def _run(tree: Path, args: list[str]) -> tuple[float, float]:
    """(CPU s, wall s) of one ``python -m psu_opt`` run from ``tree``."""
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "psu_opt", *args], cwd=tree, env={**os.environ, "PYTHONPATH": str(tree)},
                   check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    wall = time.perf_counter() - t0
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r1.ru_utime - r0.ru_utime + r1.ru_stime - r0.ru_stime, wall


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("old", type=Path)
    ap.add_argument("new", type=Path)
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--what", choices=("both", "calibrate", "job"), default="both")
    args = ap.parse_args()
    trees = {"old": args.old.resolve(), "new": args.new.resolve()}
    work = Path(tempfile.mkdtemp(prefix="interleaved_"))
    data = work / "data54.csv"
    _run(trees["old"], ["simulate", "configs/paper_3psu_s.yaml", "experiments/poses_54.csv", "--errors",
                        "experiments/table5_errors.yaml", "--out", str(data), "--seed", "1"])
    cal = {"old": [], "new": []}
    job = {"old": [], "new": []}
    for k in range(args.runs):
        for tag in ("old", "new") if k % 2 == 0 else ("new", "old"):
            if args.what in ("both", "calibrate"):
                cal[tag].append(_run(trees[tag], ["calibrate", "configs/paper_3psu_s.yaml", str(data), "--out",
                                                  str(work / f"model_{tag}.yaml"), "-q"])[0])
            if args.what in ("both", "job"):
                job[tag].append(_run(trees[tag], ["run", "experiments/full_study.yaml", "--out", str(work / f"job_{tag}"),
                                                  "-q", "--force"])[1])
        print(f"round {k + 1}: calibrate CPU {cal}, main job wall {job}", flush=True)
    for name, figures, what in (("calibrate CPU", cal, "s"), ("main job wall", job, "s")):
        if figures["old"]:
            old, new = min(figures["old"]), min(figures["new"])
            print(f"{name}: best of {args.runs} old {old:.3f} {what}, new {new:.3f} {what}, new/old {new / old:.3f}")


if __name__ == "__main__":
    main()
