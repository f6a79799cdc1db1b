"""Sensitivity study (paper Sec. 4, Fig. 6) and the joint pre-calibration error analysis."""

from __future__ import annotations

import dataclasses

import numpy as np

from psu_opt import plots
from psu_opt.mechanisms import build_catalog, exact_chain, mechanism_of, nominal_kinematics, sample_poses
from psu_opt.experiments.options import Fail, option
from psu_opt.experiments.report import Report, markdown_table
from psu_opt.rotation import angle_errors_deg, numeric
from psu_opt.sensitivity import SIGMA_PER_TOLERANCE, paper_indices, reproducing_thresholds, select, variance_shares

@dataclasses.dataclass(frozen=True)
class WorkspaceSample:
    """The workspace poses of the sensitivity indices."""

    mode: str = option("random", doc="'random' (uniform) or 'grid' (about count poses)")
    count: int = option(1000, 1, 1e6, "how many poses")

    def check(self, fail: Fail) -> None:
        if self.mode not in ("random", "grid"):
            raise fail("mode", f"expected 'random' or 'grid', got {self.mode!r}")


@dataclasses.dataclass(frozen=True)
class JointDraws:
    """The joint pre-calibration analysis: all errors drawn together, one draw per pose."""

    poses: int = option(4000, 1, 1e6, "random workspace poses (linear model)")
    exact_subsample: int = option(300, 1, 1e5, "of them, how many also through the exact chain")


@dataclasses.dataclass(frozen=True)
class SensitivityOptions:
    """Options of the ``sensitivity`` experiment."""

    workspace_sample: WorkspaceSample = option(WorkspaceSample(), doc="the poses of the indices")
    draws: int = option(1000, 1, 1e6, "Monte-Carlo draws per error type")
    limbs: tuple[int, ...] = option((1,), 1, 3, "the PSU limbs whose error types are drawn")
    threshold: float = option(0.1, 0.0, 1.0, "negligible below this fraction of the largest index")
    joint: JointDraws = option(JointDraws(), doc="the joint analysis")

    def check(self, fail: Fail) -> None:
        if any(int(x) not in (1, 2, 3) for x in self.limbs):
            raise fail("limbs", "expected PSU limb numbers among 1, 2, 3")
#: The paper's Sec. 4 conclusion: these types are negligible under Table 4.
PAPER_NEGLIGIBLE = ("dx56", "dx23", "dx34", "dz34", "dx76", "dy76", "dx12_s", "dx23_s", "dz23_s", "da34_s")


def sample_workspace(ctx, kin, rng):
    opt = ctx.options.workspace_sample
    ws = ctx.config.workspace
    n = opt.count
    if opt.mode == "random":
        ang = sample_poses(ctx.config, n, rng)
    else:  # "grid"; WorkspaceSample.check allows no other
        k = max(2, round(n ** (1 / 3)))
        axes = [np.linspace(*np.radians(r), k) for r in (ws.psi_deg, ws.theta_deg, ws.phi_deg)]
        ang = np.stack([g.ravel() for g in np.meshgrid(*axes, indexing="ij")], axis=1)
    return kin.rotations(ang)


@dataclasses.dataclass(frozen=True)
class _Joint:
    """All errors drawn together, one draw per pose: linear-model geodesic errors at every pose and
    (dpsi, dtheta, dphi), the exact chain's on the first ``m`` poses, first-order variance shares."""

    n_poses: int
    m: int
    geo_lin: np.ndarray
    ang_lin: np.ndarray
    geo_ex: np.ndarray
    shares: dict[str, float]

    def quantiles(self, q: list[int]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Geodesic quantiles: linear model, linear model on the exact chain's subsample, exact chain."""
        return np.percentile(self.geo_lin, q), np.percentile(self.geo_lin[:self.m], q), np.percentile(self.geo_ex, q)


def _symbols(cat, ind) -> dict[str, str]:
    """Each error type's symbol, that of its first member."""
    return {t: cat.entry(ind.members[t][0]).symbol for t in ind.types}


def _indices_text(opt: SensitivityOptions, n_poses: int, limbs: list[int]) -> str:
    return ("## Global sensitivity indices (Eq. 27-28, Fig. 6)\n\n"
            f"{n_poses} workspace poses ({opt.workspace_sample.mode}), N = {opt.draws} draws per "
            f"type, σ = tolerance/6, PSU types in limb(s) {limbs}. μ_r is in µm, μ_α in arc seconds. "
            f"Rule: a type is negligible when both its indices are below {opt.threshold:g} × the "
            "largest index of their kind.")


def _indices_table(cat, ind, retained: list[str]) -> str:
    sym = _symbols(cat, ind)
    rows = [[cat.entry(ind.members[t][0]).type_no, sym[t], cat.entry(ind.members[t][0]).tolerance,
             ind.mu_r[k] * 1e3, np.degrees(ind.mu_alpha[k]) * 3600, "retained" if t in retained else "negligible",
             "negligible" if t in PAPER_NEGLIGIBLE else "retained"]
            for k, t in enumerate(ind.types)]
    return markdown_table(["no.", "error", "tol.", "μ_r (µm)", "μ_α (arcsec)", "this rule", "paper"],
                          rows, fmt="{:.4g}")


def _paper_agreement_text(cat, ind, negligible: list[str], differ: list[str]) -> str:
    """Where this rule and the paper's list of negligible types part."""
    sym = _symbols(cat, ind)
    return ("The paper's list of negligible errors (Sec. 4) and this rule " +
            ("agree on every type." if not differ else
             "differ on: " + ", ".join(f"{sym[t]} (paper: {'negligible' if t in PAPER_NEGLIGIBLE else 'retained'}, "
                                       f"here: {'negligible' if t in negligible else 'retained'}, "
                                       f"μ_α = {np.degrees(ind.mu_alpha[ind.types.index(t)]) * 3600:.3g}″)"
                                       for t in differ) +
             "."))


def _paper_rule_text(ind) -> str:
    """Whether a threshold on the orientation index alone reproduces the paper's list, from the indices."""
    span = reproducing_thresholds(ind, list(PAPER_NEGLIGIBLE))
    if span is None:
        return ("No single threshold on the orientation index μ_α alone (relative to the largest) reproduces the "
                "paper's list of negligible types here: some type the paper keeps has a smaller μ_α than one it drops.")
    return (f"Ranked by the orientation index μ_α alone, the paper's {len(PAPER_NEGLIGIBLE)} negligible types are the "
            f"{len(PAPER_NEGLIGIBLE)} smallest here: any threshold from {span[0]:.3g} (the largest of them) up to "
            f"{span[1]:.3g} (the smallest retained type) times the largest μ_α reproduces the paper's split of the "
            f"{len(ind.types)} types exactly ({len(ind.types) - len(PAPER_NEGLIGIBLE)} retained, {len(PAPER_NEGLIGIBLE)} "
            "negligible). The rule above, on both indices at the "
            "stated threshold, is this project's; the paper's list reads as this orientation-index rule.")


def _indices_figures(report: Report, cat, ind, retained: list[str], threshold: float) -> None:
    sym = _symbols(cat, ind)
    labels = [sym[t] for t in ind.types]
    kept = np.array([t in retained for t in ind.types])
    paper = np.array([t in PAPER_NEGLIGIBLE for t in ind.types])
    for name, title, values, unit in (("fig6a_mu_r.png", "Position sensitivity μ_r per error type (Fig. 6a)",
                                       ind.mu_r * 1e3, "μ_r (µm)"),
                                      ("fig6b_mu_alpha.png", "Orientation sensitivity μ_α per error type (Fig. 6b)",
                                       np.degrees(ind.mu_alpha) * 3600, "μ_α (arcsec)")):
        report.figure(name, title + f"; the line is {threshold:g} × the largest, hatched: the paper's negligible types",
                      lambda p, v=values, u=unit: plots.sensitivity_bars(p, labels, v, u, threshold * v.max(), kept, paper))


def _joint_draws(cfg, cat, kin, chain, lin, names: list[str], jopt: JointDraws, rng) -> _Joint:
    """Draw every error of ``names`` at random poses; propagate by the linear model and, on a
    subsample, by the exact chain with the same draws."""
    idx = [cat.index[n] for n in names]
    sigma = cat.tolerances_internal(names) * SIGMA_PER_TOLERANCE
    Rj = kin.rotations(sample_poses(cfg, jopt.poses, rng))
    Jj = lin.jc(Rj)
    eps = np.zeros((len(Rj), chain.n))
    eps[:, idx] = rng.normal(size=(len(Rj), len(idx))) * sigma
    omega = np.einsum("pij,pj->pi", Jj[:, 3:], eps)
    R_lin = numeric.cayley(omega) @ Rj
    geo_lin = np.degrees(numeric.geodesic_angle(Rj, R_lin))
    ang_lin = angle_errors_deg(Rj, R_lin)
    m = min(jopt.exact_subsample, len(Rj))
    R_ex, _, _ = chain.pose(kin.inverse(Rj[:m]), eps[:m], z0=chain.nominal_joints(Rj[:m]))
    geo_ex = np.degrees(numeric.geodesic_angle(Rj[:m], R_ex))
    return _Joint(len(Rj), m, geo_lin, ang_lin, geo_ex, variance_shares(cat, Jj, names))


def _joint_text(report: Report, cat, names: list[str], joint: _Joint, q: list[int]) -> None:
    """The joint analysis: geodesic quantiles, components, variance shares by type."""
    ql, ql_sub, qe = joint.quantiles(q)
    report.text("## All errors together, before calibration\n\n"
                f"Every error of the 18 types in all limbs drawn from N(0, (tol/6)²), one draw per pose at "
                f"{joint.n_poses} random workspace poses. Orientation error from the linear model, checked with the "
                f"exact chain on the first {joint.m} poses (same draws).")
    report.text(markdown_table(["quantile", "geodesic, linear (deg)", "linear, same subsample", "exact chain (deg)"],
                               [[f"{k}%", a, b, c] for k, a, b, c in zip(q, ql, ql_sub, qe)], fmt="{:.5f}"))
    ang_lin = joint.ang_lin
    report.text(markdown_table(["component", "RMS (deg)", "99% |.| (deg)"],
                               [[c, float(np.sqrt(np.mean(ang_lin[:, k] ** 2))), float(np.percentile(np.abs(ang_lin[:, k]), 99))]
                                for k, c in enumerate(["Δψ", "Δθ", "Δφ"])], fmt="{:.5f}") +
                "\n\nΔψ is inflated at small tilt, where ψ is ill-conditioned; the geodesic angle is the honest number.")
    top = sorted(joint.shares.items(), key=lambda kv: -kv[1])
    report.text("Share of orientation-error variance by error type (first order; a PSU type sums its "
                "three limbs):\n\n" +
                markdown_table(["type", "error (limb 1)", "share"],
                               [[k, cat.entry(next(n for n in names if cat.entry(n).type_key == k)).symbol, v]
                                for k, v in top], fmt="{:.3f}"))


def _joint_figure(report: Report, joint: _Joint) -> None:
    report.figure("joint_geodesic.png", "Orientation error before calibration, all errors together",
                  lambda p: plots.histogram(p, joint.geo_lin, "geodesic error (deg)", "linear model vs exact chain",
                                            overlay=joint.geo_ex, labels=("linear model", "exact chain subsample")))


def run(ctx) -> Report:
    cfg, opt = ctx.config, ctx.options
    kin = nominal_kinematics(cfg)
    chain = exact_chain(cfg)
    cat = build_catalog(cfg)
    lin = mechanism_of(cfg).linear_model(chain)
    rng = ctx.rng()
    report = Report(title=ctx.name)
    limbs = [int(x) for x in opt.limbs]

    R = sample_workspace(ctx, kin, rng)
    tick, close = ctx.progress_bar(len(cat.spec.types), "sensitivity indices")
    ind = paper_indices(cat, lin.jc(R), cat.spec.types, limbs, opt.draws, rng, tick)
    close()
    retained, negligible = select(ind, opt.threshold)
    differ = [t for t in ind.types if (t in negligible) != (t in PAPER_NEGLIGIBLE)]
    report.text(_indices_text(opt, len(R), limbs))
    report.text(_indices_table(cat, ind, retained))
    report.text(_paper_agreement_text(cat, ind, negligible, differ))
    report.text(_paper_rule_text(ind))
    _indices_figures(report, cat, ind, retained, opt.threshold)

    # Joint analysis: all errors with a tolerance, every limb, drawn together.
    names = [n for n in cat.subset("paper-18-types")]
    joint = _joint_draws(cfg, cat, kin, chain, lin, names, opt.joint, rng)
    q = [50, 90, 99]
    ql, ql_sub, qe = joint.quantiles(q)
    _joint_text(report, cat, names, joint, q)
    _joint_figure(report, joint)
    report.results.update({
        "types": list(ind.types), "mu_r_mm": dict(zip(ind.types, ind.mu_r)),
        "mu_alpha_deg": dict(zip(ind.types, np.degrees(ind.mu_alpha))),
        "retained": retained, "negligible": negligible, "paper_negligible": list(PAPER_NEGLIGIBLE),
        "differs_from_paper": differ,
        "joint": {"quantiles": q, "geodesic_linear_deg": ql, "geodesic_linear_subsample_deg": ql_sub,
                  "geodesic_exact_deg": qe, "variance_share": joint.shares},
    })
    report.headlines.append(f"{len(retained)} of {len(ind.types)} error types retained ({len(differ)} differ from the "
                            f"paper); orientation error before calibration: median {qe[0]:.3g} deg, 99% {qe[2]:.3g} deg "
                            "(exact chain)")
    return report
