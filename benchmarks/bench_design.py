"""Pose planning at scale: the certified D-optimal design against the multiplicative peer.

Run: python benchmarks/bench_design.py [--candidates 100 300 1000 2000] [--poses 54] [--sets paper-26 full]

For each parameter set and candidate count, on one BLAS thread and in the same process, on the
same whitened rows:

- ours: ``design.fast.d_optimal`` (multiplicative start, barrier Newton on a working set, the
  equivalence check over all candidates) to the target certificate, 99.9% D-efficiency;
- the peer: the plain multiplicative algorithm (Titterington/Silvey) from the uniform design, run
  until the same equivalence bound certifies the same target;
- the steps around it: candidate information (the screw-model Jacobian), whitening (one matrix
  product) and rounding to ``--poses`` poses by rank-2m exchanges, with the N-pose design's
  certified efficiency against any design of that size.

It prints one row per case and the ratio peer / ours. With ``--cvxpy`` it also times the Clarabel
log-det solve over all candidates (slow: minutes at 1,000 for the full set).
"""

from __future__ import annotations

import argparse
import dataclasses
import platform
import time

import numpy as np
from threadpoolctl import threadpool_limits

from psu_opt.config import load_config
from psu_opt.design.conic import solve_design
from psu_opt.design.criteria import blocks_of, certify, criterion_value, information, whiten_rows
from psu_opt.design.fast import d_optimal, multiplicative
from psu_opt.design.planner import TARGET_EFFICIENCY, candidate_rows, workspace_candidates
from psu_opt.design.rounding import round_design

CONFIG = "configs/paper_3psu_s.yaml"


def _timed(f, *args):
    t = time.perf_counter()
    out = f(*args)
    return out, time.perf_counter() - t


def case(cfg, K: int, n: int, use_cvxpy: bool) -> dict:
    ang = workspace_candidates(cfg, K, np.random.default_rng(0))
    (raw, base, _), t_cand = _timed(candidate_rows, cfg, ang)
    rows, t_white = _timed(whiten_rows, raw)
    ours, t_ours = _timed(d_optimal, rows, TARGET_EFFICIENCY)
    peer, t_peer = _timed(multiplicative, rows, TARGET_EFFICIENCY)
    chosen, t_round = _timed(round_design, rows, ours.weights, n, "D")

    cert = certify(rows, ours.weights, "D")
    eff_n = cert.efficiency(information(rows, np.isin(np.arange(K), chosen) / n))
    out = {"r": len(base), "K": K, "candidates_s": t_cand, "whiten_s": t_white, "ours_s": t_ours,
           "ours_eff": ours.efficiency, "peer_s": t_peer, "peer_eff": peer.efficiency, "peer_iter": peer.iterations,
           "round_s": t_round, "n_eff": eff_n, "logdet_gap": criterion_value(information(rows, ours.weights), "D")
           - criterion_value(information(rows, peer.weights), "D")}
    if use_cvxpy:
        sol, out["cvxpy_s"] = _timed(solve_design, blocks_of(rows), "D")
        out["cvxpy_logdet_gap"] = (criterion_value(information(rows, ours.weights), "D")
                                   - criterion_value(information(rows, sol.weights), "D"))
    return out


def figures() -> list[tuple[str, float, dict]]:
    """[(figure, ours in s, {peer: s})] for the benchmark table: the full set at 2,000 candidates."""
    base = load_config(CONFIG)
    cfg = dataclasses.replace(base, identification=dataclasses.replace(base.identification, parameters="full"))
    with threadpool_limits(1):
        c = case(cfg, 2000, 54, False)
    total = c["candidates_s"] + c["whiten_s"] + c["ours_s"] + c["round_s"]
    return [(f"D-optimal design, full set (r = {c['r']}), 2,000 candidates, to a {TARGET_EFFICIENCY:.1%} certificate",
             c["ours_s"], {"multiplicative weights, same certificate": c["peer_s"]}),
            ("plan: candidates to 54 certified poses (D, full set, 2,000 candidates)", total, {})]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--candidates", type=int, nargs="+", default=[100, 300, 1000, 2000])
    ap.add_argument("--poses", type=int, default=54)
    ap.add_argument("--sets", nargs="+", default=["paper-26", "full"])
    ap.add_argument("--cvxpy", action="store_true", help="also time the Clarabel log-det solve")
    args = ap.parse_args()
    base = load_config(CONFIG)
    print(f"machine: {platform.node()} ({platform.processor() or platform.machine()}), 1 BLAS thread; "
          f"target certificate {TARGET_EFFICIENCY:.1%} D-efficiency; {args.poses} poses rounded")
    head = ("set", "r", "K", "cand s", "ours s", "ours cert", "peer s", "peer cert", "peer/ours", "round s",
            "N-pose eff >=", "total s")
    print(" | ".join(head))
    with threadpool_limits(1):
        for name in args.sets:
            cfg = dataclasses.replace(base, identification=dataclasses.replace(base.identification, parameters=name))
            for K in args.candidates:
                c = case(cfg, K, args.poses, args.cvxpy)
                total = c["candidates_s"] + c["whiten_s"] + c["ours_s"] + c["round_s"]
                print(" | ".join([name, str(c["r"]), str(K), f"{c['candidates_s']:.2f}", f"{c['ours_s']:.2f}",
                                  f"{c['ours_eff']:.5f}", f"{c['peer_s']:.2f}", f"{c['peer_eff']:.5f}",
                                  f"{c['peer_s'] / c['ours_s']:.1f}x", f"{c['round_s']:.2f}", f"{c['n_eff']:.4f}",
                                  f"{total:.2f}"])
                      + (f" | cvxpy {c['cvxpy_s']:.1f} s, log det ours - cvxpy {c['cvxpy_logdet_gap']:.2e}"
                         if args.cvxpy else ""), flush=True)


if __name__ == "__main__":
    main()
