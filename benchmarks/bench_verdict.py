"""What gross-reading rejection and the tolerance prior cost, and what they buy.

Run: python benchmarks/bench_verdict.py [--poses 54] [--repeat 3]

Case: 54 workspace poses x 3 targets, 0.015 mm noise, every paper-18-type error and home offset at
up to three tolerances, the `full` set, the default nonlinear method. Three routes on the same
data, in the same process, alternated over ``--repeat`` rounds (after one warm-up round, so that
every route finds its NLP built):

- plain: least squares with every reading kept (the default before rejection and the prior);
- default: gross readings rejected (snooping and refit) and the tolerance prior (evidence weight);
- the same two on the data with four readings moved by 1.5 mm, where rejection has to refit.

It prints the median times, their ratios to plain, and each fit's held-out maximum error; then
``psu-opt calibrate`` end to end in fresh processes (imports, NLP build, solve, model file), plain
(``prior: none``, ``--keep-all-readings``) against the default, on the clean data.
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from paper_case import paper_case, physical_truth

import yaml

from psu_opt.config import config_to_dict
from psu_opt.identification import identify
from psu_opt.mechanisms.psu_s.workspace import uniform_workspace_angles
from psu_opt.measurement import simulate, write_measurements
from psu_opt.manipulator import ManipulatorModel
from psu_opt.validation import compensation_errors


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--poses", type=int, default=54)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    cfg, kin, R, rng = paper_case(args.poses, seed=1)
    truth = ManipulatorModel(cfg, tuple(physical_truth(cfg, rng).items()))
    clean = simulate(cfg, kin.inverse(R), truth.eps, rng)
    xyz = clean.xyz_mm.copy()
    for k in rng.choice(len(xyz), 4, replace=False):
        v = rng.standard_normal(3)
        xyz[k] += 1.5 * v / np.linalg.norm(v)
    gross = dataclasses.replace(clean, xyz_mm=xyz)
    plain_cfg = dataclasses.replace(cfg, identification=dataclasses.replace(cfg.identification, prior="none"))
    routes = {"plain": (plain_cfg, False), "default": (cfg, True)}
    ang = uniform_workspace_angles(cfg.workspace, 100, rng)
    for label, meas in (("clean data", clean), ("4 gross readings of 1.5 mm", gross)):
        times = {r: [] for r in routes}
        fits = {}
        for round_ in range(args.repeat + 1):
            for r, (c, reject) in routes.items():
                t = time.perf_counter()
                fits[r] = identify(c, meas, reject=reject)
                if round_:
                    times[r].append(time.perf_counter() - t)
        ref = statistics.median(times["plain"])
        print(f"{label}: {args.poses} poses x 3 targets, set 'full', nonlinear; median of {args.repeat} in-process fits")
        for r, fit in fits.items():
            med = statistics.median(times[r])
            held = compensation_errors(truth, fit.model, ang).geodesic_max_deg
            print(f"  {r:8s}: {med:.3f} s, ratio to plain {med / ref:.2f}x; held-out max {held:.4f} deg; "
                  f"{len(fit.rejected)} rejected; prior weight {fit.solver.prior_weight}")
    _end_to_end(cfg, clean, args.repeat)


def _end_to_end(cfg, meas, repeat: int) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        data, model = Path(tmp) / "data.csv", Path(tmp) / "model.yaml"
        write_measurements(data, meas, cfg.tracker.target_names)
        files = {}
        for prior in ("none", "tolerance"):
            doc = config_to_dict(cfg)
            doc.setdefault("identification", {})["prior"] = prior
            files[prior] = Path(tmp) / f"{prior}.yaml"
            files[prior].write_text(yaml.safe_dump(doc))
        runs = {"plain": [sys.executable, "-m", "psu_opt.cli", "calibrate", str(files["none"]), str(data), "--out",
                          str(model), "--keep-all-readings"],
                "default": [sys.executable, "-m", "psu_opt.cli", "calibrate", str(files["tolerance"]), str(data),
                            "--out", str(model)]}
        times = {r: [] for r in runs}
        for _ in range(repeat):
            for r, cmd in runs.items():
                t = time.perf_counter()
                subprocess.run(cmd, check=True, capture_output=True)
                times[r].append(time.perf_counter() - t)
    ref = statistics.median(times["plain"])
    for r, ts in times.items():
        print(f"psu-opt calibrate, {r:8s}: {statistics.median(ts):.2f} s median of {repeat} fresh processes, "
              f"ratio to plain {statistics.median(ts) / ref:.2f}x")


if __name__ == "__main__":
    main()
