"""Nominal workspace study: reachability, inverse/forward round trip, condition-number map."""

from __future__ import annotations

import numpy as np

from psu_opt import plots
from psu_opt.experiments.report import Report, markdown_table
from psu_opt.kinematics import geodesic_angle_np, nominal_model

DEFAULTS = {
    "grid": {"psi": 36, "theta": 16, "phi": 4},
    "random_poses": 5000,
    "margin_deg": 10.0,
}


def _grid(ws, n):
    psi = np.linspace(ws.psi_deg[0], ws.psi_deg[1], n["psi"])
    theta = np.linspace(ws.theta_deg[0], ws.theta_deg[1], n["theta"])
    phi = np.linspace(ws.phi_deg[0], ws.phi_deg[1], n["phi"])
    return psi, theta, phi


def run(ctx) -> Report:
    cfg, opt = ctx.config, ctx.options
    kin = nominal_model(cfg.geometry, cfg.workspace)
    rng = ctx.rng()
    report = Report(title=ctx.name)

    psi, theta, phi = _grid(cfg.workspace, opt["grid"])
    P, T, F = np.meshgrid(psi, theta, phi, indexing="ij")
    ang = np.radians(np.stack([P.ravel(), T.ravel(), F.ravel()], axis=1))
    R = kin.rotations(ang)
    ok = kin.reachable(R)
    cond = np.full(len(R), np.nan)
    cond[ok] = kin.condition_number(R[ok])
    d = np.full((len(R), 3), np.nan)
    d[ok] = kin.inverse(R[ok])

    lo, hi = cfg.workspace.bounds_rad(opt["margin_deg"]).T
    ang_r = rng.uniform(lo, hi, size=(opt["random_poses"], 3))
    R_r = kin.rotations(ang_r)
    reach_r = kin.reachable(R_r)
    d_r = kin.inverse(R_r[reach_r])
    R_back = kin.forward(d_r)
    err = geodesic_angle_np(R_r[reach_r], R_back)

    report.text(
        "## Nominal kinematics over the workspace\n\n"
        f"Grid of {len(R)} poses over the prescribed workspace (psi {cfg.workspace.psi_deg}, theta "
        f"{cfg.workspace.theta_deg}, phi {cfg.workspace.phi_deg} deg): {ok.sum()} reachable. "
        f"Inverse position by Eq. (3); forward position by Newton's method on SO(3) with the "
        f"screw-theory velocity map, seeded from an inverse-kinematics grid.")
    rows = [["reachable grid poses", f"{ok.sum()} / {len(R)}"],
            ["cond(Jx) min / median / max", f"{np.nanmin(cond):.1f} / {np.nanmedian(cond):.1f} / {np.nanmax(cond):.1f}"],
            ["slider range d_i (mm)", f"{np.nanmin(d):.2f} .. {np.nanmax(d):.2f}"],
            [f"random poses (workspace + {opt['margin_deg']} deg margin)", f"{reach_r.sum()} reachable of {len(R_r)}"],
            ["inverse-forward round trip, max geodesic error (rad)", f"{err.max():.3g}"]]
    report.text(markdown_table(["quantity", "value"], rows))
    cgrid = cond.reshape(P.shape)
    report.figure("condition_map.png", "Condition number of Jx over the workspace, one map per torsion",
                  lambda p: plots.condition_maps(p, psi, theta, phi, cgrid))
    report.figure("roundtrip_error.png", "Inverse-then-forward round-trip error (geodesic, rad)",
                  lambda p: plots.histogram(p, np.maximum(err, 1e-17), "geodesic error (rad)",
                                            "round-trip error", log=True))
    report.results.update({
        "grid_poses": int(len(R)), "grid_reachable": int(ok.sum()),
        "cond_min": float(np.nanmin(cond)), "cond_median": float(np.nanmedian(cond)),
        "cond_max": float(np.nanmax(cond)),
        "d_min_mm": float(np.nanmin(d)), "d_max_mm": float(np.nanmax(d)),
        "random_poses": int(len(R_r)), "random_reachable": int(reach_r.sum()),
        "roundtrip_max_rad": float(err.max()),
    })
    return report
