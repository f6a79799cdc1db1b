"""What estimating the tracker registration costs: ``psu-opt calibrate`` with the registration
fixed, its translation estimated (the default) and all six estimated, on the same data.

Run: python benchmarks/bench_registration.py [--poses 54] [--repeat 3]

Case: 54 workspace poses, 3 targets, 0.015 mm noise, every paper-18-type error and home offset at
up to three tolerances, the tracker 0.05 deg and 0.5 mm off its stated registration, then exactly
where it is stated; the `full` parameter set, default (nonlinear) method. Each mode runs ``--repeat`` times in a fresh process
(imports, NLP build, solve, model file), alternating the modes so that load on the machine hits
all alike; the medians and their ratios to ``fixed`` are printed, with each fit's held-out
accuracy so that the time is set against what it buys.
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
import yaml
from paper_case import CONFIG, paper_case, physical_truth

from psu_opt.config import config_to_dict
from psu_opt.rotation import numeric
from psu_opt.mechanisms.psu_s.workspace import uniform_workspace_angles
from psu_opt.measurement import simulate, write_measurements
from psu_opt.manipulator import ManipulatorModel, load_model
from psu_opt.validation import held_out_errors, measured_errors

MODES = ("fixed", "translation", "full")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--poses", type=int, default=54)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    cfg, kin, R, rng = paper_case(args.poses, seed=1)
    truth = physical_truth(cfg, rng)
    tr = cfg.tracker
    true_cfg = dataclasses.replace(cfg, tracker=dataclasses.replace(
        tr, registration_rotation=tuple(map(tuple, (numeric.matrix_from_angle("z", np.radians(0.05)) @ np.array(tr.registration_rotation)).tolist())),
        registration_translation_mm=tuple((np.array(tr.registration_translation_mm) + [0.3, 0.4, 0.0]).tolist())))
    for label, case_cfg in (("0.05 deg and 0.5 mm off", true_cfg), ("exact", cfg)):
        _case(cfg, case_cfg, truth, kin.inverse(R), rng, args, label)


def _case(cfg, true_cfg, truth, d, rng, args, label) -> None:
    true_model = ManipulatorModel(true_cfg, tuple(truth.items()))
    meas = simulate(true_cfg, d, true_model.eps, rng)
    ang = uniform_workspace_angles(cfg.workspace, 100, rng)
    times: dict[str, list[float]] = {m: [] for m in MODES}
    accuracy, seen = {}, {}
    with tempfile.TemporaryDirectory() as tmp:
        data = Path(tmp) / "data.csv"
        write_measurements(data, meas, cfg.tracker.target_names)
        files = {}
        for m in MODES:
            doc = config_to_dict(cfg)
            doc["tracker"]["registration"]["estimate"] = m
            files[m] = Path(tmp) / f"{m}.yaml"
            files[m].write_text(yaml.safe_dump(doc))
        for _ in range(args.repeat):
            for m in MODES:
                model = Path(tmp) / f"{m}_model.yaml"
                t = time.perf_counter()
                subprocess.run([sys.executable, "-m", "psu_opt.cli", "calibrate", str(files[m]), str(data),
                                "--out", str(model)], check=True, capture_output=True)
                times[m].append(time.perf_counter() - t)
        for m in MODES:
            fitted = load_model(Path(tmp) / f"{m}_model.yaml")
            accuracy[m] = held_out_errors(true_model, fitted, ang)[0]
            seen[m] = measured_errors(true_model, fitted, ang)
    print(f"case: {args.poses} poses x 3 targets, set 'full', registration {label}; "
          f"{args.repeat} fresh-process runs per mode (config {CONFIG.name})")
    ref = statistics.median(times["fixed"])
    for m in MODES:
        med = statistics.median(times[m])
        print(f"  {m:11s}: psu-opt calibrate {med:.2f} s median (runs {', '.join(f'{t:.2f}' for t in times[m])}), "
              f"ratio to fixed {med / ref:.2f}x; held-out max {accuracy[m].geodesic_max_deg:.4f} deg "
              f"in the true base frame, {seen[m].geodesic_max_deg:.4f} deg as measured in the model's own")


if __name__ == "__main__":
    main()
