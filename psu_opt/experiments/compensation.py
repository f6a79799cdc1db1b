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

import numpy as np

from psu_opt import plots
from psu_opt.compensation import commands
from psu_opt.errors.catalog import build_catalog
from psu_opt.exceptions import InputError
from psu_opt.experiments.calibration import workspace_angles
from psu_opt.experiments.report import Report, markdown_table
from psu_opt.identification import identify
from psu_opt.identification.problem import identification_scales
from psu_opt.io import read_table
from psu_opt.kinematics import nominal_model
from psu_opt.kinematics.rotation import angles_deg_for_output, angles_from_matrix_np
from psu_opt.measurement import OrientationMeasurements, simulate
from psu_opt.model import ManipulatorModel
from psu_opt.validation import PoseErrors, compensation_errors, leave_one_out, measured_rotations, pose_errors

SIM_DEFAULTS = {
    "poses": 54,
    "noise_mm": 0.015,
    "error_set": "paper-18-types",
    "error_scale": 3.0,
    "parameters": "full",
    "method": "nonlinear",
    "validation_poses": 200,
    "table_poses": 12,
}
PAPER_DEFAULTS = {"data": "paper_table6.csv", "compare": []}
#: Table 7 of the paper: maximum deviation after its calibration, deg (PAPER_NOTES sec. 7).
PAPER_TABLE7_AFTER = {"dpsi": 0.5374, "dtheta": 0.1034, "dphi": 0.1928}


def _summary_rows(named: dict[str, PoseErrors]) -> list[list]:
    rows = []
    for name, e in named.items():
        rows.append([name, *e.max_abs_deg.tolist(), *e.rms_deg.tolist(), e.geodesic_max_deg, e.geodesic_rms_deg])
    return rows


SUMMARY_HEADER = ["", "max |Δψ|", "max |Δθ|", "max |Δφ|", "RMS Δψ", "RMS Δθ", "RMS Δφ", "max geodesic",
                  "RMS geodesic"]


def run_simulated(ctx) -> Report:
    cfg, opt = ctx.config, ctx.options
    cat = build_catalog(cfg)
    rng = ctx.rng()
    names = cat.subset(opt["error_set"], where=f"{ctx.source}: options.error_set")
    scale = float(opt["error_scale"]) * identification_scales(cat, names) / cat.scales(names)
    truth = dict(zip(names, (scale * rng.choice([-1.0, 1.0], len(names)) * rng.uniform(0.5, 1.0, len(names))).tolist()))
    eps_true = cat.vector(truth)
    kin = nominal_model(cfg.geometry, cfg.workspace)
    if int(opt["poses"]) < 1 or int(opt["validation_poses"]) < 1:
        raise InputError(f"{ctx.source}: options.poses and options.validation_poses must be positive")
    d = kin.inverse_angles(workspace_angles(cfg, int(opt["poses"]), rng))
    meas = simulate(cfg, d, eps_true, rng, noise_std_mm=float(opt["noise_mm"]))
    fit = identify(cfg, meas, opt["method"], opt["parameters"])
    model = fit.model
    truth_model = ManipulatorModel(cfg, tuple(truth.items()), source="truth")
    ang = workspace_angles(cfg, int(opt["validation_poses"]), rng)
    before = compensation_errors(truth_model, ManipulatorModel.nominal(cfg), ang)
    after = compensation_errors(truth_model, model, ang)
    exact = compensation_errors(truth_model, truth_model, ang)
    report = Report(title=ctx.name)
    ratio = before.geodesic_deg.max() / after.geodesic_deg.max()
    report.text(f"## Set-up\n\nThe manipulator: the exact chain with every `{opt['error_set']}` error at "
                f"{opt['error_scale']:g}× its tolerance (random signs, 50–100% of that), {len(truth)} errors. "
                f"Calibrated by `{opt['method']}` on the `{opt['parameters']}` set from {meas.n_poses} poses × "
                f"{cfg.tracker.targets_array().shape[0]} targets, tracker noise {opt['noise_mm']} mm; validated at "
                f"{len(ang)} held-out workspace poses by commanding the true manipulator.\n\n"
                + "\n".join(fit.lines()[:2]) +
                f"\n\nMaximum geodesic error: **{before.geodesic_deg.max():.4f}° before, "
                f"{after.geodesic_deg.max():.5f}° after** ({ratio:.0f}× smaller). Commanding with the true errors "
                f"(an exactness check of the compensation solve) leaves {exact.geodesic_deg.max():.2e}°.")
    report.text("Table 7 form, over the held-out poses (deg):\n\n" +
                markdown_table(SUMMARY_HEADER, _summary_rows({"before (nominal model)": before,
                                                              "after (calibrated model)": after}), fmt="{:.4g}"))
    k = min(int(opt["table_poses"]), len(ang))
    ang_deg = angles_deg_for_output(ang[:k])
    reach_b, reach_a = (angles_deg_for_output(angles_from_matrix_np(e.reached[:k])) for e in (before, after))
    rows = [[j + 1, *ang_deg[j], *reach_b[j], *reach_a[j]] for j in range(k)]
    report.text(f"Table 6 form, the first {k} held-out poses (deg): commanded, measured before (nominal commands), "
                "measured after (calibrated commands):\n\n" +
                markdown_table(["pose", "ψ cmd", "θ cmd", "φ cmd", "ψ before", "θ before", "φ before", "ψ after",
                                "θ after", "φ after"], rows, fmt="{:.4f}"))
    labels = [str(j + 1) for j in range(len(ang))]
    report.figure("fig13_errors.png", "Orientation errors at the held-out poses, before and after (Fig. 13)",
                  lambda p: plots.error_curves(p, labels, {"before": before.angles_deg, "after": after.angles_deg},
                                               {"before": before.geodesic_deg, "after": after.geodesic_deg}))
    report.results.update({"truth": truth, "identified": fit.values, "std": fit.std, "solver": fit.solver.to_dict(),
                           "before": before.summary(), "after": after.summary(), "with_true_errors": exact.summary(),
                           "improvement_max_geodesic": ratio})
    return report


def _table7_check(paper_after: PoseErrors) -> str:
    """Compare Table 7's printed maxima with those recomputed from Table 6's after columns."""
    got = paper_after.max_abs_deg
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
    cmd = t.matrix(cols[:3])
    labels = [t.where(k) for k in range(len(t))]
    d = nominal_model(config.geometry, config.workspace).inverse_angles(np.radians(cmd), labels)
    meas = OrientationMeasurements(source=str(path), pose_ids=tuple(t.columns["point"]), pose_lines=t.lines,
                                   d_mm=d, commanded_deg=cmd, angles_deg=t.matrix(cols[3:6]))
    return meas, cmd, t.matrix(cols[6:])


def run_paper(ctx) -> Report:
    cfg, opt = ctx.config, ctx.options
    meas, cmd, after_paper = read_paper_table6(ctx.path(opt["data"]), cfg)
    kin = nominal_model(cfg.geometry, cfg.workspace)
    R_cmd = kin.rotations(np.radians(cmd))
    before = pose_errors(R_cmd, measured_rotations(cfg, meas))
    paper_after = pose_errors(R_cmd, kin.rotations(np.radians(after_paper)))
    method = cfg.identification.method
    cv = leave_one_out(cfg, meas, None, method)
    full = cv.fits[0]
    report = Report(title=ctx.name)
    report.text(f"## Data and model\n\n`{opt['data']}`: {meas.n_poses} test poses of Table 6. The model is "
                f"identified from the measured *before* orientations, joint values from Eq. (3) at the commanded "
                f"angles; method `{method}`, parameters {', '.join(full.names)}.\n\n" + "\n".join(full.lines()) +
                f"\n\nNo regularisation in the fits: the set has full rank, condition number "
                f"{full.identifiability.condition_number:.3g} on the tolerance-scaled H, with "
                f"{3 * meas.n_poses} residual rows for {len(full.names)} parameters (GCV on the one-shot "
                f"solve picks α = {full.solver.alpha:.3g}, a small fraction of the largest s² = "
                f"{full.identifiability.singular_values[0] ** 2:.3g}). Larger sets reach rank deficiency or "
                "fit noise; the comparison below shows it.")
    report.text("Identified values (all 12 poses). σ follows the stated tracker noise; χ²/dof above shows how much "
                "larger the real misfit is, so scale σ by √(χ²/dof) for a realistic figure:\n\n" +
                markdown_table(["parameter", "value", "σ (stated noise)", "σ × √(χ²/dof)"],
                               [[n, full.values[n], full.std[n], full.std[n] * np.sqrt(full.residuals.chi2_per_dof)]
                                for n in full.identifiability.base], fmt="{:.4g}") +
                "\n\nThese are effective values: several millimetres, far beyond the Table 4 tolerances. Twelve "
                "orientations at two tilts cannot separate the physical errors; the set is a compensation model "
                "for this workspace patch, not a measurement of the machine's geometry.")
    named = {"before (measured)": before, "paper after its calibration (measured)": paper_after,
             "this model, in-sample": cv.in_sample, "this model, held out (leave one pose out)": cv.held_out}
    report.text("## Tables 6–7\n\nErrors against the commanded orientation (deg). For this model they are "
                "measured minus predicted orientation at the nominal commands: what compensating with the model "
                "would leave, to first order. In-sample and held-out side by side; the held-out row is the "
                "honest one.\n\n" + markdown_table(SUMMARY_HEADER, _summary_rows(named), fmt="{:.4g}") +
                "\n\n" + _table7_check(paper_after))
    rows = [[meas.pose_ids[j], *cmd[j], *meas.angles_deg[j], *after_paper[j], *cv.predicted_deg[j],
             before.geodesic_deg[j], paper_after.geodesic_deg[j], cv.held_out.geodesic_deg[j]]
            for j in range(meas.n_poses)]
    report.text("Per pose (deg): commanded, measured before, measured after the paper's calibration, this model's "
                "held-out prediction of the before measurement, and the geodesic errors:\n\n" +
                markdown_table(["pose", "ψ cmd", "θ cmd", "φ cmd", "ψ before", "θ before", "φ before", "ψ paper after",
                                "θ paper after", "φ paper after", "ψ predicted", "θ predicted", "φ predicted",
                                "geo before", "geo paper after", "geo held out"], rows, fmt="{:.4f}"))
    d_new = commands(full.model, np.radians(cmd), [meas.pose_where(j) for j in range(meas.n_poses)])
    report.text("Commands this model would send for the 12 test orientations (mm), next to the nominal ones, "
                "for a test on the machine:\n\n" +
                markdown_table(["pose", "d1 nominal", "d2 nominal", "d3 nominal", "d1", "d2", "d3"],
                               [[meas.pose_ids[j], *meas.d_mm[j], *d_new[j]] for j in range(meas.n_poses)],
                               fmt="{:.4f}"))
    compare = []
    for names in opt["compare"]:
        if not isinstance(names, list) or not names:
            raise InputError(f"{ctx.source}: options.compare: each entry must be a list of catalog names")
        c = leave_one_out(cfg, meas, names, method)
        compare.append([", ".join(names), c.fits[0].identifiability.rank, len(names),
                        c.in_sample.geodesic_deg.max(), float(np.sqrt(np.mean(c.in_sample.geodesic_deg ** 2))),
                        c.held_out.geodesic_deg.max(), float(np.sqrt(np.mean(c.held_out.geodesic_deg ** 2)))])
    if compare:
        report.text("## Other parameter sets\n\nLeave-one-pose-out error for other sets on the same data (deg). "
                    "They were compared on these 12 poses, so the best held-out figure among them is optimistic by "
                    "selection. In-sample error falls with every parameter added; held-out error does not:\n\n" +
                    markdown_table(["parameters", "rank", "n", "in-sample max", "in-sample RMS", "held-out max",
                                    "held-out RMS"], compare, fmt="{:.4g}"))
    labels = list(meas.pose_ids)
    report.figure("fig13_errors.png", "Orientation errors per test pose (Fig. 13)",
                  lambda p: plots.error_curves(p, labels, {"before": before.angles_deg,
                                                           "paper after": paper_after.angles_deg,
                                                           "this model, held out": cv.held_out.angles_deg},
                                               {"before": before.geodesic_deg, "paper after": paper_after.geodesic_deg,
                                                "this model, held out": cv.held_out.geodesic_deg}))
    report.results.update({"parameters": full.names, "identified": full.values, "std": full.std,
                           "residuals": full.residuals.to_dict(per_pose=False),
                           "summary": {n: e.summary() for n, e in named.items()},
                           "commands_mm": d_new, "compare": compare})
    return report
