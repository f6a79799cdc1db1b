"""Simulated calibration (paper Sec. 5, Table 5, Fig. 10): every method, without and with noise.

The virtual prototype (exact chain with the given errors) is measured at poses spread over the
workspace; each method identifies the parameter set; the report compares the identified values
with what the data can determine: for a dependent parameter nothing, for a base parameter its own
value plus the first-order share of the dependent ones it absorbs.

Any mechanism: the given errors are a file or, with ``errors: tolerance``, drawn tolerance-sized
from the experiment's seed; the paper's Table 5 columns appear where the parameter set has the
paper's names; held-out accuracy has the position error of O' (mm) besides the geodesic
orientation error where the mechanism's poses have a position (the hexapod, with its figure).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from psu_opt import plots
from psu_opt.config import PRIORS, REGISTRATION_ESTIMATES, Config
from psu_opt.catalog import Catalog, load_errors
from psu_opt.mechanisms import build_catalog, mechanism_of, nominal_kinematics, sample_poses
from psu_opt.exceptions import InputError
from psu_opt.experiments.options import Fail, option
from psu_opt.experiments.report import Report, error_panels, fit_status, markdown_table, marked, unconverged_text
from psu_opt.experiments.sweep import trial_seed
from psu_opt.identification import CalibrationResult, identify
from psu_opt.measurement import Measurements, simulate
from psu_opt.manipulator import ManipulatorModel
from psu_opt.validation import PoseErrors, held_out_errors

#: The identification methods the simulated calibration compares.
CALIBRATION_METHODS = ("linear", "iterated", "nonlinear")


def check_registration_estimate(value: str, fail: Fail) -> None:
    """``registration_estimate`` is one of the config's (fixed, translation or full)."""
    if value not in REGISTRATION_ESTIMATES:
        raise fail("registration_estimate", f"expected one of {', '.join(REGISTRATION_ESTIMATES)}, got {value!r}")


@dataclasses.dataclass(frozen=True)
class CalibrationOptions:
    """Options of the ``simulate_calibration`` experiment."""

    errors: str = option("table5_errors.yaml", doc="the given errors (YAML), relative to the experiment, or "
                         "tolerance: each error of the parameter set drawn uniform in ±its tolerance")
    parameters: str = option("paper-26", doc="the identified parameter set")
    poses: int = option(54, 1, 1e4, "poses drawn uniformly over the workspace")
    noise_mm: float = option(0.002, 0.0, 10.0, "tracker noise σ per coordinate (mm)")
    target_sets: tuple[tuple[str, ...], ...] = option((("T1",), ("T1", "T2", "T3")),
                                                      doc="the sets of measured targets, each calibrated")
    methods: tuple[str, ...] = option(CALIBRATION_METHODS, doc="identification methods, among " +
                                      ", ".join(CALIBRATION_METHODS))
    repetitions: int = option(20, 0, 1e4, "noise repetitions of the iterated fit")
    validation_poses: int = option(200, 1, 1e5, "held-out poses")
    registration_estimate: str = option("fixed", doc="the paper's setting: the registration is known; "
                                        "translation or full estimate it")
    prior: str = option("none", doc="the paper's setting: plain least squares; tolerance adds the tolerance prior")

    def check(self, fail: Fail) -> None:
        if not self.methods or any(m not in CALIBRATION_METHODS for m in self.methods):
            raise fail("methods", f"expected a list among {', '.join(CALIBRATION_METHODS)}")
        check_registration_estimate(self.registration_estimate, fail)
        if self.prior not in PRIORS:
            raise fail("prior", f"expected one of {', '.join(PRIORS)}, got {self.prior!r}")


#: Table 5's identified values (no noise, noise), by catalog name.
PAPER_TABLE5 = dict(zip(
    ["dd_1", "dx01_1", "dy01_1", "da01_1", "db01_1", "dl_1", "dz76_1", "dd_2", "dx01_2", "dy01_2", "da01_2",
     "db01_2", "dl_2", "dz76_2", "dd_3", "dx01_3", "dy01_3", "da01_3", "db01_3", "dl_3", "dz76_3", "dh", "dh0",
     "lc_T1_x", "lc_T1_y", "lc_T1_z"],
    [(0.793, 0.763), (0.399, 0.381), (0.304, 0.268), (0.048, 0.048), (0.009, 0.009), (0.994, 0.988),
     (0.200, 0.186), (0.702, 0.672), (0.504, 0.543), (0.203, 0.226), (0.106, 0.106), (0.011, 0.011),
     (1.001, 1.033), (0.298, 0.277), (0.496, 0.481), (0.097, 0.084), (0.205, -0.232), (0.057, 0.057),
     (0.020, 0.021), (0.996, 0.971), (0.401, 0.418), (0.792, 0.815), (0.799, 0.779), (0.502, 0.472),
     (0.592, 0.567), (0.807, 0.821)]))
#: The paper's claim for Table 5: every parameter identified within this relative error.
PAPER_CLAIM = 0.05


#: The fewest values whose band is called interquartile; from fewer, the band is their range.
QUARTILE_MIN = 4


def band(values) -> tuple[float, float]:
    """(low, high) of the band drawn and tabled around a median: the 25th and 75th percentiles of
    QUARTILE_MIN values or more, else the range of the values."""
    v = np.asarray(values, dtype=float)
    if len(v) >= QUARTILE_MIN:
        return float(np.percentile(v, 25)), float(np.percentile(v, 75))
    return float(v.min()), float(v.max())


def band_name(n: int, of: str = "repetitions") -> str:
    """What :func:`band` is for ``n`` values of ``of`` (plural), in words."""
    if n >= QUARTILE_MIN:
        return "interquartile band"
    return f"range of {n} {of}" if n >= 2 else f"no band ({n} of {of})"


def workspace_angles(cfg, n: int, rng) -> np.ndarray:
    """(n, k) poses in internal units (for the 3-PSU&S (n, 3) rad), uniform over the prescribed workspace."""
    return sample_poses(cfg, n, rng)


#: The ``errors`` option's value that draws the given errors rather than reading them from a file.
TOLERANCE_ERRORS = "tolerance"
#: The key of the generator that draws them (from the experiment's seed, not from its stream).
TOLERANCE_ERRORS_KEY = (("errors", TOLERANCE_ERRORS),)


def given_errors(ctx, cat: Catalog, errors: str, parameters: str) -> dict[str, float]:
    """The given errors of an experiment: the file ``errors`` (relative to the experiment), or with
    ``errors: tolerance`` every entry of the set ``parameters`` drawn uniform in ±its tolerance (the
    default scale of its unit where it has none), each entry's unit, from a generator of the
    experiment's seed of its own, so that the experiment's other draws are those of a file."""
    if errors != TOLERANCE_ERRORS:
        return load_errors(ctx.path(errors), cat)
    names = cat.subset(parameters, where=f"{ctx.source}: options.parameters")
    rng = np.random.default_rng(trial_seed(ctx.seed, TOLERANCE_ERRORS_KEY))
    tol = np.array([cat.identification_scale(n) for n in names])
    return dict(zip(names, (tol * rng.uniform(-1.0, 1.0, len(names))).tolist()))


def errors_text(errors: str, n_given: int) -> str:
    """The given errors in words, after "the exact chain with"."""
    if errors == TOLERANCE_ERRORS:
        return f"{n_given} errors drawn uniform in ±their tolerance (seeded)"
    return f"the {n_given} given errors of `{errors}`"


def with_registration_estimate(ctx, cfg: Config) -> Config:
    """``cfg`` with the experiment's ``registration_estimate`` option (fixed, translation or full)."""
    est = ctx.options.registration_estimate
    return dataclasses.replace(cfg, tracker=dataclasses.replace(cfg.tracker, registration_estimate=est))


def _target_sets(ctx, cfg) -> list[list[int]]:
    names = cfg.tracker.target_names
    out = []
    for ts in ctx.options.target_sets:
        if not ts or any(t not in names for t in ts):
            raise InputError(f"{ctx.source}: options.target_sets: each entry must be a non-empty list of "
                             f"targets among {', '.join(names)}, got {list(ts)!r}")
        out.append([names.index(t) for t in ts])
    return out


#: Every fit of one target set, keyed (method, "clean" or "noisy").
Fits = dict[tuple[str, str], CalibrationResult]


@dataclasses.dataclass(frozen=True)
class _Setup:
    """The validated options; ``cfg`` states the simulated tracker noise."""

    cfg: Config
    cat: Catalog
    given: dict[str, float]
    errors_file: str
    parameters: str
    methods: list[str]
    n_poses: int
    noise: float
    sets: list[list[int]]
    repetitions: int
    validation_poses: int
    #: The experiment's seed (each repetition's own seed derives from it and its coordinates), and
    #: the sweep engine's runner of independent trials (``Context.trials``).
    seed: int = 0
    trials: object = None


@dataclasses.dataclass(frozen=True)
class _Data:
    """The simulated campaign: joint values, the true error vector, readings without and with noise."""

    d: np.ndarray
    eps_true: np.ndarray
    clean: Measurements
    noisy: Measurements


def _read_setup(ctx) -> _Setup:
    """Validate the options and load the given errors."""
    cfg, opt = ctx.config, ctx.options
    cat = build_catalog(cfg)
    given = given_errors(ctx, cat, opt.errors, opt.parameters)
    sets = _target_sets(ctx, cfg)
    cfg = with_registration_estimate(ctx, cfg)
    cfg = dataclasses.replace(cfg, identification=dataclasses.replace(cfg.identification, prior=opt.prior))
    if opt.noise_mm > 0:
        # The identification weighs readings by the stated tracker noise; state the simulated one.
        cfg = dataclasses.replace(cfg, tracker=dataclasses.replace(cfg.tracker, noise_std_mm=opt.noise_mm))
    return _Setup(cfg, cat, given, opt.errors, opt.parameters, list(opt.methods), opt.poses, opt.noise_mm, sets,
                  opt.repetitions, opt.validation_poses, ctx.seed, ctx.trials)


def _simulate(setup: _Setup, rng) -> _Data:
    """Measure the virtual prototype at poses spread over the workspace, without and with noise."""
    kin = nominal_kinematics(setup.cfg)
    eps_true = setup.cat.vector(setup.given)
    d = kin.inverse_poses(workspace_angles(setup.cfg, setup.n_poses, rng))
    clean = simulate(setup.cfg, d, eps_true, rng, noise_std_mm=0.0)
    noisy = simulate(setup.cfg, d, eps_true, rng, noise_std_mm=setup.noise)
    return _Data(d, eps_true, clean, noisy)


def _setup_text(setup: _Setup) -> str:
    return (f"## Set-up\n\n{setup.n_poses} poses drawn uniformly over the workspace, the exact chain with "
            f"{errors_text(setup.errors_file, len(setup.given))} as the manipulator, tracker noise σ = "
            f"{setup.noise} mm per coordinate. Parameter set `{setup.parameters}`, tracker registration "
            f"`{setup.cfg.tracker.registration_estimate}`, prior `{setup.cfg.identification.prior}`. Relative errors "
            "are against the "
            "*recoverable* value: a base parameter's own value plus the first-order share of the dependent "
            "parameters it absorbs (see the identifiability statements).")


def _fit_methods(setup: _Setup, clean: Measurements, noisy: Measurements, tick) -> Fits:
    """Every method on the noise-free and on the noisy readings."""
    fits = {}
    for m in setup.methods:
        fits[(m, "clean")] = identify(setup.cfg, clean, m, setup.parameters)
        tick()
        fits[(m, "noisy")] = identify(setup.cfg, noisy, m, setup.parameters)
        tick()
    return fits


def _identifiability_text(tnames: list[str], ref: CalibrationResult) -> str:
    idf = ref.identifiability
    section = [f"## Targets {', '.join(tnames)}",
               f"Identifiable: **{idf.rank} of {len(ref.names)}** parameters (condition number "
               f"{idf.condition_number:.3g} of the tolerance-scaled H)."]
    section += [f"- {s}" for s in idf.describe()] or ["- every parameter of the set is identifiable"]
    return "\n".join(section)


#: The machine of the paper's Table 5 (the config's ``mechanism:``).
PAPER_MECHANISM = "psu_s"


def has_paper_values(cfg: Config) -> bool:
    """Whether the paper's Table 5 speaks to a config's calibration: it is the paper's machine's."""
    return mechanism_of(cfg).name == PAPER_MECHANISM


def _value_row(setup: _Setup, fits: Fits, name: str, truth: dict[str, float], paper_columns: bool = True) -> list:
    """One parameter: given, recoverable and (``paper_columns``) the paper's values, then each method's."""
    paper = PAPER_TABLE5.get(name, ("—", "—")) if paper_columns else ()
    row = [setup.cat.entry(name).symbol, setup.given.get(name, 0.0), truth.get(name, "not identifiable"), *paper]
    for m in setup.methods:
        clean, noisy = fits[(m, "clean")], fits[(m, "noisy")]
        # A fit that rejected readings may have fixed another member of a dependent group.
        if name in truth and name in clean.std and name in noisy.std:
            a, b = clean.values[name], noisy.values[name]
            rel = abs(b - truth[name]) / abs(truth[name]) if truth[name] else float("nan")
            row += [a, b, rel, noisy.std[name]]
        else:
            row += ["fixed 0", "fixed 0", "—", "—"]
    return row


def _values_table(setup: _Setup, fits: Fits, ref: CalibrationResult, truth: dict[str, float]) -> str:
    paper = has_paper_values(setup.cfg)
    header = ["error", "given", "recoverable"] + (["paper no noise", "paper noise"] if paper else [])
    for m in setup.methods:
        header += [f"{m} no noise", f"{m} noise", f"{m} rel. err.", f"{m} σ"]
    rows = [_value_row(setup, fits, name, truth, paper) for name in ref.names]
    return markdown_table(header, rows, fmt="{:.4g}")


def _paper_bias_text(ref: CalibrationResult, given: dict[str, float], fits: Fits, truth: dict[str, float]) -> str:
    """How far the paper's noise-free column is from the given values, and ours from the recoverable ones."""
    dev = [abs(PAPER_TABLE5[n][0] - given[n]) / abs(given[n]) for n in ref.names if n in PAPER_TABLE5 and given.get(n)]
    ours = {m: max((abs(f.values[n] - truth[n]) / abs(truth[n]) for n in truth if truth[n] and n in f.std), default=0.0)
            for (m, c), f in fits.items() if c == "clean"}
    noisy = [(n, (PAPER_TABLE5[n][1] - given[n]) / given[n]) for n in ref.names if n in PAPER_TABLE5 and given.get(n)]
    flips = [n for n, v in noisy if v < -1]  # identified with the opposite sign
    beyond = [v for n, v in noisy if abs(v) > 0.05 and n not in flips]
    noise_text = (f" Its noise column has {len(beyond)} of {len(noisy)} values more than 5% from the given ones (up to "
                  f"{max((abs(v) for v in beyond), default=0):.0%})" + (f", besides {len(flips)} with the sign flipped"
                                                                          if flips else "") +
                  (", so its own 'within 5%' does not hold for it." if beyond or flips else "."))
    return (f"The paper's noise-free column deviates from the given values by up to {max(dev, default=0):.0%} "
            f"(mean {float(np.mean(dev)) if dev else 0.0:.1%}).{noise_text} Here, on noise-free data, the largest relative "
            "error against the recoverable values is " + ", ".join(f"{v:.2g} ({m})" for m, v in ours.items()) +
            ". The paper reports Δh0 and Δl_c,z of a single point separately, which its data cannot separate "
            "(above).")


def _methods_text(methods: list[str], fits: Fits, truth: dict[str, float]) -> str:
    """Solver and residual figures per method, noise case, and the noise-free worst error."""
    rows = []
    for m in methods:
        f = fits[(m, "noisy")]
        worst = max((abs(fits[(m, "clean")].values[n] - truth[n]) for n in truth), default=0.0)
        rows.append([marked(m, f), f.solver.status, f.solver.iterations, f.solver.seconds, f.residuals.rms,
                     f.residuals.chi2_per_dof, worst])
    note = unconverged_text({f"{m} ({c})": f for (m, c), f in fits.items()})
    return ("Methods on this data set (noise case; the last column is the noise-free worst error):\n\n" +
            markdown_table(["method", "status", "iterations", "time (s)", "residual RMS (mm)", "χ²/dof",
                            "worst |error| no noise"], rows, fmt="{:.3g}") + (f"\n\n{note}" if note else ""))


def repetition(item) -> dict:
    """One noise repetition (a sweep-engine trial): fresh noise at the same poses, the iterated fit."""
    cfg, d, eps_true, noise, idx, parameters, base, seed = item
    m_r = simulate(cfg, d, eps_true, np.random.default_rng(seed), noise_std_mm=noise).with_targets(idx)
    fit = identify(cfg, m_r, "iterated", parameters)
    return {"converged": bool(fit.verdict.converged), "values": [fit.values[n] for n in base]}


def _repeat_fits(setup: _Setup, data: _Data, idx: list[int], base: list[str], rng, tick) -> list[list[float]]:
    """The iterated fit's base-parameter values over fresh noise draws at the same poses, on the
    sweep engine; each repetition's seed comes from the experiment's seed, the target set and its
    number (not from the experiment's stream)."""
    targets = ",".join(setup.cfg.tracker.target_names[i] for i in idx)
    trials = []
    for r in range(setup.repetitions):
        key = (("targets", targets), ("repetition", r))
        trials.append((key, (setup.cfg, data.d, data.eps_true, setup.noise, idx, setup.parameters, base,
                             trial_seed(setup.seed, key))))
    runner = setup.trials or (lambda fn, items, desc: {k: fn(p) for k, p in items})
    out = runner(repetition, trials, "noise repetitions")
    for _ in trials:
        tick()
    # A repetition that did not converge says nothing about the spread of converged fits.
    return [rec["values"] for rec in out.values() if rec["converged"]]


def _repetition_stats(setup: _Setup, reps: list[list[float]], ref: CalibrationResult,
                      truth: dict[str, float]) -> tuple[dict, str | None]:
    """The spread of the repeated fits against the stated σ, and the paper's 5% claim for the
    paper's machine (:func:`has_paper_values`): (results, text)."""
    if not reps:
        return {}, None
    if len(reps) < 2:  # one fit has no spread (a standard deviation of one value is NaN, with warnings)
        return ({"converged_repetitions": len(reps), "repetitions": setup.repetitions},
                f"One noise repetition converged (of {setup.repetitions}): no spread to set against the stated σ; "
                "two or more are needed.")
    base = ref.identifiability.base
    reps_a = np.array(reps)
    tv = np.array([truth[n] for n in base])
    sd = np.array([ref.std[n] for n in base])
    within = np.mean(np.abs(reps_a - tv) <= PAPER_CLAIM * np.abs(tv), axis=0)
    emp = reps_a.std(axis=0, ddof=1)
    stats = {"within_5pct_share": dict(zip(base, within.tolist())),
             "empirical_std": dict(zip(base, emp.tolist())), "stated_std": dict(zip(base, sd.tolist())),
             "converged_repetitions": len(reps), "repetitions": setup.repetitions}
    left_out = setup.repetitions - len(reps)
    if not has_paper_values(setup.cfg):
        return stats, (f"Over {len(reps)} noise repetitions (iterated method; each repetition's noise seeded from the "
                       "experiment's seed, the target set and the repetition's number, so that `run --workers` gives "
                       "the same" + (f"; {left_out} that did not converge left out" if left_out else "") +
                       f"): empirical/stated σ ratio {np.min(emp / sd):.2f}–{np.max(emp / sd):.2f} over the "
                       f"{len(tv)} identifiable parameters (median {np.median(emp / sd):.2f}).")
    hard = [setup.cat.entry(n).symbol for n, s, t in zip(base, sd, tv) if s > PAPER_CLAIM * abs(t) / 2]
    text = (f"Over {len(reps)} noise repetitions (iterated method; each repetition's noise seeded from the "
            "experiment's seed, the target set and the repetition's number, so that `run --workers` gives the same"
            + (f"; {left_out} that did not converge left out" if left_out else "") + "): empirical/stated σ ratio "
            f"{np.min(emp / sd):.2f}–{np.max(emp / sd):.2f}; {np.sum(within == 1.0)} of {len(tv)} "
            f"identifiable parameters were within {PAPER_CLAIM:.0%} in every repetition. "
            + (f"For {', '.join(hard)} the stated σ exceeds 2.5% of the value, so no identification at "
               f"σ = {setup.noise} mm can promise them within 5%; the paper's 'all within 5%' can only "
               "refer to the identifiable combinations and to a lucky draw for these."
               if hard else "Every identifiable parameter has σ below 2.5% of its value, so the "
               "5% claim is consistent with the noise for the identifiable combinations."))
    return stats, text


def _validate(setup: _Setup, fits: Fits, ang_v: np.ndarray) -> tuple[dict[str, PoseErrors], dict[str, PoseErrors]]:
    """The true manipulator commanded by each model at ``ang_v``: (fitted-frame, platform-frame) errors."""
    models = {"nominal model": ManipulatorModel.nominal(setup.cfg)}
    models.update({f"calibrated, {m}": fits[(m, "noisy")].model for m in setup.methods})
    truth_model = ManipulatorModel(setup.cfg, tuple(setup.given.items()), source="truth")
    both = {name: held_out_errors(truth_model, man, ang_v) for name, man in models.items()}
    return {name: e[0] for name, e in both.items()}, {name: e[1] for name, e in both.items()}


def _has_position(errors: dict[str, PoseErrors]) -> bool:
    return all(e.position_mm is not None for e in errors.values())


def _position_max(e: PoseErrors) -> float:
    return float(e.position_mm.max())


def _position_rms(e: PoseErrors) -> float:
    return float(np.sqrt(np.mean(e.position_mm ** 2)))


def _validation_text(fitted: dict[str, PoseErrors], plat: dict[str, PoseErrors], n_poses: int,
                     one_target: bool) -> str:
    if _has_position(fitted) and _has_position(plat):
        rows = [[name, _position_max(e), _position_rms(e), e.geodesic_max_deg, e.geodesic_rms_deg,
                 _position_max(plat[name]), _position_rms(plat[name]), plat[name].geodesic_max_deg,
                 plat[name].geodesic_rms_deg] for name, e in fitted.items()]
        return (f"Held-out accuracy at {n_poses} new workspace poses, commanding the true manipulator with each "
                "model: the position error of the origin O' (mm) and the geodesic orientation error (deg) of the "
                "frame fitted to all datum targets (what the tracker reports), and of the platform frame itself "
                "(the mechanism, against the platform pose the model aimed for):\n\n" +
                markdown_table(["commands from", "fitted frame position max (mm)", "position RMS (mm)",
                                "orientation max (deg)", "orientation RMS (deg)", "platform position max (mm)",
                                "position RMS (mm)", "orientation max (deg)", "orientation RMS (deg)"], rows,
                               fmt="{:.3g}"))
    rows = [[name, e.geodesic_max_deg, e.geodesic_rms_deg, plat[name].geodesic_max_deg, plat[name].geodesic_rms_deg]
            for name, e in fitted.items()]
    return (f"Held-out accuracy at {n_poses} new workspace poses, commanding the true manipulator "
            "with each model. Geodesic orientation error in degrees, of the frame fitted to all datum "
            "targets (what the tracker reports) and of the platform frame itself "
            "(the mechanism, against the platform orientation the model aimed for):\n\n" +
            markdown_table(["commands from", "fitted frame max", "fitted frame RMS", "platform max",
                            "platform RMS"], rows, fmt="{:.3g}") +
            ("\n\nWith one measured point, that point's offset along w is not identifiable, and it tilts "
             "the frame fitted to all targets; the platform itself is still calibrated."
             if one_target else ""))


def _deviations(setup: _Setup, fits: Fits, ref: CalibrationResult, truth: dict[str, float]) -> dict:
    """One case of Fig. 10: identified minus recoverable per base parameter, with the fit's σ."""
    base = [n for n in ref.names if n in truth]
    series = {f"{m}, no noise": ([fits[(m, "clean")].values[n] - truth[n] for n in base], None)
              for m in setup.methods}
    m = setup.methods[-1]
    series[f"{m}, noise (±σ)"] = ([fits[(m, "noisy")].values[n] - truth[n] for n in base],
                                 [fits[(m, "noisy")].std[n] for n in base])
    return {"labels": [setup.cat.entry(n).symbol for n in base], "series": series,
            "units": {setup.cat.entry(n).symbol: setup.cat.entry(n).unit for n in base}}


def _identified_figure(report: Report, cases: dict[str, dict]) -> None:
    """Fig. 10: the deviations of every target set, per unit, with σ bars."""
    unit_of = {lab: u for c in cases.values() for lab, u in c["units"].items()}
    report.figure("fig10_identified.png", "Identified minus recoverable errors, per unit, with ±σ of the noisy fit "
                  "(Fig. 10 as deviations; " + "; ".join(cases) + ")",
                  lambda p: plots.identified_deviations(p, cases, unit_of))


def _target_set_results(tnames: list[str], ref: CalibrationResult, truth: dict[str, float], fits: Fits,
                        stats: dict, fitted: dict[str, PoseErrors], plat: dict[str, PoseErrors]) -> dict:
    return {
        "targets": tnames, "identifiability": ref.identifiability.to_dict(), "recoverable": truth,
        "fits": {f"{m}/{c}": {"values": f.values, "std": f.std, "solver": f.solver.to_dict(),
                              "residuals": f.residuals.to_dict(per_pose=False), "verdict": fit_status(f)}
                 for (m, c), f in fits.items()},
        "repetitions": stats,
        "validation": {"fitted_frame": {n: e.summary() for n, e in fitted.items()},
                       "platform_frame": {n: e.summary() for n, e in plat.items()}},
    }


def _calibrate_targets(report: Report, setup: _Setup, data: _Data, idx: list[int], first: bool, rng,
                       tick) -> dict:
    """Fit, repeat, validate and tabulate one set of measured targets; returns its results entry
    (with its Fig. 10 deviations under ``_deviations``, taken out for the figure)."""
    tnames = [setup.cfg.tracker.target_names[i] for i in idx]
    fits = _fit_methods(setup, data.clean.with_targets(idx), data.noisy.with_targets(idx), tick)
    ref = fits[(setup.methods[-1], "noisy")]
    truth = ref.identifiability.absorbed_truth(setup.given)
    report.text(_identifiability_text(tnames, ref))
    report.text(_values_table(setup, fits, ref, truth))
    if first and has_paper_values(setup.cfg):
        report.text(_paper_bias_text(ref, setup.given, fits, truth))
    report.text(_methods_text(setup.methods, fits, truth))
    # Repetitions: the spread of the identified values against the stated sigma, and the 5% claim.
    reps = _repeat_fits(setup, data, idx, ref.identifiability.base, rng, tick)
    stats, rep_text = _repetition_stats(setup, reps, ref, truth)
    if rep_text is not None:
        report.text(rep_text)
    # Held-out validation: the manipulator commanded by each model.
    ang_v = workspace_angles(setup.cfg, setup.validation_poses, rng)
    fitted, plat = _validate(setup, fits, ang_v)
    report.text(_validation_text(fitted, plat, len(ang_v), one_target=len(idx) == 1))
    if _has_position(fitted):
        # A mechanism with a position: its held-out errors per pose, position and orientation (the
        # 3-PSU&S's part stays the paper's Table 5 form; its Fig. 13 is the compensation part's).
        mech = mechanism_of(setup.cfg)
        name = "targets_" + "".join(tnames)
        report.figure(f"held_out_{name}.png", f"Held-out errors per pose, targets {', '.join(tnames)}: commands from "
                      "each model, errors of the frame fitted to the targets",
                      lambda p, f=fitted: plots.error_curves(p, [str(k + 1) for k in range(len(ang_v))],
                                                             error_panels(mech, f)))
    out = _target_set_results(tnames, ref, truth, fits, stats, fitted, plat)
    out["_deviations"] = _deviations(setup, fits, ref, truth)
    return out


def _position_headline(ts: dict) -> str:
    """The headline of a target set whose held-out errors have a position: before and after, each method."""
    v = ts["validation"]["fitted_frame"]
    after = "; ".join(f"{k.removeprefix('calibrated, ')} {e['position_max_mm']:.3g} mm, {e['geodesic_max_deg']:.3g} deg"
                      for k, e in v.items() if k != "nominal model")
    nominal = v["nominal model"]
    return (f"targets {', '.join(ts['targets'])}: rank {ts['identifiability']['rank']}; held-out max position and "
            f"orientation error {nominal['position_max_mm']:.3g} mm, {nominal['geodesic_max_deg']:.3g} deg nominal; "
            f"after calibration {after}")


def run(ctx) -> Report:
    setup = _read_setup(ctx)
    rng = ctx.rng()
    data = _simulate(setup, rng)
    report = Report(title=ctx.name)
    report.text(_setup_text(setup))
    tick, close = ctx.progress_bar(len(setup.sets) * (2 * len(setup.methods) + setup.repetitions), "calibrations")
    target_sets = [_calibrate_targets(report, setup, data, idx, k == 0, rng, tick) for k, idx in enumerate(setup.sets)]
    close()
    _identified_figure(report, {f"targets {', '.join(ts['targets'])}": ts.pop("_deviations") for ts in target_sets})
    report.results.update({"given": setup.given, "target_sets": target_sets})
    for ts in target_sets:
        v = ts["validation"]["fitted_frame"]
        if all("position_max_mm" in e for e in v.values()):
            report.headlines.append(_position_headline(ts))
            continue
        best = min((k for k in v if k != "nominal model"), key=lambda k: v[k]["geodesic_max_deg"])
        report.headlines.append(f"targets {', '.join(ts['targets'])}: rank {ts['identifiability']['rank']}; held-out "
                                f"max {v['nominal model']['geodesic_max_deg']:.3g} deg nominal, "
                                f"{v[best]['geodesic_max_deg']:.3g} deg {best}")
    return report
