"""The D-optimal approximate design without a conic solver, and the multiplicative peer.

:func:`d_optimal` reaches a certified design in three moves:

1. a few multiplicative (Titterington/Silvey) updates over all candidates, w_k <- w_k d_k / r
   with d_k = tr(M^-1 M_k), which find where the weight goes;
2. a barrier Newton method on that working set: min -log det M(w) - mu sum log w on the simplex,
   mu decreasing, quadratically convergent, its Hessian tr(M^-1 M_k M^-1 M_l) one product of the
   working set's rows;
3. the equivalence check over *all* candidates (criteria.certify): where some candidate's d_k is
   too large, the worst ones join the working set and 2 runs again.

:func:`multiplicative` is the plain multiplicative algorithm run to the same certificate: the
peer of the benchmark.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import cho_factor, cho_solve, solve_triangular

from psu_opt.design.criteria import information

#: Multiplicative updates over all candidates before the working set is chosen.
MULTIPLICATIVE_START = 30
#: The working set, in multiples of r, and how many rounds of the equivalence check may add to it.
WORKING_SET = 1
ROUNDS = 10
#: The final barrier weight, relative to r / (working-set size): its duality gap is this times r.
BARRIER_END = 1e-5


@dataclass(frozen=True)
class FastSolve:
    """Weights of an approximate D-optimal design, with its proven efficiency and the work done."""

    weights: np.ndarray
    efficiency: float
    iterations: int
    rounds: int
    working_set: int


def variances(rows: np.ndarray, w: np.ndarray) -> np.ndarray:
    """d_k = tr(M(w)^-1 M_k) for every candidate."""
    K, m, r = rows.shape
    L = np.linalg.cholesky(information(rows, w))
    G = solve_triangular(L, rows.reshape(K * m, r).T, lower=True)
    return np.einsum("ij,ij->j", G, G).reshape(K, m).sum(axis=1)


def multiplicative(rows: np.ndarray, target: float, max_iter: int = 100_000) -> FastSolve:
    """The multiplicative algorithm from the uniform design until r / max d_k >= ``target``."""
    K, m, r = rows.shape
    w = np.full(K, 1.0 / K)
    for it in range(max_iter):
        d = variances(rows, w)
        if r / d.max() >= target:
            return FastSolve(w, float(r / d.max()), it, 1, K)
        w = w * d / r
    return FastSolve(w, float(r / variances(rows, w).max()), max_iter, 1, K)


def _logdet_barrier(rows, w, mu):
    try:
        L = np.linalg.cholesky(information(rows, w))
    except np.linalg.LinAlgError:
        return np.inf, None
    return float(-2.0 * np.sum(np.log(np.diag(L))) - mu * np.sum(np.log(w))), L


def barrier_newton(rows: np.ndarray, w: np.ndarray, mu_end: float, max_iter: int = 200) -> tuple[np.ndarray, int]:
    """Maximise log det M(w) over the simplex on these candidates (barrier, mu -> ``mu_end``)."""
    s, m, r = rows.shape
    w = np.maximum(w, 1e-6 / s)
    w = w / w.sum()
    mu, its = max(mu_end, 1e-2 * r / s), 0
    F = rows.reshape(s * m, r)
    while its < max_iter:
        for _ in range(50):
            its += 1
            f, L = _logdet_barrier(rows, w, mu)
            B = solve_triangular(L, F.T, lower=True)
            d = np.einsum("ij,ij->j", B, B).reshape(s, m).sum(axis=1)
            C = (B.T @ B).reshape(s, m, s, m)
            hess = np.einsum("kalb,kalb->kl", C, C) + np.diag(mu / w ** 2)
            grad = -d - mu / w
            # Newton step on sum dw = 0: the KKT system through the Hessian's Cholesky factor.
            cf = cho_factor(hess)
            hg, h1 = cho_solve(cf, grad), cho_solve(cf, np.ones(s))
            dw = -(hg - h1 * hg.sum() / h1.sum())
            decrement = -grad @ dw
            if decrement < 1e-10:
                break
            t, neg = 1.0, dw < 0
            if neg.any():
                t = min(1.0, 0.99 * float(np.min(-w[neg] / dw[neg])))
            while _logdet_barrier(rows, w + t * dw, mu)[0] > f - 0.25 * t * decrement and t > 1e-12:
                t *= 0.5
            w = w + t * dw
        if mu <= mu_end:
            break
        mu = max(mu_end, 0.1 * mu)
    return w, its


def d_optimal(rows: np.ndarray, target: float = 0.999) -> FastSolve:
    """An approximate D-optimal design over ``rows`` (K, m, r), certified at ``target`` or as
    near as ROUNDS of the equivalence check reach (the efficiency says which)."""
    K, m, r = rows.shape
    w = np.full(K, 1.0 / K)
    for _ in range(MULTIPLICATIVE_START):
        w = w * variances(rows, w) / r
    work = np.sort(np.argsort(-w)[: min(K, max(WORKING_SET * r, 2))])
    total = 0
    best = FastSolve(w / w.sum(), float(r / variances(rows, w / w.sum()).max()), 0, 0, len(work))
    for rnd in range(1, ROUNDS + 1):
        ws, its = barrier_newton(rows[work], w[work] / w[work].sum(), BARRIER_END * r / len(work))
        total += its
        w = np.zeros(K)
        w[work] = ws
        d = variances(rows, w)
        eff = float(r / d.max())
        if eff > best.efficiency:
            best = FastSolve(w.copy(), eff, total, rnd, len(work))
        if eff >= target or len(work) == K:
            break
        worst = np.flatnonzero(d > r)
        worst = worst[np.argsort(-d[worst])][:r]
        work = np.union1d(work[ws > 1e-7], worst)
        w = w.copy()
        w[worst] = 0.01 / len(work)  # a start for the next round only; the returned weights are ``best``
    return FastSolve(best.weights, best.efficiency, total, rnd if ROUNDS else 0, len(work))
