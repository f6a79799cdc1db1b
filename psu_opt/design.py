"""Measurement pose planning by convex experiment design (cvxpy with Clarabel).

Each candidate pose k contributes the information matrix M_k = A_k^T A_k of its whitened,
tolerance-scaled rows A_k (three per target, linear screw model at the nominal pose, base
parameters of the config's set). An approximate design is a weight vector w >= 0, sum w = 1,
over the candidates, and

- D-optimality maximises log det M(w),
- A-optimality minimises tr M(w)^-1 (the mean variance, in tolerance units),
- E-optimality maximises lambda_min M(w) (the worst direction),

with M(w) = sum_k w_k M_k: each a convex problem. The blocks are first whitened by the uniform
design's information M_u (measuring every candidate once): M_k -> T M_k T^T with T T^T = M_u^-1.
That keeps the conic solver well-conditioned (the tolerance-scaled H of the full set has condition
numbers near 1e4, 1e8 for M; whitening is the known cure for Clarabel's "InsufficientProgress"),
leaves the D-optimum unchanged, and makes A and E relative to the uniform design: A minimises
tr(M_u^-1/2 M^-1 M_u^-1/2)-style mean variance in the uniform design's principal directions, E its
worst direction. Unwhitened, A and E would be ruled by the few parameters the data barely see.
The approximate design is then rounded to N distinct poses: the N largest weights, improved by
exchanges with the other candidates while the criterion improves.
"""

from __future__ import annotations

import logging
import warnings
from dataclasses import dataclass

import numpy as np

from psu_opt.config import MAX_CONDITION, Config
from psu_opt.exceptions import InputError
from psu_opt.identification import CalibrationProblem, analyse
from psu_opt.kinematics import nominal_model
from psu_opt.measurement import PointMeasurements

log = logging.getLogger(__name__)

CRITERIA = ("D", "A", "E")
#: Exchange passes of the rounding step.
EXCHANGE_PASSES = 2


def criterion_value(M: np.ndarray, criterion: str) -> float:
    """The criterion as a number to *maximise*: log det, -tr inv, or lambda_min of (r, r) M."""
    w = np.linalg.eigvalsh(0.5 * (M + M.T))
    if w[0] <= 0:
        return -np.inf
    if criterion == "D":
        return float(np.sum(np.log(w)))
    if criterion == "A":
        return float(-np.sum(1.0 / w))
    return float(w[0])


def whiten(blocks: np.ndarray) -> np.ndarray:
    """Blocks in the coordinates where the uniform design over the candidates has M = I."""
    Mu = blocks.mean(axis=0)
    T = np.linalg.inv(np.linalg.cholesky(0.5 * (Mu + Mu.T)))
    return np.einsum("ij,kjl,ml->kim", T, blocks, T)


@dataclass(frozen=True)
class DesignSolve:
    """Weights of an approximate design and how the conic solve ended."""

    weights: np.ndarray
    solver: str
    status: str
    #: Why the first solver was not used, when it was not.
    fallback: str | None = None


def optimal_weights(blocks: np.ndarray, criterion: str) -> np.ndarray:
    """Approximate optimal design over candidate information matrices ``blocks`` (K, r, r)."""
    return solve_design(blocks, criterion).weights


def solve_design(blocks: np.ndarray, criterion: str) -> DesignSolve:
    """:func:`optimal_weights` with the solver, its status and any fallback (logged at WARNING)."""
    import cvxpy as cp

    K, r, _ = blocks.shape
    B = blocks / np.trace(blocks.mean(axis=0)) * r
    flat = B.reshape(K, r * r).T
    w = cp.Variable(K, nonneg=True)
    M = cp.reshape(flat @ w, (r, r), order="C")
    M = 0.5 * (M + M.T)
    cons = [cp.sum(w) == 1]
    if criterion == "D":
        objective = cp.Maximize(cp.log_det(M))
    elif criterion == "A":
        # tr M^-1 = min tr Y over [[M, I], [I, Y]] >= 0: one PSD block instead of r of them.
        Y = cp.Variable((r, r), symmetric=True)
        cons.append(cp.bmat([[M, np.eye(r)], [np.eye(r), Y]]) >> 0)
        objective = cp.Minimize(cp.trace(Y))
    else:
        t = cp.Variable()
        cons.append(M - t * np.eye(r) >> 0)
        objective = cp.Maximize(t)
    prob = cp.Problem(objective, cons)
    solver, fallback = "CLARABEL", None
    with warnings.catch_warnings():
        # An inaccurate solution is still a design; it is logged and recorded, and rounding checks it.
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
                raise InputError(f"pose planning: the {criterion}-optimal design problem failed in Clarabel "
                                 f"and SCS ({exc2})") from None
    if prob.status not in ("optimal", "optimal_inaccurate") or w.value is None:
        raise InputError(f"pose planning: the {criterion}-optimal design problem ended '{prob.status}'")
    if prob.status == "optimal_inaccurate":
        log.warning("the %s-optimal design solve (%s) is inaccurate", criterion, solver)
    out = np.clip(np.asarray(w.value).ravel(), 0.0, None)
    return DesignSolve(out / out.sum(), solver, prob.status, fallback)


def round_design(blocks: np.ndarray, weights: np.ndarray, n: int, criterion: str) -> np.ndarray:
    """N distinct candidates: the N largest weights, then exchanges while the criterion improves."""
    K = len(blocks)
    chosen = list(np.argsort(-weights)[:n])
    M = blocks[chosen].sum(axis=0)
    best = criterion_value(M, criterion)
    for _ in range(EXCHANGE_PASSES):
        improved = False
        for pos in range(n):
            out = chosen[pos]
            base = M - blocks[out]
            rest = np.setdiff1d(np.arange(K), chosen)
            vals = np.array([criterion_value(base + blocks[j], criterion) for j in rest])
            j = int(np.argmax(vals))
            if vals[j] > best + 1e-12 * max(1.0, abs(best)):
                chosen[pos], M, best, improved = int(rest[j]), base + blocks[rest[j]], float(vals[j]), True
        if not improved:
            break
    return np.array(sorted(chosen))


@dataclass
class Plan:
    """Planned poses and how they compare with random ones."""

    angles_rad: np.ndarray
    d_mm: np.ndarray
    criterion: str
    value: float
    random_values: np.ndarray
    condition: float
    random_condition: np.ndarray
    base: list[str]
    #: The conic solver of the approximate design, its status, and any fallback.
    solver: str = "CLARABEL"
    status: str = "optimal"
    fallback: str | None = None


def candidate_blocks(config: Config, angles_rad: np.ndarray, names) -> tuple[np.ndarray, list[str], np.ndarray]:
    """Per-candidate information (K, r, r) of the base set, the base names, and d (K, 3)."""
    kin = nominal_model(config.geometry, config.workspace)
    d = kin.inverse_angles(angles_rad)
    K, T = len(d), len(config.tracker.target_names)
    meas = PointMeasurements(source="<candidates>", pose_ids=tuple(str(k) for k in range(K)),
                             pose_lines=np.arange(K), d_mm=d, reading_pose=np.repeat(np.arange(K), T),
                             reading_target=np.tile(np.arange(T), K), xyz_mm=np.zeros((K * T, 3)),
                             reading_lines=np.arange(K * T))
    pr = CalibrationProblem(config, meas, names, R_nominal=kin.rotations(angles_rad))
    H = pr.linear_jacobian()
    idf = analyse(H, pr.names, pr.tol, pr.user_scale, config.identification.rank_rtol, pr.gauge_preference)
    base = np.array([pr.names.index(b) for b in idf.base], dtype=int)
    A = (H[:, base] * pr.tol[base]).reshape(K, 3 * T, len(base))
    return np.einsum("kmi,kmj->kij", A, A), idf.base, d


#: The steps of :func:`plan_poses`, for a progress display.
PLAN_STEPS = ("candidate information", "design solve", "rounding", "comparison with random sets")


def plan_poses(config: Config, n: int, criterion: str, rng: np.random.Generator, candidates: int = 300,
               names=None, random_trials: int = 20, progress=None) -> Plan:
    """Choose ``n`` measurement poses from ``candidates`` random workspace poses.

    ``progress(step)``, when given, is called as each of PLAN_STEPS is done."""
    done = progress or (lambda step: None)
    if criterion not in CRITERIA:
        raise InputError(f"--criterion: expected one of {', '.join(CRITERIA)}, got {criterion!r}")
    if candidates < n:
        raise InputError(f"--candidates: {candidates} candidates cannot give {n} distinct poses")
    kin = nominal_model(config.geometry, config.workspace)
    lo, hi = config.workspace.bounds_rad().T
    ang = rng.uniform(lo, hi, size=(4 * candidates, 3))
    # Candidates must be reachable and well away from singularities.
    R = kin.rotations(ang)
    ok = kin.reachable(R)
    ok[ok] = kin.condition_number(R[ok]) < 0.1 * MAX_CONDITION
    ang = ang[ok][:candidates]
    if len(ang) < candidates:
        raise InputError(f"pose planning: only {len(ang)} well-conditioned candidates in the workspace")
    raw, base, d = candidate_blocks(config, ang, names)
    blocks = whiten(raw)
    done(PLAN_STEPS[0])
    T3 = 3 * len(config.tracker.target_names)
    if n * T3 <= len(base):
        raise InputError(f"--poses: {n} poses give {n * T3} readings for {len(base)} identifiable parameters; "
                         f"plan at least {len(base) // T3 + 1} poses")
    sol = solve_design(blocks, criterion)
    done(PLAN_STEPS[1])
    chosen = round_design(blocks, sol.weights, n, criterion)
    done(PLAN_STEPS[2])
    if not np.isfinite(criterion_value(blocks[chosen].sum(axis=0), "D")):
        raise InputError(f"--poses: no {n} of the candidate poses determine the {len(base)} identifiable "
                         f"parameters (singular information matrix); plan more poses")
    rand = [rng.choice(len(blocks), n, replace=False) for _ in range(random_trials)]

    def cond(sel):  # of the tolerance-scaled H of the chosen poses
        return float(np.sqrt(np.linalg.cond(raw[sel].sum(axis=0))))

    plan = Plan(angles_rad=ang[chosen], d_mm=d[chosen], criterion=criterion,
                value=criterion_value(blocks[chosen].sum(axis=0), criterion),
                random_values=np.array([criterion_value(blocks[s].sum(axis=0), criterion) for s in rand]),
                condition=cond(chosen), random_condition=np.array([cond(s) for s in rand]), base=base,
                solver=sol.solver, status=sol.status, fallback=sol.fallback)
    done(PLAN_STEPS[3])
    return plan
