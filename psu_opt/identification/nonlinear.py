"""Nonlinear identification on the exact chain with CasADi + IPOPT (simultaneous formulation).

Unknowns are the tolerance-scaled base parameters x and, for every measured pose k, the
passive joints z_k; the closure residual of every pose is an equality constraint:

    min_x,z  1/2 sum_readings rho(|r_kt(z_k, x)|^2)   s.t.   closure(z_k, d_k, eps(x)) = 0,
             -B <= x <= B

Why simultaneous rather than nested (a rootfinder inside the objective): the problem stays
sparse (each z_k couples only to x), IPOPT gets exact second derivatives cheaply, and no inner
Newton solve can fail or jump branch half-way through an iteration. The price, 18 extra unknowns
per pose, is small next to a nested solve's implicit second derivatives. The solution is then
re-closed with the exact chain and checked.

rho is the identity (least squares), a pseudo-Huber 2c^2 (sqrt(1 + s/c^2) - 1) or a Cauchy
c^2 log(1 + s/c^2) on s = |r|^2 of one reading (sigma units), c the kink in sigma. The readings'
whitened residuals r are the measurement kind's own Function (:mod:`psu_opt.measurement.kind_specs`),
the one Gauss-Newton maps in :mod:`.problem`.
"""

from __future__ import annotations

import functools
import logging
import time
from dataclasses import dataclass

import casadi as cs
import numpy as np

from psu_opt.exceptions import FitRefused
from psu_opt.identification.problem import CalibrationProblem
from psu_opt.measurement import MeasurementKind, MeasurementModel

log = logging.getLogger(__name__)

IPOPT_TOL = 1e-8
#: IPOPT's statuses for a solve ended by an exception in CasADi's callbacks (Ctrl-C among them).
STOPPED = ("NonIpopt_Exception_Thrown", "User_Requested_Stop")
#: Not expanded to SX: building the expanded NLP costs about 1.5 s at 54 poses, against about 0.4 s
#: more solve time without it, and a ``calibrate`` call builds it once.
MAP_MODE, MAP_WORKERS = "serial", 1


@dataclass
class NonlinearOutcome:
    x: np.ndarray
    status: str
    success: bool
    iterations: int
    seconds: float
    at_bound: list[int]


def robust_rho(s, loss: str, c: float):
    """rho(s) for s = |r|^2 of one reading, a CasADi expression (the NLP objective)."""
    if loss == "huber":
        return 2 * c ** 2 * (cs.sqrt(1 + s / c ** 2) - 1)
    if loss == "cauchy":
        return c ** 2 * cs.log(1 + s / c ** 2)
    return s


def robust_weight(s: np.ndarray, loss: str, c: float) -> np.ndarray:
    """rho'(s): the weight a reading of squared residual s carries at the solution."""
    if loss == "huber":
        return 1.0 / np.sqrt(1 + s / c ** 2)
    if loss == "cauchy":
        return 1.0 / (1 + s / c ** 2)
    return np.ones_like(s)


def _pose_function(model: MeasurementModel, kind: MeasurementKind, E: np.ndarray) -> cs.Function:
    """(z, d, x, y, L, w) -> (closure (n_joints), per-reading squared residuals (G)) for one pose.

    x are the scaled base parameters, eps = E x, so derivatives are taken in x alone; y are the
    pose's measured data, L the Cholesky factors of its G readings and w their weights (0 for a
    reading the pose lacks), as the kind's residual takes them.
    """
    chain = model.chain
    z, d = cs.SX.sym("z", chain.n_joints), cs.SX.sym("d", chain.n_actuators)
    x = cs.SX.sym("x", E.shape[1])
    eps = cs.mtimes(cs.DM(E), x)
    g = chain.residual(z, d, eps)
    readings, r9 = model.readings(z, eps)
    residual = kind.residual(model)
    y, L = cs.SX.sym("y", residual.size1_in(3)), cs.SX.sym("L", residual.size1_in(4))
    G = residual.size1_in(4) // 9
    w = cs.SX.sym("w", G)
    rows = residual(readings, r9, eps, y, L)
    s = cs.sum1(cs.reshape(rows, 3, G) ** 2).T * w
    f = cs.Function("calibration_pose", [z, d, x, y, L, w], [g, s], ["z", "d_mm", "x", "y", "L", "w"],
                    ["closure", "s"])
    assert not f.has_free()
    return f


@functools.lru_cache(maxsize=16)
def _solver(model: MeasurementModel, kind: MeasurementKind, index: tuple, tol: tuple, n_poses: int,
            loss: str, c: float, max_iter: int):
    """The NLP of one problem shape; data enter as parameters, so repeated fits reuse it.

    Cached on what the NLP depends on: the measurement model, the kind of data, the parameter set
    and its scales, the number of poses and the solver options (the noise enters as data).
    """
    n_all = model.chain.n
    nx = len(index)
    E = np.zeros((n_all, nx))
    E[list(index), np.arange(nx)] = tol
    pose_f = _pose_function(model, kind, E)
    x = cs.MX.sym("x", nx)
    nj, na = model.chain.n_joints, model.chain.n_actuators
    Z = cs.MX.sym("Z", nj, n_poses)
    p, D, Y, L, W, prior = _data_parameters(pose_f, na, n_poses)
    G, S = pose_f.map(n_poses, MAP_MODE, MAP_WORKERS)(Z, D, cs.repmat(x, 1, n_poses), Y, L, W)
    # The tolerance prior: x ~ N(0, I / prior) in tolerance units, i.e. + prior/2 |x|^2.
    f = 0.5 * cs.sum2(cs.sum1(robust_rho(S, loss, c))) + 0.5 * prior * cs.sumsqr(x)
    nlp = {"x": cs.vertcat(x, cs.vec(Z)), "p": p, "f": f, "g": cs.vec(G)}
    return cs.nlpsol("calibration_nlp", "ipopt", nlp, _ipopt_options(max_iter))


def _data_parameters(pose_f: cs.Function, na: int, P: int):
    """The NLP's parameter vector p and its parts: the data enter as parameters (actuator values D,
    readings Y, their Cholesky factors L and weights W, each one column per pose) and, last, the
    prior weight."""
    n_y, n_L, n_w = pose_f.size1_in(3), pose_f.size1_in(4), pose_f.size1_in(5)
    p = cs.MX.sym("p", (na + n_y + n_L + n_w) * P + 1)
    D = cs.reshape(p[: na * P], na, P)
    Y = cs.reshape(p[na * P: (na + n_y) * P], n_y, P)
    L = cs.reshape(p[(na + n_y) * P: (na + n_y + n_L) * P], n_L, P)
    W = cs.reshape(p[(na + n_y + n_L) * P: (na + n_y + n_L + n_w) * P], n_w, P)
    return p, D, Y, L, W, p[-1]


def _ipopt_options(max_iter: int) -> dict:
    # The start is the linear estimate, usually close: begin with a small barrier and keep the
    # start where it is.
    return {"print_time": False, "ipopt": {"print_level": 0, "sb": "yes", "tol": IPOPT_TOL,
                                           "max_iter": max_iter, "mu_strategy": "adaptive",
                                           "mu_init": 1e-6, "warm_start_init_point": "yes",
                                           "warm_start_bound_push": 1e-9, "warm_start_mult_bound_push": 1e-9}}


@functools.lru_cache(maxsize=16)
def _station_solver(models: tuple, kind: MeasurementKind, index: tuple, tol: tuple, counts: tuple,
                    loss: str, c: float, max_iter: int):
    """:func:`_solver` for data of several stations: ``models[0]`` is the base station's, ``models[j
    + 1]`` station j's, ``counts`` their poses (the poses in that order). Station j's poses see its
    registration entries (past the catalog's ``n``) where the base station's see the catalog's."""
    model = models[0]
    n_all = model.chain.n
    reg = model.registration_index
    nx = len(index)
    Es = []
    for j in range(len(models)):
        E = np.zeros((n_all, nx))
        for col, (i, t) in enumerate(zip(index, tol)):
            if i < n_all and not (j and i in reg):
                E[i, col] = t
            elif j and n_all + 6 * (j - 1) <= i < n_all + 6 * j:
                E[reg[i - n_all - 6 * (j - 1)], col] = t
        Es.append(E)
    x = cs.MX.sym("x", nx)
    nj, na = model.chain.n_joints, model.chain.n_actuators
    P = sum(counts)
    Z = cs.MX.sym("Z", nj, P)
    pose_fs = [_pose_function(m, kind, E) for m, E in zip(models, Es)]
    p, D, Y, L, W, prior = _data_parameters(pose_fs[0], na, P)
    # The tolerance prior weighs the catalog's entries, not the other stations' registrations
    # (CalibrationProblem.prior_mask).
    weighed = [col for col, i in enumerate(index) if i < n_all]
    gs, f, at = [], 0.5 * prior * cs.sumsqr(x[weighed]), 0
    for pose_f, k in zip(pose_fs, counts):
        if not k:
            continue
        cols = slice(at, at + k)
        G, S = pose_f.map(k, MAP_MODE, MAP_WORKERS)(Z[:, cols], D[:, cols], cs.repmat(x, 1, k), Y[:, cols], L[:, cols],
                                                   W[:, cols])
        gs.append(cs.vec(G))
        f = f + 0.5 * cs.sum2(cs.sum1(robust_rho(S, loss, c)))
        at += k
    nlp = {"x": cs.vertcat(x, cs.vec(Z)), "p": p, "f": f, "g": cs.vertcat(*gs)}
    return cs.nlpsol("calibration_nlp_stations", "ipopt", nlp, _ipopt_options(max_iter))


def solve_nonlinear(problem: CalibrationProblem, base_idx: np.ndarray, x0: np.ndarray,
                    z0: np.ndarray, bound: float, prior_weight: float = 0.0) -> NonlinearOutcome:
    """IPOPT from (x0 scaled base parameters, z0 (P, n_joints) joints); returns the scaled solution.

    ``prior_weight`` lambda adds the tolerance prior lambda/2 |x|^2 (0: none)."""
    opts = problem.config.identification
    index = tuple(int(i) for i in problem.index[base_idx])
    tol = tuple(float(t) for t in problem.tol[base_idx])
    P = problem.meas.n_poses
    data = problem.data
    d_mm, y, L, present = problem.meas.d_mm, data.y, data.L, data.present
    if problem.stations is None:
        solver = _solver(problem.model, problem.kind, index, tol, problem.meas.n_poses,
                         opts.robust_loss, float(opts.robust_scale_sigma), int(opts.max_iterations))
    else:
        # The poses station by station (the base station's first); the joints are put back after.
        st = problem.stations.pose_station
        order = np.concatenate([np.flatnonzero(st == j) for j in range(-1, len(problem.stations.names))])
        counts = tuple(int(np.sum(st == j)) for j in range(-1, len(problem.stations.names)))
        solver = _station_solver((problem.model,) + problem.stations.models, problem.kind, index, tol, counts,
                                 opts.robust_loss, float(opts.robust_scale_sigma), int(opts.max_iterations))
        d_mm, y, L, present, z0 = d_mm[order], y[order], L[order], present[order], z0[order]
    p = np.concatenate([d_mm.ravel(), y.ravel(), L.ravel(), present.astype(float).ravel(), [prior_weight]])
    nx = len(index)
    lbx = np.concatenate([-bound * np.ones(nx), -np.inf * np.ones(problem.chain.n_joints * P)])
    ubx = -lbx
    x_init = np.concatenate([np.clip(x0, -bound, bound), z0.ravel()])
    t0 = time.perf_counter()
    sol = solver(x0=x_init, p=p, lbx=lbx, ubx=ubx, lbg=0, ubg=0)
    seconds = time.perf_counter() - t0
    stats = solver.stats()
    x = np.asarray(sol["x"]).ravel()[:nx]
    at_bound = [int(i) for i in np.flatnonzero(np.abs(x) >= bound * (1 - 1e-6))]
    status = str(stats.get("return_status", "unknown"))
    if status in STOPPED:
        # No iterate to hand over: Ctrl-C inside CasADi's callbacks ends IPOPT so (the CLI then
        # reports the interrupt), as does any other exception inside them.
        raise FitRefused(f"{problem.meas.source}: the nonlinear solve was stopped inside CasADi ({status}); "
                         "no model written", 3)
    log.info("IPOPT: %s after %d iterations, %.3f s", status, stats.get("iter_count", -1), seconds)
    return NonlinearOutcome(x=x, status=status, success=bool(stats.get("success", False)),
                            iterations=int(stats.get("iter_count", -1)), seconds=seconds, at_bound=at_bound)
