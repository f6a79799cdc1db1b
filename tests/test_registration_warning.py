"""A roughly placed tracker is not absorbed in silence (issue 27, item 8).

A registration whose rotation is 0.4 deg off, calibrated with the default ``estimate:
translation``, fits at the noise floor: the fit turns the error into a registration correction of
some 17 mm (the tracker turned about its own origin, about 2.5 m from the base) and base-side
errors, so chi2/dof cannot see it. ``calibrate`` then warns in plain words, and ``--strict`` exits 4.
A well-placed tracker with tolerance-sized errors (the paper's Table 5 errors; the hexapod example's
errors) gets no such warning.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
import yaml

from psu_opt.cli import main
from psu_opt.config import config_to_dict, load_config
from psu_opt.identification import identify
from psu_opt.identification.verdict import FRAME_SCALES, FRAME_SIGMAS, frame_findings, frame_warning
from psu_opt.measurement import simulate
from psu_opt.mechanisms import build_catalog
from psu_opt.rotation import numeric
from tests.conftest import PAPER_CONFIG, TABLE5_GIVEN, with_registration, workspace_poses

ROOT = Path(__file__).resolve().parents[1]
HEXAPOD = ROOT / "configs" / "hexapod.yaml"
POSES_54 = ROOT / "experiments" / "poses_54.csv"
TABLE5 = ROOT / "experiments" / "table5_errors.yaml"
HEXAPOD_POSES = ROOT / "psu_opt" / "data" / "hexapod_poses_60.csv"
HEXAPOD_ERRORS = ROOT / "psu_opt" / "data" / "hexapod_errors.yaml"
OFF_DEG = 0.4
#: Words every frame warning has (the issue's): what the base orientation rests on, and what to do.
ROTATION_WORDS = "the base orientation is only as good as the registration's rotation"
REMEDY_WORDS = ("psu-opt register CONFIG READINGS", "tracker.registration.estimate: full")


def _turned(cfg, R_delta, about_base=False):
    """``cfg`` whose tracker stands turned by ``R_delta``: about its own origin (the registration's
    translation kept), or ``about_base``, about the base origin (the translation turned too)."""
    tr = cfg.tracker
    R = R_delta @ np.array(tr.registration_rotation)
    t = np.array(tr.registration_translation_mm)
    t = R_delta @ t if about_base else t
    return dataclasses.replace(cfg, tracker=dataclasses.replace(
        tr, registration_rotation=tuple(map(tuple, R.tolist())), registration_translation_mm=tuple(t.tolist())))


def _frame_warnings(lines):
    return [w for w in lines if ROTATION_WORDS in w]


def _calibrate_cli(tmp_path, capsys, config, poses, errors, true_config, report=False):
    """Simulate with ``true_config`` (written beside), calibrate with ``config`` under --strict: the
    exit status, the printed lines and the model file's verdict (and results.json's, with ``report``)."""
    truth = tmp_path / "true.yaml"
    truth.write_text(yaml.safe_dump(config_to_dict(true_config)))
    data, model = tmp_path / "data.csv", tmp_path / "model.yaml"
    assert main(["simulate", str(truth), str(poses), "--errors", str(errors), "--out", str(data), "--seed", "1"]) == 0
    capsys.readouterr()
    args = ["calibrate", str(config), str(data), "--out", str(model), "--strict"]
    if report:
        args += ["--report", str(tmp_path / "report")]
    status = main(args)
    captured = capsys.readouterr()
    kept = yaml.safe_load(model.read_text())["verdict"]["warnings"]
    results = (json.loads((tmp_path / "report" / "results.json").read_text())["verdict"]["warnings"]
               if report else None)
    return status, captured, kept, results


def test_a_rough_registration_warns_and_strict_exits_4(tmp_path, capsys):
    """The new user's case: rotation 0.4 deg off about z, the default estimate (translation)."""
    cfg = load_config(PAPER_CONFIG)
    status, captured, kept, results = _calibrate_cli(tmp_path, capsys, PAPER_CONFIG, POSES_54, TABLE5,
                                                     _turned(cfg, numeric.matrix_from_angle("z", np.radians(OFF_DEG))), report=True)
    lines = [line.removeprefix("WARNING: ") for line in captured.out.splitlines() if line.startswith("WARNING: ")]
    found = _frame_warnings(lines)
    print(found)
    assert status == 4 and "warning(s) under --strict" in captured.err
    assert len(found) == 1 and all(w in found[0] for w in REMEDY_WORDS)
    # The chi2 test is blind to it: the frame warning is the only one.
    assert lines == found
    # 2.5 m x 0.4 deg: the correction's largest component is named in mm, as a multiple of its scale.
    assert "the registration correction reg_y = -1" in found[0] and "times its scale of 1 mm" in found[0]
    assert "(tracker.registration.estimate: translation)" in found[0]
    assert _frame_warnings(kept) == found and _frame_warnings(results) == found


def test_a_well_placed_tracker_gives_no_frame_warning(tmp_path, capsys):
    """The Table 5 errors at the README's 54 poses, the tracker where the config says: --strict passes."""
    status, captured, kept, _ = _calibrate_cli(tmp_path, capsys, PAPER_CONFIG, POSES_54, TABLE5,
                                               load_config(PAPER_CONFIG))
    assert status == 0 and "WARNING" not in captured.out and kept == []


def test_the_hexapod_warns_for_a_rough_registration_and_not_for_a_good_one(tmp_path, capsys):
    cfg = load_config(HEXAPOD)
    (tmp_path / "good").mkdir()
    status, captured, kept, _ = _calibrate_cli(tmp_path / "good", capsys, HEXAPOD, HEXAPOD_POSES, HEXAPOD_ERRORS, cfg)
    assert status == 0 and "WARNING" not in captured.out and kept == []
    (tmp_path / "rough").mkdir()
    status, captured, kept, _ = _calibrate_cli(tmp_path / "rough", capsys, HEXAPOD, HEXAPOD_POSES, HEXAPOD_ERRORS,
                                               _turned(cfg, numeric.matrix_from_angle("x", np.radians(OFF_DEG))))
    found = _frame_warnings(kept)
    print(found)
    assert status == 4 and len(found) == 1 and all(w in found[0] for w in REMEDY_WORDS)
    # Turned about x, the base joints take up the tilt: they are named beside the correction.
    assert "the base-side errors dB" in found[0] and "times its tolerance of 0.1 mm" in found[0]


@pytest.fixture(scope="module")
def psu_case():
    """The Table 5 errors at 54 poses, and a fit with the tracker where the config says."""
    cfg = load_config(PAPER_CONFIG)
    d = workspace_poses(cfg, 54, seed=270)
    eps = build_catalog(cfg).vector(TABLE5_GIVEN)
    return cfg, d, eps, identify(cfg, simulate(cfg, d, eps, np.random.default_rng(271)))


def test_a_tilt_about_the_base_origin_shows_in_the_base_side_errors(psu_case):
    """Turned about the base origin, the registration's translation hardly moves; the rails' errors
    take up the tilt, and those are named."""
    cfg, d, eps, _ = psu_case
    fit = identify(cfg, simulate(_turned(cfg, numeric.matrix_from_angle("y", np.radians(OFF_DEG)), about_base=True), d, eps,
                                 np.random.default_rng(271)))
    registration, side = frame_findings(fit)
    print(fit.residuals.chi2_per_dof, registration, side)
    assert side and all(n.endswith(("01_1", "01_2", "01_3")) or n == "dh" for n, _, _ in side)
    assert ROTATION_WORDS in frame_warning(fit) and fit.verdict.warnings[-1] == frame_warning(fit)


def test_estimating_the_full_registration_says_the_stated_one_is_off_and_not_to_estimate_it(psu_case):
    cfg, d, eps, _ = psu_case
    full = with_registration(cfg, "full")
    fit = identify(full, simulate(_turned(cfg, numeric.matrix_from_angle("z", np.radians(OFF_DEG))), d, eps, np.random.default_rng(271)))
    registration, side = frame_findings(fit)
    text = frame_warning(fit)
    print(text)
    assert side == [] and "reg_g" in [n for n, _, _ in registration]
    assert ROTATION_WORDS in text and "(tracker.registration.estimate: full)" in text
    assert "psu-opt register CONFIG READINGS" in text and "or set tracker.registration.estimate" not in text
    assert "dh = 0, dy01_1 = 0, da01_1 = 0, db01_1 = 0" in text


def test_the_rule_is_beyond_3_scales_by_more_than_2_sigma_with_the_configs_scale(psu_case):
    """The threshold itself, on a clean fit with one value replaced: reg_x at 3.5 mm is named with a
    sigma of 0.2 mm (3.5 - 2 x 0.2 > 3), not with 0.3 mm, nor where the config's tolerances scale it by 2 mm."""
    cfg, _, _, fit = psu_case
    assert frame_findings(fit) == ([], []) and frame_warning(fit) is None and fit.verdict.warnings == []
    assert (FRAME_SCALES, FRAME_SIGMAS) == (3.0, 2.0)

    def with_reg_x(sigma, config=cfg):
        return dataclasses.replace(fit, config=config, values={**fit.values, "reg_x": 3.5},
                                   std={**fit.std, "reg_x": sigma})

    assert frame_findings(with_reg_x(0.2))[0] == [("reg_x", 3.5, 3.5)]
    assert frame_findings(with_reg_x(0.3)) == ([], [])
    wide = dataclasses.replace(cfg, tolerances=(*cfg.tolerances, ("reg_x", 2.0)))
    assert frame_findings(with_reg_x(0.2, wide)) == ([], [])
    # A base-side error is judged against its tolerance (da01_2: 0.05 deg) in the same way.
    tilted = dataclasses.replace(fit, values={**fit.values, "da01_2": 0.2}, std={**fit.std, "da01_2": 0.02})
    assert frame_findings(tilted)[1] == [("da01_2", 0.2, pytest.approx(4.0))]
    assert "da01_2 = 0.2 deg (4 times its tolerance of 0.05 deg)" in frame_warning(tilted)


def test_with_the_registration_fixed_a_large_dh_is_named_as_it_cannot_be_told_from_the_registration(psu_case):
    """Table 5's dh is 0.8 mm, 8 times its tolerance. With the registration fixed it is estimated, and
    it acts as the registration's z does (the gauge of ``translation``), so it is named; with the default
    ``translation`` the gauge fixes it and the registration's z takes it up, within 3 mm (no warning)."""
    cfg, d, eps, fit = psu_case
    fixed = identify(with_registration(cfg, "fixed"), simulate(cfg, d, eps, np.random.default_rng(271)))
    registration, side = frame_findings(fixed)
    assert registration == [] and [n for n, _, _ in side] == ["dh"]
    assert "(tracker.registration.estimate: fixed)" in frame_warning(fixed)
    assert "registration (rotation and translation)" in frame_warning(fixed)
    assert abs(fit.values["reg_z"]) < FRAME_SCALES and fit.verdict.warnings == []
