"""Compensation and validation (paper Sec. 6, Tables 6-7, Fig. 13).

Two kinds:

- ``compensation``: a simulated manipulator (the exact chain with errors of several tolerances)
  is calibrated from noisy target readings and then commanded at held-out poses, by the nominal
  model and by the calibrated one; before/after tables in the form of Tables 6-7.
- ``paper_data``: the paper's Table 6 measurements. The model is identified from the *before*
  orientations (joint values from the nominal inverse at the commanded angles) and judged by
  leave-one-pose-out prediction, next to the residual the paper's own calibration left.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from psu_opt import plots
from psu_opt.compensation import commands
from psu_opt.config import Config
from psu_opt.catalog import Catalog
from psu_opt.mechanisms import build_catalog, mechanism_of, nominal_kinematics
from psu_opt.experiments.calibration import workspace_angles
from psu_opt.summaries import calibration_lines
from psu_opt.experiments.options import Fail, option
from psu_opt.experiments.report import Report, error_panels, fit_status, markdown_table, pose_view, unconverged_text
from psu_opt.identification import CalibrationResult, identify
from psu_opt.identification.problem import identification_scales
from psu_opt.identification.records import readings_of
from psu_opt.io import read_header, read_table
from psu_opt.rotation import angles_deg_for_output, numeric
from psu_opt.measurement import Measurements, OrientationMeasurements, read_measurements, simulate
from psu_opt.manipulator import ManipulatorModel
from psu_opt.validation import (CrossValidation, PoseErrors, compensation_errors, leave_one_out, measured_rotations,
                                pose_errors, rule_text)
from psu_opt.exceptions import InputError
from psu_opt.experiments.selection import FIT_FAILURES, failure_reason, nested_selection
from psu_opt.experiments.selection_report import best_row, failures_text, nested_results


@dataclasses.dataclass(frozen=True)
class CompensationOptions:
    """Options of the ``compensation`` experiment (a simulated manipulator)."""

    poses: int = option(54, 1, 1e4, "calibration poses drawn over the workspace")
    noise_mm: float = option(0.015, 0.0, 10.0, "tracker noise σ per coordinate (mm)")
    error_set: str = option("paper-18-types", doc="the errors the simulated manipulator has")
    error_scale: float = option(3.0, 0.0, 100.0, "each error 50-100% of this many tolerances, random signs")
    parameters: str = option("full", doc="the identified parameter set")
    method: str = option("nonlinear", doc="the identification method")
    validation_poses: int = option(200, 1, 1e5, "held-out poses")
    table_poses: int = option(12, 0, 1e4, "held-out poses shown in the Table 6 form")


@dataclasses.dataclass(frozen=True)
class PaperDataOptions:
    """Options of the ``paper_data`` experiment (measured orientations, e.g. the paper's Table 6)."""

    data: str = option("paper_table6.csv", doc="the measurement file, relative to the experiment")
    compare: tuple[tuple[str, ...], ...] = option((), doc="other parameter sets, judged by leave-one-pose-out",
                                                  expected="each entry must be a list of catalog names")
    nested: bool = option(False, doc="choose among the compare sets by nested leave-one-pose-out "
                          "(inner selects, outer scores)")

    def check(self, fail: Fail) -> None:
        if any(not names for names in self.compare):
            raise fail("compare", "each entry must be a list of catalog names")
        if self.nested and not self.compare:
            raise fail("nested", "needs the parameter sets to choose from in options.compare")


#: Identified values beyond this many identification scales are called effective in the report.
EFFECTIVE_FACTOR = 5.0
#: Table 7 of the paper: maximum deviation after its calibration, deg.
PAPER_TABLE7_AFTER = {"dpsi": 0.5374, "dtheta": 0.1034, "dphi": 0.1928}
PAPER_TABLE7_BEFORE = {"dpsi": 1.9749, "dtheta": 0.2351, "dphi": 1.7481}
#: The paper's claim: "the orientation accuracy is improved by at least 53.4%".
PAPER_IMPROVEMENT_CLAIM = 0.534


def _summary_rows(named: dict[str, PoseErrors], defined: np.ndarray | None = None) -> list[list]:
    """Table 7 rows; with ``defined`` (the mechanism's coordinate_defined at the poses), Δψ where it is defined only."""
    rows = []
    for name, e in named.items():
        mx, rms = e.table(defined)
        rows.append([name, *mx.tolist(), *rms.tolist(), e.geodesic_max_deg, e.geodesic_rms_deg])
    return rows


SUMMARY_HEADER = ["", "max |Δψ|", "max |Δθ|", "max |Δφ|", "RMS Δψ", "RMS Δθ", "RMS Δφ", "max geodesic",
                  "RMS geodesic"]


@dataclasses.dataclass(frozen=True)
class _HeldOut:
    """Errors at held-out poses ``angles`` of the true manipulator, commanded by the nominal model
    (before), the calibrated one (after) and the true errors (an exactness check)."""

    angles: np.ndarray
    before: PoseErrors
    after: PoseErrors
    exact: PoseErrors
    mech: object

    @property
    def defined(self) -> np.ndarray:
        """Where each coordinate's error means something at the held-out poses (for the 3-PSU&S Δψ at
        a tilt of 5° or more; :meth:`~psu_opt.mechanisms.interface.Mechanism.coordinate_defined`)."""
        return self.mech.coordinate_defined(self.angles)

    @property
    def improvement(self) -> float:
        """How many times smaller the maximum geodesic error is after calibration."""
        return self.before.geodesic_max_deg / self.after.geodesic_max_deg


def _draw_truth(ctx, cat: Catalog, rng) -> dict[str, float]:
    """The simulated manipulator's errors: 50-100% of error_scale x each tolerance, random signs."""
    opt = ctx.options
    names = cat.subset(opt.error_set, where=f"{ctx.source}: options.error_set")
    scale = opt.error_scale * identification_scales(cat, names) / cat.scales(names)
    return dict(zip(names, (scale * rng.choice([-1.0, 1.0], len(names)) * rng.uniform(0.5, 1.0, len(names))).tolist()))


def _calibrate_simulated(ctx, cat: Catalog, truth: dict[str, float], rng) -> tuple[Measurements, CalibrationResult]:
    """Measure the simulated manipulator at workspace poses and identify it: (readings, fit)."""
    cfg, opt = ctx.config, ctx.options
    kin = nominal_kinematics(cfg)
    d = kin.inverse_poses(workspace_angles(cfg, opt.poses, rng))
    meas = simulate(cfg, d, cat.vector(truth), rng, noise_std_mm=opt.noise_mm)
    return meas, identify(cfg, meas, opt.method, opt.parameters)


def _validate_simulated(cfg: Config, truth: dict[str, float], model: ManipulatorModel,
                        ang: np.ndarray) -> _HeldOut:
    """Command the true manipulator at ``ang`` by each model."""
    truth_model = ManipulatorModel(cfg, tuple(truth.items()), source="truth")
    before = compensation_errors(truth_model, ManipulatorModel.nominal(cfg), ang)
    after = compensation_errors(truth_model, model, ang)
    exact = compensation_errors(truth_model, truth_model, ang)
    return _HeldOut(ang, before, after, exact, mechanism_of(cfg))


def _simulated_setup_text(ctx, truth: dict[str, float], meas: Measurements, fit: CalibrationResult,
                          held: _HeldOut) -> str:
    cfg, opt = ctx.config, ctx.options
    return (f"## Set-up\n\nThe manipulator: the exact chain with every `{opt.error_set}` error at "
            f"{opt.error_scale:g}× its tolerance (random signs, 50–100% of that), {len(truth)} errors. "
            f"Calibrated by `{opt.method}` on the `{opt.parameters}` set from {meas.n_poses} poses × "
            f"{cfg.tracker.targets_array().shape[0]} targets, tracker noise {opt.noise_mm} mm; validated at "
            f"{len(held.angles)} held-out workspace poses by commanding the true manipulator.\n\n"
            + "\n".join(calibration_lines(fit)[:2] + [f"WARNING: {w}" for w in fit.verdict.warnings]) +
            f"\n\nMaximum geodesic error: **{held.before.geodesic_max_deg:.4f}° before, "
            f"{held.after.geodesic_max_deg:.5f}° after** ({held.improvement:.0f}× smaller). Commanding with the "
            f"true errors (an exactness check of the compensation solve) leaves {held.exact.geodesic_max_deg:.2e}°.")


def _table7_form(held: _HeldOut) -> str:
    seen, rule = held.defined, held.mech.coordinate_rules["dpsi"]
    header = [h.replace("Δψ", f"Δψ ({rule.caption})") for h in SUMMARY_HEADER]
    return (f"Table 7 form, over the held-out poses (deg). {rule_text(held.mech, seen)}: below it ψ and φ turn about "
            "nearly the same axis and only "
            "their sum is well defined, so a Δψ there says nothing about the error (the geodesic does).\n\n" +
            markdown_table(header, _summary_rows({"before (nominal model)": held.before,
                                                  "after (calibrated model)": held.after}, seen), fmt="{:.4g}"))


def _table6_form(held: _HeldOut, k: int) -> str:
    """The first ``k`` held-out poses: commanded, and reached with nominal and calibrated commands."""
    ang_deg = angles_deg_for_output(held.angles[:k])
    reach_b, reach_a = (angles_deg_for_output(numeric.angles_from_matrix(e.reached[:k])) for e in (held.before, held.after))
    rows = [[j + 1, *ang_deg[j], *reach_b[j], *reach_a[j]] for j in range(k)]
    return (f"Table 6 form, the first {k} held-out poses (deg): commanded, measured before (nominal commands), "
            "measured after (calibrated commands):\n\n" +
            markdown_table(["pose", "ψ cmd", "θ cmd", "φ cmd", "ψ before", "θ before", "φ before", "ψ after",
                            "θ after", "φ after"], rows, fmt="{:.4f}"))


def _simulated_figure(report: Report, held: _HeldOut) -> None:
    before, after = held.before, held.after
    labels = [str(j + 1) for j in range(len(held.angles))]
    report.figure("fig13_errors.png", "Orientation errors at the held-out poses, before and after (Fig. 13)",
                  lambda p: plots.error_curves(p, labels, error_panels(held.mech, {"before": before, "after": after},
                                                                       held.defined)))


def run_simulated(ctx) -> Report:
    cfg, opt = ctx.config, ctx.options
    cat = build_catalog(cfg)
    rng = ctx.rng()
    truth = _draw_truth(ctx, cat, rng)
    meas, fit = _calibrate_simulated(ctx, cat, truth, rng)
    held = _validate_simulated(cfg, truth, fit.model, workspace_angles(cfg, opt.validation_poses, rng))
    report = Report(title=ctx.name)
    report.text(_simulated_setup_text(ctx, truth, meas, fit, held))
    report.text(_table7_form(held))
    report.text(_table6_form(held, min(opt.table_poses, len(held.angles))))
    _simulated_figure(report, held)
    report.results.update({"truth": truth, "identified": fit.values, "std": fit.std, "solver": fit.solver.to_dict(),
                           "verdict": fit_status(fit), "before": held.before.summary(held.defined),
                           "after": held.after.summary(held.defined), "with_true_errors": held.exact.summary(held.defined), "improvement_max_geodesic": held.improvement})
    report.headlines.append(f"held-out max geodesic {held.before.geodesic_max_deg:.3g} deg before, "
                            f"{held.after.geodesic_max_deg:.3g} deg after ({held.improvement:.0f}x smaller)")
    return report


def _improvement_text(before: PoseErrors, paper_after: PoseErrors) -> str:
    """The paper's 'improved by at least 53.4%' against its Table 7 and against Table 6 recomputed."""
    keys = ("dpsi", "dtheta", "dphi")
    printed = [1 - PAPER_TABLE7_AFTER[k] / PAPER_TABLE7_BEFORE[k] for k in keys]
    recomputed = 1 - paper_after.max_abs / before.max_abs
    agree = [abs(min(v) - PAPER_IMPROVEMENT_CLAIM) < 5e-4 for v in (printed, recomputed)]
    verdict = ("Both reproduce it." if all(agree) else "Table 7 reproduces it; Table 6 does not." if agree[0] else
               "Table 6 reproduces it; Table 7 does not." if agree[1] else "Neither reproduces it.")
    return (f"The paper says the orientation accuracy improved by at least {PAPER_IMPROVEMENT_CLAIM:.1%}. The smallest "
            f"improvement of the maxima is {min(printed):.1%} from Table 7 as printed and {min(recomputed):.1%} from "
            f"the maxima of Table 6's own columns. {verdict}")


def _table7_check(paper_after: PoseErrors) -> str:
    """Compare Table 7's printed maxima with those recomputed from Table 6's after columns."""
    got = paper_after.max_abs
    parts = []
    for k, (key, sym) in enumerate((("dpsi", "Δψ"), ("dtheta", "Δθ"), ("dphi", "Δφ"))):
        printed, recomputed = PAPER_TABLE7_AFTER[key], got[k]
        parts.append(f"{sym} {printed}° printed, {recomputed:.4f}° from Table 6"
                     + ("" if abs(printed - recomputed) < 5e-4 else " (differs)"))
    return ("Paper Table 7, maximum after calibration: " + "; ".join(parts) + ". Where they differ, Table 7 "
            "is not the maximum of Table 6's own after columns; the rows above use Table 6.")


def read_paper_table6(path, config) -> tuple[OrientationMeasurements, np.ndarray, np.ndarray]:
    """The paper's Table 6 file: (orientation-only measurements of the *before* angles, commanded
    angles (P, 3) deg, measured *after* angles (P, 3) deg)."""
    cols = ["psi_cmd", "theta_cmd", "phi_cmd", "psi_before", "theta_before", "phi_before",
            "psi_after", "theta_after", "phi_after"]
    t = read_table(path, numeric=cols, text=["point"])
    seen: dict[str, int] = {}
    for k, point in enumerate(t.columns["point"]):  # as read_measurements: one row per pose
        if point in seen:
            raise InputError(f"{t.where(k)}: point {point} appears twice (line {int(t.lines[seen[point]])}); "
                             "the Table 6 layout has one row per test point")
        seen[point] = k
    cmd = t.matrix(cols[:3])
    labels = t.row_labels()
    d = nominal_kinematics(config).inverse_poses(np.radians(cmd), labels)
    meas = OrientationMeasurements(source=str(path), pose_ids=tuple(t.columns["point"]), pose_lines=t.lines,
                                   d_mm=d, commanded_deg=cmd, angles_deg=t.matrix(cols[3:6]),
                                   actuator_columns=mechanism_of(config).actuator_columns)
    return meas, cmd, t.matrix(cols[6:])


def read_orientation_data(path, config) -> tuple[Measurements, np.ndarray, np.ndarray | None]:
    """(measurements, commanded angles (P, 3) deg, the paper's measured *after* angles or None).

    The paper's Table 6 layout, or any measurement file of the contract: orientation-only or
    target readings. Without commanded angles in the file, the commanded orientation is what the
    nominal model predicts for the actuator values.
    """
    if {"psi_cmd", "psi_before", "psi_after"} <= set(read_header(path)):
        return read_paper_table6(path, config)
    meas = read_measurements(path, config)
    if meas.commanded_deg is not None:
        return meas, meas.commanded_deg, None
    kin = nominal_kinematics(config)
    labels = [meas.pose_where(k) for k in range(meas.n_poses)]
    return meas, angles_deg_for_output(numeric.angles_from_matrix(kin.forward(meas.d_mm, labels))), None


def _paper_errors(cfg: Config, meas: Measurements, cmd: np.ndarray,
                  after_paper: np.ndarray | None) -> tuple[PoseErrors, PoseErrors | None]:
    """Errors against the commanded orientation: measured before, and after the paper's calibration."""
    kin = nominal_kinematics(cfg)
    R_cmd = kin.rotations(np.radians(cmd))
    mech = mechanism_of(cfg)
    before = pose_errors(mech, R_cmd, measured_rotations(cfg, meas))
    if after_paper is None:
        return before, None
    return before, pose_errors(mech, R_cmd, kin.rotations(np.radians(after_paper)))


def _paper_model_text(data_file: str, meas: Measurements, method: str, full: CalibrationResult,
                      paper: bool) -> str:
    what = (f"{meas.n_poses} test poses of Table 6. The model is identified from the measured *before* orientations, "
            "joint values from Eq. (3) at the commanded angles" if paper else
            f"{meas.n_poses} poses of {readings_of(meas.kind)}. The model is identified from them")
    return (f"## Data and model\n\n`{data_file}`: {what}; method `{method}`, parameters "
            f"{', '.join(full.names)}.\n\n" + "\n".join(calibration_lines(full)) +
            "\n\n" + _regularisation_text(full, 3 * meas.n_poses))


def _regularisation_text(full: CalibrationResult, rows: int) -> str:
    """What regularises the fit, from the numbers: the prior's weight, or none, beside the rank."""
    idf, sv = full.identifiability, full.solver
    setting = (f"The set has rank {idf.rank} of {len(full.names)}, condition number {idf.condition_number:.3g} on the "
               f"tolerance-scaled H, with {rows} residual rows (GCV on the one-shot solve picks α = {sv.alpha:.3g}, "
               f"against the largest s² = {idf.singular_values[0] ** 2:.3g}).")
    if sv.prior_weight is None:
        return "No regularisation in the fits. " + setting
    return (f"The fits use the tolerance prior, its weight {sv.prior_weight:.3g} chosen by the evidence (prior σ "
            f"{sv.prior_weight ** -0.5:.3g} tolerances). " + setting)


def _paper_values_text(full: CalibrationResult, n_poses: int) -> str:
    base = full.identifiability.base
    rows = [[n, full.values[n], full.std[n], full.std[n] * np.sqrt(full.residuals.chi2_per_dof)] for n in base]
    cat = full.model.catalog
    size = np.abs([full.values[n] for n in base]) / (identification_scales(cat, base) / cat.scales(base))
    worst = base[int(np.argmax(size))]
    effective = (f"\n\nThe largest value is {size.max():.3g} times its identification scale ({worst}); values that "
                 "far beyond the design tolerances are effective, a compensation model for the measured workspace "
                 "rather than a measurement of the machine's geometry." if size.max() > EFFECTIVE_FACTOR else "")
    return (f"Identified values (all {n_poses} poses). σ follows the stated tracker noise; χ²/dof above shows how "
            "much larger the real misfit is, so scale σ by √(χ²/dof) for a realistic figure:\n\n" +
            markdown_table(["parameter", "value", "σ (stated noise)", "σ × √(χ²/dof)"], rows, fmt="{:.4g}") + effective)


def _tables67_text(named: dict[str, PoseErrors], paper_after: PoseErrors | None) -> str:
    return ("## Tables 6–7\n\nErrors against the commanded orientation (deg). For this model they are "
            "measured minus predicted orientation at the nominal commands: what compensating with the model "
            "would leave, to first order. In-sample and held-out side by side; the held-out row is the "
            "honest one.\n\n" + markdown_table(SUMMARY_HEADER, _summary_rows(named), fmt="{:.4g}") +
            ("" if paper_after is None else "\n\n" + _table7_check(paper_after) + " "
             + _improvement_text(named["before (measured)"], paper_after)))


def _per_pose_text(meas: Measurements, cmd: np.ndarray, after_paper: np.ndarray | None, before: PoseErrors,
                   paper_after: PoseErrors | None, cv: CrossValidation) -> str:
    measured = _measured_deg(meas, before)
    paper = after_paper is not None
    rows = [[meas.pose_ids[j], *cmd[j], *measured[j], *(after_paper[j] if paper else []), *cv.predicted[j],
             before.geodesic_deg[j], *([paper_after.geodesic_deg[j]] if paper else []), cv.held_out.geodesic_deg[j]]
            for j in range(meas.n_poses)]
    header = (["pose", "ψ cmd", "θ cmd", "φ cmd", "ψ before", "θ before", "φ before"]
              + (["ψ paper after", "θ paper after", "φ paper after"] if paper else [])
              + ["ψ predicted", "θ predicted", "φ predicted", "geo before"] + (["geo paper after"] if paper else [])
              + ["geo held out"])
    return ("Per pose (deg): commanded, measured before" + (", measured after the paper's calibration" if paper else "")
            + ", this model's held-out prediction of the before measurement, and the geodesic errors:\n\n"
            + markdown_table(header, rows, fmt="{:.4f}"))


def _commands_text(meas: OrientationMeasurements, d_new: np.ndarray) -> str:
    return (f"Commands this model would send for the {meas.n_poses} test orientations (mm), next to the nominal ones, "
            "for a test on the machine:\n\n" +
            markdown_table(["pose", "d1 nominal", "d2 nominal", "d3 nominal", "d1", "d2", "d3"],
                           [[meas.pose_ids[j], *meas.d_mm[j], *d_new[j]] for j in range(meas.n_poses)],
                           fmt="{:.4f}"))


def _check_compare(ctx) -> None:
    """Each set of options.compare names the catalog's errors, each once: refused by its key
    before any fit (a fit would name the config's identification.parameters instead)."""
    cat = build_catalog(ctx.config)
    for i, names in enumerate(ctx.options.compare):
        cat.subset(list(names), where=f"{ctx.source}: options.compare[{i}]")


def _compare_sets(ctx, meas: OrientationMeasurements, method: str) -> tuple[list[list], dict[str, str]]:
    """Leave-one-pose-out figures of each parameter set in options.compare, one row each, and
    {set: why} of the sets that could not be fitted (their row's figures None)."""
    compare, failed = [], {}
    for names in map(list, ctx.options.compare):
        try:
            c = leave_one_out(ctx.config, meas, names, method)
        except FIT_FAILURES as exc:  # a set the readings cannot determine: failed, the others go on
            failed[", ".join(names)] = failure_reason(exc, meas.source)
            compare.append([", ".join(names), None, len(names), None, None, None, None])
            continue
        compare.append([", ".join(names), c.fits[0].identifiability.rank, len(names),
                        c.in_sample.geodesic_max_deg, c.in_sample.geodesic_rms_deg,
                        c.held_out.geodesic_max_deg, c.held_out.geodesic_rms_deg])
    return compare, failed


def _compare_text(compare: list[list], failed: dict[str, str], n_poses: int) -> str:
    best = best_row(compare)
    lowest = (f"The lowest held-out maximum here is {best[5]:.4g} deg, with the {best[2]} parameters {best[0]}"
              if best is not None else "No set here could be fitted")
    text = ("## Other parameter sets\n\nLeave-one-pose-out error for other sets on the same data (deg). "
            f"They were compared on these {n_poses} poses, so the best held-out figure among them is optimistic by "
            f"selection. {lowest}:\n\n" +
            markdown_table(["parameters", "rank", "n", "in-sample max", "in-sample RMS", "held-out max",
                            "held-out RMS"], [[("failed" if v is None else v) for v in row] for row in compare],
                           fmt="{:.4g}"))
    if failed:
        text += "\n\nSets that could not be fitted (failed):\n\n" + "\n".join(
            f"- {names}: {why}" for names, why in failed.items())
    return text


def _nested(ctx, report: Report, meas, method: str, compare: list[list], paper_after: PoseErrors | None):
    """The nested leave-one-pose-out selection among options.compare, when options.nested; its text."""
    if not ctx.options.nested:
        return None
    tick, close = ctx.progress_bar(meas.n_poses, "nested leave one pose out")
    nested = nested_selection(ctx.config, meas, [list(names) for names in ctx.options.compare], method,
                              progress=tick)
    close()
    report.text(_nested_text(ctx, nested, compare, paper_after, meas.n_poses, meas.pose_ids))
    return nested


def _nested_text(ctx, nested, compare: list[list], paper_after: PoseErrors | None, n_poses: int,
                 pose_ids=None) -> str:
    """The nested result against the best set's own (optimistic) figure and the paper's, and the
    candidates that failed in a fold (named by ``pose_ids``)."""
    sets = [", ".join(names) for names in ctx.options.compare]
    counts = {i: nested.chosen.count(i) for i in sorted(set(nested.chosen))}
    picks = "; ".join(f"{sets[i]} in {c} of {n_poses} folds" for i, c in counts.items())
    best = best_row(compare)
    h = nested.held_out
    text = (f"## Model selection by nested leave-one-pose-out\n\nFor each pose, an inner leave-one-pose-out on the "
            f"other {n_poses - 1} poses chose among the {len(sets)} sets above (lowest held-out maximum), and the chosen "
            f"set, fitted to those {n_poses - 1} poses, predicted the pose left out: the selection never saw it. The "
            f"inner loop chose {picks}. **Nested held-out error: max {h.geodesic_max_deg:.4g} deg, RMS "
            f"{h.geodesic_rms_deg:.4g} deg.** This is the result")
    if best is not None:
        lower = "below" if h.geodesic_max_deg < best[5] else ("equal to" if h.geodesic_max_deg == best[5] else "above")
        text += (f"; the best set's own leave-one-pose-out maximum, {best[5]:.4g} deg, is optimistic by selection, "
                 f"and the nested figure is {lower} it.")
    else:
        text += "."
    if paper_after is not None:
        cmp = "below" if h.geodesic_max_deg < paper_after.geodesic_max_deg else "above"
        text += (f" The paper's own figures after its calibration are max {paper_after.geodesic_max_deg:.4g} deg and "
                 f"RMS {paper_after.geodesic_rms_deg:.4g} deg; the nested maximum is {cmp} the paper's. The two "
                 "differ in kind: the paper's are measured at the same 12 poses its model was calibrated on, after "
                 "commanding the compensated machine; the nested figures predict each pose from a model that neither "
                 "chose its parameters nor fitted them with that pose, from the *before* readings alone.")
    return text + failures_text(nested, sets, pose_ids if pose_ids is not None else [str(k + 1) for k in range(n_poses)])


def _measured_deg(meas: Measurements, before: PoseErrors) -> np.ndarray:
    """(P, 3) measured angles: as the file gives them, or those of the frames fitted to the targets."""
    given = meas.kind_spec.measured_angles_deg(meas)
    return given if given is not None else angles_deg_for_output(numeric.angles_from_matrix(before.reached))


def _paper_figure(report: Report, meas: Measurements, before: PoseErrors, paper_after: PoseErrors | None,
                  cv: CrossValidation, cfg: Config) -> None:
    labels, mech = list(meas.pose_ids), mechanism_of(cfg)
    series = {"before": before, **({"paper after": paper_after} if paper_after is not None else {}),
              "this model, held out": cv.held_out}
    report.figure("fig13_errors.png", "Orientation errors per test pose (Fig. 13)",
                  lambda p: plots.error_curves(p, labels, error_panels(
                      mech, series, mech.coordinate_defined(mech.poses_from_output(_measured_deg(meas, before))))))
    measured = _measured_deg(meas, before)
    report.figure("poses.png", "The measured poses over the workspace (Fig. 8 form)",
                  lambda p: plots.workspace_poses(p, {"measured (before)": measured}, pose_view(mech, cfg.workspace)))


def run_paper(ctx) -> Report:
    cfg, opt = ctx.config, ctx.options
    _check_compare(ctx)
    meas, cmd, after_paper = read_orientation_data(ctx.path(opt.data), cfg)
    before, paper_after = _paper_errors(cfg, meas, cmd, after_paper)
    method = cfg.identification.method
    tick, close = ctx.progress_bar(meas.n_poses, "leave one pose out")
    cv = leave_one_out(cfg, meas, None, method, progress=tick)
    close()
    full = cv.fits[0]
    report = Report(title=ctx.name)
    report.text(_paper_model_text(opt.data, meas, method, full, after_paper is not None))
    report.text(_paper_values_text(full, meas.n_poses))
    named = {"before (measured)": before,
             **({"paper after its calibration (measured)": paper_after} if paper_after is not None else {}),
             "this model, in-sample": cv.in_sample, "this model, held out (leave one pose out)": cv.held_out}
    report.text(_tables67_text(named, paper_after))
    report.text(_per_pose_text(meas, cmd, after_paper, before, paper_after, cv))
    d_new = commands(full.model, np.radians(cmd), [meas.pose_where(j) for j in range(meas.n_poses)])
    report.text(_commands_text(meas, d_new))
    compare, compare_failed = _compare_sets(ctx, meas, method)
    if compare:
        report.text(_compare_text(compare, compare_failed, meas.n_poses))
    nested = _nested(ctx, report, meas, method, compare, paper_after)
    _paper_figure(report, meas, before, paper_after, cv, cfg)
    # Every leave-one-out fit is checked: one that did not converge is named, and recorded.
    loo = {"all poses": full, **{f"without {meas.pose_ids[k]}": f for k, f in enumerate(cv.fits[1:])}}
    note = unconverged_text(loo)
    if note:
        report.text(note)
    report.results.update({"verdicts": {name: fit_status(f) for name, f in loo.items()},
                           "parameters": full.names, "identified": full.values, "std": full.std,
                           "residuals": full.residuals.to_dict(per_pose=False),
                           "summary": {n: e.summary() for n, e in named.items()},
                           "commands_mm": d_new, "compare": compare,
                           **({"compare_failed": compare_failed} if compare_failed else {}),
                           **({"nested": nested_results(opt.compare, nested, meas)} if nested is not None else {})})
    if nested is not None:
        report.headlines.append(f"nested leave-one-pose-out (the set chosen inside each fold): max "
                                f"{nested.held_out.geodesic_max_deg:.3g} deg, RMS {nested.held_out.geodesic_rms_deg:.3g} deg")
    report.headlines.append(f"leave-one-pose-out max {cv.held_out.geodesic_max_deg:.3g} deg, RMS "
                            f"{cv.held_out.geodesic_rms_deg:.3g} deg (before: {before.geodesic_max_deg:.3g} deg max"
                            + (f"; the paper's after: {paper_after.geodesic_max_deg:.3g} deg)"
                               if paper_after is not None else ")"))
    return report
