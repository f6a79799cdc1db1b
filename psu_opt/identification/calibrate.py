"""Identification from tracker data: linear (Eq. 37), iterated Gauss-Newton and nonlinear IPOPT.

All three share the identifiability analysis at the nominal poses, from the design alone (the
poses' commands, with noiseless readings as the measured side): only the base parameters are
estimated, the dependent ones are fixed at zero and named with the combination they belong to.

- ``linear``: one Tikhonov solve on the screw-theory H at the nominal poses, alpha by GCV or the
  L-curve. Its linearisation bias is stated per parameter: the distance from the estimate to the
  exact model's least-squares point for the same data.
- ``iterated``: Gauss-Newton with the exact Jacobian (implicit through the closure), damped
  Levenberg-Marquardt style, from the linear estimate until the step is negligible. Damping acts
  on the step only, so the limit is the unregularised least-squares solution.
- ``nonlinear``: IPOPT on the exact chain, bounded, optionally robust, warm-started from the
  linear estimate (:mod:`psu_opt.identification.nonlinear`).

Uncertainties are for the noise stated in the config (whitened residuals): the covariance is
(A^T W A)^-1 at the solution for the iterated and nonlinear fits (W the robust weights), and
sigma^2 (A^T A + alpha I)^-1 A^T A (A^T A + alpha I)^-1 for the regularised one. That last is the
spread of an estimate shrunk towards nominal, not its error: it leaves out the shrinkage bias
-alpha (A^T A + alpha I)^-1 x, and is smaller than the data alone give. So the linear method's
``std`` is labelled Tikhonov's (``solver.std_is``), and its ``std_without_prior``, which the poorly
determined parameters are judged by as for the other methods, is the data alone's (A^T A)^-1.

The stated noise is not taken as true. The noise covariance is s^2 times the stated one, and the
tolerance prior's weight lambda (x ~ N(0, s^2 I / lambda) in tolerance units, the weight of
|r|^2 + lambda |x|^2 in the stated whitening) is chosen by the evidence jointly with s^2: at each
lambda the evidence's s^2 is (|r|^2 + lambda |x|^2) / m in closed form, and lambda maximises the
evidence so profiled (:meth:`~psu_opt.identification.linear.SVDSystem.log_evidence_joint`). At
that maximum s^2 = |r|^2 / (m - gamma), gamma = sum s_i^2 / (s_i^2 + lambda) the effective
number of parameters (MacKay 1992, the Bayesian ridge). The fit reports s = sqrt(chi2 / dof),
dof = m - gamma (m - n without the prior), as ``residuals.noise_scale``: the same number as
chi2/dof, tested against the same band. ``std`` stays with the stated noise (as model files
always had it); ``std_estimated_scale`` is s times it, the posterior sigma with the estimated noise.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from dataclasses import dataclass, field

import numpy as np

from psu_opt.config import METHODS, Config, Registration
from psu_opt.catalog import REGISTRATION_NAMES
from psu_opt.exceptions import ChainNotClosed, InputError
from psu_opt.identification.identifiability import Identifiability, analyse
from psu_opt.identification.linear import SVDSystem, tikhonov
from psu_opt.identification.nonlinear import robust_weight, solve_nonlinear
from psu_opt.identification.problem import CalibrationProblem, Evaluation
from psu_opt.identification.records import FlaggedReading, PoseRMS, ResidualSummary, SolverStatus, Verdict
from psu_opt.identification.verdict import check_readings, chi2_band, judge
from psu_opt.measurement import Measurements
from psu_opt.manipulator import ManipulatorModel

log = logging.getLogger(__name__)

#: A base parameter whose sigma exceeds this many tolerances (identification scales) is reported
#: as poorly determined: the data do not pin it below its own design tolerance.
POOR_FACTOR = 1.0
#: Median of a chi distribution with 3 degrees of freedom: the median norm of one reading's
#: whitened residual (3 rows) when the stated noise is right.
CHI3_MEDIAN = 1.5382
#: Gross-reading rejection: at most this many rounds of snooping and refitting.
MAX_REJECTION_ROUNDS = 3
#: The tolerance prior's weight is chosen again at the solution; the solve is repeated with the
#: new weight only where the evidence prefers it to the one used by more than this (log units),
#: at most PRIOR_PASSES solves in all. The evidence is flat near its peak, and weights it can
#: hardly tell apart give estimates well within their sigma.
PRIOR_EVIDENCE_NATS = 0.5
PRIOR_PASSES = 3
#: Poorly determined parameters the default summary names (the worst first).
POOR_SHOWN = 3
#: A linear estimate beyond this many tolerances (or 10 times the bounds, if more) is refused
#: before any exact solve: errors of a set-up are a few tolerances, data that fit no set-up thousands.
LINEAR_FAR = 1000.0
#: The iterated solve stops when the largest scaled step falls below this.
STEP_TOL = 1e-11
#: Gauss-Newton also stops when its predicted decrease of the cost, -g.step, is below this
#: fraction of the cost: the cost is then at round-off, and further steps only move the parameters
#: the data barely see by round-off (scipy's ftol, at the same value in the benchmark's peer).
DECREMENT_TOL = 1e-15


@dataclass
class CalibrationResult:
    """An identification: the calibrated model, named values and standard deviations in catalog
    units, and the diagnostics of the fit."""

    config: Config
    method: str
    names: list[str]
    identifiability: Identifiability
    values: dict[str, float]
    std: dict[str, float]
    solver: SolverStatus
    residuals: ResidualSummary
    flagged: list[FlaggedReading] = field(default_factory=list)
    linearisation_bias: dict[str, float] | None = None
    covariance_scaled: np.ndarray | None = None
    #: {name: sigma / tolerance} of the base parameters with sigma above POOR_FACTOR tolerances.
    poorly_determined: dict[str, float] = field(default_factory=dict)
    #: The calibrated model: the base values; dependent parameters stay at 0.
    model: ManipulatorModel | None = None
    #: What was estimated of the tracker registration: fixed, translation or full.
    registration_estimate: str = "fixed"
    #: {name: sigma} from the data alone (without the tolerance prior), catalog units.
    std_without_prior: dict[str, float] = field(default_factory=dict)
    #: {name: sigma} with the estimated noise scale (``residuals.noise_scale`` times ``std``): the
    #: posterior sigma where the noise is s^2 times the stated covariance, s from the data.
    std_estimated_scale: dict[str, float] = field(default_factory=dict)
    #: Readings rejected as gross before the final fit, each as found (size against that fit).
    rejected: list[FlaggedReading] = field(default_factory=list)
    verdict: Verdict | None = None

    def trusted(self) -> bool:
        """Converged and without warnings."""
        return self.verdict is not None and self.verdict.converged and not self.verdict.warnings

    def record(self, meas: Measurements) -> dict:
        """How the model was obtained, as the model file keeps it beside the values."""
        idf = self.identifiability
        return {"method": self.method,
                "data": {"source": meas.source, "kind": meas.kind, "poses": meas.n_poses,
                         "readings": meas.n_readings},
                "parameters": list(self.names),
                "fixed": {d: idf.statement(d) for d in idf.dependent},
                "poorly_determined_sigma_in_tolerances": self.poorly_determined,
                "std_without_prior": self.std_without_prior,
                "std_estimated_scale": self.std_estimated_scale,
                "identifiability": idf.to_dict(),
                "residuals": {**self.residuals.to_dict(), "flagged": [f.to_dict() for f in self.flagged]},
                "solver": self.solver.to_dict(),
                "rejected": [f.to_dict() for f in self.rejected],
                **({"verdict": self.verdict.to_dict()} if self.verdict is not None else {}),
                **({"linearisation_bias": self.linearisation_bias} if self.linearisation_bias else {})}


def linear_std_is(alpha: float, rule: str) -> str:
    """What the linear method's ``std`` is, for the record and the summary."""
    return (f"Tikhonov-regularised sigma (alpha {alpha:.3g} by {rule}): the spread of an estimate shrunk towards "
            "nominal, smaller than the data alone give and without the shrinkage bias, which "
            "linearisation_bias includes; the data alone's sigma is std_without_prior")


def identify(config: Config, meas: Measurements, method: str | None = None,
             names: list[str] | str | None = None, reject: bool = True) -> CalibrationResult:
    """Identify the errors of ``config``'s parameter set (or ``names``) from ``meas``.

    Gross readings are rejected unless ``reject`` is False (or the method is ``linear``): the fit
    is searched for readings more
    than ``flag_sigma`` off by data snooping (one at a time, each against the fit without the ones
    found before), those are dropped, and the fit is repeated on the rest, for at most
    MAX_REJECTION_ROUNDS rounds. The result lists them (``rejected``) and carries a verdict.
    """
    method = method or config.identification.method
    if method not in METHODS:
        raise InputError(f"unknown method {method!r} (known: {', '.join(METHODS)})")
    first = _enough_rows(CalibrationProblem(config, meas, names))
    check_readings(first)
    n_readings = meas.n_readings
    result, rejected = _fit(first, method), []
    # The one-shot linear estimate carries its linearisation bias in its residuals, which would
    # read as gross readings; it rejects nothing.
    for _ in range(MAX_REJECTION_ROUNDS if reject and method != "linear" else 0):
        if not result.flagged:
            break
        rejected += result.flagged
        meas = meas.without_lines({f.line for f in rejected})
        result = _fit(_enough_rows(CalibrationProblem(config, meas, names)), method)
    result.rejected = rejected
    result.verdict = judge(result, n_readings)
    result.model = ManipulatorModel(config, result.model.errors, result.model.std, record=result.record(meas))
    return result


def _evidence_weight(pr: CalibrationProblem, base: np.ndarray, x: np.ndarray, ev: Evaluation,
                     current: float | None = None):
    """The prior weight of largest evidence for the model linearised at ``x`` (r(x') ~ J x' - b),
    chosen jointly with the noise scale (the data's covariance s^2 times the stated one, see
    :meth:`~psu_opt.identification.linear.SVDSystem.log_evidence_joint`), and which end of the
    search it lies at (None: inside); with ``current``, also how much more evidence (log units) it
    has than ``current``."""
    J = pr.jacobian(_expand(x, base, pr), ev)[:, base] * pr.tol[base]
    system = SVDSystem(J, J @ x - ev.r)
    best, edge = system.alpha_evidence_joint()
    if current is None:
        return best, edge
    return best, edge, system.log_evidence_joint(best) - system.log_evidence_joint(current)


def _solve(pr: CalibrationProblem, base: np.ndarray, x: np.ndarray, ev: Evaluation, method: str, prior: float,
           solver: SolverStatus, idf: Identifiability) -> tuple[np.ndarray, Evaluation]:
    """One iterated or nonlinear solve from ``x`` with prior weight ``prior``; fills ``solver``."""
    opts = pr.config.identification
    if method == "iterated":
        x, ev, (solver.status, solver.success, solver.iterations) = _gauss_newton(pr, base, x, ev,
                                                                                  opts.max_iterations, prior)
        return x, ev
    fast = _fast_path(pr, base, x, ev, prior, solver)
    if fast is not None:
        return fast
    out = solve_nonlinear(pr, base, x, ev.z, opts.bound_multiple, prior)
    solver.route = "ipopt"
    solver.status, solver.success, solver.iterations = out.status, out.success, out.iterations
    solver.ipopt_seconds, solver.bound_multiple = out.seconds, opts.bound_multiple
    solver.at_bound = [idf.base[i] for i in out.at_bound]
    if not out.success:
        log.warning("IPOPT did not converge: %s", out.status)
    return out.x, pr.evaluate(_expand(out.x, base, pr), z0=ev.z)


def _fast_path(pr: CalibrationProblem, base: np.ndarray, x: np.ndarray, ev: Evaluation, prior: float,
               solver: SolverStatus):
    """The nonlinear fit by Gauss-Newton/LM with the exact Jacobian, kept where no bound and no robust
    weight is active at its solution (there it is also the bounded problem's optimum); else None,
    with the reason in ``solver.ipopt_because``, and IPOPT solves it."""
    opts = pr.config.identification
    if opts.robust_loss != "none":
        solver.ipopt_because = f"robust loss {opts.robust_loss}"
        return None
    xg, evg, (status, ok, k) = _gauss_newton(pr, base, x, ev, opts.max_iterations, prior)
    if not ok:
        solver.ipopt_because = f"Gauss-Newton: {status}"
        return None
    outside = np.flatnonzero(np.abs(xg) >= opts.bound_multiple * (1 - 1e-6))
    if len(outside):
        solver.ipopt_because = f"a bound is active ({len(outside)} parameter(s) at +/-{opts.bound_multiple:g} tolerances)"
        return None
    solver.route, solver.ipopt_because = "gauss-newton", None
    solver.status, solver.success, solver.iterations = "converged (Gauss-Newton, no bound active)", True, k
    solver.bound_multiple, solver.at_bound = opts.bound_multiple, []
    return xg, evg


#: Workspace poses (seeded) over which the rank of a parameter set is counted for the advice on
#: too few poses.
RANK_SAMPLE_POSES = 60


def _set_rank(pr: CalibrationProblem) -> int:
    """How many of the set's parameters are identifiable over the workspace (the rank calibrate
    reports with enough poses): the linear model at RANK_SAMPLE_POSES seeded workspace poses."""
    from psu_opt.mechanisms import nominal_kinematics
    from psu_opt.mechanisms import sample_poses
    from psu_opt.measurement import simulate

    config = pr.config
    ang = sample_poses(config, RANK_SAMPLE_POSES, np.random.default_rng(0))
    kin = nominal_kinematics(config)
    ang = ang[kin.reachable_poses(ang)]
    sample = simulate(config, kin.inverse_poses(ang), np.zeros(pr.chain.n), np.random.default_rng(0),
                      kind=pr.meas.kind, noise_std_mm=0.0)
    sampled = CalibrationProblem(config, sample, [n for n in pr.names if n not in REGISTRATION_NAMES])
    assert sampled.names == pr.names
    H = sampled.linear_jacobian()
    return analyse(H, pr.names, pr.tol, pr.user_scale, config.identification.rank_rtol, pr.gauge_preference).rank


def _enough_rows(pr: CalibrationProblem) -> CalibrationProblem:
    n = len(pr.names)
    if pr.m <= n:
        rank = _set_rank(pr)
        if pr.m <= rank:
            per_pose = max(int(pr.rows_per_pose.max()), 1)
            of = f"{n} parameters" if rank == n else f"{n} parameters, of which {rank} are identifiable"
            raise InputError(f"{pr.meas.source}: too few poses for the chosen parameters: {pr.m} residual rows "
                             f"({pr.meas.n_poses} poses) for {of}; measure at least {rank // per_pose + 1} "
                             f"poses or choose a smaller identification.parameters set")
    return pr


def _fit(pr: CalibrationProblem, method: str) -> CalibrationResult:
    """One identification of the problem's set from all of its measurements (see :func:`identify`)."""
    config = pr.config
    opts = config.identification
    t0 = time.perf_counter()
    n = len(pr.names)
    zero = np.zeros(n)
    ev0 = pr.evaluate(zero)
    H = pr.linear_jacobian()
    # Which parameters are estimated is the design's (the poses' commands), not the noise's: the
    # analysis runs on H with noiseless readings as the measured side; the fit on the data's H.
    idf = analyse(pr.linear_jacobian(design=True), pr.names, pr.tol, pr.user_scale, opts.rank_rtol,
                  pr.gauge_preference, pr.null_families)
    base = np.array([pr.names.index(b) for b in idf.base], dtype=int)
    tol_b = pr.tol[base]
    A0 = H[:, base] * tol_b
    lin = tikhonov(A0, -ev0.r, opts.regularization)
    solver = SolverStatus(status="solved", success=True, iterations=1, alpha=lin.alpha, alpha_rule=lin.rule,
                          effective_parameters=lin.effective_parameters)
    bias = None
    x = lin.x
    far = int(np.argmax(np.abs(x))) if len(x) else 0
    limit = max(LINEAR_FAR, 10 * opts.bound_multiple)
    if len(x) and not abs(x[far]) <= limit:
        # Fail fast: from so far out, every exact solve is a slow non-closing one, for nothing.
        raise InputError(f"{pr.meas.source}: the linear estimate puts {idf.base[far]} at {abs(x[far]):.3g} tolerances, "
                         f"beyond {limit:g} (and the bounds, +/-{opts.bound_multiple:g}): these readings are no errors "
                         "of this set-up (another set-up, a wrong registration, or data that do not follow the "
                         "poses); no model written")
    if method != "linear":
        x, ev = _closing_start(pr, base, x, ev0)
    if method == "linear":
        ev = pr.evaluate(_expand(x, base, pr), z0=ev0.z, check=False)
        if not np.all(np.isfinite(ev.r)):
            bad = int(np.flatnonzero(~np.isfinite(ev.z).all(axis=1))[0])
            raise ChainNotClosed(f"{pr.labels[bad]}: the one-shot linear estimate is so far from nominal that the "
                                 "exact chain no longer assembles there; the errors are too large for a linearised "
                                 "identification, use {method} iterated or nonlinear", pr.labels[bad], bad,
                                 options=("method",))
        # The stated linearisation bias: the distance to the exact model's least-squares point
        # from the same data (Gauss-Newton from here), i.e. what linearising and regularising cost.
        x_exact, _, (bias_status, bias_converged, _) = _gauss_newton(pr, base, x, ev, opts.max_iterations)
        bias = dict(zip(idf.base, (np.abs(x_exact - x) * tol_b / pr.user_scale[base]).tolist()))
        solver.bias_converged = bias_converged
        cov = lin.covariance
        solver.std_is = linear_std_is(lin.alpha, lin.rule)
    else:
        prior, edge = _evidence_weight(pr, base, x, ev) if opts.prior == "tolerance" else (0.0, None)
        for _ in range(PRIOR_PASSES):
            x, ev = _solve(pr, base, x, ev, method, prior, solver, idf)
            if opts.prior != "tolerance":
                break
            # The weight again, from the model linearised at this solution: r(x') ~ J x' - b.
            again, again_edge, gain = _evidence_weight(pr, base, x, ev, prior)
            if gain < PRIOR_EVIDENCE_NATS:
                break
            prior, edge = again, again_edge
        solver.prior_weight = prior if opts.prior == "tolerance" else None
        solver.prior_weight_edge = edge
    if method != "linear":
        J = pr.jacobian(_expand(x, base, pr), ev)[:, base] * tol_b
        w = _row_weights(pr, ev.r, opts) if method == "nonlinear" else np.ones(len(ev.r))
        JtWJ = (J * w[:, None]).T @ J
        cov_data = np.linalg.pinv(JtWJ)
        cov = np.linalg.inv(JtWJ + prior * np.eye(len(base))) if prior else cov_data
    solver.seconds = time.perf_counter() - t0
    values = {nm: 0.0 for nm in pr.names}
    std = {}
    to_user = tol_b / pr.user_scale[base]
    for i, nm in enumerate(idf.base):
        values[nm] = float(x[i] * to_user[i])
        std[nm] = float(np.sqrt(max(cov[i, i], 0.0)) * to_user[i])
    # Poorly determined is what the data alone leave open, whatever the prior (or, for linear,
    # Tikhonov's alpha) makes of it.
    cov_alone = lin.covariance_data if method == "linear" else cov_data
    std_alone = {nm: float(np.sqrt(max(cov_alone[i, i], 0.0)) * to_user[i]) for i, nm in enumerate(idf.base)}
    poor = {nm: float(np.sqrt(max(cov_alone[i, i], 0.0))) for i, nm in enumerate(idf.base)
            if np.sqrt(max(cov_alone[i, i], 0.0)) > POOR_FACTOR}
    if method == "linear":
        dof = pr.m - lin.effective_parameters
    else:
        s2 = np.linalg.eigvalsh(JtWJ)
        dof = pr.m - (float(np.sum(s2 / (s2 + prior))) if prior else len(base))
    J_final = A0 if method == "linear" else J
    residuals, flagged = _residual_report(pr, ev.r, dof, J_final)
    scale = residuals.noise_scale if residuals.noise_scale is not None else 1.0
    result = CalibrationResult(config=config, method=method, names=pr.names, identifiability=idf, values=values,
                               std=std, solver=solver, residuals=residuals, flagged=flagged,
                               linearisation_bias=bias, covariance_scaled=cov, poorly_determined=poor,
                               registration_estimate=pr.registration_estimate, std_without_prior=std_alone,
                               std_estimated_scale={nm: scale * v for nm, v in std.items()})
    result.model = ManipulatorModel(config, tuple((n, values[n]) for n in idf.base),
                                    tuple((n, std[n]) for n in idf.base))
    return result


def identify_registration(model: ManipulatorModel, meas: Measurements, estimate: str = "full",
                          registration: Registration | None = None) -> tuple[ManipulatorModel, SolverStatus,
                                                                              ResidualSummary]:
    """A new tracker station: the registration of ``meas`` estimated with ``model``'s errors held.

    The start is ``registration`` (for example from ``psu-opt register``) or the model's own; the
    correction (``translation`` or ``full``) is fitted by Gauss-Newton on the exact chain. No
    gauge is needed: with the errors held, nothing else can stand in for the registration.
    Returns the model as seen from this station, the solver status and the residual summary.
    """
    if estimate not in ("translation", "full"):
        raise InputError(f"registration estimate: expected translation or full, got {estimate!r}")
    if not meas.kind_spec.sees_registration:
        raise InputError(f"{meas.source}: orientation-only data do not see the tracker registration; "
                         "a new station needs target readings")
    t0 = time.perf_counter()
    reg = model.tracker_registration if registration is None else registration
    held = dataclasses.replace(model, errors=tuple(e for e in model.errors if e[0] not in REGISTRATION_NAMES),
                               std=tuple(e for e in model.std if e[0] not in REGISTRATION_NAMES), registration=reg)
    cfg = dataclasses.replace(model.config, tracker=dataclasses.replace(model.config.tracker, registration_estimate=estimate))
    pr = CalibrationProblem(cfg, meas, [], held=held)
    base = np.arange(len(pr.names))
    x0 = np.zeros(len(base))
    x, ev, (status, success, iterations) = _gauss_newton(pr, base, x0, pr.evaluate(pr.tol * x0),
                                                         cfg.identification.max_iterations)
    J = pr.jacobian(_expand(x, base, pr), ev) * pr.tol
    residuals, _ = _residual_report(pr, ev.r, pr.m - len(base), J)
    cov = np.linalg.pinv(J.T @ J)
    to_user = pr.tol / pr.user_scale
    values = tuple((n, float(v)) for n, v in zip(pr.names, x * to_user))
    std = tuple((n, float(np.sqrt(max(cov[i, i], 0.0)) * to_user[i])) for i, n in enumerate(pr.names))
    solver = SolverStatus(status=status, success=success, iterations=iterations, alpha=0.0, alpha_rule="none",
                          effective_parameters=float(len(base)), seconds=time.perf_counter() - t0)
    station = dataclasses.replace(held, errors=held.errors + values, std=held.std + std,
                                  source=f"{model.source} at the station of {meas.source}")
    return station, solver, residuals


def _expand(x_base: np.ndarray, base: np.ndarray, pr: CalibrationProblem) -> np.ndarray:
    out = np.zeros(len(pr.names))
    out[base] = x_base * pr.tol[base]
    return out


def _closing_start(pr: CalibrationProblem, base: np.ndarray, x: np.ndarray, ev0: Evaluation):
    """The linear estimate as a start, shrunk towards nominal until the exact chain closes at every
    pose; returns it with its evaluation (``ev0``, the nominal one, if nothing closer closes).

    A linear estimate can be far off when the errors are large; the exact solves need a start
    where every pose still assembles.
    """
    for _ in range(30):
        ev = pr.evaluate(_expand(x, base, pr), z0=ev0.z, check=False)
        if np.all(np.isfinite(ev.r)):
            return x, ev
        x = 0.5 * x
    return np.zeros_like(x), ev0


def _gauss_newton(pr: CalibrationProblem, base: np.ndarray, x: np.ndarray, ev: Evaluation, max_iter: int,
                  prior: float = 0.0):
    """Damped Gauss-Newton from ``x`` (scaled base parameters) whose closed evaluation is ``ev``,
    on |r|^2 + prior |x|^2 (the tolerance prior; 0: plain least squares)."""
    cost = float(ev.r @ ev.r) + prior * float(x @ x)
    lam = 0.0
    status, k = "maximum iterations reached", 0
    for k in range(1, max_iter + 1):
        J = pr.jacobian(_expand(x, base, pr), ev)[:, base] * pr.tol[base]
        JtJ, g = J.T @ J + prior * np.eye(len(x)), J.T @ ev.r + prior * x
        while True:
            step = -np.linalg.solve(JtJ + lam * np.diag(np.diag(JtJ)), g)
            trial = pr.evaluate(_expand(x + step, base, pr), z0=ev.z, check=False)
            new_cost = float(trial.r @ trial.r) + prior * float((x + step) @ (x + step))
            # A step to where some pose cannot close (NaN) is refused like an uphill one.
            if np.isfinite(new_cost) and new_cost <= cost * (1 + 1e-12):
                break
            lam = max(10 * lam, 1e-6)
            if lam > 1e8:
                return x, ev, ("no descent", False, k)
        decrement = -float(g @ step)
        x, ev, cost = x + step, trial, new_cost
        lam = lam / 10 if lam > 1e-9 else 0.0
        if np.abs(step).max() < STEP_TOL * max(1.0, np.abs(x).max()) or decrement <= DECREMENT_TOL * cost:
            status = "converged"
            break
    return x, ev, (status, status == "converged", k)


def _row_weights(pr: CalibrationProblem, r: np.ndarray, opts) -> np.ndarray:
    s = (r.reshape(-1, 3) ** 2).sum(axis=1)
    return np.repeat(robust_weight(s, opts.robust_loss, opts.robust_scale_sigma), 3)


def snoop_outliers(J: np.ndarray, r: np.ndarray, k_sigma: float, max_share: float = 0.1) -> dict[int, float]:
    """Readings (3-row blocks) more than ``k_sigma`` off, found one at a time (data snooping).

    A least-squares fit spreads one gross error over many readings, so a plain threshold flags
    innocent neighbours. Instead the worst reading is flagged, the fit is updated without it (a
    linear update about the solution), and the search repeats. Returns {reading: residual norm in
    sigma, measured against the fit without the flagged readings}.

    Where the residuals as a whole are larger than the stated noise (the median reading beyond
    what noise of that size gives), the threshold grows with them: a reading is judged against the
    scatter of the others, not against a noise figure the data contradict.
    """
    n_read = len(r) // 3
    scale = max(1.0, float(np.median(np.sqrt((r.reshape(-1, 3) ** 2).sum(axis=1)))) / CHI3_MEDIAN)
    k_sigma = k_sigma * scale
    keep = np.ones(n_read, dtype=bool)
    flagged: dict[int, float] = {}
    res = r.copy()
    for _ in range(max(1, int(max_share * n_read))):
        norms = np.sqrt((res.reshape(-1, 3) ** 2).sum(axis=1))
        norms_kept = np.where(keep, norms, -np.inf)
        j = int(np.argmax(norms_kept))
        if norms_kept[j] <= k_sigma:
            break
        keep[j] = False
        rows = np.repeat(keep, 3)
        delta = np.linalg.lstsq(J[rows], r[rows], rcond=None)[0]
        res = r - J @ delta
        flagged = {i: float(np.linalg.norm(res[3 * i: 3 * i + 3])) for i in np.flatnonzero(~keep)}
    return flagged


def _residual_report(pr: CalibrationProblem, r: np.ndarray, dof: float,
                     J: np.ndarray) -> tuple[ResidualSummary, list[FlaggedReading]]:
    """Residual statistics in user units (mm, or deg for orientation data) and flagged readings.

    The statistics and flags are those of the kind's main blocks; the others (the orientations of
    mixed data, Eq. 35) are summarised apart and never rejected on their own."""
    meas, blocks = pr.meas, pr.blocks
    to_unit = blocks.sigma
    main = np.repeat(blocks.main, 3)
    r_all = r
    orientation_rms = None
    if not blocks.main.all():
        r_o = r[~main].reshape(-1, 3)
        orientation_rms = float(np.sqrt(np.mean((r_o ** 2).sum(axis=1))) * blocks.aside_sigma_deg)
        r, J = r[main], J[main]
    per_reading = np.sqrt((r.reshape(-1, 3) ** 2).sum(axis=1))  # sigma units
    pose_of = blocks.pose[blocks.main]
    kept = np.flatnonzero(blocks.main)
    where, target = [blocks.where[i] for i in kept], [blocks.target[i] for i in kept]
    line = blocks.line[blocks.main]
    per_pose = [PoseRMS(meas.pose_ids[k], float(np.sqrt(np.mean(per_reading[pose_of == k] ** 2)) * to_unit))
                for k in range(meas.n_poses)]
    flagged = []
    snooped = snoop_outliers(J, r, pr.config.identification.flag_sigma)
    for j, size_sigma in sorted(snooped.items(), key=lambda kv: -kv[1]):
        flagged.append(FlaggedReading(where=where[j], pose=meas.pose_ids[int(pose_of[j])], target=target[j],
                                      sigma=size_sigma, size=size_sigma * to_unit, line=int(line[j])))
    chi2 = float(r_all @ r_all)
    # The estimated noise scale: s^2 = chi2 / (m - gamma), the evidence's joint maximum (MacKay).
    band = chi2_band(dof)
    residuals = ResidualSummary(unit=blocks.unit, rms=float(np.sqrt(np.mean(per_reading ** 2)) * to_unit),
                                max=float(per_reading.max() * to_unit), chi2=chi2, dof=float(dof),
                                chi2_per_dof=chi2 / max(dof, 1e-12), sigma=float(to_unit), per_pose=per_pose,
                                orientation_rms_deg=orientation_rms,
                                noise_scale=float(np.sqrt(chi2 / dof)) if dof > 0 else None,
                                noise_scale_band=[float(np.sqrt(b)) for b in band] if band else None)
    return residuals, flagged
