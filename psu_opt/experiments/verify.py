"""Verification of the linear error model against the exact chain (paper Sec. 3.2, Fig. 3-5).

For each error of Table 1, acting alone at its Table 1 value, at each verification pose: the pose
error of the exact chain (the virtual prototype) against the linear prediction Jc eps, as the
position error of O' and the orientation error, and their deviation. Then a convergence study:
the error scaled by 1e-3 .. 10, where the deviation must fall as O(scale^2).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from psu_opt import plots
from psu_opt.mechanisms import build_catalog, exact_chain, mechanism_of, nominal_kinematics
from psu_opt.numerics import inactive_errors, pose_error_twist
from psu_opt.experiments.options import Fail, option
from psu_opt.experiments.report import Report, markdown_table

@dataclasses.dataclass(frozen=True)
class VerifyOptions:
    """Options of the ``verify_error_model`` experiment."""

    poses_deg: tuple[tuple[float, ...], ...] = option(
        ((35.0, 15.0, 60.0), (45.0, 20.0, -30.0), (55.0, 20.0, -45.0)), 0.0, 60.0,
        "the verification poses [psi, theta, phi] (deg); the tilt theta within [0, 60]", column=(1, "theta", 3))
    pose_names: tuple[str, ...] = option(("I", "II'", "III'"), doc="a name per verification pose")
    paper_poses_deg: tuple[tuple[float, ...], ...] = option(
        ((35.0, 15.0, 60.0), (45.0, 20.0, 120.0), (55.0, 20.0, 240.0)),
        doc="the paper's Table 2 poses (deg), checked for reachability")
    limb: int = option(1, 1, 3, "the PSU limb whose errors are checked")
    scales: tuple[float, ...] = option((1e-3, 3e-3, 1e-2, 3e-2, 0.1, 0.3, 1.0, 3.0, 10.0), 1e-6, 100.0,
                                       "the convergence study's error scales")

    def check(self, fail: Fail) -> None:
        if any(len(p) != 3 for p in self.poses_deg) or len(self.pose_names) != len(self.poses_deg):
            raise fail("poses_deg", "expected a list of [psi, theta, phi] matching pose_names")


@dataclasses.dataclass(frozen=True)
class _Poses:
    """The verification poses and what each error's check needs there: orientations, joint values,
    nominal closed joints, the nominal position of O' and the linear model's Jc."""

    names: list[str]
    R: np.ndarray
    d: np.ndarray
    z0: np.ndarray
    p0: np.ndarray
    Jc: np.ndarray


@dataclasses.dataclass(frozen=True)
class _ErrorCheck:
    """One error alone at each verification pose: exact and linear ‖δr‖ (mm) and ‖δα‖ (deg), and the
    norms of the differences of the two error vectors."""

    dr_exact_mm: np.ndarray
    dr_linear_mm: np.ndarray
    dalpha_exact_deg: np.ndarray
    dalpha_linear_deg: np.ndarray
    dev_r_mm: np.ndarray
    dev_alpha_deg: np.ndarray

    @property
    def relative_orientation_deviation(self) -> float:
        """Largest orientation deviation over the poses, relative to the largest orientation effect."""
        return float(np.max(self.dev_alpha_deg) / np.max(self.dalpha_exact_deg))

    def to_dict(self, e) -> dict:
        """With the catalog entry ``e``'s symbol, type, value and unit; for results and the figure."""
        return {"symbol": e.symbol, "type_no": e.type_no, "value": e.table1, "unit": e.unit,
                **dataclasses.asdict(self)}


def _read_poses(opt: VerifyOptions) -> tuple[np.ndarray, list[str]]:
    """The verification poses (P, 3) rad and their names."""
    return np.radians(np.array(opt.poses_deg, dtype=float)), list(opt.pose_names)


def _paper_poses(kin, paper_deg: list, poses: np.ndarray, names_p: list[str]) -> tuple[np.ndarray, str]:
    """The paper's Table 2 poses, checked for reachability: (reachable flags, text)."""
    paper = np.radians(np.array(paper_deg, dtype=float))
    reach = kin.reachable(kin.rotations(paper))
    far = kin.horizontal_reach_mm(kin.rotations(paper))
    lines = [f"- ({', '.join(f'{v:g}' for v in np.degrees(p))}) deg: "
             + ("reachable" if r else f"UNREACHABLE with the Table 3 geometry: a U joint lies {h:.0f} mm "
                f"horizontally from its slider's rail, beyond the {kin.geometry.l_mm:g} mm legs")
             for p, r, h in zip(paper, reach, far)]
    why = ("" if reach.all() else " The unreachable ones cannot be the poses the paper used with Table 3.")
    text = ("## Verification poses\n\nThe paper's Table 2 poses:\n\n" + "\n".join(lines) + "\n\n" + why.strip() +
            " This study uses " + ", ".join(f"{n} = ({', '.join(f'{v:g}' for v in np.degrees(p))})"
                                               for n, p in zip(names_p, poses)) + " deg.")
    return reach, text


def _at_poses(cfg, kin, chain, lin, poses: np.ndarray, names_p: list[str]) -> _Poses:
    R = kin.rotations(poses)
    d = kin.inverse(R, labels=[f"pose {n}" for n in names_p])
    p0 = mechanism_of(cfg).platform_origin(cfg.geometry, R)
    return _Poses(names_p, R, d, chain.nominal_joints(R), p0, lin.jc(R))


def _check_error(cat, chain, at: _Poses, name: str) -> _ErrorCheck:
    """The exact chain against the linear prediction Jc eps for error ``name`` at its Table 1 value."""
    eps = cat.vector({name: cat.entry(name).table1})
    Rs, p, _ = chain.pose(at.d, eps, z0=at.z0)
    exact = pose_error_twist(at.R, at.p0, Rs, p)
    pred = at.Jc @ eps
    r_m, a_m = np.linalg.norm(exact[:, :3], axis=1), np.linalg.norm(exact[:, 3:], axis=1)
    r_c, a_c = np.linalg.norm(pred[:, :3], axis=1), np.linalg.norm(pred[:, 3:], axis=1)
    dev_r = np.linalg.norm(exact[:, :3] - pred[:, :3], axis=1)
    dev_a = np.linalg.norm(exact[:, 3:] - pred[:, 3:], axis=1)
    return _ErrorCheck(r_m, r_c, np.degrees(a_m), np.degrees(a_c), dev_r, np.degrees(dev_a))


def _comparison_report(report: Report, cat, checks: dict[str, _ErrorCheck], names_p: list[str], limb: int) -> None:
    """Fig. 5 as a table: every error at every pose."""
    rows = []
    for name, c in checks.items():
        e = cat.entry(name)
        for k, pn in enumerate(names_p):
            rows.append([e.type_no, e.symbol, f"{e.table1:g} {e.unit}", pn, c.dr_exact_mm[k], c.dr_linear_mm[k],
                         c.dev_r_mm[k], c.dalpha_exact_deg[k], c.dalpha_linear_deg[k], c.dev_alpha_deg[k]])
    report.text("## Exact chain versus linear model (Fig. 5)\n\nEach Table 1 error alone (PSU errors in limb "
                f"{limb}). ‖δr‖ is the displacement of O′ (mm), ‖δα‖ the rotation angle (deg); 'dev' is the norm of "
                "the difference of the two error vectors, not the difference of their norms.")
    report.text(markdown_table(["no.", "error", "value", "pose", "‖δr‖ exact", "‖δr‖ linear", "dev r",
                                "‖δα‖ exact", "‖δα‖ linear", "dev α"], rows, fmt="{:.4g}"))


#: The paper's statement of the relative deviation of the linear model at its poses.
PAPER_RELATIVE_DEVIATION = 1e-3


def _deviation_text(rel: float, h0_mm: float) -> str:
    ratio = rel / PAPER_RELATIVE_DEVIATION
    if 1 / 3 <= ratio <= 3:
        against = f"close to the paper's 'around 1e-3' at its poses ({ratio:.2g} times it)"
    else:
        against = (f"{ratio:.2g} times the paper's 'around 1e-3' at its poses, so not consistent with it "
                   "(measured at this study's poses, listed above, not necessarily the paper's)")
    return (f"Largest orientation deviation relative to the error's largest orientation effect: {rel:.2e}. "
            f"It is second order, of the size of the error over its lever arm (1 mm over h0 = {h0_mm:g} mm "
            f"is {1 / h0_mm:.2g} for Δh and Δh0); it is {against}.")


def _convergence(cat, chain, at: _Poses, errs: list[str], scales: np.ndarray) -> np.ndarray:
    """(scales, errors) deviation, max over the poses of ‖exact − Jc·s·ε‖; NaN where the chain did not close."""
    dev = np.full((len(scales), len(errs)), np.nan)
    for j, name in enumerate(errs):
        base = cat.vector({name: cat.entry(name).table1})
        for k, s in enumerate(scales):
            Rs, p, _ = chain.pose(at.d, s * base, z0=at.z0, check=False)
            exact = pose_error_twist(at.R, at.p0, Rs, p)
            dev[k, j] = np.linalg.norm(exact - at.Jc @ (s * base), axis=1).max()
    return dev


def _slopes(scales: np.ndarray, dev: np.ndarray) -> np.ndarray:
    """Each error's log-log slope of deviation against scale, over s <= 1 where every error closed."""
    fit = (scales <= 1) & np.isfinite(dev).all(axis=1)
    return np.array([np.polyfit(np.log10(scales[fit]), np.log10(dev[fit, j]), 1)[0] for j in range(dev.shape[1])])


def _convergence_report(report: Report, cat, errs: list[str], scales: np.ndarray, dev: np.ndarray,
                        slopes: np.ndarray) -> None:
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


def _inactive_text(cat, geo_zero: list[str]) -> str:
    kinds = sorted({n.rsplit("_", 1)[0] + ("_s" if n.endswith("_s") else "") for n in geo_zero})
    typo = [n for n in geo_zero if n.startswith("dz56_")]
    note = (f" ⁵δz6,i is among them ({', '.join(f'`{n}`' for n in typo)}: exactly no effect), so the paper's label "
            "⁵δz6,i in Eq. (32) and the Table 5 headers cannot be the error it identifies; its sensitivity list and "
            "this chain both have ⁷δz6,i (`dz76_i`), read here as what was meant." if typo else "")
    return ("## Errors with no effect on the pose\n\nThese catalog entries have a zero column in Jc at "
            f"every verification pose (the zero entries the paper omits), {len(geo_zero)} entries of {len(kinds)} "
            "kinds: " + ", ".join(f"`{n}` ({cat.entry(n).symbol})" for n in geo_zero) +
            ". Datum-target offsets do not move the platform; they act on the measurements only." + note)


def run(ctx) -> Report:
    cfg, opt = ctx.config, ctx.options
    kin = nominal_kinematics(cfg)
    chain = exact_chain(cfg)
    lin = mechanism_of(cfg).linear_model(chain)
    cat = build_catalog(cfg)
    report = Report(title=ctx.name)
    poses, names_p = _read_poses(opt)
    reach, text = _paper_poses(kin, opt.paper_poses_deg, poses, names_p)
    report.text(text)
    at = _at_poses(cfg, kin, chain, lin, poses, names_p)

    limb = opt.limb
    errs = [n for n in cat.subset("paper-18-types") if cat.entry(n).limb in (limb, 4)]
    checks = {name: _check_error(cat, chain, at, name) for name in errs}
    _comparison_report(report, cat, checks, names_p, limb)
    # Relative to each error's largest effect over the poses, so that a pose where an error
    # happens to do almost nothing does not inflate the figure.
    rel = max(c.relative_orientation_deviation for c in checks.values())
    report.text(_deviation_text(rel, cfg.geometry.h0_mm))
    table = {name: c.to_dict(cat.entry(name)) for name, c in checks.items()}
    report.figure("fig5_comparison.png", "Exact chain against linear model per error and pose (Fig. 5)",
                  lambda p: plots.verification_bars(p, table, names_p))

    # Convergence: each error alone, scaled; deviation summed over the verification poses.
    scales = np.array(opt.scales, dtype=float)
    dev = _convergence(cat, chain, at, errs, scales)
    slopes = _slopes(scales, dev)
    _convergence_report(report, cat, errs, scales, dev, slopes)

    geo_zero = [n for n in inactive_errors(at.Jc, cat.names) if cat.entry(n).limb != 0]
    report.text(_inactive_text(cat, geo_zero))
    report.results.update({"poses_deg": np.degrees(poses), "pose_names": names_p,
                           "paper_poses_reachable": reach, "per_error": table,
                           "convergence": {"scales": scales, "errors": errs, "deviation": dev,
                                           "slope": dict(zip(errs, slopes))},
                           "inactive_errors": geo_zero, "max_relative_orientation_deviation": rel})
    report.headlines.append(f"linear model against the exact chain: largest relative orientation deviation {rel:.2e}; "
                            f"convergence slopes {np.nanmin(slopes):.3f}-{np.nanmax(slopes):.3f}")
    return report
