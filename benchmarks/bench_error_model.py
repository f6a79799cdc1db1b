"""Exact erroneous forward solves and Jc evaluations per second; Jc against finite differences.

Run: python benchmarks/bench_error_model.py [--n 10000]
Baseline: the same Jacobian by central finite differences of the exact chain (2 solves per error
entry and pose), on a subsample, in the same process.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from paper_case import paper_case

from psu_opt.mechanisms.psu_s.screw_model import linear_model
from psu_opt.numerics import pose_error_twist
from psu_opt.mechanisms.psu_s.chain import chain_of
from psu_opt.mechanisms.psu_s.kinematics import platform_origin

def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=10_000)
    ap.add_argument("--fd-n", type=int, default=20)
    args = ap.parse_args()
    cfg, kin, R, rng = paper_case(args.n)
    chain = chain_of(cfg)
    lin = linear_model(chain)
    cat = chain.catalog
    d = kin.inverse(R)
    names = cat.subset("paper-18-types")
    eps = np.zeros((args.n, chain.n))
    eps[:, [cat.index[n] for n in names]] = rng.normal(0, 1, (args.n, len(names))) * cat.tolerances_internal(names) / 6 * 3
    z0 = chain.nominal_joints(R)
    chain.pose(d[:10], eps[:10], z0=z0[:10]); lin.jc(R[:10])

    t = time.perf_counter(); chain.pose(d, eps, z0=z0); t_fk = time.perf_counter() - t
    t = time.perf_counter(); chain.pose(d, eps); t_fk_seed = time.perf_counter() - t
    t = time.perf_counter(); Jc = lin.jc(R); t_jc = time.perf_counter() - t

    m = args.fd_n
    h = 1e-6
    p0 = platform_origin(cfg.geometry, R[:m])
    active = [cat.index[n] for n in names]
    t = time.perf_counter()
    J_fd = np.zeros((m, 6, len(active)))
    for j, k in enumerate(active):
        e = np.zeros(chain.n); e[k] = h
        Rp, pp, _ = chain.pose(d[:m], e, z0=z0[:m])
        Rm, pm, _ = chain.pose(d[:m], -e, z0=z0[:m])
        J_fd[:, :, j] = (pose_error_twist(R[:m], p0, Rp, pp) - pose_error_twist(R[:m], p0, Rm, pm)) / (2 * h)
    t_fd = time.perf_counter() - t
    err = np.abs(J_fd - Jc[:m][:, :, active]).max() / np.abs(Jc[:m][:, :, active]).max()

    print(f"exact erroneous forward solves ({args.n} poses, 18 error types at 3 sigma scale), "
          f"seeded with nominal joints: {args.n / t_fk:,.0f} poses/s")
    print(f"  same, including the nominal forward solve for the seed: {args.n / t_fk_seed:,.0f} poses/s")
    print(f"screw-theory Jc ({chain.n} columns): {args.n / t_jc:,.0f} poses/s")
    print(f"finite-difference Jc of the exact chain ({len(active)} active columns, {m} poses): "
          f"{m / t_fd:,.1f} poses/s; screw Jc is {(args.n / t_jc) / (m / t_fd):,.0f}x faster "
          f"(max relative difference {err:.1e})")


if __name__ == "__main__":
    main()
