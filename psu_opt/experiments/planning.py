"""Pose-planning study: planned (D, A, E) against random measurement poses, judged by the
uncertainty of the identified parameters and by held-out compensation accuracy."""

from __future__ import annotations

import dataclasses

import numpy as np

from psu_opt import plots
from psu_opt.config import Config
from psu_opt.design import plan_poses
from psu_opt.design.criteria import percent_at_least
from psu_opt.design.planner import design_condition
from psu_opt.errors.catalog import Catalog, build_catalog, load_errors
from psu_opt.exceptions import InputError
from psu_opt.experiments.calibration import with_registration_estimate, workspace_angles
from psu_opt.experiments.report import NOT_CONVERGED_MARK, Report, markdown_table
from psu_opt.identification import identify
from psu_opt.identification.problem import identification_scales
from psu_opt.kinematics import nominal_model
from psu_opt.kinematics.rotation import angles_deg_for_output
from psu_opt.measurement import simulate
from psu_opt.model import ManipulatorModel
from psu_opt.validation import compensation_errors

DEFAULTS = {
    "errors": "table5_errors.yaml",
    "parameters": "paper-26",
    "poses": 30,
    "candidates": 200,
    "criteria": ["D", "A", "E", "K"],
    "noise_mm": 0.015,
    "random_designs": 10,
    "validation_poses": 200,
    # As in the paper, the registration is known; ``translation`` or ``full`` plan for estimating it.
    "registration_estimate": "fixed",
}


@dataclasses.dataclass(frozen=True)
class _Score:
    """How well a design's data calibrate: parameter σ in tolerance units, held-out geodesic error."""

    mean_sigma_tol: float
    max_sigma_tol: float
    geodesic_max_deg: float
    geodesic_rms_deg: float
    #: Whether the design's fit converged (a median keeps it only if all did).
    converged: bool = True

    def cells(self) -> list[float]:
        return [self.mean_sigma_tol, self.max_sigma_tol, self.geodesic_max_deg, self.geodesic_rms_deg]

    def to_dict(self) -> dict[str, float]:
        return dataclasses.asdict(self)

    @staticmethod
    def median(scores: list["_Score"]) -> "_Score":
        """Each figure's median over ``scores``, figure by figure."""
        return _Score(*(float(np.median(col)) for col in zip(*(s.cells() for s in scores))),
                      converged=all(s.converged for s in scores))


@dataclasses.dataclass(frozen=True)
class _Judge:
    """Scores a design: one simulated campaign at its joint values, identified, then compensation
    of the true manipulator at the held-out poses ``ang_v``."""

    cfg: Config
    cat: Catalog
    eps: np.ndarray
    truth: ManipulatorModel
    ang_v: np.ndarray

    def __call__(self, d: np.ndarray, seed: int) -> _Score:
        # A generator of its own (fixed seed), so that judging draws nothing from the experiment's stream.
        fit = identify(self.cfg, simulate(self.cfg, d, self.eps, np.random.default_rng(seed)), "iterated")
        base = fit.identifiability.base
        rel = np.array([fit.std[b] for b in base]) / (identification_scales(self.cat, base) / self.cat.scales(base))
        held = compensation_errors(self.truth, fit.model, self.ang_v)
        return _Score(float(rel.mean()), float(rel.max()), held.geodesic_max_deg, held.geodesic_rms_deg,
                      converged=fit.verdict.converged)


def _planning_config(ctx) -> Config:
    """The config with the experiment's parameter set and tracker noise."""
    cfg, opt = with_registration_estimate(ctx, ctx.config), ctx.options
    return dataclasses.replace(cfg, identification=dataclasses.replace(cfg.identification, parameters=opt["parameters"]),
                               tracker=dataclasses.replace(cfg.tracker, noise_std_mm=float(opt["noise_mm"])))


def _random_designs(cfg: Config, judge: _Judge, n: int, count: int, rng, tick) -> tuple[list, dict]:
    """Score ``count`` designs of ``n`` random workspace poses: (the median's table row, results)."""
    kin = nominal_model(cfg.geometry, cfg.workspace)
    rand, conds = [], []
    for k in range(count):
        ang = workspace_angles(cfg, n, rng)
        rand.append(judge(kin.inverse_angles(ang), 1000 + k))
        conds.append(design_condition(cfg, ang))
        tick()
    med = _Score.median(rand)
    label = f"random (median of {len(rand)})"
    row = [label if med.converged else f"{label} {NOT_CONVERGED_MARK}", "—", *med.cells(), "—", "—", float(np.median(conds))]
    return row, {"median": med.to_dict(), "designs": [r.to_dict() for r in rand], "condition": conds}


def _planned_design(cfg: Config, judge: _Judge, n: int, criterion: str, candidates: int, rng) -> tuple[list, dict]:
    """Plan ``n`` poses by ``criterion`` and score them: (table row, results)."""
    plan = plan_poses(cfg, n, criterion, rng, candidates)
    r = judge(plan.d_mm, 2000)
    better = float(np.mean(plan.value > plan.random_values))
    row = [f"{criterion}-optimal" + ("" if r.converged else f" {NOT_CONVERGED_MARK}"), f"{better:.0%}", *r.cells(),
           percent_at_least(plan.design.efficiency), percent_at_least(plan.efficiency, 1), plan.condition]
    return row, {**r.to_dict(), "poses_deg": angles_deg_for_output(plan.angles_rad), "certificate": plan.sidecar(),
                 "criterion": plan.value, "random_criterion": plan.random_values.tolist(),
                 "condition": plan.condition, "random_condition_median": float(np.median(plan.random_condition))}


def _planning_text(opt: dict, n: int, n_validation: int) -> str:
    return (f"## Set-up\n\n{n} poses per design, parameter set `{opt['parameters']}`, the errors of "
            f"`{opt['errors']}`, tracker noise {opt['noise_mm']} mm, tracker registration "
            f"`{opt['registration_estimate']}`, identification `iterated`. Planned designs "
            f"choose from {opt['candidates']} random well-conditioned candidates (`psu-opt plan`). σ is in units "
            f"of each parameter's tolerance; held-out accuracy is the geodesic error after compensation at "
            f"{n_validation} new poses.")


def run(ctx) -> Report:
    opt = ctx.options
    cfg = _planning_config(ctx)
    cat = build_catalog(cfg)
    given = load_errors(ctx.path(opt["errors"]), cat)
    truth = ManipulatorModel(cfg, tuple(given.items()), source="truth")
    n = int(opt["poses"])
    if n < 1 or int(opt["random_designs"]) < 1:
        raise InputError(f"{ctx.source}: options.poses and options.random_designs must be positive")
    rng = ctx.rng()
    judge = _Judge(cfg, cat, cat.vector(given), truth, workspace_angles(cfg, int(opt["validation_poses"]), rng))
    tick, close = ctx.progress_bar(int(opt["random_designs"]) + len(opt["criteria"]), "designs")
    row, random_results = _random_designs(cfg, judge, n, int(opt["random_designs"]), rng, tick)
    rows, results = [row], {"random": random_results}
    for c in opt["criteria"]:
        row, results[c] = _planned_design(cfg, judge, n, c, int(opt["candidates"]), rng)
        rows.append(row)
        tick()
    close()
    report = Report(title=ctx.name)
    report.text(_planning_text(opt, n, len(judge.ang_v)))
    report.text(markdown_table(["design", "beats random sets (own criterion)", "mean σ/tol", "max σ/tol",
                                "held-out max (deg)", "held-out RMS (deg)", "approximate design certified",
                                "N poses: efficiency ≥", "cond(H)"], rows, fmt="{:.4g}"))
    report.text("Certified: the approximate design's proven efficiency against the best design on the "
                "candidates; N poses: a lower bound on the planned poses' efficiency against any design of the "
                "same size, in the criterion's own sense. cond(H) is of the tolerance-scaled base Jacobian.")
    labels = [r[0] for r in rows]
    report.figure("planning_sigma.png", "Mean parameter σ (tolerance units) by design",
                  lambda p: plots.bars(p, labels, np.array([r[2] for r in rows]), "mean σ / tolerance"))
    planned = {f"{c}-optimal": results[c]["poses_deg"] for c in opt["criteria"]}
    report.figure("planning_poses.png", "The planned poses over the workspace (Fig. 8 form)",
                  lambda p: plots.workspace_poses(p, planned, cfg.workspace.theta_deg[1]))
    report.results.update(results)
    med = results["random"]["median"]
    report.headlines.append(f"held-out max after calibration: random designs {med['geodesic_max_deg']:.3g} deg "
                            "(median), " + ", ".join(f"{c}-optimal {results[c]['geodesic_max_deg']:.3g} deg"
                                                     for c in opt["criteria"]))
    return report
