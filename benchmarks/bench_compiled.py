"""Compiled evaluation (psu_opt.compiled, PSU_OPT_COMPILE=1) against CasADi's virtual machine (issue 29).

Run: python benchmarks/bench_compiled.py [--repeats 5] [--cli-runs 5]

Cases (benchmarks/bench_hexapod_calibrate.py's): the 3-PSU&S at 54 poses and the hexapod at 60.
Figures, each compiled against the virtual machine in this process:
- bit identity: every Function ``identify`` evaluates through MapCache, on the arguments it was
  called with and on as many perturbed copies (1e-6 relative), at least 1,000 instances each: the
  compiled outputs are compared with the VM's as bit patterns; and ``identify``'s estimate;
- per-pose residual and Jacobian: the Functions a Gauss-Newton iteration evaluates (the readings,
  their sensitivities, the kind's residual and its derivatives), at the fit's pose count, best of
  ``--repeats`` x 10 calls, summed over the Functions;
- the forward solve: CasADi cannot generate C for a Newton rootfinder, so the compiled path keeps
  it on the VM; the chain's rootfinder at the fit's largest batch against the same rootfinder built
  with CasADi's ``jit`` option (residual and Jacobian compiled, the Newton loop still the VM's);
- ``identify`` in process, time.process_time, best of ``--repeats`` after one untimed call;
- ``python -m psu_opt calibrate``, fresh process, the child's user + system CPU, best of
  ``--cli-runs``, VM and compiled interleaved, the cache warm; and once with an empty cache (cold:
  every library compiled in that run).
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


def forward_solve(cfg, calls, repeats: int) -> tuple[float, float, float, int, bool]:
    """(VM s, jit s, jit build s, poses, same doubles): the chain's Newton rootfinder at the fit's
    largest forward-solve batch, against the same rootfinder built with CasADi's ``jit`` option
    (its residual and Jacobian compiled; CasADi cannot generate the Newton loop itself)."""
    import casadi as cs

    from psu_opt.measurement import measurement_model
    from psu_opt.numerics import NEWTON_OPTIONS

    solver = measurement_model(cfg).chain.solver
    n, (z0, d, E) = max((r for f, rec in calls.values() if f.name() == "exact_pose" for r in rec), key=lambda r: r[0])
    P = np.vstack([d, E])
    t = time.perf_counter()
    jit = cs.rootfinder("closure_solve_jit", "newton", solver.oracle(),
                        dict(NEWTON_OPTIONS, jit=True, compiler="shell",
                             jit_options={"flags": ["-O1", "-ffp-contract=off"], "verbose": False}))
    build = time.perf_counter() - t
    best = {}
    outs = {}
    for name, f in (("vm", solver), ("jit", jit)):
        mapped = f.map(n, "serial")
        best[name] = np.inf
        for _ in range(repeats):
            t = time.perf_counter()
            outs[name] = np.asarray(mapped(z0, P))
            best[name] = min(best[name], time.perf_counter() - t)
    same = bool(np.array_equal(outs["vm"].view(np.uint64), outs["jit"].view(np.uint64)))
    return best["vm"], best["jit"], build, n, same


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
            fvm, fjit, fbuild, fn, fsame = forward_solve(cfg, calls, args.repeats)
            print(f"{name}: forward solve, {fn} poses: VM {fvm * 1e3:.1f} ms, jit (its residual and Jacobian compiled) "
                  f"{fjit * 1e3:.1f} ms, VM / jit = {fvm / fjit:.2f}, jit built in {fbuild:.2f} s in every process; "
                  f"{'bit-identical' if fsame else 'DIFFERENT'}")
            vm_id, comp_id, same = in_process(cfg, meas, args.repeats)
            print(f"{name}: identify in process, best of {args.repeats}: VM {vm_id:.3f} s, compiled {comp_id:.3f} s "
                  f"CPU, VM / compiled = {vm_id / comp_id:.2f}; estimate {'bit-identical' if same else 'DIFFERENT'}")
            cold_cache = work / f"cold_{name}"
            os.environ["PSU_OPT_CACHE"] = str(cold_cache)
            os.environ["PSU_OPT_COMPILE"] = "1"
            cold = _cli(["calibrate", str(cfg_path), str(data), "--out", str(work / "cold.yaml"), "-q"])
            cli = {"0": [], "1": []}
            for k in range(args.cli_runs):
                for flag in (("0", "1") if k % 2 == 0 else ("1", "0")):
                    os.environ["PSU_OPT_COMPILE"] = flag
                    cli[flag].append(_cli(["calibrate", str(cfg_path), str(data), "--out",
                                           str(work / f"model_{flag}.yaml"), "-q"]))
            same_file = _untimed(work / "model_0.yaml") == _untimed(work / "model_1.yaml")
            os.environ["PSU_OPT_COMPILE"] = "0"
            os.environ["PSU_OPT_CACHE"] = str(work / "cache")
            vm_cli, comp_cli = min(cli["0"]), min(cli["1"])
            print(f"{name}: psu-opt calibrate, fresh process, best of {args.cli_runs}: VM {vm_cli:.3f} s, compiled "
                  f"(warm cache) {comp_cli:.3f} s CPU, VM / compiled = {vm_cli / comp_cli:.2f} "
                  f"({100 * (1 - comp_cli / vm_cli):.0f} % less CPU); cold cache {cold:.2f} s "
                  f"({cold / vm_cli:.1f} x the VM's); model files, timings aside, "
                  f"{'identical' if same_file else 'DIFFERENT'}")


if __name__ == "__main__":
    main()
