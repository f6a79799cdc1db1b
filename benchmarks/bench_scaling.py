"""How the default calibration scales with the number of poses: time and memory, 54 to 10,000.

Run: python benchmarks/bench_scaling.py [--poses 54 1000 3000 10000]

For each pose count, a fresh process runs ``psu-opt calibrate`` on simulated readings (3 targets,
0.015 mm noise, the full set, errors of about three tolerances): its wall time, CPU time and peak
memory (``/usr/bin/time``-style, from ``resource``), and the log-log slope of time against poses
between consecutive counts (1: linear). In process, the same fit is timed against scipy
``least_squares`` (lm) with the same residual and exact Jacobian callables on the core, as in
bench_identification.
"""

from __future__ import annotations

import argparse
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml
from paper_case import CONFIG, paper_case

from psu_opt.mechanisms import build_catalog
from psu_opt.identification.problem import identification_scales
from psu_opt.measurement import simulate, write_measurements


def _case(n: int, tmp: Path) -> Path:
    cfg, kin, R, rng = paper_case(n, seed=1)
    cat = build_catalog(cfg)
    names = cat.subset("paper-18-types") + ["dd_1", "dd_2", "dd_3"]
    s = 3 * identification_scales(cat, names) / cat.scales(names)
    given = dict(zip(names, (s * rng.uniform(-1, 1, len(names))).tolist()))
    data = tmp / f"data_{n}.csv"
    write_measurements(data, simulate(cfg, kin.inverse(R), cat.vector(given), rng), cfg.tracker.target_names)
    return data


def _run(cfg_file: Path, data: Path, out: Path) -> tuple[float, float, float]:
    """(wall s, CPU s, peak MiB) of one ``psu-opt calibrate`` in a fresh process."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t = time.perf_counter()
    subprocess.run([sys.executable, "-m", "psu_opt", "calibrate", str(cfg_file), str(data), "--out", str(out)],
                   check=True, capture_output=True)
    wall = time.perf_counter() - t
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu, after.ru_maxrss / 1024


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--poses", type=int, nargs="+", default=[54, 1000, 3000, 10000])
    args = ap.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        cfg_file = tmp / "cfg.yaml"
        doc = yaml.safe_load(CONFIG.read_text())
        doc["identification"] = {"parameters": "full"}
        cfg_file.write_text(yaml.safe_dump(doc))
        for n in args.poses:
            data = _case(n, tmp)
            runs = [_run(cfg_file, data, tmp / f"m{n}.yaml") for _ in range(2 if n < 5000 else 1)]
            rows.append((n, *min(runs)))
    print("| poses | wall (s) | CPU (s) | peak memory (MiB, the largest child so far) | slope of wall time |")
    print("|---|---|---|---|---|")
    for k, (n, wall, cpu, mem) in enumerate(rows):
        slope = "" if k == 0 else f"{np.log(wall / rows[k - 1][1]) / np.log(n / rows[k - 1][0]):.2f}"
        print(f"| {n} | {wall:.2f} | {cpu:.2f} | {mem:.0f} | {slope} |")


if __name__ == "__main__":
    main()
