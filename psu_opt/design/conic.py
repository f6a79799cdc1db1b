"""Every criterion as a convex problem in cvxpy (Clarabel, with SCS as the recorded fallback).

- D: maximise log det M(w);
- A: minimise tr Y over [[M, I], [I, Y]] >= 0 (= tr M^-1, one PSD block instead of r);
- E: maximise t with M - t I >= 0;
- K: the condition number is quasi-convex; in homogeneous weights (w >= 0, no sum constraint) it
  is one SDP, maximise s with s I <= M(w) <= I, and cond M* = 1/s*. The weights are normalised
  to sum 1 afterwards (cond does not depend on their scale).

All on w >= 0 (sum w = 1 except for K). Preconditioning: the blocks are scaled by one number so
that the uniform design's largest eigenvalue (K) or mean eigenvalue (D, A, E) is 1; a scalar
leaves every criterion's optimal weights unchanged. The dual matrices of the PSD constraints
come back with the weights, for the certificates (criteria.certify).

K with ``whitened`` (:func:`solve_design`): where cond M* is near 1e8 (the hexapod's 45 parameters),
s* is at the solvers' tolerance (1e-8) in ``M - s I >= 0``, and Clarabel stops at its first step
(NumericalError) or inaccurate, SCS far from the optimum. The same constraint is then posed by
congruence with T (T M_u T^T = I) and s = sigma lambda_min(M_u): T M T^T - sigma lambda_min(M_u)
T T^T >= 0, whose entries and sigma* are of order one. A congruence and a change of variable: the
problem, and its optimal weights, are the same; the dual Y of the original constraint is
T^T Y' T.
"""

from __future__ import annotations

import logging
import warnings
from dataclasses import dataclass

import numpy as np

from psu_opt.exceptions import NoConvergence

log = logging.getLogger("psu_opt.design")


@dataclass(frozen=True)
class DesignSolve:
    """Weights of an approximate design and how the solve ended."""

    weights: np.ndarray
    solver: str
    status: str
    #: Why the first solver was not used, when it was not.
    fallback: str | None = None
    #: The PSD constraint's dual (E), or the pair (Y, Z) of s I <= M and M <= I (K); else None.
    duals: object = None


def _lower_whitening(blocks: np.ndarray) -> tuple[np.ndarray, float] | None:
    """(T, lambda_min M_u) with T M_u T^T = I for the uniform design M_u of (scaled) ``blocks``;
    None where M_u is not positive definite (some direction no candidate sees)."""
    Mu = blocks.mean(axis=0)
    Mu = 0.5 * (Mu + Mu.T)
    lam = np.linalg.eigvalsh(Mu)[0]
    if not lam > 0:
        return None
    try:
        L = np.linalg.cholesky(Mu)
    except np.linalg.LinAlgError:
        return None
    return np.linalg.solve(L, np.eye(len(L))), float(lam)


def _problem(blocks: np.ndarray, criterion: str, whitened: bool = False):
    import cvxpy as cp

    K, r, _ = blocks.shape
    Mu = blocks.mean(axis=0)
    scale = np.linalg.eigvalsh(Mu)[-1] if criterion == "K" else np.trace(Mu) / r
    blocks = blocks / scale
    flat = blocks.reshape(K, r * r).T
    w = cp.Variable(K, nonneg=True)
    M = cp.reshape(flat @ w, (r, r), order="C")
    M = 0.5 * (M + M.T)
    lower = _lower_whitening(blocks) if criterion == "K" and whitened else None
    if lower is not None:  # K, its lower constraint by congruence with T (module docstring)
        T, lam = lower
        Wk = (T @ blocks @ T.T).reshape(K, r * r).T
        W = cp.reshape(Wk @ w, (r, r), order="C")
        C = lam * (T @ T.T)
        sigma = cp.Variable()
        cons = [0.5 * (W + W.T) - sigma * (0.5 * (C + C.T)) >> 0, np.eye(r) - M >> 0]
        return cp.Problem(cp.Maximize(sigma), cons), w, cons, T
    cons = [] if criterion == "K" else [cp.sum(w) == 1]
    if criterion == "D":
        objective = cp.Maximize(cp.log_det(M))
    elif criterion == "A":
        Y = cp.Variable((r, r), symmetric=True)
        cons.append(cp.bmat([[M, np.eye(r)], [np.eye(r), Y]]) >> 0)
        objective = cp.Minimize(cp.trace(Y))
    elif criterion == "E":
        t = cp.Variable()
        cons.append(M - t * np.eye(r) >> 0)
        objective = cp.Maximize(t)
    else:
        s = cp.Variable()
        cons += [M - s * np.eye(r) >> 0, np.eye(r) - M >> 0]
        objective = cp.Maximize(s)
    return cp.Problem(objective, cons), w, cons, None


def _duals(cons, criterion, T=None):
    def value(c):
        v = c.dual_value
        return None if v is None else np.asarray(v, dtype=float)

    if criterion == "E":
        return value(cons[-1])
    if criterion == "K":
        Y, Z = value(cons[0]), value(cons[1])
        if Y is None or Z is None:
            return None
        return (Y, Z) if T is None else (T.T @ Y @ T, Z)
    return None


def solve_design(blocks: np.ndarray, criterion: str, whitened: bool = False) -> DesignSolve:
    """The approximate ``criterion``-optimal design over blocks (K, r, r), with the solver, its
    status and any fallback (logged at WARNING). ``whitened`` (K only): the lower eigenvalue
    constraint by congruence with the uniform design's whitening (module docstring)."""
    import cvxpy as cp

    prob, w, cons, T = _problem(blocks, criterion, whitened)
    solver, fallback = "CLARABEL", None
    with warnings.catch_warnings():
        # An inaccurate solution is still a design; it is logged and recorded, and certified.
        warnings.simplefilter("ignore", UserWarning)
        try:
            prob.solve(solver=cp.CLARABEL)
        except cp.error.SolverError as exc:
            # Clarabel stops with NumericalError where the optimum is degenerate (E-optimality
            # relative to the uniform design is often attained by nearly uniform weights); the
            # first-order SCS still returns a design there.
            solver, fallback = "SCS", f"Clarabel failed ({' '.join(str(exc).split())[:120]})"
            log.warning("the %s-optimal design: %s; solved with SCS instead", criterion, fallback)
            try:
                prob.solve(solver=cp.SCS)
            except cp.error.SolverError as exc2:
                raise NoConvergence(f"pose planning: the {criterion}-optimal design problem failed in Clarabel "
                                    f"and SCS ({exc2})", status="solver_error") from None
    if prob.status not in ("optimal", "optimal_inaccurate") or w.value is None:
        raise NoConvergence(f"pose planning: the {criterion}-optimal design problem ended '{prob.status}' in {solver}",
                            status=prob.status)
    if prob.status == "optimal_inaccurate":
        log.warning("the %s-optimal design solve (%s) is inaccurate", criterion, solver)
    out = np.clip(np.asarray(w.value).ravel(), 0.0, None)
    if out.sum() <= 0:
        raise NoConvergence(f"pose planning: the {criterion}-optimal design solve ({solver}) returned no weights",
                            status=prob.status)
    return DesignSolve(out / out.sum(), solver, prob.status, fallback, _duals(cons, criterion, T))


def optimal_weights(blocks: np.ndarray, criterion: str) -> np.ndarray:
    """Approximate optimal design over candidate information matrices ``blocks`` (K, r, r)."""
    return solve_design(blocks, criterion).weights
