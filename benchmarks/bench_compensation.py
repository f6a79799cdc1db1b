"""Compensated inverse solves per second (exact chain with identified errors) for 10^4 targets.

Run: python benchmarks/bench_compensation.py [--n 10000]
Baselines in the same process, on subsamples: a Python loop calling the same Newton solve one
target at a time, and a Python loop over scipy.optimize.root (scalar-style Newton-like hybrid
solver, finite-difference Jacobian) on the same 21 closure equations.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from paper_case import paper_case
from scipy.optimize import root

from psu_opt.compensation import commands
from psu_opt.mechanisms import build_catalog
from psu_opt.mechanisms.psu_s.chain import chain_of
from psu_opt.identification.problem import identification_scales
from psu_opt.rotation import matrix_from_r9
from psu_opt.manipulator import ManipulatorModel
from psu_opt.validation import compensation_errors


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=10_000)
    ap.add_argument("--loop-n", type=int, default=300)
    ap.add_argument("--scipy-n", type=int, default=30)
    args = ap.parse_args()
    cfg, kin, R, rng = paper_case(args.n, seed=2)
    cat = build_catalog(cfg)
    names = cat.subset("paper-18-types")
    s = 3 * identification_scales(cat, names) / cat.scales(names)
    truth = dict(zip(names, (s * rng.uniform(-1, 1, len(names))).tolist()))
    man = ManipulatorModel(cfg, tuple(truth.items()))
    ang = kin.angles_of(R)
    commands(man, ang[:10])

    t = time.perf_counter()
    d = commands(man, ang)
    t_batch = time.perf_counter() - t
    err = compensation_errors(man, man, ang[:500]).geodesic_deg.max()

    chain = chain_of(cfg)
    f = chain._inverse  # the exact inverse of one pose (PsuSChain.exact_inverse maps it)
    m = min(args.loop_n, args.n)
    d0 = kin.inverse(R[:m])
    z0 = chain.nominal_joints(R[:m])
    t = time.perf_counter()
    loop = [np.asarray(f(R[k].reshape(9), d0[k], z0[k], man.eps)[0]).ravel() for k in range(m)]
    t_loop = (time.perf_counter() - t) / m * args.n

    import casadi as cs

    w = cs.SX.sym("w", 21)
    r9 = cs.SX.sym("r", 9)
    zs, ds = w[:18], w[18:]
    RP, _ = chain.platform(zs, man.eps)
    from psu_opt.rotation import vee_rotation_error

    g = cs.Function("g", [w, r9], [cs.vertcat(chain.residual(zs, ds, man.eps),
                                               vee_rotation_error(matrix_from_r9(r9), matrix_from_r9(RP)))])
    q = min(args.scipy_n, args.n)
    t = time.perf_counter()
    sp = []
    for k in range(q):
        sol = root(lambda x, k=k: np.asarray(g(x, R[k].reshape(9))).ravel(), np.concatenate([z0[k], d0[k]]),
                   method="hybr", options={"xtol": 1e-13})
        sp.append(sol.x[18:])
    t_scipy = (time.perf_counter() - t) / q * args.n
    agree = max(np.abs(np.array(loop) - d[:m]).max(), np.abs(np.array(sp) - d[:q]).max())
    print(f"{args.n} targets, {len(truth)} errors at up to 3 tolerances")
    print(f"batched exact compensation: {t_batch:.3f} s, {args.n / t_batch:,.0f} targets/s; "
          f"platform on target to {np.radians(err):.1e} rad (500 checked)")
    print(f"loop over the same Newton solve: {args.n / t_loop:,.0f} targets/s (from {m}); "
          f"ratio {t_loop / t_batch:.1f}x")
    print(f"loop over scipy.optimize.root (hybr, FD Jacobian): {args.n / t_scipy:,.0f} targets/s (from {q}); "
          f"ratio {t_scipy / t_batch:.1f}x")
    print(f"largest difference between the three in d: {agree:.1e} mm")


if __name__ == "__main__":
    main()
