"""Pose-planning study: how few poses are enough, and which ones.

For each N of the sweep, planned designs (D, A, E, K by ``psu-opt plan``), random designs (median
and the interquartile band over repetitions, or their range when there are fewer than four) and a regular grid of about N poses, each judged by one
simulated campaign on the exact chain with tracker noise: the identified parameters' σ in
tolerance units, the held-out geodesic error after compensating the true manipulator, and cond(H)
of the tolerance-scaled base Jacobian. The headline is the smallest N whose D- or K-optimal design
reaches the median held-out error of ``reference_poses`` random poses.

Any mechanism: where its poses have a position (the hexapod), the held-out position error of O'
(mm) is scored, tabled, drawn and given its headline beside the orientation; ``errors: tolerance``
draws tolerance-sized given errors; the regular grid is the 3-PSU&S's (ψ, θ, φ) only.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from psu_opt import plots
from psu_opt.config import Config
from psu_opt.design import CRITERIA, plan_poses
from psu_opt.design.criteria import percent_at_least
from psu_opt.design.planner import candidate_rows, design_condition, workspace_candidates
from psu_opt.catalog import Catalog
from psu_opt.mechanisms import build_catalog, mechanism_of, nominal_kinematics
from psu_opt.exceptions import InputError, NoConvergence, SingularDesign
from psu_opt.experiments.calibration import (TOLERANCE_ERRORS, band, band_name, check_registration_estimate, given_errors,
                                             has_paper_values, with_registration_estimate, workspace_angles)
from psu_opt.experiments.options import AUTO, Fail, option
from psu_opt.experiments.report import NOT_CONVERGED_MARK, Report, markdown_table, pose_view
from psu_opt.identification import identify
from psu_opt.identification.problem import identification_scales
from psu_opt.measurement import simulate
from psu_opt.manipulator import ManipulatorModel
from psu_opt.validation import compensation_errors


@dataclasses.dataclass(frozen=True)
class PlanningOptions:
    """Options of the ``pose_planning`` experiment."""

    errors: str = option("table5_errors.yaml", doc="the given errors (YAML), relative to the experiment, or "
                         "tolerance: each error of the parameter set drawn uniform in ±its tolerance")
    parameters: str = option("paper-26", doc="the identified parameter set")
    poses: str | int | tuple[int, ...] = option(AUTO, 1, 1e4, "the sweep of N: a size, a list of sizes, or "
                                                "auto: six sizes from the smallest full-rank design to "
                                                "reference_poses")
    reference_poses: int = option(54, 1, 1e4, "the random designs' size whose median error is the reference")
    candidates: int = option(200, 1, 1e5, "random candidate poses the planner chooses from")
    criteria: tuple[str, ...] = option(("D", "A", "E", "K"), doc="the planning criteria")
    grid: bool = option(True, doc="also judge a regular grid of about N poses")
    noise_mm: float = option(0.015, 1e-6, 10.0, "tracker noise σ (mm)")
    random_designs: int = option(10, 1, 1e4, "random designs per N")
    validation_poses: int = option(200, 1, 1e5, "held-out poses")
    registration_estimate: str = option("fixed", doc="as in the paper, the registration is known; "
                                        "translation or full plan for estimating it")

    def check(self, fail: Fail) -> None:
        sizes = list(self.poses) if isinstance(self.poses, tuple) else [self.poses]
        if self.poses != AUTO and not all(isinstance(n, int) and not isinstance(n, bool) and n >= 1 for n in sizes):
            shown = sizes if isinstance(self.poses, tuple) else self.poses
            raise fail("poses", f"expected \"auto\", a positive integer or a list of them, got {shown!r}")
        unknown = [c for c in self.criteria if c not in CRITERIA]
        if unknown or len(set(self.criteria)) != len(self.criteria):
            raise fail("criteria", f"expected a list of distinct criteria among {', '.join(CRITERIA)}, "
                       f"got {list(self.criteria)!r}"[:200])
        check_registration_estimate(self.registration_estimate, fail)


FIGURES = ("mean_sigma_tol", "max_sigma_tol", "geodesic_max_deg", "geodesic_rms_deg", "condition")
#: The figures of a mechanism whose poses have a position, besides FIGURES.
POSITION_FIGURES = ("position_max_mm", "position_rms_mm")


@dataclasses.dataclass(frozen=True)
class _Score:
    """How well a design's data calibrate: parameter σ in tolerance units, held-out geodesic
    error, and cond(H) of its poses."""

    mean_sigma_tol: float
    max_sigma_tol: float
    geodesic_max_deg: float
    geodesic_rms_deg: float
    condition: float
    #: How many base parameters the design's data determine (the set's full rank: every one).
    rank: int = 0
    #: Whether the design's fit converged.
    converged: bool = True
    #: The held-out position error of O' (mm), where the mechanism's poses have a position.
    position_max_mm: float | None = None
    position_rms_mm: float | None = None

    def to_dict(self) -> dict[str, float]:
        """The figures; the position's only where there is one."""
        return {k: v for k, v in dataclasses.asdict(self).items() if not (k in POSITION_FIGURES and v is None)}


@dataclasses.dataclass(frozen=True)
class _Judge:
    """Scores a design: one simulated campaign at its poses, identified, then compensation of the
    true manipulator at the held-out poses ``ang_v``."""

    cfg: Config
    cat: Catalog
    eps: np.ndarray
    truth: ManipulatorModel
    ang_v: np.ndarray

    def __call__(self, angles: np.ndarray, seed: int) -> _Score:
        # A generator of its own (fixed seed), so that judging draws nothing from the experiment's stream.
        d = nominal_kinematics(self.cfg).inverse_poses(angles)
        fit = identify(self.cfg, simulate(self.cfg, d, self.eps, np.random.default_rng(seed)), "iterated")
        base = fit.identifiability.base
        rel = np.array([fit.std[b] for b in base]) / (identification_scales(self.cat, base) / self.cat.scales(base))
        held = compensation_errors(self.truth, fit.model, self.ang_v)
        position = {} if held.position_mm is None else {
            "position_max_mm": float(held.position_mm.max()),
            "position_rms_mm": float(np.sqrt(np.mean(held.position_mm ** 2)))}
        return _Score(float(rel.mean()), float(rel.max()), held.geodesic_max_deg, held.geodesic_rms_deg,
                      design_condition(self.cfg, angles), rank=len(base), converged=fit.verdict.converged, **position)


def _summary(scores: list[_Score]) -> dict:
    """Median and band (interquartile, or the range of fewer than QUARTILE_MIN) of each figure over
    ``scores``; ``low`` and ``high`` are the band's ends."""
    out = {}
    position = all(getattr(s, "position_max_mm", None) is not None for s in scores)
    for f in FIGURES + (POSITION_FIGURES if position else ()):
        v = np.array([getattr(s, f) for s in scores])
        lo, hi = band(v)
        out[f] = {"median": float(np.median(v)), "low": lo, "high": hi, "band": band_name(len(v), "random designs")}
    out["converged"] = all(s.converged for s in scores)
    out["rank_min"] = min(s.rank for s in scores)
    return out


def _planning_config(ctx) -> Config:
    """The config with the experiment's parameter set and tracker noise."""
    cfg, opt = with_registration_estimate(ctx, ctx.config), ctx.options
    return dataclasses.replace(cfg, identification=dataclasses.replace(cfg.identification, parameters=opt.parameters),
                               tracker=dataclasses.replace(cfg.tracker, noise_std_mm=opt.noise_mm))


def full_rank(cfg: Config, candidates: int) -> tuple[int, int]:
    """(r, N): the base set's size over the candidates, and the fewest poses of which a D-optimal
    design determines all of it (from the counting bound r / rows per pose upwards)."""
    rng = np.random.default_rng(0)  # its own stream: the experiment's draws do not depend on it
    rows = candidate_rows(cfg, workspace_candidates(cfg, candidates, rng))[0]
    r = rows.shape[2]
    for n in range(r // rows.shape[1] + 1, candidates + 1):
        try:
            plan_poses(cfg, n, "D", np.random.default_rng(0), candidates, random_trials=1)
            return r, n
        except (SingularDesign, NoConvergence):  # no determining design of n poses: try one more
            continue
    raise SingularDesign(f"pose planning: no design of up to {candidates} poses determines the {r} base parameters",
                         needed=r)


def _sizes(opt: PlanningOptions, n_min: int) -> list[int]:
    """The sweep of N (PlanningOptions.check has checked the sizes given)."""
    if opt.poses == AUTO:
        return sorted({int(round(x)) for x in np.geomspace(n_min, max(opt.reference_poses, n_min), 6)})
    return sorted(set(opt.poses if isinstance(opt.poses, tuple) else [opt.poses]))


def poses_key(cfg: Config) -> str:
    """The results key of a design's poses, in the pose columns' units: ``poses_deg`` for a mechanism
    whose pose is its orientation (the 3-PSU&S), else ``poses`` (mm and deg)."""
    return "poses" if mechanism_of(cfg).has_position else "poses_deg"


def check_grid(ctx, cfg: Config) -> None:
    """The regular grid is drawn over the paper's machine's (ψ, θ, φ) only: refuse ``grid: true`` for another."""
    if ctx.options.grid and not has_paper_values(cfg):
        raise InputError(f"{ctx.source}: options.grid: the regular grid is drawn over the 3-PSU&S's (ψ, θ, φ) only; "
                         f"give grid: false for the {mechanism_of(cfg).title}")


def grid_angles(cfg: Config, n: int) -> np.ndarray:
    """About ``n`` poses on a regular grid over the workspace (cell centres, reachable and well
    conditioned), psi with four times the points of theta and phi."""
    k = max(1, int(round((n / 4.0) ** (1.0 / 3.0))))
    counts = (max(1, int(round(n / k ** 2))), k, k)
    axes = [lo + (np.arange(c) + 0.5) * (hi - lo) / c for (lo, hi), c in zip(cfg.workspace.bounds_rad(), counts)]
    ang = np.array(np.meshgrid(*axes, indexing="ij")).reshape(3, -1).T
    kin = nominal_kinematics(cfg)
    return ang[kin.reachable(kin.rotations(ang))]


def _designs_at(ctx, cfg: Config, judge: _Judge, n: int, rng, tick) -> dict:
    """Every design of ``n`` poses, scored: random (summary), grid, and each criterion."""
    opt = ctx.options
    rand = []
    for k in range(opt.random_designs):
        rand.append(judge(workspace_angles(cfg, n, rng), 1000 * n + k))
        tick()
    out = {"random": {**_summary(rand), "designs": [r.to_dict() for r in rand]}}
    if opt.grid:
        g = grid_angles(cfg, n)
        out["grid"] = {**judge(g, 500 * n).to_dict(), "poses": len(g)}
    for c in opt.criteria:
        try:
            plan = plan_poses(cfg, n, c, rng, opt.candidates)
        except (SingularDesign, NoConvergence) as exc:  # no full-rank design of n poses among the candidates
            out[c] = {"failed": str(exc)}
            continue
        out[c] = {**judge(plan.poses, 2000 * n).to_dict(), "certificate": plan.sidecar(),
                  poses_key(cfg): mechanism_of(cfg).poses_to_output(plan.poses)}
        tick()
    return out


def _figure(entry: dict, f: str) -> tuple[float, float, float]:
    """(median, low, high) of a figure for one design entry (a single design: all three equal)."""
    if "failed" in entry:
        return (np.nan,) * 3
    if isinstance(entry.get(f), dict):
        return entry[f]["median"], entry[f]["low"], entry[f]["high"]
    return (entry[f],) * 3


def _rows(sweep: dict, labels: list[str], r: int, figures=FIGURES) -> list[list]:
    rows = []
    for n, designs in sweep.items():
        for key in labels:
            e = designs.get(key)
            if e is None:
                continue
            if "failed" in e:
                rows.append([n, _label(key, e), "no full-rank design", *[""] * len(figures)])
                continue
            med = [_figure(e, f)[0] for f in figures]
            cert = e.get("certificate", {}).get("planned_design", {}).get("efficiency_at_least")
            rank = e.get("rank_min", e.get("rank", r))
            label = _label(key, e) + ("" if rank >= r else f" (rank {rank} of {r})")
            rows.append([n, label, *med, "—" if cert is None else percent_at_least(cert, 1)])
    return rows


def _label(key: str, e: dict) -> str:
    base = {"random": "random (median)", "grid": f"grid ({e.get('poses', '?')} poses)"}.get(key, f"{key}-optimal")
    return base if e.get("converged", True) or "failed" in e else f"{base} {NOT_CONVERGED_MARK}"


def _headline(sweep: dict, reference: float, ref_n: int, criteria, figure: str = "geodesic_max_deg", unit: str = "deg",
              error: str = "") -> str:
    """The headline of one held-out ``figure`` (``error`` names it where there are several)."""
    hits = [n for n, d in sweep.items() for c in ("D", "K") if c in criteria and "failed" not in d.get(c, {"failed": 1})
            and d[c][figure] <= reference]
    first = min(sweep)
    where = (f"the smallest N whose D- or K-optimal design reaches it is {min(hits)}" if hits and min(hits) > first else
             f"a D- or K-optimal design reaches it already at N = {first}, the smallest N tried: the smallest such N "
             f"is at or below {first}" if hits else
             f"no D- or K-optimal design of the sweep's sizes ({', '.join(map(str, sweep))}) reaches it")
    return (f"median held-out max {error + ' ' if error else ''}error of {ref_n} random poses: {reference:.3g} {unit}; "
            + where)


def _held_out_figures(cfg: Config) -> list[tuple[str, str, str, str]]:
    """(max figure, RMS figure, unit, name) of each held-out error: the orientation's, and the
    position's where the mechanism's poses have one (then each is named)."""
    if not mechanism_of(cfg).has_position:
        return [("geodesic_max_deg", "geodesic_rms_deg", "deg", "")]
    return [("position_max_mm", "position_rms_mm", "mm", "position"),
            ("geodesic_max_deg", "geodesic_rms_deg", "deg", "orientation")]


def _setup_text(opt, sizes: list[int], n_given: int, n_held: int, n_validation: int, rank: tuple[int, int]) -> str:
    """The report's set-up paragraph: the sizes, the errors, the noise, what is measured held out."""
    errors = (f"{n_given} errors drawn uniform in ±their tolerance (seeded)" if opt.errors == TOLERANCE_ERRORS
              else f"the errors of `{opt.errors}`")
    measured = ("the geodesic error" if n_held == 1 else
                "the position error of O' (mm) and the geodesic orientation error (deg)")
    return (f"## Set-up\n\nN = {', '.join(map(str, sizes))} poses; parameter set `{opt.parameters}`, "
            f"{errors}, tracker noise {opt.noise_mm} mm, registration "
            f"`{opt.registration_estimate}`, identification `iterated`. Planned designs choose from "
            f"{opt.candidates} random candidates; random designs: {opt.random_designs} per N. σ is in units "
            f"of each parameter's tolerance; held-out: {measured} after compensation at {n_validation} "
            "new poses; cond(H) of the tolerance-scaled base Jacobian; the last column the planned poses' proven "
            "efficiency against any design of that size, in the criterion's own sense. The set has "
            f"{rank[0]} base parameters over the candidates; the fewest poses of a D-optimal design that determines "
            f"them all is {rank[1]}. A design marked (rank k of {rank[0]}) determines only k: its σ is of those "
                "k, not comparable with the others'.")


def _report(ctx, cfg: Config, sizes: list[int], sweep: dict, ref: dict, ref_n: int, n_validation: int,
            rank: tuple[int, int], n_given: int) -> Report:
    opt = ctx.options
    labels = ["random", "grid", *opt.criteria]
    held = _held_out_figures(cfg)
    report = Report(title=ctx.name)
    report.text(_setup_text(opt, sizes, n_given, len(held), n_validation, rank))
    figures = FIGURES[:2] + tuple(f for mx, rms, _, _ in held for f in (mx, rms)) + FIGURES[4:]
    held_header = [h for _, _, unit, name in held for h in
                   (f"held-out max{' ' + name if name else ''} ({unit})", f"held-out RMS{' ' + name if name else ''} ({unit})")]
    report.text(markdown_table(["N", "design", "mean σ/tol", "max σ/tol", *held_header,
                                "cond(H)", "efficiency ≥"], _rows(sweep, labels, rank[0], figures), fmt="{:.4g}"))
    ns = np.array(sizes, dtype=float)
    bname = band_name(opt.random_designs, "random designs")

    def series(f):  # {design: (median, low, high) against N}
        names = {"random": f"random (median, {bname})", "grid": "grid (about N poses)"}
        return {names.get(k, f"{k}-optimal"): tuple(np.array([_figure(sweep[n].get(k, {"failed": 1}), f)[i] for n in sizes])
                                     for i in range(3))
                for k in labels if any(k in sweep[n] for n in sizes)}

    for mx, _, unit, name in held:
        # The orientation's file and caption are those of a mechanism without a position.
        named = f"{name} " if name else ""
        filename = "planning_error.png" if mx == "geodesic_max_deg" else f"planning_{name}.png"
        report.figure(filename, f"Held-out max {named}error after calibration against N (random: median and "
                      f"{bname})", lambda p, mx=mx, label=f"held-out max {named}error ({unit})",
                      reference=ref[mx]["median"]: plots.design_curves(
                          p, ns, series(mx), label, reference, f"median of {ref_n} random poses"))
    report.figure("planning_sigma.png", "Mean parameter σ (tolerance units) against N",
                  lambda p: plots.design_curves(p, ns, series("mean_sigma_tol"), "mean σ / tolerance"))
    _poses_figure(report, cfg, sweep, sizes[-1], opt.criteria)
    for mx, _, unit, name in held:
        report.headlines.append(_headline(sweep, ref[mx]["median"], ref_n, opt.criteria, mx, unit, name))
        report.text(f"**Headline.** {report.headlines[-1]}.")
    return report


def _poses_figure(report: Report, cfg: Config, sweep: dict, n_show: int, criteria) -> None:
    """The planned poses of the largest N over the workspace, in the mechanism's pose view."""
    key = poses_key(cfg)
    planned = {f"{c}-optimal": sweep[n_show][c][key] for c in criteria if key in sweep[n_show][c]}
    if planned:
        view = pose_view(mechanism_of(cfg), cfg.workspace)
        report.figure("planning_poses.png", f"The planned poses of N = {n_show} over the workspace{view.form}",
                      lambda p: plots.workspace_poses(p, planned, view))


def run(ctx) -> Report:
    opt = ctx.options
    cfg = _planning_config(ctx)
    check_grid(ctx, cfg)
    cat = build_catalog(cfg)
    given = given_errors(ctx, cat, opt.errors, opt.parameters)
    truth = ManipulatorModel(cfg, tuple(given.items()), source="truth")
    rank = full_rank(cfg, opt.candidates)
    sizes, rng = _sizes(opt, rank[1]), ctx.rng()
    judge = _Judge(cfg, cat, cat.vector(given), truth, workspace_angles(cfg, opt.validation_poses, rng))
    per_n = opt.random_designs + len(opt.criteria)
    tick, close = ctx.progress_bar(per_n * len(sizes) + opt.random_designs, "designs")
    sweep = {n: _designs_at(ctx, cfg, judge, n, rng, tick) for n in sizes}
    ref_n = opt.reference_poses
    ref = sweep[ref_n]["random"] if ref_n in sweep else _summary(
        [judge(workspace_angles(cfg, ref_n, rng), 7000 + k) for k in range(opt.random_designs)])
    close()
    report = _report(ctx, cfg, sizes, sweep, ref, ref_n, len(judge.ang_v), rank, len(given))
    report.results.update({"base_parameters": rank[0], "smallest_full_rank_design": rank[1], "sizes": sizes, "reference": {"poses": ref_n, **ref}, "sweep": {str(n): v for n, v in sweep.items()}})
    return report
