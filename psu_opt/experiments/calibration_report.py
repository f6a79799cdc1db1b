"""The report of ``psu-opt calibrate`` (its report folder) for the user's own data.

Every number in report.md is formatted from the value that goes to results.json next to it.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from psu_opt import __version__, plots
from psu_opt.compensation import predict_poses
from psu_opt.config import config_to_dict
from psu_opt.experiments.report import Report, markdown_table, pose_view
from psu_opt.identification.problem import identification_scales
from psu_opt.identification.records import method_name, readings_of
from psu_opt.mechanisms import mechanism_of
from psu_opt.summaries import registration_statement
from psu_opt.experiments.validation_report import write_stepped
from psu_opt.io import dump_yaml
from psu_opt.validation import merged_validation, station_table, validate_by_station


#: Steps of :func:`write_calibration_report` where it computes what it was not given.
PREDICTED_POSES, PREDICTED_ACCURACY = "the poses the model predicts", "the predicted accuracy"


def write_calibration_report(out_dir: str | Path, result, meas, *, config_file: str | Path,
                             data_file: str | Path, accuracy=None, progress=None, model: dict | None = None) -> Path:
    """report.md, residuals_qq.png, poses.png, predicted_accuracy.png and results.json for a
    calibration from ``config_file`` and ``data_file`` (for the provenance); ``accuracy`` is
    (workspace poses, :class:`psu_opt.accuracy.PredictedAccuracy` there), computed when not given.
    ``progress(step)``, when given, is called as each step is done: the readings' validation
    (:func:`~psu_opt.validation.validate_by_station`'s steps), PREDICTED_POSES and
    PREDICTED_ACCURACY where they are computed here, each figure, the files (:func:`write_stepped`).
    ``model``: the model file this report comes with (``file`` and its text's ``sha256``), in the
    provenance of results.json; calibrate writes the model after the report."""
    done = progress or (lambda step: None)
    vals = validate_by_station(result.model, meas, progress=progress)
    val = merged_validation(vals)
    report = Report(title=f"Calibration from {meas.source}")
    report.text(_summary_text(result, meas))
    report.text(_residual_text(result, val))
    if result.stations or vals[0][0] is not None:
        report.text(_station_text(result, vals))
    report.figure("residuals_qq.png", "Normalised residuals of the kept readings against a normal distribution",
                  lambda p: plots.normal_qq(p, val.normalized[~val.gross], "residual / σ"))
    report.text(_parameter_text(result))
    if result.rejected:
        report.text("## Readings rejected as gross\n\n" + markdown_table(
            ["reading", "size (σ)", f"size ({result.residuals.unit})"],
            [[f.where, f.sigma, f.size] for f in result.rejected], fmt="{:.4g}"))
    angles = meas.kind_spec.measured_angles_deg(meas)
    if angles is None:
        angles = predict_poses(result.model, meas.d_mm)
        done(PREDICTED_POSES)
    view = pose_view(mechanism_of(result.config), result.config.workspace)
    report.figure("poses.png", f"The measured poses over the workspace{view.form}",
                  lambda p: plots.workspace_poses(p, {"measured": angles}, view))
    _accuracy_section(report, result, view, accuracy, done)
    report.text(_identifiability_appendix(result))
    report.results.update(_results(result, val, angles))
    provenance = {"command": "calibrate", "config_file": str(config_file), "data_file": str(data_file),
                  "method": result.method, "version": __version__, **({"model": model} if model else {}),
                  "summary": f"`psu-opt calibrate {config_file} {data_file}`, psu_opt {__version__}; the "
                             "configuration is in `config.yaml`, every figure below also in `results.json`."}
    return write_stepped(report, out_dir, progress, provenance, dump_yaml(config_to_dict(result.config)),
                         force_hint="give another {report} directory")


def _summary_text(result, meas) -> str:
    sv, idf = result.solver, result.identifiability
    lines = [f"## Fit\n\n{meas.n_poses} poses, {meas.n_readings} {readings_of(meas.kind)}; method `{result.method}`, {method_name(result.method, sv.prior_weight is not None)}: "
             f"{sv.status}, {sv.iterations} iteration(s), {sv.seconds:.3g} s. Identifiable: {idf.rank} of "
             f"{len(result.names)} parameters, condition number {idf.condition_number:.3g} of the tolerance-scaled H.",
             f"Registration: {registration_statement(result.registration_estimate, idf.gauge)}."]
    r = result.residuals
    s = r.noise_scale if r.noise_scale is not None else 1.0
    if sv.prior_weight is not None:
        edge = f", at the {sv.prior_weight_edge} end of the evidence's search" if sv.prior_weight_edge else ""
        lines.append(f"Tolerance prior: weight {sv.prior_weight:.3g} by the evidence, jointly with the noise scale "
                     f"(prior σ {s * sv.prior_weight ** -0.5:.3g} tolerances){edge}.")
    if r.noise_scale is not None:
        band = (f"; the stated noise allows {r.noise_scale_band[0]:.3g}–{r.noise_scale_band[1]:.3g}"
                if r.noise_scale_band else "")
        lines.append(f"Noise: estimated σ {r.sigma_estimated:.3g} {r.unit}, {r.noise_scale:.3g} times the stated "
                     f"{r.sigma:.3g} {r.unit}, from {r.dof:.4g} degrees of freedom{band}.")
    lines += [f"- **Warning:** {w}" for w in result.verdict.warnings] or ["The verdict has no warning."]
    return "\n\n".join(lines)


def _residual_text(result, val) -> str:
    r = result.residuals
    rows = [[p.pose, p.rms] for p in r.per_pose]
    kept = ~val.gross
    groups = sorted(set(val.groups))
    per_group = [[g, float(np.sqrt(np.mean(np.sum(val.normalized[kept & (np.array(val.groups) == g)] ** 2, axis=1))))
                  * r.sigma] for g in groups]
    return ("## Residuals\n\n"
            f"RMS {r.rms:.4g} {r.unit} per reading against σ {r.sigma:.3g} {r.unit} per coordinate; χ²/dof "
            f"{r.chi2_per_dof:.3g} with {r.dof:.4g} degrees of freedom.\n\n"
            + markdown_table(["pose", f"RMS ({r.unit})"], rows, fmt="{:.4g}") + "\n\n"
            + markdown_table(["target", f"RMS ({r.unit})"], per_group, fmt="{:.4g}"))


def _station_text(result, vals) -> str:
    """The tracker stations: the base station, each other's correction with its sigma, the
    residuals by station."""
    unit = result.residuals.unit
    text = (f"## Tracker stations\n\nBase station: {result.model.base_station or vals[0][0]} (its registration is "
            f"the config's `tracker.registration`, estimate `{result.registration_estimate}`).")
    if result.stations:
        text += (" Every other station's registration is estimated in full (all six); its correction is from its "
                 "start (x, y, z in mm; a, b, g in degrees, the `reg_*` convention), with σ at the stated noise.\n\n"
                 + markdown_table(["station", "started from"] + [f"{n}" for n in ("x", "y", "z", "a", "b", "g")]
                                  + [f"σ {n}" for n in ("x", "y", "z", "a", "b", "g")],
                                  [[c.name, c.started_from, *c.correction, *c.std] for c in result.stations],
                                  fmt="{:.4g}"))
    return (text + "\n\nResiduals by station (the fit's, then the model checked at each station's readings):\n\n"
            + markdown_table(["station", "readings", f"fit RMS ({unit})"], [list(r) for r in result.station_rms],
                             fmt="{:.4g}") + "\n\n"
            + markdown_table(["station", "poses", "readings kept", f"RMS ({unit})", "χ²/dof", "orientation RMS (°)"],
                             station_table(vals), fmt="{:.4g}"))


def _parameter_rows(result) -> list[list]:
    cat = result.model.catalog
    base = [n for n in result.identifiability.base if n in cat.index]  # other stations' entries: their own section
    tol = identification_scales(cat, base) / cat.scales(base)
    at_bound = set(result.solver.at_bound or [])
    return [[n, cat.entry(n).unit, result.values[n], result.std[n], result.std_without_prior.get(n, result.std[n]),
             result.std_estimated_scale.get(n, result.std[n]), t, "yes" if n in at_bound else ""]
            for n, t in zip(base, tol)]


def _parameter_text(result) -> str:
    sigma = (f"σ: {result.solver.std_is}; and" if result.solver.std_is else "σ with the prior (if any) and")
    return (f"## Identified parameters\n\nValues and σ in each entry's unit; {sigma} from "
            "the data alone, both with the stated noise; the first again with the noise estimated from the "
            "residuals (σ × √(χ²/dof)); the tolerance is the identification scale.\n\n"
            + markdown_table(["parameter", "unit", "value", "σ", "σ, data alone", "σ, estimated noise", "tolerance",
                              "at a bound"],
                             _parameter_rows(result), fmt="{:.4g}"))


def _accuracy_section(report: Report, result, view, accuracy=None, done=lambda step: None) -> None:
    """The predicted accuracy over the workspace sample: a sentence, a map and results.json's
    ``predicted_accuracy`` (see :mod:`psu_opt.accuracy`)."""
    from psu_opt.accuracy import WORKSPACE_SEED, predicted_accuracy, workspace_sample

    if accuracy is None:
        sample = workspace_sample(result.config)
        accuracy = (sample, predicted_accuracy(result, sample))
        done(PREDICTED_ACCURACY)
    poses, acc = accuracy
    mech = mechanism_of(result.config)
    shown = mech.poses_to_output(poses)
    summary = acc.summary()
    o = summary["orientation_deg"]
    text = (f"## Predicted accuracy\n\nThe parameter covariance propagated to the pose, √tr(J C Jᵀ) with J the "
            f"fitted target frame's change per unit error, over {acc.n} workspace poses (uniform, seed "
            f"{WORKSPACE_SEED}): orientation median {o['median']:.3g}°, 95th percentile {o['p95']:.3g}°")
    if acc.position_mm is not None:
        p = summary["position_mm"]
        text += f"; position median {p['median']:.3g} mm, 95th percentile {p['p95']:.3g} mm"
    text += (". This is the 1σ error that compensation with this model leaves from the parameters' uncertainty at "
             "the stated tracker noise, not from errors the model does not have.")
    report.text(text)
    report.figure("predicted_accuracy.png", f"Predicted orientation error over the workspace{view.form}",
                  lambda p: plots.workspace_values(p, shown, acc.orientation_deg, view, "predicted orientation error (deg)"))
    if acc.position_mm is not None:
        report.figure("predicted_position_accuracy.png", "Predicted position error over the workspace",
                      lambda p: plots.workspace_values(p, shown, acc.position_mm, view, "predicted position error (mm)"))
    per_pose = {"poses": shown, "pose_columns": list(mech.pose_columns), "orientation_deg": acc.orientation_deg,
                **({"position_mm": acc.position_mm} if acc.position_mm is not None else {})}
    report.results["predicted_accuracy"] = {**summary, "seed": WORKSPACE_SEED, "per_pose": per_pose}


def _identifiability_appendix(result) -> str:
    idf = result.identifiability
    lines = "\n".join(f"- {s}" for s in idf.describe()) or "- every parameter of the set is identifiable"
    return (f"## Appendix: identifiability\n\nRank {idf.rank} of {len(result.names)}, condition number "
            f"{idf.condition_number:.3g}; base-frame gauge: {', '.join(idf.gauge) or 'none (the registration as given defines the base frame)'}"
            + (f"; {idf.weakest_text()}" if idf.weakest else "") + ". The parameters fixed at 0:\n\n" + lines)


def _results(result, val, angles: np.ndarray) -> dict:
    r = result.residuals
    mech = mechanism_of(result.config)
    return {"method": result.method, "solver": result.solver.to_dict(), "verdict": result.verdict.to_dict(),
            "identifiability": {**result.identifiability.to_dict(),
                                "weakest_direction": dict(result.identifiability.weakest)}, "registration": result.registration_estimate,
            "residuals": r.to_dict(), "parameters": [dict(zip(["name", "unit", "value", "std", "std_without_prior",
                                                              "std_estimated_scale", "tolerance", "at_bound"], row))
                                                     for row in _parameter_rows(result)],
            "rejected": [f.to_dict() for f in result.rejected],
            **({"stations": {"base": result.model.base_station, "others": [c.to_dict() | {"name": c.name}
                                                                          for c in result.stations],
                             "residuals": [dict(zip(("station", "readings", "rms"), r)) for r in result.station_rms]}}
               if result.stations else {}),
            **({"gross_test": result.gross_test.to_dict()} if result.gross_test is not None else {}),
            # The measured poses in the pose columns (the 3-PSU&S's all in degrees, as before).
            **({"poses": angles, "pose_columns": list(mech.pose_columns)} if mech.has_position else {"poses_deg": angles})}
