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
import functools
import logging
import time
from dataclasses import dataclass, field

import numpy as np

from psu_opt.config import METHODS, Config, Registration
from psu_opt.catalog import FAR_TOLERANCES, REGISTRATION_NAMES
from psu_opt.exceptions import ChainNotClosed, InputError, SingularDesign
from psu_opt.identification.identifiability import Identifiability, analyse
from psu_opt.identification.linear import SVDSystem, tikhonov
from psu_opt.identification.nonlinear import robust_weight, solve_nonlinear
from psu_opt.identification.problem import CalibrationProblem, Evaluation
from psu_opt.identification.records import (FlaggedReading, GrossTest, PoseRMS, ReadingCheck, ResidualSummary,
                                            SolverStatus, Verdict)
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
#: The gross-reading test's family-wise false-alarm rate, over all readings (and, for the per-pose
#: test, over all poses): per reading 1 - (1 - FAMILY_ALPHA)^(1/n) (Sidak).
FAMILY_ALPHA = 0.01
#: The probability at which a reading's minimal detectable bias is found.
MDB_POWER = 0.8
#: Readings whose redundancy (trace(I - J_i C J_i^T) / 3, whitened) is below this cannot be checked:
#: the fit follows them, and a blunder there moves the parameters instead of showing.
UNCHECKABLE_REDUNDANCY = 0.05
#: Directions of a reading's residual covariance with an eigenvalue below this carry no check.
CHECK_EIGEN_FLOOR = 1e-3
#: The robust noise scale (over the stated noise) is held to this range: below, noise-free data
#: would test round-off; above, the residuals are no noise (the chi2 verdict says so).
SCALE_RANGE = (0.1, 10.0)
#: Singular values of J below this fraction of the largest span no direction of the fit.
RANGE_RTOL = 1e-10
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
LINEAR_FAR = FAR_TOLERANCES
#: Past LINEAR_FAR, readings whose residual at the linear estimate is beyond this many times the
#: stated noise (RMS per row) fit no set-up; below it, and within LINEAR_FAR along the directions
#: they determine, the parameter set is what they cannot determine (:func:`_far_estimate`).
LINEAR_FAR_NOISE = 100.0
#: The most parameters a set the readings cannot determine is named by.
FAR_NAMED = 4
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
    #: The gross-reading test of the final fit: the noise scale, thresholds, and each reading's
    #: redundancy and minimal detectable bias (the uncheckable ones named).
    gross_test: GrossTest | None = None
    #: The other tracker stations' registrations as estimated (:class:`StationCorrection`), in
    #: data order; empty for one station.
    stations: list = field(default_factory=list)
    #: (station, readings, RMS per reading in the residual's unit) of every station, the base first;
    #: empty for one station.
    station_rms: list = field(default_factory=list)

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
                **({"gross_test": self.gross_test.to_dict()} if self.gross_test is not None else {}),
                **({"station_fit": {"base": self.model.base_station,
                                 "others": {c.name: c.to_dict() for c in self.stations}}} if self.stations else {}),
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
    is searched for gross readings by :func:`gross_test` (leverage-corrected, against a robust
    two-sided noise scale, one at a time and then pose by pose), those are dropped, and the fit is
    repeated on the rest, for at most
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
    stations = {} if not result.stations else dict(stations=result.model.stations, base_station=result.model.base_station)
    result.model = ManipulatorModel(config, result.model.errors, result.model.std, record=result.record(meas), **stations)
    return result


def _evidence_weight(pr: CalibrationProblem, base: np.ndarray, x: np.ndarray, ev: Evaluation,
                     current: float | None = None):
    """The prior weight of largest evidence for the model linearised at ``x`` (r(x') ~ J x' - b),
    chosen jointly with the noise scale (the data's covariance s^2 times the stated one, see
    :meth:`~psu_opt.identification.linear.SVDSystem.log_evidence_joint`), and which end of the
    search it lies at (None: inside); with ``current``, also how much more evidence (log units) it
    has than ``current``."""
    J = pr.jacobian(_expand(x, base, pr), ev)[:, base] * pr.tol[base]
    b = J @ x - ev.r
    mask = pr.prior_mask(base)
    if mask is None:
        system = SVDSystem(J, b)
    else:
        # The other stations' registrations have a flat prior: marginalised, they leave the
        # evidence of the rest on the readings' part outside their columns' range (m - 6 per station).
        Q = _range_basis(J[:, mask == 0])
        J = J[:, mask == 1]
        J, b = J - Q @ (Q.T @ J), b - Q @ (Q.T @ b)
        system = SVDSystem(J, b, rows=J.shape[0] - Q.shape[1])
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
    own = [n for n in pr.names if n in pr.start.catalog.index]
    sampled = CalibrationProblem(config, sample, [n for n in own if n not in REGISTRATION_NAMES])
    assert sampled.names == own
    H = sampled.linear_jacobian()
    k = len(own)
    # Another station's registration (six entries) is fixed by its readings, three points or more.
    return analyse(H, own, pr.tol[:k], pr.user_scale[:k], config.identification.rank_rtol,
                   pr.gauge_preference).rank + len(pr.names) - k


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


def _far_estimate(pr: CalibrationProblem, names: list[str], A: np.ndarray, b: np.ndarray, lin,
                  limit: float) -> Exception:
    """Why the linear estimate ``lin.x`` of ``A x = b`` (whitened, in tolerances) lies beyond ``limit``
    tolerances: readings that fit no set-up (an :class:`InputError`), or a parameter set the
    readings cannot determine (a :class:`SingularDesign` naming the parameters).

    The readings fit no set-up when the residual they leave at that estimate is beyond
    LINEAR_FAR_NOISE times the stated noise (RMS per row), or when the estimate is beyond ``limit``
    along the directions they determine (the right singular vectors of ``A`` whose sigma is at
    most POOR_FACTOR tolerances, the poorly determined parameters' own test). Otherwise the far
    value lies along the directions the readings hardly see: the set asks of them what they do not
    hold, and the parameters that carry it are named."""
    x = lin.x
    far = int(np.argmax(np.abs(x)))
    bound = pr.config.identification.bound_multiple
    beyond = (f"the linear estimate puts {names[far]} at {abs(x[far]):.3g} tolerances, beyond {limit:g} (and the "
              f"bounds, +/-{bound:g})")
    _, s, Vt = np.linalg.svd(A, full_matrices=False)
    well = s * POOR_FACTOR >= 1.0
    x_well = Vt[well].T @ (Vt[well] @ x)
    rms = lin.residual_norm / np.sqrt(max(len(b), 1))
    if not rms <= LINEAR_FAR_NOISE or not np.max(np.abs(x_well), initial=0.0) <= limit or well.all():
        return InputError(f"{pr.meas.source}: {beyond}: these readings are no errors of this set-up (another "
                          "set-up, a wrong registration, or data that do not follow the poses); no model written")
    poor = np.abs(x - x_well)
    carried = [names[j] for j in np.argsort(-poor, kind="stable")[:FAR_NAMED] if poor[j] >= 0.1 * poor.max()]
    return SingularDesign(f"{pr.meas.source}: these readings cannot determine {', '.join(carried)} in this parameter "
                          f"set: {beyond}, along {int((~well).sum())} of its {len(s)} directions that they hardly see "
                          f"(sigma up to {1.0 / s[-1]:.3g} tolerances); along the others it is within "
                          f"{np.max(np.abs(x_well), initial=0.0):.3g} tolerances, with the readings left at {rms:.3g} "
                          "sigma RMS; identify fewer parameters, or add poses that move them; no "
                          "model written", rank=int(well.sum()), needed=len(s))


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
        raise _far_estimate(pr, idf.base, A0, -ev0.r, lin, limit)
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
        mask = pr.prior_mask(base)
        cov = np.linalg.inv(JtWJ + _prior_matrix(prior, mask, len(base))) if prior else cov_data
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
        if mask is None:
            s2 = np.linalg.eigvalsh(JtWJ)
            dof = pr.m - (float(np.sum(s2 / (s2 + prior))) if prior else len(base))
        else:  # the effective parameters: tr((J^T W J + lambda D)^-1 J^T W J)
            dof = pr.m - (float(np.trace(cov @ JtWJ)) if prior else len(base))
    J_final = A0 if method == "linear" else J
    residuals, flagged, gross = _residual_report(pr, ev.r, dof, J_final)
    scale = residuals.noise_scale if residuals.noise_scale is not None else 1.0
    result = CalibrationResult(config=config, method=method, names=pr.names, identifiability=idf, values=values,
                               std=std, solver=solver, residuals=residuals, flagged=flagged,
                               linearisation_bias=bias, covariance_scaled=cov, poorly_determined=poor,
                               registration_estimate=pr.registration_estimate, std_without_prior=std_alone,
                               std_estimated_scale={nm: scale * v for nm, v in std.items()}, gross_test=gross)
    if pr.stations is None:
        result.model = ManipulatorModel(config, tuple((n, values[n]) for n in idf.base),
                                        tuple((n, std[n]) for n in idf.base))
        return result
    result.stations = station_corrections(pr.stations, values, std)
    result.station_rms = station_rms(pr, ev.r)
    own = [n for n in idf.base if n in pr.start.catalog.index]
    result.model = ManipulatorModel(config, tuple((n, values[n]) for n in own), tuple((n, std[n]) for n in own),
                                    stations=tuple((c.name, c.registration) for c in result.stations),
                                    base_station=pr.stations.base)
    return result


@dataclass(frozen=True)
class StationCorrection:
    """Another station's registration as a fit estimated it: its start (and where that came
    from), the correction (x, y, z mm; a, b, g deg, the ``reg_*`` convention) with its sigma, and
    the registration corrected (the base frame from this station's tracker frame)."""

    name: str
    start: Registration
    started_from: str
    correction: tuple[float, ...]
    std: tuple[float, ...]
    registration: Registration

    def to_dict(self) -> dict:
        return {"started_from": self.started_from, "start": self.start.to_dict(),
                "correction": {n: {"value": v, "std": s} for n, v, s in zip(REGISTRATION_NAMES, self.correction, self.std)},
                "registration": self.registration.to_dict()}


def corrected_registration(start: Registration, correction) -> Registration:
    """The registration ``start`` corrected by (x, y, z mm, a, b, g deg): readings seen through it
    are R_s^T (Rc p + tc - t_s), i.e. p = Rc^T (R_s y + t_s - tc)."""
    from psu_opt.rotation import numeric

    c = np.asarray(correction, dtype=float)
    Rc = numeric.matrix_from_euler_xyz(*np.radians(c[3:]))
    R = Rc.T @ start.rotation_array()
    t = Rc.T @ (start.translation_array() - c[:3])
    return Registration(tuple(map(tuple, R.tolist())), tuple(t.tolist()))


def station_rms(pr: CalibrationProblem, r: np.ndarray) -> list[tuple[str, int, float]]:
    """(station, readings, RMS per reading) of the residual ``r``, the base station first."""
    blocks = pr.blocks
    norm2 = (r.reshape(-1, 3) ** 2).sum(axis=1)[blocks.main] * blocks.sigma ** 2
    of = pr.stations.pose_station[blocks.pose[blocks.main]]
    out = []
    for j, name in enumerate((pr.stations.base,) + pr.stations.names):
        at = of == j - 1
        out.append((name, int(at.sum()), float(np.sqrt(np.mean(norm2[at]))) if at.any() else float("nan")))
    return out


def station_lines(result) -> list[str]:
    """What ``calibrate`` prints of the stations: the base station, each other station's
    correction with its sigma and where it started from, and the RMS per station."""
    if not result.stations:
        return []
    unit = result.residuals.unit
    rms = ", ".join(f"{n} {v:.4g} {unit} ({k} readings)" for n, k, v in result.station_rms)
    out = [f"tracker stations: base {result.model.base_station} (tracker.registration, {result.registration_estimate}); "
           f"RMS per reading by station: {rms}"]
    for c in result.stations:
        v, e = c.correction, c.std
        out.append(f"  station {c.name} (from {c.started_from}): correction x {v[0]:+.4f} ± {e[0]:.2g}, y {v[1]:+.4f} ± "
                   f"{e[1]:.2g}, z {v[2]:+.4f} ± {e[2]:.2g} mm; a {v[3]:+.5f} ± {e[3]:.2g}, b {v[4]:+.5f} ± {e[4]:.2g}, "
                   f"g {v[5]:+.5f} ± {e[5]:.2g} deg (|t| {float(np.linalg.norm(v[:3])):.4g} mm)")
    return out


def station_corrections(stations, values: dict, std: dict) -> list[StationCorrection]:
    """Each other station's correction (catalog units) with its sigma, from a fit's values."""
    from psu_opt.identification.problem import station_parameter

    out = []
    for name, start, source in zip(stations.names, stations.start, stations.started_from):
        keys = [station_parameter(n, name) for n in REGISTRATION_NAMES]
        corr = tuple(float(values[k]) for k in keys)
        out.append(StationCorrection(name, start, source, corr, tuple(float(std.get(k, np.inf)) for k in keys),
                                     corrected_registration(start, corr)))
    return out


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
    residuals, _, _ = _residual_report(pr, ev.r, pr.m - len(base), J)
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
    mask = pr.prior_mask(base)
    weights = _prior_matrix(prior, mask, len(x))
    if mask is None:
        pull, penalty = lambda v: prior * v, lambda v: prior * float(v @ v)
    else:  # the other stations' registrations are not weighed (Problem.prior_mask)
        pull, penalty = lambda v: prior * mask * v, lambda v: prior * float((mask * v) @ v)
    cost = float(ev.r @ ev.r) + penalty(x)
    lam = 0.0
    status, k = "maximum iterations reached", 0
    for k in range(1, max_iter + 1):
        J = pr.jacobian(_expand(x, base, pr), ev)[:, base] * pr.tol[base]
        JtJ, g = J.T @ J + weights, J.T @ ev.r + pull(x)
        while True:
            step = -np.linalg.solve(JtJ + lam * np.diag(np.diag(JtJ)), g)
            trial = pr.evaluate(_expand(x + step, base, pr), z0=ev.z, check=False)
            new_cost = float(trial.r @ trial.r) + penalty(x + step)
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


def _prior_matrix(prior: float, mask: np.ndarray | None, n: int) -> np.ndarray:
    """The tolerance prior's term in the normal equations over ``n`` estimated entries: prior I,
    or prior diag(mask) where the other stations' registrations have none (Problem.prior_mask)."""
    return prior * np.eye(n) if mask is None else np.diag(prior * mask)


def _row_weights(pr: CalibrationProblem, r: np.ndarray, opts) -> np.ndarray:
    s = (r.reshape(-1, 3) ** 2).sum(axis=1)
    return np.repeat(robust_weight(s, opts.robust_loss, opts.robust_scale_sigma), 3)


def _range_basis(J: np.ndarray) -> np.ndarray:
    """An orthonormal basis of J's column space (the directions the fit absorbs)."""
    if J.shape[1] == 0 or J.shape[0] == 0:
        return np.zeros((J.shape[0], 0))
    # QR first, then the SVD of the small R: as exact as J's own SVD, and much cheaper for tall J.
    Q, R = np.linalg.qr(J)
    Ur, sv, _ = np.linalg.svd(R)
    return Q @ Ur[:, sv > RANGE_RTOL * max(sv[0], 1e-300)]


def _block_statistics(U: np.ndarray, e: np.ndarray, groups: list[np.ndarray]):
    """For each group of rows: the redundancy trace(Q) / size, the statistic e^T Q^+ e and its
    degrees of freedom (Q's eigenvalues above CHECK_EIGEN_FLOOR), with Q = I - U_g U_g^T the
    covariance of the least-squares residual e of whitened rows."""
    red, stat, dof = np.zeros(len(groups)), np.zeros(len(groups)), np.zeros(len(groups), dtype=int)
    sizes = np.array([len(g) for g in groups])
    for size in np.unique(sizes):
        at = np.flatnonzero(sizes == size)
        rows = np.array([groups[k] for k in at])  # (g, size)
        Ug = U[rows]  # (g, size, rank)
        Q = np.eye(size) - Ug @ np.swapaxes(Ug, 1, 2)
        lam, V = np.linalg.eigh(Q)
        keep = lam > CHECK_EIGEN_FLOOR
        proj = np.einsum("gij,gi->gj", V, e[rows])
        red[at] = np.clip(lam, 0.0, 1.0).sum(axis=1) / size
        stat[at] = np.sum(np.where(keep, proj ** 2 / np.where(keep, lam, 1.0), 0.0), axis=1)
        dof[at] = keep.sum(axis=1)
    return red, stat, dof


def _noncentrality(threshold: float, dof: int, power: float) -> float:
    """The noncentrality at which a chi2_dof statistic exceeds ``threshold`` with ``power``."""
    # scipy.special's inverse of the noncentral chi2 CDF in its noncentrality (scipy.stats and
    # scipy.optimize cost calibrate 0.6 s of imports, tests/test_startup.py).
    from scipy.special import chndtrinc
    return float(chndtrinc(threshold, dof, 1.0 - power))


@dataclass
class GrossFinding:
    """What :func:`gross_test` found, in whitened (stated-sigma) units: the readings flagged
    {reading: (residual norm against the fit without the flagged, test, statistic, threshold,
    redundancy)}, each reading's redundancy and minimal detectable bias (NaN: cannot be checked),
    and the test's record (:class:`GrossTest`, its unit and per-reading checks left for the caller,
    who knows where each reading is)."""

    flagged: dict[int, tuple[float, str, float, float, float]]
    redundancy: np.ndarray
    mdb_sigma: np.ndarray
    test: GrossTest


def gross_test(J: np.ndarray, r: np.ndarray, main: np.ndarray, pose: np.ndarray,
               flag_sigma: float | None = None, max_share: float = 0.1) -> GrossFinding:
    """Gross readings (3-row blocks of the whitened residual ``r``, Jacobian ``J``) by data snooping.

    ``main`` marks the blocks that are readings to test (the others, the orientations of mixed
    data, constrain the fit but are never rejected on their own), ``pose`` the pose of each block.

    The statistic of reading i is w_i = e_i^T (I - J_i C J_i^T)^+ e_i, with e the least-squares
    residual about the solution and C = (J^T J)^+ the data-alone covariance of the whitened problem:
    I - J_i C J_i^T is the covariance of e_i, so w_i is chi2_3 for a good reading whatever its
    leverage (the prior is left out: it checks no reading). Its redundancy is trace(I - J_i C J_i^T)/3.
    The noise scale s^2 is the median of w_i over its chi2 median, two-sided (a stated sigma too
    large gives s < 1 as too small gives s > 1), held to SCALE_RANGE. A reading is gross when
    w_i / s^2 exceeds the chi2_3 quantile at the Sidak-corrected rate 1 - (1 - FAMILY_ALPHA)^(1/n)
    over the n readings checked (or ``flag_sigma`` squared, where given, and then the per-pose test
    at the same tail probability). The worst is flagged, the
    fit updated without it (linear, about the solution), and the search repeats, up to
    ``max_share`` of the readings. Then all of a pose's remaining readings are tested jointly
    (chi2 with 3 T degrees of freedom, Sidak over the poses), one pose at a time in the same way:
    a pose shifted as a whole, as a mis-joined actuator log does, with each reading below its own
    threshold.

    Readings with redundancy below UNCHECKABLE_REDUNDANCY are not tested: the fit follows them.
    The minimal detectable bias of the others is s sqrt(lambda0 / redundancy) (stated sigma), with
    lambda0 the noncentrality at which the reading test finds a bias with probability MDB_POWER:
    a bias of that size along an average direction of the reading.
    """
    from scipy.special import chdtrc, chdtri  # chi2's survival function and its inverse (not scipy.stats)
    n_block = len(r) // 3
    rows_of = [np.arange(3 * i, 3 * i + 3) for i in range(n_block)]
    readings = np.flatnonzero(main)
    keep = np.ones(n_block, dtype=bool)

    def residual(kept):
        rows = np.repeat(kept, 3)
        U = np.zeros((len(r), 0))
        if rows.any():
            Uk = _range_basis(J[rows])
            U = np.zeros((len(r), Uk.shape[1]))
            U[rows] = Uk
        # The least-squares residual of the kept rows, and the others' prediction errors.
        delta = np.linalg.lstsq(J[rows], r[rows], rcond=None)[0] if rows.any() else np.zeros(J.shape[1])
        return U, r - J @ delta

    U, e = residual(keep)
    red, stat, dof = _block_statistics(U, e, [rows_of[i] for i in readings])
    checkable = red >= UNCHECKABLE_REDUNDANCY
    redundancy = np.full(n_block, np.nan)
    redundancy[readings] = red
    if checkable.any():
        ratio = stat[checkable] / chdtri(np.maximum(dof[checkable], 1), 0.5)
        scale = float(np.sqrt(np.clip(np.median(ratio), SCALE_RANGE[0] ** 2, SCALE_RANGE[1] ** 2)))
    else:
        scale = 1.0
    n_checked = int(checkable.sum())
    alpha = 1.0 - (1.0 - FAMILY_ALPHA) ** (1.0 / max(n_checked, 1))
    threshold_from = "flag_sigma" if flag_sigma is not None else "chi2_3 quantile"

    @functools.lru_cache(maxsize=None)
    def threshold(k):
        return float(flag_sigma) ** 2 if flag_sigma is not None else float(chdtri(max(k, 1), alpha))

    t3 = threshold(3)
    lam0 = _noncentrality(t3, 3, MDB_POWER)
    mdb = np.full(n_block, np.nan)
    mdb[readings[checkable]] = scale * np.sqrt(lam0 / red[checkable])
    tested = np.zeros(n_block, dtype=bool)
    tested[readings[checkable]] = True

    flagged: dict[int, tuple[float, str, float, float, float]] = {}
    found: list[tuple[int, str, float, float]] = []
    for _ in range(max(1, int(max_share * len(readings)))):
        idx = np.flatnonzero(tested & keep)
        if not len(idx):
            break
        red_k, stat_k, dof_k = _block_statistics(U, e, [rows_of[i] for i in idx])
        ok = (red_k >= UNCHECKABLE_REDUNDANCY) & (dof_k > 0)
        thr = np.array([threshold(k) for k in dof_k])
        over = np.where(ok, stat_k / scale ** 2 / thr, -np.inf)
        j = int(np.argmax(over))
        if over[j] <= 1.0:
            break
        keep[idx[j]] = False
        found.append((int(idx[j]), "reading", float(stat_k[j] / scale ** 2), float(thr[j])))
        U, e = residual(keep)
    # The per-pose test on the readings left: all of a pose's readings jointly.
    poses = [p for p in np.unique(pose[readings]) if np.sum(main & (pose == p)) >= 2]
    alpha_pose = 1.0 - (1.0 - FAMILY_ALPHA) ** (1.0 / len(poses)) if poses else None
    if flag_sigma is not None and poses:
        # flag_sigma sets the per-test tail (that of flag_sigma^2 for chi2_3); the poses take the same.
        alpha_pose = float(chdtrc(3, float(flag_sigma) ** 2))
    pose_threshold = functools.lru_cache(maxsize=None)(lambda k: float(chdtri(max(k, 1), alpha_pose)))
    for _ in range(max(1, int(max_share * len(poses)))):
        groups = [(p, np.flatnonzero(main & keep & tested & (pose == p))) for p in poses]
        groups = [(p, g) for p, g in groups if len(g) >= 2]
        if not groups:
            break
        red_p, stat_p, dof_p = _block_statistics(U, e, [np.concatenate([rows_of[i] for i in g]) for _, g in groups])
        thr = np.array([pose_threshold(int(k)) for k in dof_p])
        over = np.where(dof_p > 0, stat_p / scale ** 2 / thr, -np.inf)
        j = int(np.argmax(over))
        if over[j] <= 1.0:
            break
        keep[groups[j][1]] = False
        found += [(int(i), "pose", float(stat_p[j] / scale ** 2), float(thr[j])) for i in groups[j][1]]
        U, e = residual(keep)
    for i, test, st, th in found:
        flagged[i] = (float(np.linalg.norm(e[rows_of[i]])), test, st, th, float(redundancy[i]))
    record = GrossTest(scale=scale, scale_range=SCALE_RANGE, family_alpha=FAMILY_ALPHA, alpha_reading=alpha,
                       threshold_reading=t3, threshold_from=threshold_from, alpha_pose=alpha_pose,
                       poses_tested=len(poses), checked=n_checked, power=MDB_POWER, noncentrality=lam0,
                       uncheckable_below=UNCHECKABLE_REDUNDANCY, unit="")
    return GrossFinding(flagged=flagged, redundancy=redundancy, mdb_sigma=mdb, test=record)


def _residual_report(pr: CalibrationProblem, r: np.ndarray, dof: float,
                     J: np.ndarray) -> tuple[ResidualSummary, list[FlaggedReading], GrossTest]:
    """Residual statistics in user units (mm, or deg for orientation data) and flagged readings.

    The statistics and flags are those of the kind's main blocks; the others (the orientations of
    mixed data, Eq. 35) are summarised apart and never rejected on their own."""
    meas, blocks = pr.meas, pr.blocks
    to_unit = blocks.sigma
    main = np.repeat(blocks.main, 3)
    r_all, J_all = r, J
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
    test = gross_test(J_all, r_all, blocks.main, blocks.pose, pr.config.identification.flag_sigma)
    at = {int(b): j for j, b in enumerate(kept)}
    for b, (size_sigma, how, st, th, red) in sorted(test.flagged.items(), key=lambda kv: -kv[1][0]):
        j = at[b]
        flagged.append(FlaggedReading(where=where[j], pose=meas.pose_ids[int(pose_of[j])], target=target[j],
                                      sigma=size_sigma, size=size_sigma * to_unit, line=int(line[j]), test=how,
                                      statistic=st, threshold=th, redundancy=red))
    checks = [ReadingCheck(where=where[j], line=int(line[j]), redundancy=float(test.redundancy[b]),
                           mdb=None if np.isnan(test.mdb_sigma[b]) else float(test.mdb_sigma[b] * to_unit))
              for j, b in enumerate(kept)]
    gross = dataclasses.replace(test.test, unit=blocks.unit, readings=checks)
    chi2 = float(r_all @ r_all)
    # The estimated noise scale: s^2 = chi2 / (m - gamma), the evidence's joint maximum (MacKay).
    band = chi2_band(dof)
    residuals = ResidualSummary(unit=blocks.unit, rms=float(np.sqrt(np.mean(per_reading ** 2)) * to_unit),
                                max=float(per_reading.max() * to_unit), chi2=chi2, dof=float(dof),
                                chi2_per_dof=chi2 / max(dof, 1e-12), sigma=float(to_unit), per_pose=per_pose,
                                orientation_rms_deg=orientation_rms,
                                noise_scale=float(np.sqrt(chi2 / dof)) if dof > 0 else None,
                                noise_scale_band=[float(np.sqrt(b)) for b in band] if band else None)
    return residuals, flagged, gross
