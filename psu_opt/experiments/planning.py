"""Pose-planning study: planned (D, A, E) against random measurement poses, judged by the
uncertainty of the identified parameters and by held-out compensation accuracy."""

from __future__ import annotations

import dataclasses

import numpy as np

from psu_opt import plots
from psu_opt.design import plan_poses
from psu_opt.errors.catalog import build_catalog, load_errors
from psu_opt.exceptions import InputError
from psu_opt.experiments.calibration import workspace_angles
from psu_opt.experiments.report import Report, markdown_table
from psu_opt.identification import identify
from psu_opt.identification.problem import identification_scales
from psu_opt.kinematics import nominal_model
from psu_opt.measurement import simulate
from psu_opt.model import ManipulatorModel
from psu_opt.validation import compensation_errors

DEFAULTS = {
    "errors": "table5_errors.yaml",
    "parameters": "paper-26",
    "poses": 30,
    "candidates": 200,
    "criteria": ["D", "A", "E"],
    "noise_mm": 0.015,
    "random_designs": 10,
    "validation_poses": 200,
}


def run(ctx) -> Report:
    cfg, opt = ctx.config, ctx.options
    cfg = dataclasses.replace(cfg, identification=dataclasses.replace(cfg.identification, parameters=opt["parameters"]),
                              tracker=dataclasses.replace(cfg.tracker, noise_std_mm=float(opt["noise_mm"])))
    cat = build_catalog(cfg)
    given = load_errors(ctx.path(opt["errors"]), cat)
    eps = cat.vector(given)
    truth = ManipulatorModel(cfg, tuple(given.items()), source="truth")
    n = int(opt["poses"])
    if n < 1 or int(opt["random_designs"]) < 1:
        raise InputError(f"{ctx.source}: options.poses and options.random_designs must be positive")
    rng = ctx.rng()
    kin = nominal_model(cfg.geometry, cfg.workspace)
    ang_v = workspace_angles(cfg, int(opt["validation_poses"]), rng)

    def judge(d, seed):
        fit = identify(cfg, simulate(cfg, d, eps, np.random.default_rng(seed)), "iterated")
        base = fit.identifiability.base
        rel = np.array([fit.std[b] for b in base]) / (identification_scales(cat, base) / cat.scales(base))
        held = compensation_errors(truth, fit.model, ang_v)
        return {"mean_sigma_tol": float(rel.mean()), "max_sigma_tol": float(rel.max()),
                "geodesic_max_deg": float(held.geodesic_deg.max()),
                "geodesic_rms_deg": float(np.sqrt(np.mean(held.geodesic_deg ** 2)))}

    rows, results = [], {}
    rand = [judge(kin.inverse_angles(workspace_angles(cfg, n, rng)), 1000 + k) for k in range(int(opt["random_designs"]))]
    keys = ("mean_sigma_tol", "max_sigma_tol", "geodesic_max_deg", "geodesic_rms_deg")
    med = {k: float(np.median([r[k] for r in rand])) for k in keys}
    rows.append([f"random (median of {len(rand)})", "—", *[med[k] for k in keys]])
    results["random"] = {"median": med, "designs": rand}
    for c in opt["criteria"]:
        plan = plan_poses(cfg, n, c, rng, int(opt["candidates"]))
        r = judge(plan.d_mm, 2000)
        better = float(np.mean(plan.value > plan.random_values))
        rows.append([f"{c}-optimal", f"{better:.0%}", *[r[k] for k in keys]])
        results[c] = {**r, "criterion": plan.value, "random_criterion": plan.random_values.tolist(),
                      "condition": plan.condition, "random_condition_median": float(np.median(plan.random_condition))}
    report = Report(title=ctx.name)
    report.text(f"## Set-up\n\n{n} poses per design, parameter set `{opt['parameters']}`, the errors of "
                f"`{opt['errors']}`, tracker noise {opt['noise_mm']} mm, identification `iterated`. Planned designs "
                f"choose from {opt['candidates']} random well-conditioned candidates (`psu-opt plan`). σ is in units "
                f"of each parameter's tolerance; held-out accuracy is the geodesic error after compensation at "
                f"{len(ang_v)} new poses.")
    report.text(markdown_table(["design", "beats random sets (own criterion)", "mean σ/tol", "max σ/tol",
                                "held-out max (deg)", "held-out RMS (deg)"], rows, fmt="{:.4g}"))
    labels = [r[0] for r in rows]
    report.figure("planning_sigma.png", "Mean parameter σ (tolerance units) by design",
                  lambda p: plots.bars(p, labels, np.array([r[2] for r in rows]), "mean σ / tolerance"))
    report.results.update(results)
    return report
