"""The paper's sensitivity indices: 18 types, N = 1,000 draws, 1,000 workspace poses.

Run: python benchmarks/bench_sensitivity.py
End to end = Jc over the workspace sample + the Monte-Carlo maxima (no plotting). Baseline: the
naive loop, one linear-model evaluation (Jc column block times the draw) per draw, per pose and per
type, timed on a subsample and scaled.
"""

from __future__ import annotations

import time

import numpy as np
from paper_case import paper_case

from psu_opt.mechanisms.psu_s.screw_model import linear_model
from psu_opt.mechanisms.psu_s.catalog import PAPER_TYPES
from psu_opt.mechanisms.psu_s.chain import chain_of
from psu_opt.sensitivity import SIGMA_PER_TOLERANCE, paper_indices, type_members

def main() -> None:
    cfg, kin, R, rng = paper_case(1000)
    chain = chain_of(cfg)
    lin = linear_model(chain)
    cat = chain.catalog
    lin.jc(R[:10])
    t = time.perf_counter()
    Jc = lin.jc(R)
    t_jc = time.perf_counter() - t
    t = time.perf_counter()
    ind = paper_indices(cat, Jc, PAPER_TYPES, [1], 1000, np.random.default_rng(1))
    t_mc = time.perf_counter() - t

    members = type_members(cat, PAPER_TYPES, [1])
    sub_p, sub_n = 50, 50
    draws = np.random.default_rng(1)
    t = time.perf_counter()
    for ty in PAPER_TYPES:
        idx = [cat.index[n] for n in members[ty]]
        sig = cat.tolerances_internal(members[ty]) * SIGMA_PER_TOLERANCE
        for _ in range(sub_n):
            e = draws.normal(size=len(idx)) * sig
            for p in range(sub_p):
                tw = Jc[p][:, idx] @ e
                np.linalg.norm(tw[:3]), np.linalg.norm(tw[3:])
    t_loop = (time.perf_counter() - t) * (1000 / sub_p) * (1000 / sub_n)
    total = t_jc + t_mc
    print(f"Jc over 1,000 poses: {t_jc:.3f} s; Monte-Carlo indices, 18 types x 1,000 draws x 1,000 poses: {t_mc:.3f} s")
    print(f"end to end (no plotting): {total:.3f} s")
    print(f"naive loop (one evaluation per draw, pose and type), scaled from {sub_n} x {sub_p}: {t_loop:.1f} s "
          f"-> vectorised is {(t_jc + t_loop) / total:.0f}x faster end to end")
    print(f"largest mu_alpha: {np.degrees(ind.mu_alpha.max()) * 3600:.1f} arcsec")


if __name__ == "__main__":
    main()
