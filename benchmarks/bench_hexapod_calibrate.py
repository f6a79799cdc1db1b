"""The hexapod's calibration CPU at 60 poses against the 3-PSU&S's at its 54 (issue 26, Performance).

Run: python benchmarks/bench_hexapod_calibrate.py [--repeats 5] [--cli-runs 3] [--profile]

Cases:
- the 3-PSU&S: configs/paper_3psu_s.yaml, experiments/poses_54.csv simulated with
  experiments/table5_errors.yaml, seed 1 (as benchmarks/interleaved.py);
- the hexapod: configs/hexapod.yaml, 60 uniform workspace poses, every ``standard`` entry uniform
  within its tolerance (benchmarks/bench_hexapod_peer.py's truth, seed 1), the config's noise.

Both as configured (the default method, prior and rejection). Figures, each a ratio hexapod / 3-PSU&S:
- in process: ``identify`` (what ``calibrate`` runs), time.process_time, best of ``--repeats``
  after one untimed call that builds the CasADi functions; the first call's CPU is shown too;
- fresh process: ``python -m psu_opt calibrate CONFIG DATA --out MODEL -q``, the child's user +
  system CPU, best of ``--cli-runs``, the two machines interleaved.
Where the hexapod is the slower in process (or with ``--profile``) the hexapod's fit is profiled
(cProfile) and the top functions by cumulative time are printed.

``figures()`` returns the rows of ``python -m benchmarks`` (ours: the hexapod; "peer": the 3-PSU&S;
above 1 the hexapod takes less CPU).
"""

from __future__ import annotations

import argparse
import cProfile
import io
import os
import pstats
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
PSU_CONFIG = ROOT / "configs" / "paper_3psu_s.yaml"
HEX_CONFIG = ROOT / "configs" / "hexapod.yaml"


def _cli(args: list[str]) -> float:
    """CPU s (user + system) of one ``python -m psu_opt`` child run from the repository root."""
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    subprocess.run([sys.executable, "-m", "psu_opt", *args], cwd=ROOT, check=True,
                   env={**os.environ, "PYTHONPATH": str(ROOT)}, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r1.ru_utime - r0.ru_utime + r1.ru_stime - r0.ru_stime


def cases(work: Path, n_hex: int = 60):
    """{machine: (config, measurements, config path, data path)}: the two calibrations, data written."""
    from bench_hexapod_peer import load_case, true_values

    from psu_opt.config import load_config
    from psu_opt.measurement import read_measurements, simulate, write_measurements
    from psu_opt.mechanisms import nominal_kinematics

    psu_data = work / "psu54.csv"
    _cli(["simulate", str(PSU_CONFIG), "experiments/poses_54.csv", "--errors", "experiments/table5_errors.yaml",
          "--out", str(psu_data), "--seed", "1", "-q"])
    psu_cfg = load_config(PSU_CONFIG)
    cfg, cat, mech = load_case()
    rng = np.random.default_rng(1)
    values = true_values(cfg, cat, mech, rng)
    x = mech.sample_poses(cfg.workspace, n_hex, rng)
    hex_meas = simulate(cfg, nominal_kinematics(cfg).inverse_poses(x), cat.vector(values), rng)
    hex_data = work / f"hex{n_hex}.csv"
    write_measurements(hex_data, hex_meas, cfg.tracker.target_names)
    return {"3-PSU&S": (psu_cfg, read_measurements(psu_data, psu_cfg), PSU_CONFIG, psu_data),
            "hexapod": (cfg, read_measurements(hex_data, cfg), HEX_CONFIG, hex_data)}


def in_process(cfg, meas, repeats: int) -> tuple[float, float, object]:
    """(first call CPU s, best of ``repeats`` CPU s, the result) of ``identify``."""
    from psu_opt.identification import identify
    t = time.process_time()
    res = identify(cfg, meas)
    first = time.process_time() - t
    best = np.inf
    for _ in range(repeats):
        t = time.process_time()
        res = identify(cfg, meas)
        best = min(best, time.process_time() - t)
    if not res.solver.success:
        raise RuntimeError(f"{cfg.source}: the fit did not converge: {res.solver.status}")
    return first, best, res


def profile(cfg, meas, top: int = 15) -> str:
    from psu_opt.identification import identify
    pr = cProfile.Profile()
    pr.enable()
    identify(cfg, meas)
    pr.disable()
    out = io.StringIO()
    pstats.Stats(pr, stream=out).sort_stats("cumulative").print_stats(top)
    return out.getvalue()


def figures(repeats: int = 5, cli_runs: int = 3, n_hex: int = 60, show_profile: bool = False) -> list[tuple[str, float, dict]]:
    with tempfile.TemporaryDirectory(prefix="bench_hex_cal_") as tmp:
        work = Path(tmp)
        cs = cases(work, n_hex)
        inproc, cli = {}, {k: [] for k in cs}
        for name, (cfg, meas, _, _) in cs.items():
            first, best, res = in_process(cfg, meas, repeats)
            inproc[name] = (first, best)
            print(f"{name}: {meas.n_poses} poses, {meas.n_readings} readings, {len(res.names)} parameters "
                  f"({len(res.identifiability.base)} base), {res.solver.iterations} iterations, {res.solver.status}; "
                  f"identify CPU first call {first:.3f} s, best of {repeats} {best:.3f} s")
        for k in range(cli_runs):
            for name in (cs if k % 2 == 0 else reversed(list(cs))):
                _, _, cfg_path, data = cs[name]
                cli[name].append(_cli(["calibrate", str(cfg_path), str(data), "--out", str(work / f"model_{k}.yaml"),
                                       "-q"]))
        ratio_in = inproc["hexapod"][1] / inproc["3-PSU&S"][1]
        ratio_first = inproc["hexapod"][0] / inproc["3-PSU&S"][0]
        best_cli = {k: min(v) for k, v in cli.items()}
        ratio_cli = best_cli["hexapod"] / best_cli["3-PSU&S"]
        n_psu = cs["3-PSU&S"][1].n_poses

        def verdict(r: float) -> str:
            return "no more CPU than the 3-PSU&S's" if r <= 1 else "more CPU than the 3-PSU&S's"

        print(f"in process, warm: hexapod ({n_hex} poses) / 3-PSU&S ({n_psu} poses) = {ratio_in:.3f}: the hexapod "
              f"takes {verdict(ratio_in)}")
        print(f"in process, first call (CasADi functions built): hexapod / 3-PSU&S = {ratio_first:.3f}: the hexapod "
              f"takes {verdict(ratio_first)}")
        print(f"psu-opt calibrate, fresh process, best of {cli_runs}: hexapod {best_cli['hexapod']:.2f} s, 3-PSU&S "
              f"{best_cli['3-PSU&S']:.2f} s CPU; hexapod / 3-PSU&S = {ratio_cli:.3f}: the hexapod takes "
              f"{verdict(ratio_cli)}")
        if show_profile or ratio_in > 1 or ratio_cli > 1:
            cfg, meas, _, _ = cs["hexapod"]
            print("the hexapod's fit, by cumulative time (cProfile):")
            print(profile(cfg, meas))
    return [(f"identify in process, hexapod {n_hex} poses (vs 3-PSU&S {n_psu}), best of {repeats}", inproc["hexapod"][1],
             {"3-PSU&S identify": inproc["3-PSU&S"][1]}),
            (f"psu-opt calibrate CPU, fresh process, hexapod {n_hex} poses (vs 3-PSU&S {n_psu})", best_cli["hexapod"],
             {"3-PSU&S calibrate": best_cli["3-PSU&S"]})]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--cli-runs", type=int, default=3)
    ap.add_argument("--poses", type=int, default=60)
    ap.add_argument("--profile", action="store_true")
    args = ap.parse_args()
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from threadpoolctl import threadpool_limits
    with threadpool_limits(1):
        figures(args.repeats, args.cli_runs, args.poses, args.profile)


if __name__ == "__main__":
    main()
