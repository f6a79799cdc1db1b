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


def _problem(blocks: np.ndarray, criterion: str):
    import cvxpy as cp

    K, r, _ = blocks.shape
    Mu = blocks.mean(axis=0)
    scale = np.linalg.eigvalsh(Mu)[-1] if criterion == "K" else np.trace(Mu) / r
    flat = (blocks / scale).reshape(K, r * r).T
    w = cp.Variable(K, nonneg=True)
    M = cp.reshape(flat @ w, (r, r), order="C")
    M = 0.5 * (M + M.T)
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
    return cp.Problem(objective, cons), w, cons


def _duals(cons, criterion):
    def value(c):
        v = c.dual_value
        return None if v is None else np.asarray(v, dtype=float)

    if criterion == "E":
        return value(cons[-1])
    if criterion == "K":
        Y, Z = value(cons[0]), value(cons[1])
        return None if Y is None or Z is None else (Y, Z)
    return None


def solve_design(blocks: np.ndarray, criterion: str) -> DesignSolve:
    """The approximate ``criterion``-optimal design over blocks (K, r, r), with the solver, its
    status and any fallback (logged at WARNING)."""
    import cvxpy as cp

    prob, w, cons = _problem(blocks, criterion)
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
    return DesignSolve(out / out.sum(), solver, prob.status, fallback, _duals(cons, criterion))


def optimal_weights(blocks: np.ndarray, criterion: str) -> np.ndarray:
    """Approximate optimal design over candidate information matrices ``blocks`` (K, r, r)."""
    return solve_design(blocks, criterion).weights
