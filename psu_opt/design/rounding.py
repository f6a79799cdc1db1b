"""Rounding an approximate design to N distinct poses: the N largest weights, then exchanges.

Each pass tries, for every chosen pose j, the swap with every candidate k outside the design, and
makes the best one if it improves the criterion. A swap changes M by U S U^T with U = [A_j^T,
A_k^T] and S = diag(-I, I), a rank-2m update, so for D and A every trial is a small (2m, 2m)
computation from G = A M^-1, refreshed only when a swap is made:

- D: log det(M + U S U^T) - log det M = log det(I + S U^T M^-1 U);
- A: tr (M + U S U^T)^-1 = tr M^-1 - tr[(S + U^T M^-1 U)^-1 U^T M^-2 U] (Woodbury).

E and K have no such formula; their trials are eigenvalue solves, on a shortlist of the
candidates the approximate design favours (its support and the best by weight), ``shortlist``
long.
"""

from __future__ import annotations

import numpy as np

from psu_opt.design.criteria import criterion_value, information
from psu_opt.exceptions import OptionError

#: Exchange passes of the rounding step.
EXCHANGE_PASSES = 3
#: The Schur-complement shortcut for D needs I - A_j M^-1 A_j^T at least this far from singular.
SCHUR_MIN_EIGENVALUE = 1e-8


def _low_rank_trials(rows, G, diag, chosen_j, cand, criterion):
    """The gain in the criterion from swapping pose ``chosen_j`` for each of ``cand``, for D or A.

    ``G`` is rows @ M^-1 and ``diag`` the blocks A_k M^-1 A_k^T (K, m, m); the cross terms are one
    matrix product per trial pose."""
    K, m, r = rows.shape
    c = len(cand)
    Aj, Gj = rows[chosen_j], G[chosen_j]
    Wkj = (G[cand].reshape(c * m, r) @ Aj.T).reshape(c, m, m)  # A_k M^-1 A_j^T
    Wjj, Wkk = diag[chosen_j], diag[cand]
    eye = np.eye(m)
    if criterion == "D":
        # det(I + S W) through its Schur complement on the removed pose's block (I - W_jj).
        # Only where removing pose j leaves a well-conditioned remainder: with (I - W_jj) near
        # singular, its log det and inverse each carry round-off that does not cancel.
        sign0, ld0 = np.linalg.slogdet(eye - Wjj)
        if sign0 > 0 and np.linalg.eigvalsh(0.5 * (eye - Wjj + (eye - Wjj).T))[0] > SCHUR_MIN_EIGENVALUE:
            Einv = np.linalg.inv(eye - Wjj)
            inner = eye + Wkk + (Wkj.reshape(c * m, m) @ Einv).reshape(c, m, m) @ np.transpose(Wkj, (0, 2, 1))
            sign, logdet = np.linalg.slogdet(inner)
            return np.where(sign > 0, ld0 + logdet, -np.inf)
    W = np.empty((c, 2 * m, 2 * m))
    W[:, :m, :m] = Wjj
    W[:, :m, m:] = np.transpose(Wkj, (0, 2, 1))
    W[:, m:, :m] = Wkj
    W[:, m:, m:] = Wkk
    S = np.concatenate([-np.ones(m), np.ones(m)])
    if criterion == "D":
        sign, logdet = np.linalg.slogdet(np.eye(2 * m) + S[:, None] * W)
        return np.where(sign > 0, logdet, -np.inf)
    Vkj = (G[cand].reshape(c * m, r) @ Gj.T).reshape(c, m, m)  # A_k M^-2 A_j^T
    V = np.empty_like(W)
    V[:, :m, :m] = Gj @ Gj.T
    V[:, :m, m:] = np.transpose(Vkj, (0, 2, 1))
    V[:, m:, :m] = Vkj
    V[:, m:, m:] = np.einsum("kir,kjr->kij", G[cand], G[cand])
    core = np.diag(S) + W
    with np.errstate(all="ignore"):
        try:
            drop = np.einsum("kii->k", np.linalg.solve(core, V))
        except np.linalg.LinAlgError:
            drop = np.array([np.trace(np.linalg.lstsq(a, v, rcond=None)[0]) for a, v in zip(core, V)])
    return np.where(np.isfinite(drop), drop, -np.inf)  # the decrease of tr M^-1


def _start(order, n, fixed, conflicts) -> list:
    """The first ``n`` of ``order`` that keep the spacing (with ``fixed`` and with each other)."""
    chosen: list = []
    for k in order:
        if conflicts is not None and (conflicts[k, fixed].any() or conflicts[k, chosen].any()):
            continue
        chosen.append(int(k))
        if len(chosen) == n:
            return chosen
    raise OptionError(f"{{poses}}: only {len(chosen)} candidate poses keep limits.min_spacing_deg from each other "
                      f"and from the kept poses; plan fewer poses, more candidates, or a smaller spacing", ("poses",))


def round_design(rows: np.ndarray, weights: np.ndarray, n: int, criterion: str, shortlist: int | None = None,
                 fixed: np.ndarray | None = None, conflicts: np.ndarray | None = None,
                 start: np.ndarray | None = None) -> np.ndarray:
    """N distinct candidates: the N largest weights (or ``start``, N candidates that keep the
    spacing), then exchanges while the criterion improves.

    ``fixed`` candidates stay in the design (their information counts) and are not among the N;
    ``conflicts`` (K, K) marks pairs of poses too close to be chosen together."""
    K = len(rows)
    fixed = np.array([], dtype=int) if fixed is None else np.asarray(fixed, dtype=int)
    free = np.setdiff1d(np.arange(K), fixed)
    order = free[np.argsort(-weights[free], kind="stable")]
    # A candidate without information (no target in sight) is chosen only where too few others are
    # left: K's weights on them are arbitrary (they do not enter M), and cond M can fall as a pose's
    # information leaves the design.
    blind = ~np.any(rows.reshape(K, -1) != 0, axis=1)
    order = np.concatenate([order[~blind[order]], order[blind[order]]])
    chosen = _start(order, n, fixed, conflicts) if start is None else [int(k) for k in start]
    pool = order if shortlist is None or criterion in ("D", "A") else order[: max(shortlist, n + 1)]
    if (~blind[pool]).sum() > n:
        pool = pool[~blind[pool]]
    M = information(rows, np.isin(np.arange(K), np.concatenate([fixed, chosen])).astype(float))
    best = criterion_value(M, criterion)
    G = None  # rows @ M^-1, refreshed when a swap is made
    for _ in range(EXCHANGE_PASSES):
        improved = False
        for pos in range(n):
            rest = np.setdiff1d(pool, chosen)
            if conflicts is not None and len(rest):
                others = np.concatenate([fixed, chosen[:pos], chosen[pos + 1:]]).astype(int)
                rest = rest[~conflicts[np.ix_(rest, others)].any(axis=1)]
            if not len(rest):
                continue
            if criterion in ("D", "A") and np.isfinite(best):
                if G is None:
                    G = rows @ np.linalg.inv(M)
                    diag = np.einsum("kir,kjr->kij", G, rows)
                # D: the change of log det; A: the decrease of tr M^-1, i.e. the gain of -tr M^-1.
                vals = best + _low_rank_trials(rows, G, diag, chosen[pos], rest, criterion)
            else:
                base = M - rows[chosen[pos]].T @ rows[chosen[pos]]
                vals = np.array([criterion_value(base + rows[j].T @ rows[j], criterion) for j in rest])
            j = int(np.argmax(vals))
            if vals[j] > best + 1e-12 * max(1.0, abs(best)):
                out, inn = chosen[pos], int(rest[j])
                M = M - rows[out].T @ rows[out] + rows[inn].T @ rows[inn]
                chosen[pos] = inn
                best, G, improved = criterion_value(M, criterion), None, True
        if not improved:
            break
    return np.array(sorted(chosen))
