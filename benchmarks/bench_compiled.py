"""Compiled evaluation (psu_opt.compiled) against CasADi's virtual machine (issue 29).

Run: python benchmarks/bench_compiled.py [--repeats 5] [--cli-runs 5] [--job] [--job-runs 2]

Three settings of PSU_OPT_COMPILE: ``0`` (everything on the VM), unset (the default: each Newton
rootfinder's Jacobian compiled) and ``1`` (every batched Function as well).
Cases (benchmarks/bench_hexapod_calibrate.py's): the 3-PSU&S at 54 poses and the hexapod at 60.
Figures, each against the virtual machine in this process:
- bit identity: every Function ``identify`` evaluates through MapCache, on the arguments it was
  called with and on as many perturbed copies (1e-6 relative), at least 1,000 instances each: the
  compiled outputs are compared with the VM's as bit patterns; and ``identify``'s estimate;
- per-pose residual and Jacobian: the Functions a Gauss-Newton iteration evaluates (the readings,
  their sensitivities, the kind's residual and its derivatives), at the fit's pose count, best of
  ``--repeats`` x 10 calls, summed over the Functions;
- the forward solve: the chain's Newton rootfinder at the fit's largest batch, on the VM, with its
  Jacobian compiled (the default), and built with CasADi's ``jit`` option (residual and Jacobian
  compiled in every process, not cached);
- ``identify`` in process, time.process_time, best of ``--repeats`` after one untimed call
  (``1`` against ``0``; the rootfinders are the VM's in both);
- ``python -m psu_opt calibrate``, fresh process, the child's user + system CPU, best of
  ``--cli-runs``, the three settings interleaved, the cache warm; and once each with an empty cache
  (cold: every library compiled in that run);
- with ``--job``: the main job (``python -m psu_opt run experiments/full_study.yaml``), fresh
  processes, CPU, the three settings interleaved ``--job-runs`` times with a warm cache, once cold
  each, and whether their results.json agree bit for bit (benchmarks/compare_results.py, rtol 0).
The caches go to a temporary folder (PSU_OPT_CACHE), never the user's.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
ROOT = Path(__file__).resolve().parents[1]

#: The Functions of one Gauss-Newton iteration's residual and Jacobian.
PER_POSE = ("target_readings", "reading_sensitivities", "points_residual", "points_error_sensitivities",
            "frame_residual", "frame_error_sensitivities")


def _record(cfg, meas):
    """{id(f): (f, [(n, args), ...])} of every MapCache evaluation in one ``identify``, and its result."""
    from psu_opt import numerics
    from psu_opt.identification import identify

    calls: dict = {}
    original = numerics.MapCache.__call__

    def recording(self, f, n):
        mapped = original(self, f, n)

        def call(*args):
            entry = calls.setdefault(id(f), (f, []))
            if len(entry[1]) < 4:
                entry[1].append((n, [np.array(np.asarray(a, dtype=float)) for a in args]))
            return mapped(*args)
        return call

    numerics.MapCache.__call__ = recording
    try:
        res = identify(cfg, meas)
    finally:
        numerics.MapCache.__call__ = original
    return calls, res


def _as_list(out):
    return list(out) if isinstance(out, (list, tuple)) else [out]


def _widened(n: int, args: list[np.ndarray], rng, least: int = 1000):
    """The recorded arguments and perturbed copies side by side: (n k, args) with n k >= least."""
    k = max(1, -(-least // max(n, 1)))
    out = []
    for a in args:
        if a.shape[1] != 1 or n == 1:
            copies = [a] + [a * (1 + 1e-6 * rng.standard_normal(a.shape)) for _ in range(k - 1)]
            out.append(np.concatenate(copies, axis=1))
        else:
            out.append(a)
    return n * k, out


def identity_check(calls, rng) -> tuple[int, int, int, list[str]]:
    """(Functions compiled, Functions kept on the VM, instances compared, mismatching names)."""
    from psu_opt import compiled

    n_comp = n_vm = instances = 0
    bad = []
    for f, recorded in calls.values():
        c = compiled.load(f)
        if c is None:
            n_vm += 1
            continue
        n_comp += 1
        for n, args in recorded:
            m, wide = _widened(n, args, rng)
            ref = _as_list(f.map(m, "serial")(*wide))
            got = _as_list(c(m, *wide))
            instances += m
            if not all(np.array_equal(np.asarray(a, dtype=float).view(np.uint64), b.view(np.uint64))
                       for a, b in zip(ref, got)):
                bad.append(f.name())
    return n_comp, n_vm, instances, sorted(set(bad))


def per_pose(calls, repeats: int) -> tuple[float, float, list[str]]:
    """(VM s, compiled s, names): the per-pose Functions at their largest recorded batch, best of
    ``repeats`` rounds of 10 calls each, summed."""
    from psu_opt import compiled

    vm_s = comp_s = 0.0
    names = []
    for f, recorded in calls.values():
        if f.name() not in PER_POSE:
            continue
        c = compiled.load(f)
        if c is None:
            continue
        n, args = max(recorded, key=lambda r: r[0])
        mapped = f.map(n, "serial")
        names.append(f"{f.name()} ({n})")
        for side, run in (("vm", lambda: [np.asarray(o) for o in _as_list(mapped(*args))]),
                          ("comp", lambda: c(n, *args))):
            best = np.inf
            for _ in range(repeats):
                t = time.perf_counter()
                for _ in range(10):
                    run()
                best = min(best, (time.perf_counter() - t) / 10)
            if side == "vm":
                vm_s += best
            else:
                comp_s += best
    return vm_s, comp_s, names


def forward_solve(cfg, calls, repeats: int) -> dict:
    """{setting: (best s, same doubles as the VM)} and the jit build time: the chain's Newton
    rootfinder at the fit's largest forward-solve batch on the VM, with its Jacobian compiled
    (:func:`psu_opt.numerics.newton_rootfinder`, cached) and with CasADi's ``jit`` option."""
    import casadi as cs

    from psu_opt.measurement import measurement_model
    from psu_opt.numerics import NEWTON_OPTIONS, newton_rootfinder

    solver = measurement_model(cfg).chain.solver  # built with PSU_OPT_COMPILE=0: the VM's
    n, (z0, d, E) = max((r for f, rec in calls.values() if f.name() == "exact_pose" for r in rec), key=lambda r: r[0])
    P = np.vstack([d, E])
    os.environ["PSU_OPT_COMPILE"] = ""
    compiled_jacobian = newton_rootfinder("closure_solve_compiled", solver.oracle())
    os.environ["PSU_OPT_COMPILE"] = "0"
    t = time.perf_counter()
    jit = cs.rootfinder("closure_solve_jit", "newton", solver.oracle(),
                        dict(NEWTON_OPTIONS, jit=True, compiler="shell",
                             jit_options={"flags": ["-O1", "-ffp-contract=off", "-fno-builtin"], "verbose": False}))
    build = time.perf_counter() - t
    best, outs = {}, {}
    for name, f in (("vm", solver), ("compiled Jacobian", compiled_jacobian), ("jit", jit)):
        mapped = f.map(n, "serial")
        best[name] = np.inf
        for _ in range(repeats):
            t = time.perf_counter()
            outs[name] = np.asarray(mapped(z0, P))
            best[name] = min(best[name], time.perf_counter() - t)
    same = {k: bool(np.array_equal(outs["vm"].view(np.uint64), v.view(np.uint64))) for k, v in outs.items()}
    return {k: (best[k], same[k]) for k in best}, build, n


def in_process(cfg, meas, repeats: int) -> tuple[float, float, bool]:
    """(VM s, compiled s, same estimate): ``identify`` best of ``repeats``, alternating."""
    from psu_opt.identification import identify

    best = {"0": np.inf, "1": np.inf}
    x = {}
    for flag in ("0", "1"):
        os.environ["PSU_OPT_COMPILE"] = flag
        res = identify(cfg, meas)  # untimed: builds the Functions, loads the libraries
        x[flag] = np.array([res.values[k] for k in sorted(res.values)] + [res.std[k] for k in sorted(res.std)])
    for _ in range(repeats):
        for flag in ("0", "1"):
            os.environ["PSU_OPT_COMPILE"] = flag
            t = time.process_time()
            identify(cfg, meas)
            best[flag] = min(best[flag], time.process_time() - t)
    os.environ["PSU_OPT_COMPILE"] = "0"
    return best["0"], best["1"], bool(np.array_equal(x["0"], x["1"]))


def _untimed(path: Path) -> list[str]:
    return [line for line in path.read_text().splitlines() if "seconds:" not in line]


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--cli-runs", type=int, default=5)
    ap.add_argument("--job", action="store_true", help="also the main job under each setting (minutes)")
    ap.add_argument("--job-runs", type=int, default=2)
    args = ap.parse_args(argv)
    from bench_hexapod_calibrate import _cli, cases

    from psu_opt import compiled

    if compiled.find_compiler() is None:
        print("no C compiler found: nothing to compare (every Function stays on the virtual machine)")
        return
    rng = np.random.default_rng(29)
    with tempfile.TemporaryDirectory(prefix="bench_compiled_") as tmp:
        work = Path(tmp)
        os.environ["PSU_OPT_CACHE"] = str(work / "cache")
        os.environ["PSU_OPT_COMPILE"] = "0"
        all_cases = cases(work)
        for name, (cfg, meas, cfg_path, data) in all_cases.items():
            calls, _ = _record(cfg, meas)
            t = time.perf_counter()
            n_comp, n_vm, instances, bad = identity_check(calls, rng)
            compile_s = time.perf_counter() - t
            verdict = "bit-identical" if not bad else f"DIFFERENT in {', '.join(bad)}"
            print(f"{name}: {n_comp} Functions compiled ({compile_s:.1f} s wall, cold cache), {n_vm} kept on the VM "
                  f"(they call a rootfinder); {instances} instances compared: {verdict}")
            vm_s, comp_s, names = per_pose(calls, args.repeats)
            print(f"{name}: per-pose residual and Jacobian ({', '.join(names)}): VM {vm_s * 1e3:.2f} ms, "
                  f"compiled {comp_s * 1e3:.2f} ms, VM / compiled = {vm_s / comp_s:.1f}")
            fs, fbuild, fn = forward_solve(cfg, calls, args.repeats)
            vm_f = fs["vm"][0]
            print(f"{name}: forward solve, {fn} poses: " + ", ".join(
                f"{k} {t * 1e3:.1f} ms (VM / it {vm_f / t:.2f}, {'bit-identical' if same else 'DIFFERENT'})"
                for k, (t, same) in fs.items()) + f"; jit built in {fbuild:.2f} s in every process")
            vm_id, comp_id, same = in_process(cfg, meas, args.repeats)
            print(f"{name}: identify in process, best of {args.repeats}: VM {vm_id:.3f} s, compiled {comp_id:.3f} s "
                  f"CPU, VM / compiled = {vm_id / comp_id:.2f}; estimate {'bit-identical' if same else 'DIFFERENT'}")
            cli_figures(name, ["calibrate", str(cfg_path), str(data)], work, args.cli_runs, _cli, "model.yaml")
        if args.job:
            cli_figures("main job", ["run", str(ROOT / "experiments" / "full_study.yaml")], work, args.job_runs, _cli,
                        "job", results=True)


#: The settings of PSU_OPT_COMPILE compared, with their names.
SETTINGS = {"0": "VM", "": "default (rootfinders' Jacobians)", "1": "all compiled"}


def cli_figures(name: str, command: list[str], work: Path, runs: int, cli, out_name: str, results: bool = False) -> None:
    """Fresh ``python -m psu_opt`` processes of ``command`` under each setting: once with an empty
    cache, then ``runs`` times interleaved with a warm one; CPU (user + system) and identical outputs."""
    cache = os.environ.get("PSU_OPT_CACHE")
    cold = {}
    for flag in SETTINGS:
        os.environ["PSU_OPT_CACHE"] = str(work / f"cold_{name.replace(' ', '_')}_{flag or 'default'}")
        os.environ["PSU_OPT_COMPILE"] = flag
        cold[flag] = cli([*command, "--out", str(work / f"cold_{flag or 'default'}_{out_name}"), "-q"])
    os.environ["PSU_OPT_CACHE"] = str(work / f"warm_{name.replace(' ', '_')}")
    for flag in SETTINGS:  # warms the cache
        os.environ["PSU_OPT_COMPILE"] = flag
        cli([*command, "--out", str(work / f"warmup_{flag or 'default'}_{out_name}"), "-q"])
    cpu = {flag: [] for flag in SETTINGS}
    for k in range(runs):
        order = list(SETTINGS) if k % 2 == 0 else list(SETTINGS)[::-1]
        for flag in order:
            os.environ["PSU_OPT_COMPILE"] = flag
            out = work / f"{flag or 'default'}_{k}_{out_name}"
            cpu[flag].append(cli([*command, "--out", str(out), "-q"]))
    os.environ["PSU_OPT_COMPILE"] = "0"
    os.environ["PSU_OPT_CACHE"] = cache or ""
    if results:
        from compare_results import differences

        import json

        ref = json.loads((work / f"0_0_{out_name}" / "results.json").read_text())
        same = {}
        for flag in SETTINGS:
            num, disc, _ = differences(ref, json.loads((work / f"{flag or 'default'}_0_{out_name}" / "results.json").read_text()),
                                       rtol=0.0)
            same[flag] = "bit-identical" if not (num or disc) else f"{len(num)} numbers and {len(disc)} values differ"
    else:
        same = {flag: "identical" if _untimed(work / f"0_0_{out_name}") == _untimed(work / f"{flag or 'default'}_0_{out_name}")
                else "DIFFERENT" for flag in SETTINGS}
    vm = min(cpu["0"])
    for flag, label in SETTINGS.items():
        best = min(cpu[flag])
        print(f"{name}: {label}, fresh process, best of {runs}: {best:.3f} s CPU (warm cache), {best / vm:.2f} x the VM's; "
              f"cold cache {cold[flag]:.2f} s ({cold[flag] / vm:.2f} x); output against the VM's: {same[flag]}")

if __name__ == "__main__":
    main()
