"""The report of ``psu-opt validate`` (its report folder): a model against new measurements.

Every figure in the text is formatted from the same numbers that go to ``results.json``.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from psu_opt import __version__, plots
from psu_opt.config import config_to_dict
from psu_opt.experiments.report import Report, error_panels, markdown_table
from psu_opt.identification.records import readings_of
from psu_opt.exceptions import flag
from psu_opt.io import dump_yaml
from psu_opt.mechanisms import mechanism_of
from psu_opt.validation import rule_text

def _header(mech) -> list[str]:
    """max |error| per pose coordinate (a coordinate with a rule says so), then the geodesic."""
    cols = [f"max |{sym}" + (f" ({mech.coordinate_rules[n].caption})" if n in mech.coordinate_rules else "") + "|"
            for n, sym in zip(mech.error_names, mech.error_symbols)]
    return ["", *cols, "max geodesic", "RMS geodesic"] + (["max position of O'", "RMS position of O'"]
                                                          if mech.has_position else [])


def _row(name: str, e, defined) -> list:
    position = [] if e.position_mm is None else [float(e.position_mm.max()),
                                                 float(np.sqrt(np.mean(e.position_mm ** 2)))]
    return [name, *e.table(defined)[0].tolist(), e.geodesic_max_deg, e.geodesic_rms_deg, *position]


def _per_pose_text(val, mech) -> str:
    """Each pose: measured and predicted, in the mechanism's pose columns, and the geodesic errors."""
    position = val.after.position_mm is not None and val.before.position_mm is not None
    rows = [[p, *val.measured[k], *val.predicted[k], val.before.geodesic_deg[k], val.after.geodesic_deg[k]]
            + ([val.before.position_mm[k], val.after.position_mm[k]] if position else [])
            for k, p in enumerate(val.pose_ids)]
    return "Per pose:\n\n" + markdown_table(["pose", *(f"{s} measured" for s in mech.pose_symbols),
                                             *(f"{s} predicted" for s in mech.pose_symbols), "geodesic before",
                                             "geodesic after"] + (["position before", "position after"]
                                                                  if position else []), rows, fmt="{:.4f}")


def _summary_table(val, mech) -> str:
    """Before and after, max per pose coordinate and the geodesic (a coordinate's rule said first)."""
    defined = val.defined
    rules = rule_text(mech, defined)
    return ((f"{rules} (measured poses): elsewhere such an error says nothing about the pose (the geodesic "
             "does).\n\n" if rules else "")
            + markdown_table(_header(mech), [_row("before (nominal model)", val.before, defined),
                                             _row("after (this model)", val.after, defined)], fmt="{:.4g}"))


def write_validation_report(out_dir: str | Path, val, model, *, model_file: str | Path, data_file: str | Path,
                            registration_from: str | Path | None = None,
                            estimate_registration: str | None = None, accuracy=None, progress=None) -> Path:
    """report.md, errors.png and results.json for a :class:`~psu_opt.validation.Validation` of
    ``model`` (read from ``model_file``) against ``data_file``; ``registration_from``: the config
    whose tracker registration was given, ``estimate_registration``: what was estimated, if anything
    (for the provenance); ``accuracy``: the :class:`psu_opt.accuracy.AccuracyCheck` of these data, if any;
    ``progress(step)``, when given, is called as each figure is drawn and when all is written."""
    report = Report(title=f"Validation of {model.describe()}")
    report.results.update(_validation_part(report, val, model, accuracy, "##", "errors.png"))
    provenance = _provenance(model_file, data_file, registration_from, estimate_registration)
    return write_stepped(report, out_dir, progress, provenance, dump_yaml(config_to_dict(model.config)),
                         force_hint="give another {report} directory")


def write_station_validation_report(out_dir: str | Path, vals: list, model, *, model_file: str | Path,
                                    data_file: str | Path, progress=None) -> Path:
    """The report of ``validate`` for data from several tracker stations: the residuals by station,
    then each station's validation (through its own registration) as in :func:`write_validation_report`,
    its figure ``errors_K_NAME.png``; results.json holds ``by_station`` and ``stations: {NAME: ...}``."""
    from psu_opt.validation import station_table

    report = Report(title=f"Validation of {model.describe()} at {len(vals)} tracker stations")
    unit = vals[0][1].unit
    header = ["station", "poses", "readings kept", f"residual RMS ({unit})", "χ²/dof", "orientation error RMS (deg)"]
    table = station_table(vals)
    report.text("## Residuals by station\n\nEach station's readings through that station's registration as the "
                "model file records it.\n\n" + markdown_table(header, table, fmt="{:.4g}"))
    report.results["by_station"] = [dict(zip(("station", "poses", "readings", "rms", "chi2_per_dof",
                                              "orientation_rms_deg"), row)) for row in table]
    report.results["stations"] = {}
    for k, (name, val) in enumerate(vals):
        report.text(f"## Station {name}")
        figure = f"errors_{k + 1}_{re.sub(r'[^A-Za-z0-9_.-]', '_', name)}.png"
        report.results["stations"][name] = _validation_part(report, val, model.at_station(name), None, "###", figure)
    provenance = _provenance(model_file, data_file, None, None)
    return write_stepped(report, out_dir, progress, provenance, dump_yaml(config_to_dict(model.config)),
                         force_hint="give another {report} directory")


def _validation_part(report: Report, val, model, accuracy, level: str, figure: str) -> dict:
    """One validation's sections (headings at ``level``) and its figure into ``report``; its results."""
    mech, defined = mechanism_of(model.config), val.defined
    registration, warnings = val.spelled(flag)
    report.text(f"{level} Data\n\n`{val.source}`: {len(val.pose_ids)} poses of {readings_of(val.kind)}; tracker "
                f"registration: {registration or val.registration}. Pose errors are measured minus predicted, in the "
                "units of the pose columns" + ("; the position error of O' is in mm, the geodesic in degrees."
                                               if mech.has_position else "."))
    report.text(_summary_table(val, mech))
    report.text(f"Residual RMS {val.rms:.4g} {val.unit} per reading against the stated σ {val.sigma:.3g} "
                f"{val.unit} per coordinate: χ²/dof {val.chi2_per_dof:.3g} with {val.dof} degrees of freedom.")
    results = {}
    if accuracy is not None:
        report.text(_accuracy_text(accuracy))
        results["predicted_accuracy"] = accuracy.to_dict()
    if val.rejected:
        report.text("Readings left out of the figures as gross:\n\n" +
                    markdown_table(["reading", "size (σ)"], [[w, s] for w, s in val.rejected], fmt="{:.1f}"))
    if warnings:
        report.text("\n".join(f"- **Warning:** {w}" for w in warnings))
    report.text(_per_pose_text(val, mech))
    labels = list(val.pose_ids)
    report.figure(figure, "Pose error per pose, nominal model against this one",
                  lambda p: plots.error_curves(p, labels, error_panels(
                      mech, {"before": val.before, "after": val.after}, defined)))
    results.update({
        "data": val.source, "kind": val.kind, "registration": val.registration,
        "registration_text": registration, "registration_estimated_rms": val.registration_rms,
        "poses": list(val.pose_ids), "before": val.before.summary(defined), "after": val.after.summary(defined), "rms": val.rms, "unit": val.unit,
        "sigma": val.sigma, "chi2_per_dof": val.chi2_per_dof, "dof": val.dof,
        "rejected": [{"where": w, "sigma": s} for w, s in val.rejected], "warnings": warnings,
        "pose_columns": list(mech.pose_columns), "measured": val.measured, "predicted": val.predicted,
    })
    return results


def _provenance(model_file, data_file, registration_from, estimate_registration) -> dict:
    return {"command": "validate", "model": str(model_file), "data_file": str(data_file),
            "registration_from": None if registration_from is None else str(registration_from),
            "estimate_registration": estimate_registration, "version": __version__,
            "summary": f"`psu-opt validate {model_file} {data_file}`, psu_opt {__version__}; the model's "
                       "configuration is in `config.yaml`, the figures below also in `results.json`."}


#: The last step :func:`write_stepped` reports, after each figure's (its file name); the steps of
#: :func:`write_validation_report`.
REPORT_WRITTEN = "report.md, report.html and results.json"
VALIDATION_REPORT_STEPS = ("errors.png", REPORT_WRITTEN)


def write_stepped(report: Report, out_dir, progress, provenance: dict, config_text: str, force_hint: str) -> Path:
    """``report.write``, with ``progress(step)`` (when given) called as each figure is drawn (its file
    name) and, last, REPORT_WRITTEN; the files are the same with or without it."""
    if progress is not None:
        def drawn(filename, draw):
            def draw_then_say(path):
                draw(path)
                progress(filename)
            return draw_then_say

        report.figures = [(f, c, drawn(f, draw)) for f, c, draw in report.figures]
    out = report.write(out_dir, provenance, config_text, force_hint=force_hint)
    if progress is not None:
        progress(REPORT_WRITTEN)
    return out


def _accuracy_text(acc) -> str:
    """The predicted accuracy beside the measured error, the readings' own noise accounted for."""
    return (f"Predicted accuracy (the calibration's parameter covariance at these {acc.poses} poses, RMS) against the "
            "measured error; the readings' own noise is that of the frame fitted to them: "
            + "; ".join(acc.sentence(*p) for p in acc.parts()) + ".")
