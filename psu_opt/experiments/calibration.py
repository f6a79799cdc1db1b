"""Simulated calibration (paper Sec. 5, Table 5, Fig. 10): every method, without and with noise.

The virtual prototype (exact chain with the given errors) is measured at poses spread over the
workspace; each method identifies the parameter set; the report compares the identified values
with what the data can determine: for a dependent parameter nothing, for a base parameter its own
value plus the first-order share of the dependent ones it absorbs.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from psu_opt import plots
from psu_opt.errors.catalog import build_catalog, load_errors
from psu_opt.exceptions import InputError
from psu_opt.experiments.report import Report, markdown_table
from psu_opt.identification import identify
from psu_opt.kinematics import nominal_model
from psu_opt.measurement import simulate
from psu_opt.model import ManipulatorModel
from psu_opt.validation import held_out_errors

DEFAULTS = {
    "errors": "table5_errors.yaml",
    "parameters": "paper-26",
    "poses": 54,
    "noise_mm": 0.002,
    "target_sets": [["T1"], ["T1", "T2", "T3"]],
    "methods": ["linear", "iterated", "nonlinear"],
    "repetitions": 20,
    "validation_poses": 200,
}
#: Table 5's identified values (no noise, noise), by catalog name (PAPER_NOTES sec. 6).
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


def workspace_angles(cfg, n: int, rng) -> np.ndarray:
    """(n, 3) rad, uniform over the prescribed workspace."""
    lo, hi = cfg.workspace.bounds_rad().T
    return rng.uniform(lo, hi, size=(n, 3))


def _target_sets(ctx, cfg) -> list[list[int]]:
    names = cfg.tracker.target_names
    out = []
    for ts in ctx.options["target_sets"]:
        if not isinstance(ts, list) or not ts or any(t not in names for t in ts):
            raise InputError(f"{ctx.source}: options.target_sets: each entry must be a non-empty list of "
                             f"targets among {', '.join(names)}, got {ts!r}")
        out.append([names.index(t) for t in ts])
    return out


def run(ctx) -> Report:
    cfg, opt = ctx.config, ctx.options
    cat = build_catalog(cfg)
    given = load_errors(ctx.path(opt["errors"]), cat)
    methods = list(opt["methods"])
    if not methods or any(m not in ("linear", "iterated", "nonlinear") for m in methods):
        raise InputError(f"{ctx.source}: options.methods: expected a list among linear, iterated, nonlinear")
    n_poses, noise = int(opt["poses"]), float(opt["noise_mm"])
    if n_poses < 1 or noise < 0:
        raise InputError(f"{ctx.source}: options.poses must be positive and options.noise_mm non-negative")
    sets = _target_sets(ctx, cfg)
    if noise > 0:
        # The identification weighs readings by the stated tracker noise; state the simulated one.
        cfg = dataclasses.replace(cfg, tracker=dataclasses.replace(cfg.tracker, noise_std_mm=noise))
    rng = ctx.rng()
    kin = nominal_model(cfg.geometry, cfg.workspace)
    eps_true = cat.vector(given)
    d = kin.inverse_angles(workspace_angles(cfg, n_poses, rng))
    clean_all = simulate(cfg, d, eps_true, rng, noise_std_mm=0.0)
    noisy_all = simulate(cfg, d, eps_true, rng, noise_std_mm=noise)
    report = Report(title=ctx.name)
    report.text(f"## Set-up\n\n{n_poses} poses drawn uniformly over the workspace, the exact chain with the "
                f"{len(given)} given errors of `{opt['errors']}` as the manipulator, tracker noise σ = {noise} mm "
                f"per coordinate. Parameter set `{opt['parameters']}`. Relative errors are against the "
                "*recoverable* value: a base parameter's own value plus the first-order share of the dependent "
                "parameters it absorbs (see the identifiability statements).")
    results: dict = {"given": given, "target_sets": []}
    tick, close = ctx.progress_bar(len(sets) * (2 * len(methods) + int(opt["repetitions"])), "calibrations")
    for k, idx in enumerate(sets):
        tnames = [cfg.tracker.target_names[i] for i in idx]
        clean, noisy = clean_all.with_targets(idx), noisy_all.with_targets(idx)
        fits = {}
        for m in methods:
            fits[(m, "clean")] = identify(cfg, clean, m, opt["parameters"])
            tick()
            fits[(m, "noisy")] = identify(cfg, noisy, m, opt["parameters"])
            tick()
        ref = fits[(methods[-1], "noisy")]
        idf = ref.identifiability
        truth = idf.absorbed_truth(given)
        section = [f"## Targets {', '.join(tnames)}",
                   f"Identifiable: **{idf.rank} of {len(ref.names)}** parameters (condition number "
                   f"{idf.condition_number:.3g} of the tolerance-scaled H)."]
        section += [f"- {s}" for s in idf.describe()] or ["- every parameter of the set is identifiable"]
        report.text("\n".join(section))
        header = ["error", "given", "recoverable", "paper no noise", "paper noise"]
        rows = []
        for m in methods:
            header += [f"{m} no noise", f"{m} noise", f"{m} rel. err.", f"{m} σ"]
        for name in ref.names:
            paper = PAPER_TABLE5.get(name, ("—", "—"))
            row = [cat.entry(name).symbol, given.get(name, 0.0), truth.get(name, "not identifiable"), *paper]
            for m in methods:
                if name in truth:
                    a, b = fits[(m, "clean")].values[name], fits[(m, "noisy")].values[name]
                    rel = abs(b - truth[name]) / abs(truth[name]) if truth[name] else float("nan")
                    row += [a, b, rel, fits[(m, "noisy")].std[name]]
                else:
                    row += ["fixed 0", "fixed 0", "—", "—"]
            rows.append(row)
        report.text(markdown_table(header, rows, fmt="{:.4g}"))
        if k == 0:
            dev = [abs(PAPER_TABLE5[n][0] - given[n]) / abs(given[n]) for n in ref.names if n in PAPER_TABLE5 and given.get(n)]
            report.text(f"The paper's noise-free column deviates from the given values by up to {max(dev, default=0):.0%} "
                        "(mean {:.1%}): the signature of a one-shot linearised solve, whose bias here is of the same "
                        "order; the iterated and nonlinear fits recover noise-free data to round-off. The paper "
                        "reports Δh0 and Δl_c,z of a single point separately, which its data cannot separate "
                        "(above).".format(float(np.mean(dev)) if dev else 0.0))
        timing = [[m, fits[(m, "noisy")].solver.status, fits[(m, "noisy")].solver.iterations,
                   fits[(m, "noisy")].solver.seconds, fits[(m, "noisy")].residuals.rms,
                   fits[(m, "noisy")].residuals.chi2_per_dof,
                   max((abs(fits[(m, "clean")].values[n] - truth[n]) for n in truth), default=0.0)]
                  for m in methods]
        report.text("Methods on this data set (noise case; the last column is the noise-free worst error):\n\n" +
                    markdown_table(["method", "status", "iterations", "time (s)", "residual RMS (mm)", "χ²/dof",
                                    "worst |error| no noise"], timing, fmt="{:.3g}"))
        # Repetitions: the spread of the identified values against the stated sigma, and the 5% claim.
        reps = []
        for r in range(int(opt["repetitions"])):
            m_r = simulate(cfg, d, eps_true, rng, noise_std_mm=noise).with_targets(idx)
            fit = identify(cfg, m_r, "iterated", opt["parameters"])
            reps.append([fit.values[n] for n in idf.base])
            tick()
        stats = {}
        if reps:
            reps_a = np.array(reps)
            tv = np.array([truth[n] for n in idf.base])
            sd = np.array([ref.std[n] for n in idf.base])
            within = np.mean(np.abs(reps_a - tv) <= PAPER_CLAIM * np.abs(tv), axis=0)
            emp = reps_a.std(axis=0, ddof=1)
            stats = {"within_5pct_share": dict(zip(idf.base, within.tolist())),
                     "empirical_std": dict(zip(idf.base, emp.tolist())), "stated_std": dict(zip(idf.base, sd.tolist()))}
            hard = [cat.entry(n).symbol for n, s, t in zip(idf.base, sd, tv) if s > PAPER_CLAIM * abs(t) / 2]
            report.text(f"Over {len(reps)} noise repetitions (iterated method): empirical/stated σ ratio "
                        f"{np.min(emp / sd):.2f}–{np.max(emp / sd):.2f}; {np.sum(within == 1.0)} of {len(tv)} "
                        f"identifiable parameters were within {PAPER_CLAIM:.0%} in every repetition. "
                        + (f"For {', '.join(hard)} the stated σ exceeds 2.5% of the value, so no identification at "
                           f"σ = {noise} mm can promise them within 5%; the paper's 'all within 5%' can only "
                           "refer to the identifiable combinations and to a lucky draw for these."
                           if hard else "Every identifiable parameter has σ below 2.5% of its value, so the "
                           "5% claim is consistent with the noise for the identifiable combinations."))
        # Held-out validation: the manipulator commanded by each model.
        ang_v = workspace_angles(cfg, int(opt["validation_poses"]), rng)
        models = {"nominal model": ManipulatorModel.nominal(cfg)}
        models.update({f"calibrated, {m}": fits[(m, "noisy")].model for m in methods})
        truth_model = ManipulatorModel(cfg, tuple(given.items()), source="truth")
        both = {name: held_out_errors(truth_model, man, ang_v) for name, man in models.items()}
        fitted = {name: e[0] for name, e in both.items()}
        plat = {name: e[1] for name, e in both.items()}
        vrows = [[name, e.geodesic_max_deg, e.geodesic_rms_deg, plat[name].geodesic_max_deg, plat[name].geodesic_rms_deg]
                 for name, e in fitted.items()]
        report.text(f"Held-out accuracy at {len(ang_v)} new workspace poses, commanding the true manipulator "
                    "with each model. Geodesic orientation error in degrees, of the frame fitted to all datum "
                    "targets (what the tracker reports, INTERFACES.md) and of the platform frame itself "
                    "(the mechanism, against the platform orientation the model aimed for):\n\n" +
                    markdown_table(["commands from", "fitted frame max", "fitted frame RMS", "platform max",
                                    "platform RMS"], vrows, fmt="{:.3g}") +
                    ("\n\nWith one measured point, that point's offset along w is not identifiable, and it tilts "
                     "the frame fitted to all targets; the platform itself is still calibrated."
                     if len(idx) == 1 else ""))
        if k == 0:
            base = [n for n in ref.names if n in truth]
            series = {f"{m}, no noise": [fits[(m, "clean")].values[n] for n in base] for m in methods}
            series.update({f"{m}, noise": [fits[(m, "noisy")].values[n] for n in base] for m in methods[-1:]})
            report.figure("fig10_identified.png", f"Given (recoverable) and identified errors, targets {', '.join(tnames)} (Fig. 10)",
                          lambda p, base=base, series=series, rec=[truth[n] for n in base],
                          giv=[given.get(n, 0.0) for n in base]: plots.identified_bars(
                              p, [cat.entry(n).symbol for n in base], giv, rec, series))
        results["target_sets"].append({
            "targets": tnames, "identifiability": idf.to_dict(), "recoverable": truth,
            "fits": {f"{m}/{c}": {"values": f.values, "std": f.std, "solver": f.solver.to_dict(),
                                  "residuals": f.residuals.to_dict(per_pose=False)}
                     for (m, c), f in fits.items()},
            "repetitions": stats,
            "validation": {"fitted_frame": {n: e.summary() for n, e in fitted.items()},
                           "platform_frame": {n: e.summary() for n, e in plat.items()}},
        })
    close()
    report.results.update(results)
    return report
