"""Nonlinear identification end to end, against scipy.optimize.least_squares on the same residual.

Run: python benchmarks/bench_identification.py [--poses 54] [--set full]

Case: 54 workspace poses, 3 targets, tracker noise 0.015 mm, every base parameter of the set
given an error of about three tolerances. Figures:
- ``psu-opt calibrate`` wall time in a fresh process (imports, model build, identification, file);
- in-process identification times and iterations per method;
- the peers, on the same whitened residual and base set, from the same warm start, in the same
  process: scipy least_squares (Levenberg-Marquardt) with a finite-difference Jacobian, and --
  the strongest fair one -- with the project's own exact Jacobian callable, the same tolerances
  (step 1e-11, relative decrease 1e-15), against the fit's own Gauss-Newton/LM core on plain least squares.

``figures()`` returns the rows of ``python -m benchmarks``.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml
from paper_case import CONFIG, paper_case
from scipy.optimize import least_squares

from psu_opt.mechanisms import build_catalog
from psu_opt.identification import CalibrationProblem, identify
from psu_opt.identification.linear import tikhonov
from psu_opt.identification.problem import identification_scales
from psu_opt.measurement import simulate, write_measurements


def figures(poses: int = 54, set_name: str = "full", verbose: bool = False) -> list[tuple[str, float, dict]]:
    """[(figure, ours in s, {peer: s})] for the benchmark table."""
    args = argparse.Namespace(poses=poses, set=set_name)
    cfg, kin, R, rng = paper_case(args.poses, seed=1)
    cat = build_catalog(cfg)
    d = kin.inverse(R)
    zero = simulate(cfg, d, np.zeros(len(cat)), rng, noise_std_mm=0.0)
    base = identify(cfg, zero, "iterated", args.set).identifiability.base
    scales = identification_scales(cat, base) / cat.scales(base)
    given = dict(zip(base, (3 * scales * rng.uniform(-1, 1, len(base))).tolist()))
    meas = simulate(cfg, d, cat.vector(given), rng)

    with tempfile.TemporaryDirectory() as tmp:
        data, model = Path(tmp) / "data.csv", Path(tmp) / "model.yaml"
        write_measurements(data, meas, cfg.tracker.target_names)
        cfg_file = Path(tmp) / "cfg.yaml"
        doc = yaml.safe_load(CONFIG.read_text())
        doc["identification"] = {"parameters": args.set}
        cfg_file.write_text(yaml.safe_dump(doc))
        t = time.perf_counter()
        subprocess.run([sys.executable, "-m", "psu_opt.cli", "calibrate", str(cfg_file), str(data), "--out",
                        str(model)], check=True, capture_output=True)
        t_cli = time.perf_counter() - t
        t = time.perf_counter()
        subprocess.run([sys.executable, "-c", "import psu_opt.cli, psu_opt.identification"], check=True)
        t_import = time.perf_counter() - t

    fits, wall = {}, {}
    for m in ("linear", "iterated", "nonlinear"):
        t = time.perf_counter()
        fits[m] = identify(cfg, meas, m, args.set)
        wall[m] = time.perf_counter() - t

    # The peer: the same residual, base set and warm start, Levenberg-Marquardt with FD Jacobian.
    pr = CalibrationProblem(cfg, meas, args.set)
    bidx = np.array([pr.names.index(n) for n in base])
    t = time.perf_counter()
    ev0 = pr.evaluate(np.zeros(len(pr.names)))
    A0 = pr.linear_jacobian()[:, bidx] * pr.tol[bidx]
    x0 = tikhonov(A0, -ev0.r, "gcv").x
    z_cache = {"z": ev0.z}

    def residual(x):
        full = np.zeros(len(pr.names))
        full[bidx] = x * pr.tol[bidx]
        ev = pr.evaluate(full, z0=z_cache["z"], check=False)
        return np.nan_to_num(ev.r, nan=1e6)

    sol = least_squares(residual, x0, method="lm", x_scale=1.0)
    t_peer = time.perf_counter() - t

    # The strongest fair peer: the same residual and exact Jacobian callables, the same closing
    # start, the same step tolerance, plain least squares, against the fit's own core.
    from psu_opt.identification.calibrate import DECREMENT_TOL, STEP_TOL, _closing_start, _expand, _gauss_newton

    xs, evs = _closing_start(pr, bidx, x0, ev0)
    t = time.perf_counter()
    x_ours, ev_ours, (st, ok, k_ours) = _gauss_newton(pr, bidx, xs, evs, 200)
    t_core = time.perf_counter() - t
    last = {"x": None, "ev": evs}

    def ev_at(x):
        if last["x"] is None or not np.array_equal(last["x"], x):
            last["x"], last["ev"] = x.copy(), pr.evaluate(_expand(x, bidx, pr), z0=last["ev"].z, check=False)
        return last["ev"]

    t = time.perf_counter()
    exact = least_squares(lambda x: np.nan_to_num(ev_at(x).r, nan=1e6),
                          xs, jac=lambda x: pr.jacobian(_expand(x, bidx, pr), ev_at(x))[:, bidx] * pr.tol[bidx],
                          method="lm", xtol=STEP_TOL, ftol=DECREMENT_TOL, gtol=1e-15)
    t_exact = time.perf_counter() - t
    agree = float(np.linalg.norm(exact.x - x_ours) / np.linalg.norm(x_ours))
    cost_ours, cost_peer = float(ev_ours.r @ ev_ours.r), float(2 * exact.cost)

    def err(values):
        return max(abs(values[n] - given[n]) / fits["nonlinear"].std[n] for n in base)

    peer_values = dict(zip(base, (sol.x * pr.tol[bidx] / pr.user_scale[bidx]).tolist()))
    print(f"case: {args.poses} poses x 3 targets, set '{args.set}' ({len(pr.names)} entries, {len(base)} base), "
          f"noise {cfg.tracker.noise_std_mm} mm")
    print(f"psu-opt calibrate, fresh process: {t_cli:.2f} s (of which Python + imports {t_import:.2f} s)")
    for m, f in fits.items():
        print(f"{m:9s}: {wall[m]:.3f} s in process, {f.solver.iterations} iterations, "
              f"{f.solver.status}, worst |error|/sigma {err(f.values):.2f}, chi2 {f.residuals.chi2:.6g}"
              + (f", at bound: {', '.join(f.solver.at_bound)}" if f.solver.at_bound else ""))
    print(f"poorly determined (sigma > 1 tolerance): {len(fits['nonlinear'].poorly_determined)} of {len(base)}")
    print(f"scipy least_squares (lm, FD): {t_peer:.3f} s, {sol.nfev} residual evaluations, status {sol.status}, "
          f"worst |error|/sigma {err(peer_values):.2f}, chi2 {2 * sol.cost:.6g} (unbounded)")
    print(f"ratio peer / nonlinear: {t_peer / wall['nonlinear']:.1f}x; peer / iterated: {t_peer / wall['iterated']:.1f}x")
    print(f"core, plain least squares from the same start: ours (Gauss-Newton/LM, exact Jacobian) {t_core:.3f} s, "
          f"{k_ours} iterations, {st}; scipy lm with the same exact Jacobian {t_exact:.3f} s, {exact.nfev} residual and "
          f"{exact.njev} Jacobian evaluations; the optima's costs differ by {abs(cost_ours - cost_peer) / cost_peer:.1e} "
          f"relative (ours {cost_ours:.12g}, peer {cost_peer:.12g}) and their parameters by {agree:.1e} (the poorly "
          f"determined directions at round-off); peer / ours {t_exact / t_core:.2f}x")
    out = [(f"identify, default nonlinear fit ({args.poses} poses, set {args.set}), in process", wall["nonlinear"],
            {"scipy lm, FD Jacobian": t_peer, "scipy lm, exact Jacobian (core only)": t_exact}),
           (f"least-squares core, exact Jacobian, same start ({args.poses} poses)", t_core,
            {"scipy lm, exact Jacobian": t_exact}),
           ("psu-opt calibrate, fresh process (imports included)", t_cli, {})]
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--poses", type=int, default=54)
    ap.add_argument("--set", default="full")
    args = ap.parse_args()
    figures(args.poses, args.set)


if __name__ == "__main__":
    main()
