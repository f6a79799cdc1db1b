"""Nominal workspace study: reachability, inverse/forward round trip, condition-number map."""

from __future__ import annotations

import dataclasses

import numpy as np

from psu_opt import plots
from psu_opt.experiments.options import option
from psu_opt.experiments.report import Report, markdown_table
from psu_opt.rotation import numeric
from psu_opt.mechanisms import nominal_kinematics, sample_poses

@dataclasses.dataclass(frozen=True)
class GridCounts:
    """Grid points per angle over the prescribed workspace."""

    psi: int = option(36, 2, 400, "points of psi")
    theta: int = option(16, 2, 400, "points of theta")
    phi: int = option(4, 2, 400, "points of phi")


@dataclasses.dataclass(frozen=True)
class WorkspaceOptions:
    """Options of the ``workspace`` experiment."""

    grid: GridCounts = option(GridCounts(), doc="the reachability and cond(Jx) grid")
    random_poses: int = option(5000, 1, 1e6, "random poses through the inverse-forward round trip")
    margin_deg: float = option(10.0, 0.0, 30.0, "the random poses' margin beyond the workspace (deg)")


def _grid(ws, n: GridCounts):
    psi = np.linspace(ws.psi_deg[0], ws.psi_deg[1], n.psi)
    theta = np.linspace(ws.theta_deg[0], ws.theta_deg[1], n.theta)
    phi = np.linspace(ws.phi_deg[0], ws.phi_deg[1], n.phi)
    return psi, theta, phi


@dataclasses.dataclass(frozen=True)
class _GridStudy:
    """The workspace grid: its axes (deg), reachability, cond(Jx) and slider positions (NaN where
    unreachable)."""

    axes: tuple[np.ndarray, np.ndarray, np.ndarray]
    shape: tuple[int, int, int]
    reachable: np.ndarray
    cond: np.ndarray
    d: np.ndarray


@dataclasses.dataclass(frozen=True)
class _RoundTrip:
    """Random poses (with a margin) through the inverse and back through the forward kinematics."""

    n_poses: int
    reachable: np.ndarray
    err: np.ndarray


def _grid_study(kin, ws, n) -> _GridStudy:
    psi, theta, phi = _grid(ws, n)
    P, T, F = np.meshgrid(psi, theta, phi, indexing="ij")
    ang = np.radians(np.stack([P.ravel(), T.ravel(), F.ravel()], axis=1))
    R = kin.rotations(ang)
    ok = kin.reachable(R)
    cond = np.full(len(R), np.nan)
    cond[ok] = kin.condition_number(R[ok])
    d = np.full((len(R), 3), np.nan)
    d[ok] = kin.inverse(R[ok])
    return _GridStudy((psi, theta, phi), P.shape, ok, cond, d)


def _round_trip(kin, cfg, opt: WorkspaceOptions, rng) -> _RoundTrip:
    R_r = kin.rotations(sample_poses(cfg, opt.random_poses, rng, opt.margin_deg))
    reach_r = kin.reachable(R_r)
    R_back = kin.forward(kin.inverse(R_r[reach_r]))
    return _RoundTrip(len(R_r), reach_r, numeric.geodesic_angle(R_r[reach_r], R_back))


def _workspace_tables(report: Report, ws, g: _GridStudy, rt: _RoundTrip, margin_deg: float) -> None:
    ok, cond, d = g.reachable, g.cond, g.d
    report.text("## Nominal kinematics over the workspace\n\n"
                f"Grid of {len(ok)} poses over the prescribed workspace (psi {ws.psi_deg}, theta "
                f"{ws.theta_deg}, phi {ws.phi_deg} deg): {ok.sum()} reachable. "
                f"Inverse position by Eq. (3); forward position by Newton's method on SO(3) with the "
                f"screw-theory velocity map, seeded from an inverse-kinematics grid.")
    rows = [["reachable grid poses", f"{ok.sum()} / {len(ok)}"],
            ["cond(Jx) min / median / max", f"{np.nanmin(cond):.1f} / {np.nanmedian(cond):.1f} / {np.nanmax(cond):.1f}"],
            ["slider range d_i (mm)", f"{np.nanmin(d):.2f} .. {np.nanmax(d):.2f}"],
            [f"random poses (workspace + {margin_deg} deg margin)", f"{rt.reachable.sum()} reachable of {rt.n_poses}"],
            ["inverse-forward round trip, max geodesic error (rad)", f"{rt.err.max():.3g}"]]
    report.text(markdown_table(["quantity", "value"], rows))


def _workspace_figures(report: Report, g: _GridStudy, rt: _RoundTrip) -> None:
    psi, theta, phi = g.axes
    cgrid = g.cond.reshape(g.shape)
    err = rt.err
    report.figure("condition_map.png", "Condition number of Jx over the workspace, one map per torsion",
                  lambda p: plots.condition_maps(p, psi, theta, phi, cgrid))
    report.figure("roundtrip_error.png", "Inverse-then-forward round-trip error (geodesic, rad)",
                  lambda p: plots.histogram(p, np.maximum(err, 1e-17), "geodesic error (rad)",
                                            "round-trip error", log=True))


def _workspace_results(g: _GridStudy, rt: _RoundTrip) -> dict:
    cond, d = g.cond, g.d
    return {
        "grid_poses": int(len(g.reachable)), "grid_reachable": int(g.reachable.sum()),
        "cond_min": float(np.nanmin(cond)), "cond_median": float(np.nanmedian(cond)),
        "cond_max": float(np.nanmax(cond)),
        "d_min_mm": float(np.nanmin(d)), "d_max_mm": float(np.nanmax(d)),
        "random_poses": int(rt.n_poses), "random_reachable": int(rt.reachable.sum()),
        "roundtrip_max_rad": float(rt.err.max()),
    }


def run(ctx) -> Report:
    cfg, opt = ctx.config, ctx.options
    kin = nominal_kinematics(cfg)
    rng = ctx.rng()
    report = Report(title=ctx.name)
    grid = _grid_study(kin, cfg.workspace, opt.grid)
    trip = _round_trip(kin, cfg, opt, rng)
    _workspace_tables(report, cfg.workspace, grid, trip, opt.margin_deg)
    _workspace_figures(report, grid, trip)
    res = _workspace_results(grid, trip)
    report.results.update(res)
    report.headlines.append(f"{res['grid_reachable']} of {res['grid_poses']} grid poses reachable; cond(Jx) "
                            f"{res['cond_min']:.3g}-{res['cond_max']:.3g}; round trip to {res['roundtrip_max_rad']:.2g} rad")
    return report
