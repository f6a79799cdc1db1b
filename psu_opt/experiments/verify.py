"""Verification of the linear error model against the exact chain (paper Sec. 3.2, Fig. 3-5).

For each error of Table 1, acting alone at its Table 1 value, at each verification pose: the pose
error of the exact chain (the virtual prototype) against the linear prediction Jc eps, as the
position error of O' and the orientation error, and their deviation. Then a convergence study:
the error scaled by 1e-3 .. 10, where the deviation must fall as O(scale^2).
"""

from __future__ import annotations

import numpy as np

from psu_opt import plots
from psu_opt.error_model import inactive_errors, linear_model, pose_error_twist
from psu_opt.errors.catalog import build_catalog
from psu_opt.errors.chain import error_chain
from psu_opt.exceptions import InputError
from psu_opt.experiments.report import Report, markdown_table
from psu_opt.kinematics import nominal_model

DEFAULTS = {
    "poses_deg": [[35.0, 15.0, 60.0], [45.0, 20.0, -30.0], [55.0, 20.0, -45.0]],
    "pose_names": ["I", "II'", "III'"],
    "paper_poses_deg": [[35.0, 15.0, 60.0], [45.0, 20.0, 120.0], [55.0, 20.0, 240.0]],
    "limb": 1,
    "scales": [1e-3, 3e-3, 1e-2, 3e-2, 0.1, 0.3, 1.0, 3.0, 10.0],
}


def run(ctx) -> Report:
    cfg, opt = ctx.config, ctx.options
    kin = nominal_model(cfg.geometry, cfg.workspace)
    chain = error_chain(cfg)
    lin = linear_model(chain)
    cat = build_catalog(cfg)
    report = Report(title=ctx.name)
    poses = np.radians(np.array(opt["poses_deg"], dtype=float))
    names_p = list(opt["pose_names"])
    if poses.ndim != 2 or poses.shape[1] != 3 or len(names_p) != len(poses):
        raise InputError(f"{ctx.source}: options.poses_deg: expected a list of [psi, theta, phi] matching pose_names")

    # The paper's Table 2 poses, checked for reachability first.
    paper = np.radians(np.array(opt["paper_poses_deg"], dtype=float))
    reach = kin.reachable(kin.rotations(paper))
    lines = [f"- ({', '.join(f'{v:g}' for v in np.degrees(p))}) deg: {'reachable' if r else 'UNREACHABLE with the Table 3 geometry'}"
             for p, r in zip(paper, reach)]
    report.text("## Verification poses\n\nThe paper's Table 2 poses:\n\n" + "\n".join(lines) +
                "\n\nAt torsion 120 or 240 deg each U joint lies about 327 mm horizontally from its slider, "
                "beyond the 280 mm legs, so those poses cannot be the ones the paper used with Table 3. "
                "This study uses " + ", ".join(f"{n} = ({', '.join(f'{v:g}' for v in np.degrees(p))})"
                                                  for n, p in zip(names_p, poses)) + " deg.")
    R = kin.rotations(poses)
    d = kin.inverse(R, labels=[f"pose {n}" for n in names_p])
    z0 = chain.nominal_joints(R)
    p0 = cfg.geometry.h_mm * np.array([0, 0, 1.0]) + cfg.geometry.h0_mm * R[:, :, 2]
    Jc = lin.jc(R)

    limb = int(opt["limb"])
    errs = [n for n in cat.subset("paper-18-types") if cat.entry(n).limb in (limb, 4)]
    rows, table = [], {}
    for name in errs:
        e = cat.entry(name)
        eps = cat.vector({name: e.table1})
        Rs, p, _ = chain.pose(d, eps, z0=z0)
        exact = pose_error_twist(R, p0, Rs, p)
        pred = Jc @ eps
        r_m, a_m = np.linalg.norm(exact[:, :3], axis=1), np.linalg.norm(exact[:, 3:], axis=1)
        r_c, a_c = np.linalg.norm(pred[:, :3], axis=1), np.linalg.norm(pred[:, 3:], axis=1)
        dev_r = np.linalg.norm(exact[:, :3] - pred[:, :3], axis=1)
        dev_a = np.linalg.norm(exact[:, 3:] - pred[:, 3:], axis=1)
        table[name] = {"symbol": e.symbol, "type_no": e.type_no, "value": e.table1, "unit": e.unit,
                       "dr_exact_mm": r_m, "dr_linear_mm": r_c, "dalpha_exact_deg": np.degrees(a_m),
                       "dalpha_linear_deg": np.degrees(a_c), "dev_r_mm": dev_r, "dev_alpha_deg": np.degrees(dev_a)}
        for k, pn in enumerate(names_p):
            rows.append([e.type_no, e.symbol, f"{e.table1:g} {e.unit}", pn, r_m[k], r_c[k], dev_r[k],
                         np.degrees(a_m[k]), np.degrees(a_c[k]), np.degrees(dev_a[k])])
    report.text("## Exact chain versus linear model (Fig. 5)\n\nEach Table 1 error alone (PSU errors in limb "
                f"{limb}). ‖δr‖ is the displacement of O′ (mm), ‖δα‖ the rotation angle (deg); 'dev' is the norm of "
                "the difference of the two error vectors, not the difference of their norms.")
    report.text(markdown_table(["no.", "error", "value", "pose", "‖δr‖ exact", "‖δr‖ linear", "dev r",
                                "‖δα‖ exact", "‖δα‖ linear", "dev α"], rows, fmt="{:.4g}"))
    # Relative to each error's largest effect over the poses, so that a pose where an error
    # happens to do almost nothing does not inflate the figure.
    rel = max(float(np.max(v["dev_alpha_deg"]) / np.max(v["dalpha_exact_deg"])) for v in table.values())
    report.text(f"Largest orientation deviation relative to the error's largest orientation effect: {rel:.2e}. "
                "It is second order, of the size of the error over its lever arm (1 mm over h0 = 75 mm "
                "is 1.3e-2 for Δh and Δh0), consistent with the paper's 'around 1e-3' at its poses.")
    report.figure("fig5_comparison.png", "Exact chain against linear model per error and pose (Fig. 5)",
                  lambda p: plots.verification_bars(p, table, names_p))

    # Convergence: each error alone, scaled; deviation summed over the verification poses.
    scales = np.array(opt["scales"], dtype=float)
    dev = np.full((len(scales), len(errs)), np.nan)
    for j, name in enumerate(errs):
        base = cat.vector({name: cat.entry(name).table1})
        for k, s in enumerate(scales):
            Rs, p, _ = chain.pose(d, s * base, z0=z0, check=False)
            exact = pose_error_twist(R, p0, Rs, p)
            dev[k, j] = np.linalg.norm(exact - Jc @ (s * base), axis=1).max()
    fit = (scales <= 1) & np.isfinite(dev).all(axis=1)
    slopes = np.array([np.polyfit(np.log10(scales[fit]), np.log10(dev[fit, j]), 1)[0] for j in range(len(errs))])
    failed = [f"{cat.entry(n).symbol} at s = {scales[k]:g}" for j, n in enumerate(errs)
              for k in range(len(scales)) if not np.isfinite(dev[k, j])]
    report.text("## Convergence\n\nEach Table 1 error alone, scaled by s from "
                f"{scales.min():g} to {scales.max():g}; deviation max over poses of ‖exact − Jc·s·ε‖ "
                "(mm and rad together). The log-log slope fitted over s ≤ 1 is 2 for a first-order-exact "
                f"model: here it lies in [{slopes.min():.3f}, {slopes.max():.3f}]."
                + (" The exact chain did not close for: " + "; ".join(failed) + "." if failed else ""))
    report.text(markdown_table(["error", "slope"] + [f"s={s:g}" for s in scales],
                               [[cat.entry(n).symbol, slopes[j]] + list(dev[:, j]) for j, n in enumerate(errs)],
                               fmt="{:.3g}"))
    report.figure("convergence.png", "Deviation of the linear model against error scale, per error",
                  lambda p: plots.convergence(p, scales, dev, [cat.entry(n).symbol for n in errs]))

    zero = inactive_errors(Jc, cat.names)
    geo_zero = [n for n in zero if cat.entry(n).limb != 0]
    report.text("## Errors with no effect on the pose\n\nThese catalog entries have a zero column in Jc at "
                "every verification pose (the zero entries the paper omits): " +
                ", ".join(f"`{n}` ({cat.entry(n).symbol})" for n in geo_zero) +
                ". Datum-target offsets do not move the platform; they act on the measurements only.")
    report.results.update({"poses_deg": np.degrees(poses), "pose_names": names_p,
                           "paper_poses_reachable": reach, "per_error": table,
                           "convergence": {"scales": scales, "errors": errs, "deviation": dev,
                                           "slope": dict(zip(errs, slopes))},
                           "inactive_errors": geo_zero, "max_relative_orientation_deviation": rel})
    return report
