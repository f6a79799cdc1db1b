"""Batch inverse and forward kinematics: poses per second, map versus a plain Python loop.

Run: python benchmarks/bench_kinematics.py [--n 10000]
The loop baseline calls the very same CasADi Function once per pose, on a subsample.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from paper_case import paper_case

from psu_opt.rotation import numeric

def best_of(f, repeats=3):
    best = np.inf
    for _ in range(repeats):
        t = time.perf_counter()
        out = f()
        best = min(best, time.perf_counter() - t)
    return best, out


def figures(n: int = 10_000, loop_n: int = 1_000, verbose: bool = True) -> list[tuple[str, float, dict]]:
    """[(figure, ours in s, {peer: s})] for the benchmark table (per 10,000 poses)."""
    args = argparse.Namespace(n=n, loop_n=loop_n)
    cfg, kin, R, rng = paper_case(args.n)
    r9 = R.reshape(-1, 9)
    kin.inverse(R), kin.forward(kin.inverse(R[:10]))  # build the maps once

    t_ik, d = best_of(lambda: kin.inverse(R))
    sub = r9[: args.loop_n]
    t_loop, _ = best_of(lambda: [kin.ik_matrix(x) for x in sub])
    t_fk, R_back = best_of(lambda: kin.forward(d))
    err = numeric.geodesic_angle(R, R_back).max()
    # Forward loop baseline: the same Newton iteration, one pose at a time through fk_step.
    def fk_loop():
        for k in range(args.loop_n // 10):
            x = kin._seed(d[k:k + 1])[0].reshape(9)
            for _ in range(30):
                x, res = kin.fk_step(x, d[k])
                if float(np.abs(np.array(res)).max()) < 1e-11:
                    break
    t_fk_loop, _ = best_of(fk_loop)

    ik_rate, ik_loop_rate = args.n / t_ik, args.loop_n / t_loop
    fk_rate, fk_loop_rate = args.n / t_fk, (args.loop_n // 10) / t_fk_loop
    print(f"inverse kinematics, map over {args.n}: {ik_rate:,.0f} poses/s")
    print(f"inverse kinematics, Python loop over the same Function: {ik_loop_rate:,.0f} poses/s "
          f"(map is {ik_rate / ik_loop_rate:.0f}x faster)")
    print(f"forward kinematics, batched Newton over {args.n}: {fk_rate:,.0f} poses/s "
          f"(max round-trip error {err:.2e} rad)")
    print(f"forward kinematics, Python loop over fk_step: {fk_loop_rate:,.0f} poses/s "
          f"(batched is {fk_rate / fk_loop_rate:.0f}x faster)")
    per = 10_000
    return [("inverse kinematics, 10,000 poses (CasADi map)", per / ik_rate,
             {"Python loop over the same Function": per / ik_loop_rate}),
            ("forward kinematics, 10,000 poses (batched Newton)", per / fk_rate,
             {"Python loop over the same Newton step": per / fk_loop_rate})]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=10_000)
    ap.add_argument("--loop-n", type=int, default=1_000)
    args = ap.parse_args()
    figures(args.n, args.loop_n)


if __name__ == "__main__":
    main()
