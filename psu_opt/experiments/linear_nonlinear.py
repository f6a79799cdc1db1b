"""Linear against nonlinear identification at scale: where one-shot linear stops being enough.

A sweep over the error magnitude (multiples of the Table 4 tolerances, with or without mm-scale
home offsets), the tracker noise and the pose count, with seeded repetitions. Each trial draws one
manipulator (every error of the drawn set uniform in +/- scale x its tolerance, home offsets
uniform in +/- ``home_offset_mm``), simulates one campaign on the exact chain, and identifies it by
every method on the same data:

- ``linear``: one-shot Tikhonov with GCV (Eq. 37);
- ``iterated``: Gauss-Newton on the exact chain, no prior;
- ``nonlinear``: the bounded nonlinear fit, no prior;
- ``map``: the bounded nonlinear fit with the tolerance prior (MAP): what ``calibrate --method
  nonlinear`` does with the default ``identification.prior``.

Reports name them by :func:`~psu_opt.identification.records.method_name`, as ``calibrate`` does.

Each records the parameter error in σ units on the identifiable set (RMS of (estimate -
recoverable value) / σ), the held-out geodesic error after compensating the true manipulator (and
the position error of O', in mm, where the mechanism's poses have a position: the hexapod), the
solve time and its status. The home offsets add to each mechanism's actuator zeros
(the mechanism's ``actuator_zero_errors``). A trial whose poses do not all assemble is recorded as a failure. The
trials run on the sweep engine (``run --workers`` / ``--scheduler``), stream, and resume.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import time

import numpy as np

from psu_opt import plots
from psu_opt.config import Config
from psu_opt.mechanisms import build_catalog, mechanism_of, nominal_kinematics
from psu_opt.exceptions import ChainNotClosed, InputError, NumericalFailure
from psu_opt.experiments.calibration import band, band_name, has_paper_values, workspace_angles
from psu_opt.experiments.options import Fail, option
from psu_opt.experiments.report import Report, markdown_table
from psu_opt.experiments.sweep import trial_seed
from psu_opt.identification import identify
from psu_opt.identification.problem import identification_scales
from psu_opt.identification.records import method_name
from psu_opt.measurement import simulate
from psu_opt.manipulator import ManipulatorModel
from psu_opt.validation import compensation_errors

#: method label: (identification method, prior)
METHODS = {"linear": ("linear", "tolerance"), "iterated": ("iterated", "none"),
           "nonlinear": ("nonlinear", "none"), "map": ("nonlinear", "tolerance")}
#: What each label is, as calibrate names its methods ("map" is calibrate's default nonlinear).
LABELS = {m: method_name(method, method != "linear" and prior == "tolerance") for m, (method, prior) in METHODS.items()}
#: The sentence that says so in the report.
NAMES_TEXT = ("Methods: `linear` is the one-shot Tikhonov solve (Eq. 37); `iterated` Gauss-Newton on the exact chain "
              "without a prior; `nonlinear` the bounded nonlinear fit without a prior; `map` the same fit with the "
              "tolerance prior, a MAP estimate: `map` is what `psu-opt calibrate --method nonlinear` does with the "
              "default `identification.prior: tolerance`, and `nonlinear` is that command with `prior: none`.")


@dataclasses.dataclass(frozen=True)
class LinearNonlinearOptions:
    """Options of the ``linear_vs_nonlinear`` experiment; the four lists span the sweep (AXES)."""

    errors_drawn: str = option("paper-26", doc="the errors each trial's manipulator has")
    parameters: str = option("paper-26", doc="the identified parameter set")
    error_scale: tuple[float, ...] = option((0.1, 1.0, 5.0, 20.0), 0.0, 100.0,
                                            "error sizes, in tolerances (uniform in +/- size x tolerance)")
    home_offset_mm: tuple[float, ...] = option((0.0, 3.0), 0.0, 50.0, "home offsets, uniform in +/- this (mm)")
    noise_mm: tuple[float, ...] = option((0.002, 0.015, 0.05), 1e-6, 10.0, "tracker noise σ (mm)")
    poses: tuple[int, ...] = option((20, 54, 200), 1, 1e4, "pose counts")
    repetitions: int = option(2, 1, 1e4, "seeded repetitions per sweep point")
    methods: tuple[str, ...] = option(tuple(METHODS), doc="the methods compared, among " + ", ".join(METHODS))
    validation_poses: int = option(100, 1, 1e5, "held-out poses after compensation")
    linear_factor: float = option(1.5, 1.0, 1e3, "the headline's threshold: linear costs more than this factor "
                                  "in held-out error")
    headline_poses: int = option(54, 1, 1e4, "the pose count of the headline, one of poses")

    def check(self, fail: Fail) -> None:
        unknown = [m for m in self.methods if m not in METHODS]
        if unknown:
            raise fail("methods", f"{unknown[0]!r} is not one of {', '.join(METHODS)}")
        if "linear" not in self.methods or len(self.methods) < 2:
            raise fail("methods", "the comparison needs linear and at least one other method")
        if self.headline_poses not in self.poses:
            raise fail("headline_poses", f"{self.headline_poses} is not among options.poses")


#: The sweep's axes: options of LinearNonlinearOptions, and the coordinates of each trial's key.
AXES = ("error_scale", "home_offset_mm", "noise_mm", "poses")

#: The held-out figures a trial records: (key, what, unit); the position only where the mechanism's
#: poses have one.
ORIENTATION = ("held_out_max_deg", "orientation", "deg")
POSITION = ("held_out_max_mm", "position", "mm")


def home_offset_names(cfg: Config, where: str = "options.home_offset_mm") -> list[str]:
    """The catalog names of the config's actuator zeros (the mechanism's ``actuator_zero_errors``)."""
    mech = mechanism_of(cfg)
    if not mech.actuator_zero_errors:
        raise InputError(f"{where}: no home offsets are known for the {mech.title}; give [0]")
    return list(mech.actuator_zero_errors)


def held_out_figures(cfg: Config) -> list[tuple[str, str, str]]:
    """The held-out figures of the config's mechanism: the orientation, and the position where it has one."""
    return [ORIENTATION, POSITION] if mechanism_of(cfg).has_position else [ORIENTATION]


@dataclasses.dataclass(frozen=True)
class Spec:
    """What every trial shares (picklable: sent once per trial to the workers)."""

    config: Config
    drawn: tuple[str, ...]
    methods: tuple[str, ...]
    ang_v: np.ndarray


def _truth(cfg: Config, drawn, scale: float, home_mm: float, rng) -> dict[str, float]:
    cat = build_catalog(cfg)
    s = scale * identification_scales(cat, list(drawn)) / cat.scales(list(drawn))
    truth = dict(zip(drawn, (s * rng.uniform(-1, 1, len(drawn))).tolist()))
    for name in home_offset_names(cfg):
        truth[name] = truth.get(name, 0.0) + float(rng.uniform(-1, 1) * home_mm)
    return truth


def _method_record(cfg: Config, meas, label: str, truth: dict, truth_model, ang_v) -> dict:
    method, prior = METHODS[label]
    cfg_m = dataclasses.replace(cfg, identification=dataclasses.replace(cfg.identification, prior=prior))
    t0 = time.perf_counter()
    try:
        fit = identify(cfg_m, meas, method)
    except NumericalFailure as exc:
        return {"status": "failed", "detail": f"identification: {str(exc)[:200]}", "seconds": time.perf_counter() - t0}
    seconds = time.perf_counter() - t0
    base = fit.identifiability.base
    rec = fit.identifiability.absorbed_truth(truth)
    z = np.array([(fit.values[b] - rec[b]) / fit.std[b] for b in base if fit.std[b] > 0])
    try:
        held = compensation_errors(truth_model, fit.model, ang_v)
    except NumericalFailure as exc:  # the model's commands take the true machine where it does not assemble
        return {"status": "failed", "detail": f"compensation: {str(exc)[:200]}", "seconds": seconds}
    out = {"status": "converged" if fit.verdict.converged else "not converged", "solver": fit.solver.status,
           "param_error_sigma_rms": float(np.sqrt(np.mean(z ** 2))) if len(z) else float("nan"),
           "held_out_max_deg": held.geodesic_max_deg, "held_out_rms_deg": held.geodesic_rms_deg,
           "seconds": seconds, "rank": len(base)}
    if held.position_mm is not None:
        out.update(held_out_max_mm=float(held.position_mm.max()),
                   held_out_rms_mm=float(np.sqrt(np.mean(held.position_mm ** 2))))
    return out


def trial(item) -> dict:
    """One manipulator, one campaign, every method: the record of trial ``item`` = (spec, coords, seed)."""
    spec, coords, seed = item
    c = dict(coords)
    rng = np.random.default_rng(seed)
    cfg = dataclasses.replace(spec.config, tracker=dataclasses.replace(spec.config.tracker,
                                                                       noise_std_mm=float(c["noise_mm"])))
    truth = _truth(cfg, spec.drawn, c["error_scale"], c["home_offset_mm"], rng)
    truth_model = ManipulatorModel(cfg, tuple(truth.items()), source="truth")
    ang = workspace_angles(cfg, int(c["poses"]), rng)
    try:
        meas = simulate(cfg, nominal_kinematics(cfg).inverse_poses(ang),
                        build_catalog(cfg).vector(truth), rng)
    except ChainNotClosed as exc:  # a pose of this manipulator does not assemble
        return {"status": "failed", "detail": str(exc)[:200], "seed": seed}
    return {"status": "ok", "seed": seed,
            "methods": {m: _method_record(cfg, meas, m, truth, truth_model, spec.ang_v) for m in spec.methods}}


def _trial_cost(item) -> float:
    """An estimate of trial ``item``'s run time, for the sweep's longest-first dispatch: its pose
    count times its method count (the fits and the simulation grow with the poses)."""
    spec, coords, _ = item
    return float(dict(coords)["poses"] * len(spec.methods))


trial.cost = _trial_cost


def _trials(ctx, spec: Spec) -> list:
    opt = ctx.options
    grid = [[(a, v) for v in getattr(opt, a)] for a in AXES]
    out = []
    for point in itertools.product(*grid):
        for rep in range(opt.repetitions):
            key = (*point, ("rep", rep))
            out.append((key, (spec, key, trial_seed(ctx.seed, key))))
    return out


def _cell(records: list[dict], method: str, figure: str) -> tuple[float, float, float, int]:
    """(median, low, high, failures) of a figure over the trials of one sweep point: the band is
    interquartile from QUARTILE_MIN values on, else their range (see :func:`band`)."""
    vals = [r["methods"][method][figure] for r in records
            if r["status"] == "ok" and r["methods"][method]["status"] != "failed"]
    fails = len(records) - len(vals)
    if not vals:
        return (np.nan, np.nan, np.nan, fails)
    v = np.array(vals, dtype=float)
    return (float(np.median(v)), *band(v), fails)


def _grouped(records: dict) -> dict:
    """{(scale, home, noise, poses): [records of its repetitions]}."""
    out: dict = {}
    for key, rec in records.items():
        c = dict((k, v) for k, v in json.loads(key))
        out.setdefault(tuple(c[a] for a in AXES), []).append(rec)
    return out


def _crossover(ctx, groups: dict, figure: str = ORIENTATION[0]) -> dict:
    """Per noise level at N = headline_poses: the smallest error size (per home offset) at which
    linear costs more than linear_factor x the best other method's held-out max ``figure`` (medians)."""
    opt = ctx.options
    others = [m for m in opt.methods if m != "linear"]
    out = {}
    for noise in opt.noise_mm:
        for home in opt.home_offset_mm:
            worse = []
            for scale in sorted(opt.error_scale):
                recs = groups.get((scale, home, noise, opt.headline_poses), [])
                lin = _cell(recs, "linear", figure)[0]
                best = min((_cell(recs, m, figure)[0] for m in others), default=np.nan)
                if np.isfinite(lin) and np.isfinite(best) and lin > opt.linear_factor * best:
                    worse.append(scale)
            out[f"{noise}|{home}"] = min(worse) if worse else None
    return out


def _headline(ctx, cross: dict, error: str = "") -> str:
    """The crossover in words; ``error`` names the held-out error (``position``) where there are several."""
    opt = ctx.options
    parts = []
    for noise in opt.noise_mm:
        for home in opt.home_offset_mm:
            s = cross[f"{noise}|{home}"]
            what = (f"at or below {s:g}x tolerance, the smallest size tried" if s is not None and s == min(opt.error_scale)
                    else f"from {s:g}x tolerance" if s is not None else
                    f"at none of {', '.join(f'{x:g}' for x in sorted(opt.error_scale))}x tolerance")
            parts.append(f"noise {noise:g} mm, home offsets ±{home:g} mm: {what}")
    return (f"at N = {opt.headline_poses}, linear identification costs more than {opt.linear_factor:g}x "
            f"the best of the other methods' ({', '.join(m for m in opt.methods if m != 'linear')}) held-out max "
            f"{error + ' ' if error else ''}error: " + "; ".join(parts))


def _table(ctx, groups: dict, figures=(ORIENTATION,)) -> str:
    opt = ctx.options
    rows = []
    for point in sorted(groups):
        recs = groups[point]
        for m in opt.methods:
            held = []
            for key, _, _ in figures:
                med, lo, hi, fails = _cell(recs, m, key)
                held += [med, f"{lo:.3g}–{hi:.3g}"]
            z = _cell(recs, m, "param_error_sigma_rms")[0]
            t = _cell(recs, m, "seconds")[0]
            rows.append([*point, f"`{m}`: {LABELS[m]}", *held, z, t, f"{fails} of {len(recs)}"])
    header = []
    for _, what, unit in figures:
        header += [f"held-out max ({unit}, median)" if len(figures) == 1 else f"held-out max {what} ({unit}, median)",
                   band_name(opt.repetitions)]
    return markdown_table(["error scale (× tol)", "home offsets (mm)", "noise (mm)", "N", "method", *header,
                           "param. error (σ, RMS)", "time (s)", "failed"], rows, fmt="{:.4g}")


def _figures(ctx, report: Report, groups: dict, figures=(ORIENTATION,)) -> None:
    """Per held-out figure (the orientation; the position too where the mechanism has one): the
    error against error size per noise level and linear's ratio map; then the solve times."""
    opt = ctx.options
    scales = np.array(sorted(opt.error_scale), dtype=float)
    n, home = opt.headline_poses, max(opt.home_offset_mm)
    for key, what, unit in figures:
        # The orientation's files and captions are those of a mechanism without a position.
        tag, name = ("", "") if key == ORIENTATION[0] else (f"_{what}", f"{what} ")
        named = f"{what} " if len(figures) > 1 else ""
        for noise in opt.noise_mm:
            def series(figure, noise=noise):
                return {f"{m}: {LABELS[m]}": tuple(np.array([_cell(groups.get((s, home, noise, n), []), m, figure)[i]
                                                              for s in scales])
                                 for i in range(3)) for m in opt.methods}
            report.figure(f"lvn_{name.strip() or 'error'}_noise{noise:g}.png",
                          f"Held-out max {named}error against error size, noise {noise:g} mm, N = {n}, home offsets "
                          f"±{home:g} mm (median and {band_name(opt.repetitions)})",
                          lambda p, s=series, key=key, label=f"held-out max {named}({unit})": plots.design_curves(
                              p, scales, s(key), label, xlabel="error size (× tolerance)", logx=True))
        ratio = np.array([[_cell(groups.get((s, home, noise, n), []), "linear", key)[0]
                           / min(_cell(groups.get((s, home, noise, n), []), m, key)[0]
                                 for m in opt.methods if m != "linear") for s in scales] for noise in opt.noise_mm])
        level = opt.linear_factor
        contour = (f", the dashed line is the {level:g}x contour" if plots.contour_drawable(ratio, level) else
                   f" (no {level:g}x contour: the grid is smaller than 2 × 2)" if min(ratio.shape) < 2 else
                   f" (no {level:g}x contour: the ratio lies on one side of it everywhere)")
        report.figure(f"lvn_crossover{tag}.png", f"Linear's held-out max {named}over the best other method's (N = {n}, "
                      f"home offsets ±{home:g} mm); the cells outlined are above {level:g}x{contour}",
                      lambda p, ratio=ratio: plots.ratio_map(p, scales, np.array(opt.noise_mm, dtype=float), ratio,
                                                             opt.linear_factor, "error size (× tolerance)",
                                                             "noise (mm)"))
    times = {m: np.array([r["methods"][m]["seconds"] for recs in groups.values() for r in recs
                          if r["status"] == "ok"]) for m in opt.methods}
    report.figure("lvn_time.png", "Solve time per method (all trials)",
                  lambda p: plots.bars(p, [f"{m}: {LABELS[m]}" for m in times], np.array([np.median(t) if len(t) else np.nan
                                                                 for t in times.values()]), "median time (s)"))


def run(ctx) -> Report:
    opt = ctx.options
    cfg = ctx.config
    cfg = dataclasses.replace(cfg, identification=dataclasses.replace(cfg.identification, parameters=opt.parameters),
                              tracker=dataclasses.replace(cfg.tracker, registration_estimate="fixed"))
    drawn = tuple(build_catalog(cfg).subset(opt.errors_drawn, where=f"{ctx.source}: options.errors_drawn"))
    spec = Spec(cfg, drawn, tuple(opt.methods), workspace_angles(cfg, opt.validation_poses, ctx.rng()))
    trials = _trials(ctx, spec)
    records = ctx.trials(trial, trials, "linear vs nonlinear trials")
    groups = _grouped(records)
    report = Report(title=ctx.name)
    failed = sum(r["status"] != "ok" for r in records.values())
    tolerances = "the Table 4 tolerances" if has_paper_values(cfg) else "the tolerances"
    report.text(f"## Set-up\n\n{len(trials)} trials: error sizes {list(opt.error_scale)} × {tolerances} of "
                f"`{opt.errors_drawn}`, home offsets ±{list(opt.home_offset_mm)} mm, noise {list(opt.noise_mm)} mm, "
                f"N = {list(opt.poses)} poses, {opt.repetitions} repetitions each; identified set `{opt.parameters}`, "
                f"the registration known; held-out: {opt.validation_poses} poses after compensation. {failed} trials "
                "had a pose that does not assemble and are counted as failures. Each trial's seed comes from the study "
                "seed and its coordinates.")
    report.text(NAMES_TEXT)
    figures = held_out_figures(cfg)
    crossings = {key: _crossover(ctx, groups, key) for key, _, _ in figures}
    for key, what, _ in figures:
        report.headlines.append(_headline(ctx, crossings[key], what if len(figures) > 1 else ""))
        report.text(f"**Headline.** {report.headlines[-1]}.")
    report.text(_table(ctx, groups, figures))
    _figures(ctx, report, groups, figures)
    # The orientation's crossover is "crossover" for every mechanism; the position's is "crossover_position".
    report.results.update({"crossover": crossings[ORIENTATION[0]],
                           **{f"crossover_{what}": crossings[key] for key, what, _ in figures if key != ORIENTATION[0]},
                           "trials": [{"key": json.loads(key), **rec} for key, rec in records.items()]})
    return report
