"""The figures are described, not hard-coded: error_curves draws any mechanism's panels (the
3-PSU&S's geodesic and Δψ/Δθ/Δφ, a 6-DOF machine's geodesic and position error) and
workspace_poses any mechanism's pose columns."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from psu_opt import plots
from psu_opt.experiments.report import error_panels, pose_view
from psu_opt.mechanisms.psu_s import PSU_S
from tests.conftest import psu_s_errors

HEXAPOD_COLUMNS = ("px_mm", "py_mm", "pz_mm", "rx_deg", "ry_deg", "rz_deg")


def _hexapod_errors(n=12, seed=0):
    rng = np.random.default_rng(seed)
    geo = {"before": np.abs(rng.normal(0, 0.3, n)) + 0.01, "after": np.abs(rng.normal(0, 0.003, n)) + 1e-4}
    pos = {"before": np.abs(rng.normal(0, 0.5, n)) + 0.05, "after": np.abs(rng.normal(0, 0.01, n)) + 1e-3}
    return geo, pos


def test_a_six_dof_machine_gets_a_geodesic_and_a_position_panel(captured, tmp_path):
    geo, pos = _hexapod_errors()
    labels = [f"P{k}" for k in range(12)]
    axes = plots.error_curves(tmp_path / "e.png", labels, [plots.geodesic_panel(geo), plots.position_panel(pos)])
    fig = captured[0]
    assert axes == fig.axes and len(axes) == 2
    assert [ax.get_ylabel() for ax in axes] == ["geodesic error (deg)", "position error (mm)"]
    assert [ax.get_yscale() for ax in axes] == ["log", "log"]
    assert [t.get_text() for t in axes[0].get_legend().get_texts()] == ["before", "after"]
    for ax, series in zip(axes, (geo, pos)):
        lo, hi = ax.get_ylim()
        shown = np.concatenate(list(series.values()))
        assert lo < shown.min() and shown.max() < hi  # no point on the frame
        assert np.allclose(ax.lines[0].get_ydata(), series["before"])
    assert [t.get_text() for t in axes[1].get_xticklabels()] == labels and axes[1].get_xlabel() == "pose"


def test_signed_panels_and_a_mask_with_its_caption_for_any_mechanism(captured, tmp_path):
    geo, pos = _hexapod_errors()
    rng = np.random.default_rng(1)
    dz = {"before": rng.normal(0, 0.5, 12), "after": rng.normal(0, 0.005, 12)}
    keep = np.arange(12) >= 2
    plots.error_curves(tmp_path / "e.png", [str(k) for k in range(12)],
                       [plots.geodesic_panel(geo), plots.position_panel(pos),
                        plots.Panel("Δz", "mm", dz, "symlog", keep, "z above the base")])
    axes = captured[0].axes
    assert axes[2].get_yscale() == "symlog" and axes[2].get_ylabel() == "Δz (mm),\nz above the base"
    y = axes[2].lines[0].get_ydata()
    assert np.all(np.isnan(y[:2])) and np.allclose(y[2:], dz["before"][2:])
    # a log panel twice the height of a signed one
    h = [ax.get_position().height for ax in axes]
    assert h[0] == pytest.approx(h[1]) and h[0] / h[2] == pytest.approx(2 / 1.2, rel=0.05)


def test_panels_are_checked():
    with pytest.raises(ValueError, match="scale"):
        plots.Panel("x", "mm", {"a": np.ones(2)}, "linear")
    with pytest.raises(ValueError, match="series"):
        plots.error_curves("unused.png", ["0", "1"], [plots.geodesic_panel({"a": np.ones(2)}),
                                                      plots.position_panel({"b": np.ones(2)})])


def test_the_3psus_figure_keeps_its_four_panels(captured, tmp_path):
    rng = np.random.default_rng(2)
    before, after = rng.normal(0, 0.4, (8, 3)), rng.normal(0, 0.004, (8, 3))
    plots.error_curves(tmp_path / "e.png", [str(k) for k in range(8)], error_panels(
        PSU_S, {"before": psu_s_errors(before, np.abs(before).sum(1)), "after": psu_s_errors(after, np.abs(after).sum(1))}))
    axes = captured[0].axes
    assert [ax.get_ylabel() for ax in axes] == ["geodesic error (deg)", "Δψ (deg)", "Δθ (deg)", "Δφ (deg)"]
    assert [ax.get_yscale() for ax in axes] == ["log", "symlog", "symlog", "symlog"]
    assert tuple(captured[0].get_size_inches()) == pytest.approx((9, 9.5))


def test_poses_of_any_mechanism_in_pairs_of_columns(captured, tmp_path):
    rng = np.random.default_rng(3)
    poses = np.column_stack([rng.uniform(-50, 50, (10, 3)), rng.uniform(-10, 10, (10, 3))])
    view = plots.PoseView(HEXAPOD_COLUMNS, ("px", "py", "pz", "rx", "ry", "rz"), ("mm",) * 3 + ("deg",) * 3)
    assert view.panels() == ((0, 1, 2), (3, 4, 5))
    axes = plots.workspace_poses(tmp_path / "p.png", {"planned": poses, "measured": poses + 1}, view)
    assert len(axes) == 2
    assert [(ax.get_xlabel(), ax.get_ylabel()) for ax in axes] == [("px (mm)", "py (mm)"), ("rx (deg)", "ry (deg)")]
    labels = {ax.get_ylabel() for ax in captured[0].axes if ax not in axes}  # the colour bars
    assert labels == {"pz (mm)", "rz (deg)"}
    assert np.allclose(axes[0].collections[0].get_offsets(), poses[:, :2])
    assert np.allclose(axes[1].collections[1].get_offsets(), poses[:, 3:5] + 1)
    picked = plots.PoseView(HEXAPOD_COLUMNS[:3], ("x", "y", "z"), ("mm",) * 3, pairs=((0, 2),))
    axes = plots.workspace_poses(tmp_path / "q.png", {"p": poses[:, :3]}, picked)
    assert [(ax.get_xlabel(), ax.get_ylabel()) for ax in axes] == [("x (mm)", "z (mm)")]
    with pytest.raises(ValueError, match=r"\(N, 6\)"):
        plots.workspace_poses(tmp_path / "r.png", {"p": poses[:, :3]}, view)


def test_a_column_alone_in_its_unit_is_drawn_against_its_neighbour():
    view = plots.PoseView(("a", "b", "c"), ("a", "b", "c"), ("mm", "mm", "deg"))
    assert view.panels() == ((0, 1), (2, 1))


def test_the_3psus_keeps_its_polar_view_and_a_file_is_written(tmp_path):
    angles = np.column_stack([np.linspace(-180, 180, 9), np.linspace(0, 30, 9), np.linspace(-10, 10, 9)])
    axes = plots.workspace_poses(tmp_path / "poses.png", {"measured": angles}, pose_view(PSU_S, SimpleNamespace(theta_deg=(0.0, 35.0))))
    assert (tmp_path / "poses.png").stat().st_size > 0
    assert axes[0].name == "polar" and axes[0].get_rmax() == pytest.approx(35.0)
    assert axes[0].get_title() == "poses: ψ around, θ (deg) outwards"
    fig = axes[0].figure
    assert {ax.get_ylabel() for ax in fig.axes if ax is not axes[0]} == {"φ (deg)"}
