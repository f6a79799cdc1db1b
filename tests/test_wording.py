"""Sentences a user reads: computed words that say what was computed."""

import pytest

from psu_opt.cli import main
from psu_opt.design.criteria import percent_at_least
from psu_opt.experiments.calibration_report import calibration_lines
from tests.conftest import PAPER_CONFIG, ROOT


@pytest.mark.parametrize("x,digits,shown", [
    (0.38931, 2, "38.93%"), (0.9696, 2, "96.96%"), (0.999999, 3, "99.999%"),  # rounded down, never up
    (3.14e-5, 2, "0.0031%"), (9.99e-5, 2, "0.0099%"), (4.4e-7, 3, "0.000044%"),  # two significant digits, not 0.00%
    (1.2345e-13, 2, "1.2e-11%"), (0.0, 2, "0.00%"),
])
def test_a_lower_bound_never_reads_as_zero_or_above_itself(x, digits, shown):
    assert percent_at_least(x, digits) == shown
    assert float(shown.rstrip("%")) / 100 <= x


@pytest.mark.parametrize("kind,words", [("points", "target readings"), ("orientation", "orientation readings"),
                                        ("mixed", "target readings with their poses' orientations (mixed)")])
def test_simulate_counts_readings_in_words_not_the_kind_name(tmp_path, capsys, kind, words):
    out = tmp_path / "d.csv"
    assert main(["simulate", str(PAPER_CONFIG), str(ROOT / "experiments" / "poses_54.csv"), "--errors",
                 str(ROOT / "experiments" / "table5_errors.yaml"), "--out", str(out), "--kind", kind]) == 0
    text = capsys.readouterr().out
    n = 54 if kind == "orientation" else 162
    assert text.startswith(f"wrote {n} {words} at 54 poses"), text
    assert "points readings" not in text


def test_a_band_is_interquartile_only_from_four_values_else_the_range_of_n():
    import numpy as np

    from psu_opt.experiments.calibration import band, band_name

    assert band_name(2) == "range of 2 repetitions" and band_name(3, "random designs") == "range of 3 random designs"
    assert band_name(4) == band_name(20) == "interquartile band"
    assert band([1.0, 5.0]) == (1.0, 5.0)  # the range, not interpolated quartiles (2.0, 4.0)
    v = np.arange(1.0, 10.0)
    assert band(v) == (3.0, 7.0)


def test_the_crossover_headline_at_the_sweeps_edge_says_at_or_below_the_smallest_tried():
    from types import SimpleNamespace

    from psu_opt.experiments.linear_nonlinear import LinearNonlinearOptions, _headline

    ctx = SimpleNamespace(options=LinearNonlinearOptions(noise_mm=(0.015,), home_offset_mm=(0.0, 3.0),
                                                         error_scale=(0.1, 1.0, 5.0)))
    text = _headline(ctx, {"0.015|0.0": 1.0, "0.015|3.0": 0.1})
    assert "home offsets ±0 mm: from 1x tolerance" in text
    assert "home offsets ±3 mm: at or below 0.1x tolerance, the smallest size tried" in text
    assert "from 0.1x" not in text


def test_calibrate_names_its_method_with_the_prior_it_used(cfg):
    import numpy as np

    from psu_opt.identification import identify
    from psu_opt.measurement import simulate
    from psu_opt.manipulator import ManipulatorModel
    from tests.conftest import TABLE5_GIVEN, with_identification, workspace_poses

    truth = ManipulatorModel(cfg, tuple(TABLE5_GIVEN.items()))
    meas = simulate(cfg, workspace_poses(cfg, 20, seed=3), truth.eps, np.random.default_rng(4))
    fit = identify(cfg, meas, "nonlinear", "paper-26")
    assert calibration_lines(fit)[0].startswith("method nonlinear (bounded, MAP with the tolerance prior): ")
    plain = identify(with_identification(cfg, prior="none"), meas, "nonlinear", "paper-26")
    assert calibration_lines(plain)[0].startswith("method nonlinear (bounded, no prior): ")
    assert calibration_lines(identify(cfg, meas, "linear", "paper-26"))[0].startswith("method linear (one-shot Tikhonov")


def test_the_study_names_its_methods_as_calibrate_does():
    from psu_opt.experiments.linear_nonlinear import LABELS, NAMES_TEXT

    assert LABELS["map"] == "nonlinear (bounded, MAP with the tolerance prior)"
    assert LABELS["nonlinear"] == "nonlinear (bounded, no prior)"
    assert "`map` is what `psu-opt calibrate --method nonlinear` does" in NAMES_TEXT


def test_fig13_panels_keep_every_point_inside_and_no_tick_crowds_zero(captured, tmp_path):
    import numpy as np

    from psu_opt import plots

    rng = np.random.default_rng(0)
    before = rng.normal(0, 0.4, (20, 3))
    before[3] = [2.9, -0.33, 0.53]  # the largest of each column sits near a decade's edge
    after = rng.normal(0, 0.004, (20, 3))
    theta = np.r_[np.full(17, 12.0), [0.5, 2.0, 4.0]]
    from psu_opt.experiments.report import error_panels
    from psu_opt.mechanisms.psu_s import PSU_S
    from tests.conftest import psu_s_errors, tilt_defined

    plots.error_curves(tmp_path / "e.png", [str(k) for k in range(20)], error_panels(
        PSU_S, {"before": psu_s_errors(before, np.abs(before).sum(1)), "after": psu_s_errors(after, np.abs(after).sum(1))},
        tilt_defined(theta)))
    axes = captured[0].axes
    for j, ax in enumerate(axes[1:4]):
        lo, hi = ax.get_ylim()
        shown = before[:, j] if j else before[theta >= 5.0, 0]
        assert lo < shown.min() and shown.max() < hi and np.abs(shown).max() * 1.5 <= hi  # inside the frame
        ticks = np.array([t for t in ax.get_yticks() if lo <= t <= hi])
        lin = ax.yaxis.get_transform().linthresh
        assert 0.0 in ticks and not np.any((ticks != 0) & (np.abs(ticks) <= lin)), ticks  # none crowding 0
        assert len(ticks) <= 7
    # Δψ left out below the tilt rule
    psi = axes[1].lines[0].get_ydata()
    assert np.all(np.isnan(psi[17:])) and np.all(np.isfinite(psi[:17]))
    assert "θ ≥ 5°" in axes[1].get_ylabel()


def test_coinciding_series_stay_apart_and_the_crossover_contour_is_drawn_where_promised(captured, tmp_path):
    import numpy as np

    from psu_opt import plots

    ns = np.array([1.0, 5.0, 20.0])
    same = (np.array([0.02, 0.02, 0.02]),) * 3
    plots.design_curves(tmp_path / "c.png", ns, {"iterated": same, "nonlinear": same}, "err", logx=True)
    a, b = captured[0].axes[0].lines[:2]
    assert a.get_marker() != b.get_marker() and a.get_linestyle() != b.get_linestyle()
    assert not np.allclose(a.get_xdata(), b.get_xdata())  # a slight offset: both visible
    ratio = np.array([[1.1, 2.0], [1.2, 3.0]])
    assert plots.contour_drawable(ratio, 1.5) and not plots.contour_drawable(ratio[:1], 1.5)
    assert not plots.contour_drawable(ratio + 5, 1.5)
    plots.ratio_map(tmp_path / "r.png", np.array([1.0, 5.0]), np.array([0.01, 0.05]), ratio, 1.5, "x", "y")
    ax = captured[1].axes[0]
    assert len(ax.patches) == 2  # the cells above the level outlined
    assert ax.collections[1:]  # the contour set beside the mesh


def test_fig5_lower_panel_shows_the_figure_the_text_states(captured, tmp_path):
    """Part 1's sentence gives max deviation / the error's largest effect over the poses; the
    panel is on the same normalisation, so its largest point is that number."""
    import numpy as np

    from psu_opt import plots

    entry = {"symbol": "Δh", "dr_exact_mm": [1.0, 0.9], "dr_linear_mm": [1.0, 0.9], "dalpha_exact_deg": [1.0, 0.1],
             "dalpha_linear_deg": [0.99, 0.095], "dev_alpha_deg": [0.01, 0.005]}
    plots.verification_bars(tmp_path / "f.png", {"dh": entry}, ["I", "II"])
    shown = np.concatenate([ln.get_ydata() for ln in captured[0].axes[2].lines])
    stated = max(entry["dev_alpha_deg"]) / max(entry["dalpha_exact_deg"])
    assert shown.max() == pytest.approx(stated)  # not 0.05, the deviation over that pose's own small effect
    assert "max over poses" in captured[0].axes[2].get_ylabel()
