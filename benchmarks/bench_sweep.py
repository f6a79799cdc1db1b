"""Sweeps that scale: the linear-vs-nonlinear study on 1 worker, 2 local workers and 2 Dask workers.

Run from the repository root: ``python benchmarks/bench_sweep.py [--quick] [--no-dask]``

Not part of ``python -m benchmarks``: the headline runs the real study
(experiments/linear_vs_nonlinear.yaml, 144 trials) three times, many minutes on two cores.
``--quick`` runs a 24-trial cut of it (two error sizes, home offsets ±3 mm, two noise levels, every
pose count, two repetitions) for a figure in a few minutes.

In this process, one after another: ``run_experiment`` with one worker (the trials in process),
with ``workers=2`` (a local process pool), and with the scheduler address of a
``distributed.LocalCluster(n_workers=2, threads_per_worker=1)`` started beforehand (its start is
timed apart: a user passes the address of a running cluster), twice: first configured as
docs/interfaces.md recommends for psu-opt's trials (``sweep.DASK_WORKER_CONFIG``: Dask's profiler
off, the nanny's malloc trim threshold unset), then with distributed's defaults (in that order: a
nanny writes its variables into the environment of the process it runs in, and the workers of a
later cluster inherit them). Printed:

- the wall time of each run (import excluded: it is the same for all three) and of its trials
  phase, the ratios one worker / two, and ``uptime``'s load before and after each run;
- per worker: its start-up (from the start of the trials phase to its first trial's start: process
  start, imports, unpickling), its busy time and its idle time at the end (the critical path);
- per-trial wall and CPU seconds (min / median / max; the process's CPU, and that of the thread
  the trial ran on: a Dask worker's own threads, its profiler and heartbeats, take CPU beside the
  trial), the longest trial's share of the run, the order trials started in (their pose counts:
  longest first is the engine's dispatch order), the workers' user and system CPU over the run
  (the pool's start-up included) and this process's (where a LocalCluster's scheduler and nannies
  run), and
  the CPU share (CPU seconds over wall seconds of the trials: below 1, other processes took the
  cores);
- the start-up of a fresh process, measured apart in a subprocess: interpreter start, the imports
  of the trial module, and the one-off construction (CasADi functions, seed grid) that a process's
  first trial pays (its CPU time over that of the same trial run again);
- a model of the quiet-machine figure, labelled as such: the per-trial CPU times of the one-worker
  run, list-scheduled on two workers in the engine's dispatch order (and in the order the study
  gives them, for comparison), plus the measured start-up; on a quiet machine a trial's wall time
  is its CPU time;
- whether the three results.json agree exactly (benchmarks/compare_results.py, rtol 0; timings
  skipped): the engine promises results that do not depend on the workers.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))
EXPERIMENT = ROOT / "experiments" / "linear_vs_nonlinear.yaml"
QUICK = {"error_scale": [1.0, 20.0], "home_offset_mm": [3.0], "noise_mm": [0.015, 0.05], "repetitions": 2}


class _Collect(logging.Handler):
    """The sweep engine's DEBUG timings: ``trials`` (one per finished trial) and ``runs``."""

    def __init__(self):
        super().__init__(logging.DEBUG)
        self.trials, self.runs = [], []

    def emit(self, record):
        if hasattr(record, "sweep_trial"):
            self.trials.append(record.sweep_trial)
        if hasattr(record, "sweep_run"):
            self.runs.append(record.sweep_run)


def _load() -> str:
    return "load average " + ", ".join(f"{x:.2f}" for x in os.getloadavg())


def _experiment(quick: bool, tmp: Path) -> Path:
    if not quick:
        return EXPERIMENT
    spec = yaml.safe_load(EXPERIMENT.read_text())
    spec["config"] = str((EXPERIMENT.parent / spec["config"]).resolve())
    spec["options"].update(QUICK)
    path = tmp / "lvn_quick.yaml"
    path.write_text(yaml.safe_dump(spec, sort_keys=False))
    return path


def _cpu(who: int, pids: list[int]) -> tuple[float, float]:
    """(user, system) CPU seconds of ``who`` (resource.RUSAGE_*), plus those of the processes ``pids``."""
    import psutil

    ru = resource.getrusage(who)
    times = [psutil.Process(pid).cpu_times() for pid in pids]
    return ru.ru_utime + sum(t.user for t in times), ru.ru_stime + sum(t.system for t in times)


def _run(label: str, path: Path, out: Path, collect: _Collect, pids: list[int] = (), **engine) -> dict:
    """One run; ``pids``: the Dask workers' processes (a pool's are this process's children)."""
    from psu_opt.experiments.runner import run_experiment

    collect.trials.clear()
    collect.runs.clear()
    before = _load()
    cpu0 = _cpu(resource.RUSAGE_CHILDREN, list(pids)), _cpu(resource.RUSAGE_SELF, [])
    t0 = time.perf_counter()
    run_experiment(path, out, progress=False, **engine)
    wall = time.perf_counter() - t0
    cpu1 = _cpu(resource.RUSAGE_CHILDREN, list(pids)), _cpu(resource.RUSAGE_SELF, [])
    (run,) = collect.runs
    print(f"  {label}: {wall:.1f} s ({_load()} after; {before} before)", flush=True)
    workers, me = ([b - a for a, b in zip(x0, x1)] for x0, x1 in zip(cpu0, cpu1))
    return {"label": label, "wall": wall, "run": run, "trials": list(collect.trials), "out": out,
            "workers_cpu": workers, "self_cpu": me}


def _workers(r: dict) -> list[dict]:
    start, end = r["run"]["start"], r["run"]["end"]
    by_pid: dict[int, list] = {}
    for t in r["trials"]:
        by_pid.setdefault(t["pid"], []).append(t)
    out = []
    for pid, ts in by_pid.items():
        out.append({"pid": pid, "trials": len(ts), "start_up": min(t["start"] for t in ts) - start,
                    "busy": sum(t["end"] - t["start"] for t in ts), "cpu": sum(t["cpu"] for t in ts),
                    "idle_end": end - max(t["end"] for t in ts)})
    return out


def _stats(xs: list[float]) -> str:
    return f"{min(xs):.2f} / {statistics.median(xs):.2f} / {max(xs):.2f}"


def _breakdown(r: dict) -> None:
    phase = r["run"]["end"] - r["run"]["start"]
    walls = [t["end"] - t["start"] for t in r["trials"]]
    cpus = [t["cpu"] for t in r["trials"]]
    threads = [t["thread_cpu"] for t in r["trials"]]
    print(f"- {r['label']}: run {r['wall']:.1f} s, trials phase {phase:.1f} s ({len(walls)} trials); "
          f"trial wall s min/median/max {_stats(walls)}, CPU s {_stats(cpus)} (of which on the trial's own "
          f"thread {_stats(threads)}; the rest is the worker's other threads); longest trial "
          f"{max(walls):.1f} s = {max(walls) / phase:.1%} of the trials phase; CPU share {sum(cpus) / sum(walls):.2f}")
    poses = [dict(json.loads(t["key"]))["poses"] for t in sorted(r["trials"], key=lambda t: t["start"])]
    (wu, ws), (su, ss) = r["workers_cpu"], r["self_cpu"]
    workers = f"worker processes user {wu:.1f} system {ws:.1f}" if wu + ws > 0 else "no worker processes"
    print(f"    started in the order (poses) {poses}; CPU s over the run: {workers}, this process user {su:.1f} "
          f"system {ss:.1f}")
    for w in _workers(r):
        print(f"    worker pid {w['pid']}: {w['trials']} trials, start-up {w['start_up']:.2f} s, busy "
              f"{w['busy']:.1f} s (CPU {w['cpu']:.1f} s), idle at the end {w['idle_end']:.2f} s")


def _list_schedule(costs: list[float], workers: int) -> float:
    """The makespan of ``costs`` handed out in this order, each to the worker that frees first."""
    free = [0.0] * workers
    for c in costs:
        i = free.index(min(free))
        free[i] += c
    return max(free)


def _identical(runs: list[dict]) -> list[str]:
    from compare_results import differences

    base = json.loads((runs[0]["out"] / "results.json").read_text())
    lines = []
    for r in runs[1:]:
        numeric, discrete, n = differences(base, json.loads((r["out"] / "results.json").read_text()), 0.0, 0.0)
        lines.append(f"{runs[0]['label']} vs {r['label']}: {n} numbers compared, {len(numeric)} differ, "
                     f"{len(discrete)} other values differ" + "".join(f"\n    {x}" for x in (numeric + discrete)[:5]))
    return lines


_PROBE = """
import sys, time
t0, c0 = time.perf_counter(), time.process_time()
from psu_opt.experiments import linear_nonlinear, runner
t1, c1 = time.perf_counter(), time.process_time()

class Stop(Exception):
    pass

class Capture(runner.Context):
    def trials(self, fn, trials, desc="trials"):
        raise Stop(min(trials, key=lambda kv: fn.cost(kv[1])))

resolved, options, config = runner._read(sys.argv[1])
ctx = Capture(name="", source=runner.Path(sys.argv[1]).resolve(), config=config, options=options,
              seed=resolved["seed"], progress=False)
try:
    linear_nonlinear.run(ctx)
except Stop as stop:
    _, payload = stop.args[0]
from threadpoolctl import threadpool_limits
cpu = []
with threadpool_limits(1):
    for _ in range(2):
        c = time.process_time()
        linear_nonlinear.trial(payload)
        cpu.append(time.process_time() - c)
print(t1 - t0, c1 - c0, cpu[0], cpu[1])
"""


def _probe(path: Path) -> dict:
    """Start-up of a fresh process: interpreter, imports of the trial module, one-off construction."""
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}
    t = time.perf_counter()
    subprocess.run([sys.executable, "-c", "pass"], check=True, env=env)
    interpreter = time.perf_counter() - t
    out = subprocess.run([sys.executable, "-c", _PROBE, str(path)], check=True, env=env, capture_output=True,
                         text=True, cwd=ROOT).stdout.split()
    imp_wall, imp_cpu, first, second = map(float, out[-4:])
    return {"interpreter": interpreter, "import_wall": imp_wall, "import_cpu": imp_cpu,
            "construct_cpu": first - second, "cheapest_trial_cpu": second}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="a 24-trial cut of the study instead of all 144 trials")
    p.add_argument("--no-dask", action="store_true", help="skip the Dask LocalCluster run")
    args = p.parse_args(argv)
    import psu_opt.experiments.linear_nonlinear  # noqa: F401 - imports are outside every timing

    collect = _Collect()
    sweep_log = logging.getLogger("psu_opt.experiments.sweep")
    sweep_log.addHandler(collect)
    sweep_log.setLevel(logging.DEBUG)
    sweep_log.propagate = False
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        path = _experiment(args.quick, tmp)
        print(f"# bench_sweep: {path.name}{' (quick cut)' if args.quick else ''}, {os.cpu_count()} cores, {_load()}",
              flush=True)
        probe = _probe(path)
        runs = [_run("1 worker", path, tmp / "one", collect),
                _run("--workers 2", path, tmp / "two", collect, workers=2)]
        if not args.no_dask:
            from psu_opt.experiments.sweep import DASK_WORKER_CONFIG

            runs.append(_dask("Dask LocalCluster, 2 workers, recommended config", path, tmp / "dask", collect,
                              DASK_WORKER_CONFIG))
            runs.append(_dask("Dask LocalCluster, 2 workers, distributed's defaults", path, tmp / "dask_default",
                              collect, {}))
        _report(runs, probe)
        same = _identical(runs)
    print("\n## results.json, exact comparison (timings skipped)")
    for line in same:
        print("- " + line)
    return 0 if all(" 0 differ, 0 other" in line for line in same) else 1


def _dask(label: str, path: Path, out: Path, collect: _Collect, config: dict) -> dict:
    """A run on a LocalCluster of 2 one-thread workers started beforehand under ``config``."""
    import dask
    import distributed

    t = time.perf_counter()
    with dask.config.set(config), distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                                           dashboard_address=None) as cluster:
        print(f"  (LocalCluster of 2 workers started in {time.perf_counter() - t:.1f} s, not counted)")
        pids = [ws.pid for ws in cluster.scheduler.workers.values()]
        return _run(label, path, out, collect, pids, scheduler=cluster.scheduler_address)


def _report(runs: list[dict], probe: dict) -> None:
    one = runs[0]
    print("\n## wall times and ratios (one worker / this)")
    print("| run | wall (s) | trials phase (s) | ratio, run | ratio, trials phase |")
    print("|---|---|---|---|---|")
    phase = [r["run"]["end"] - r["run"]["start"] for r in runs]
    for r, ph in zip(runs, phase):
        print(f"| {r['label']} | {r['wall']:.1f} | {ph:.1f} | {one['wall'] / r['wall']:.2f}× | {phase[0] / ph:.2f}× |")
    print("\n## breakdown")
    for r in runs:
        _breakdown(r)
    print(f"- a fresh process: interpreter {probe['interpreter']:.2f} s wall; imports of the trial module "
          f"{probe['import_wall']:.2f} s wall ({probe['import_cpu']:.2f} s CPU); one-off construction in its first "
          f"trial {probe['construct_cpu']:.2f} s CPU (the cheapest trial: {probe['cheapest_trial_cpu']:.2f} s CPU)")
    # Trial CPU without the one-off construction (which the one-worker run's first trial paid).
    construct = max(probe["construct_cpu"], 0.0)
    cpu = {t["key"]: t["cpu"] for t in one["trials"]}
    first = one["trials"][0]["key"]
    cpu[first] = max(cpu[first] - construct, 0.0)
    dispatch = [cpu[t["key"]] for t in one["trials"]]  # one worker runs them in the dispatch order
    given = [cpu[json.dumps(t["key"], sort_keys=True)]
             for t in json.loads((one["out"] / "results.json").read_text())["trials"]]
    start = probe["import_cpu"] + construct
    total = sum(dispatch) + construct
    for name, order in (("longest first (the engine's order)", dispatch), ("as the study lists them", given)):
        span = _list_schedule(order, 2)
        print(f"- model, quiet machine ({name}): one worker {total:.1f} s of trial CPU (construction included); two workers "
              f"{span:.1f} s makespan + {start:.1f} s start-up (imports and construction) = {span + start:.1f} s; "
              f"ratio {total / (span + start):.2f}× (a wall equal to the CPU; the parent's report writing left out)")


if __name__ == "__main__":
    sys.exit(main())
