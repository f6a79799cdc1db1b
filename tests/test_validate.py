"""psu-opt validate: a model against measurements it was not fitted on."""

import dataclasses
import json
import re

import numpy as np

from psu_opt.exceptions import flag
import pytest

from psu_opt.cli import main
from psu_opt.identification import identify
from psu_opt.rotation import numeric
from psu_opt.measurement import simulate, write_measurements
from psu_opt.manipulator import ManipulatorModel
from psu_opt.validation import validate
from tests.conftest import TABLE5_GIVEN, workspace_poses


@pytest.fixture(scope="module")
def fitted(cfg):
    truth = ManipulatorModel(cfg, tuple(TABLE5_GIVEN.items()))
    meas = simulate(cfg, workspace_poses(cfg, 40, seed=61), truth.eps, np.random.default_rng(62))
    xyz = meas.xyz_mm.copy()
    xyz[[10, 50]] += [1.5, 0.0, 0.0]
    meas = dataclasses.replace(meas, xyz_mm=xyz)
    return truth, meas, identify(cfg, meas, "nonlinear", "paper-26")


def test_in_sample_it_reproduces_the_fit(fitted):
    _, meas, fit = fitted
    val = validate(fit.model, meas)
    assert [w for w, _ in val.rejected] == [f.where for f in fit.rejected] and len(val.rejected) == 2
    assert val.rms == pytest.approx(fit.residuals.rms, rel=1e-6)
    assert val.warnings == []


def test_fresh_data_from_the_same_machine_agree_with_the_noise(cfg, fitted):
    truth, _, fit = fitted
    fresh = simulate(cfg, workspace_poses(cfg, 30, seed=63), truth.eps, np.random.default_rng(64))
    val = validate(fit.model, fresh)
    assert val.warnings == [] and 0.7 < val.chi2_per_dof < 1.3
    assert val.after.geodesic_max_deg < 0.1 * val.before.geodesic_max_deg


def test_data_from_another_machine_do_not_and_the_verdict_says_so(cfg, fitted):
    _, _, fit = fitted
    other = ManipulatorModel(cfg, tuple({**TABLE5_GIVEN, "dl_2": 1.3, "dx01_3": 0.4}.items()))
    val = validate(fit.model, simulate(cfg, workspace_poses(cfg, 30, seed=65), other.eps, np.random.default_rng(66)))
    assert any("does not predict these readings to the stated noise" in w for w in val.warnings), val.warnings


def test_a_moved_tracker_needs_its_station_registration(cfg, fitted):
    truth, _, fit = fitted
    tr = cfg.tracker
    moved_cfg = dataclasses.replace(cfg, tracker=dataclasses.replace(
        tr, registration_rotation=tuple(map(tuple, (numeric.matrix_from_angle("z", np.radians(0.1)) @ np.array(tr.registration_rotation)).tolist())),
        registration_translation_mm=tuple((np.array(tr.registration_translation_mm) + [4.0, -2.0, 1.0]).tolist())))
    moved = ManipulatorModel(moved_cfg, truth.errors)
    data = simulate(moved_cfg, workspace_poses(cfg, 30, seed=67), moved.eps, np.random.default_rng(68))
    stale = validate(fit.model, data)
    # The library names the option; the edge (CLI, report) spells it as the flag.
    assert any("{estimate_registration}" in w for w in stale.warnings)
    assert any("--estimate-registration" in w for w in stale.spelled(flag)[1])
    assert not any("--" in w for w in stale.spelled()[1])
    station = validate(fit.model, data, "full")
    assert station.warnings == [] and station.after.geodesic_max_deg < 0.2 * stale.after.geodesic_max_deg


def test_orientation_data_are_validated_too(cfg):
    truth = ManipulatorModel(cfg, (("frame_g", 0.8), ("dd_1", 0.5), ("dl_2", -0.4)))
    names = ["frame_g", "dd_1", "dl_2"]
    meas = simulate(cfg, workspace_poses(cfg, 20, seed=69), truth.eps, np.random.default_rng(70), kind="orientation")
    fit = identify(cfg, meas, "iterated", names)
    fresh = simulate(cfg, workspace_poses(cfg, 20, seed=71), truth.eps, np.random.default_rng(72), kind="orientation")
    val = validate(fit.model, fresh)
    assert val.unit == "deg" and val.warnings == [] and val.after.geodesic_max_deg < 0.02


def test_the_command_prints_and_reports_the_same_numbers(cfg, fitted, tmp_path, capsys):
    truth, _, fit = fitted
    model, data, rep = tmp_path / "m.yaml", tmp_path / "fresh.csv", tmp_path / "rep"
    fit.model.save(model)
    fresh = simulate(cfg, workspace_poses(cfg, 12, seed=73), truth.eps, np.random.default_rng(74))
    write_measurements(data, fresh, cfg.tracker.target_names)
    assert main(["validate", str(model), str(data), "--report", str(rep)]) == 0
    out = capsys.readouterr().out
    res = json.loads((rep / "results.json").read_text())
    text = (rep / "report.md").read_text()
    assert f"residual RMS {res['rms']:.4g} mm per reading" in out and f"Residual RMS {res['rms']:.4g} mm" in text
    assert f"{res['after']['geodesic_max_deg']:.4g} deg with this one" in out
    assert (rep / "errors.png").stat().st_size > 1000 and "errors.png" in text
    assert len(re.findall(r"^\| \d+ \|", text, flags=re.M)) == 12


def test_strict_validation_exits_4_on_a_warning(cfg, fitted, tmp_path, capsys):
    _, _, fit = fitted
    model, data = tmp_path / "m.yaml", tmp_path / "other.csv"
    fit.model.save(model)
    other = ManipulatorModel(cfg, tuple({**TABLE5_GIVEN, "dl_2": 1.3}.items()))
    write_measurements(data, simulate(cfg, workspace_poses(cfg, 12, seed=75), other.eps, np.random.default_rng(76)),
                       cfg.tracker.target_names)
    assert main(["validate", str(model), str(data), "--strict"]) == 4
    assert "WARNING: the model does not predict" in capsys.readouterr().out


def test_calibrate_report_on_the_readme_data_matches_its_results(tmp_path, capsys):
    """The README's simulated data: report.md, results.json and every PNG it names, and the numbers
    in the text are the ones in results.json."""
    from tests.conftest import PAPER_CONFIG, ROOT

    data, model, rep = tmp_path / "data.csv", tmp_path / "model.yaml", tmp_path / "report"
    assert main(["simulate", str(PAPER_CONFIG), str(ROOT / "experiments" / "poses_54.csv"), "--errors",
                 str(ROOT / "experiments" / "table5_errors.yaml"), "--out", str(data), "--seed", "1"]) == 0
    assert main(["calibrate", str(PAPER_CONFIG), str(data), "--out", str(model), "--report", str(rep)]) == 0
    out = capsys.readouterr().out
    assert len(out.strip().splitlines()) <= 16  # the console summary stays short
    text = (rep / "report.md").read_text()
    res = json.loads((rep / "results.json").read_text())
    for png in re.findall(r"\]\(([^)]+\.png)\)", text):
        assert (rep / png).stat().st_size > 1000, png
    assert len(re.findall(r"\]\(([^)]+\.png)\)", text)) == 3  # residuals, poses, predicted accuracy (issue 27)
    r = res["residuals"]
    assert f"RMS {r['rms']:.4g} mm per reading" in text and f"χ²/dof {r['chi2_per_dof']:.3g}" in text
    for p in res["parameters"]:
        assert f"| {p['name']} | {p['unit']} | {p['value']:.4g} | {p['std']:.4g} |" in text, p["name"]
    for pose in r["per_pose"]:
        assert f"| {pose['pose']} | {pose['rms']:.4g} |" in text
    assert f"Rank {res['identifiability']['rank']} of" in text


def _low_tilt_data(cfg, truth, seed):
    """Readings at 10 workspace poses and 3 of a tilt below PSI_MIN_TILT_DEG (psi ill-defined)."""
    from psu_opt.mechanisms.psu_s.kinematics import kinematics_for

    rng = np.random.default_rng(seed)
    lo, hi = cfg.workspace.bounds_rad().T
    ang = rng.uniform(lo, hi, size=(13, 3))
    ang[:10, 1] = np.radians(rng.uniform(8.0, 25.0, 10))
    ang[10:, 1] = np.radians([0.3, 1.0, 2.5])
    d = kinematics_for(cfg.geometry, cfg.workspace).inverse_poses(ang)
    return simulate(cfg, d, truth.eps, np.random.default_rng(seed + 1))


def test_dpsi_figures_follow_the_tilt_rule_of_the_plot_and_table7(cfg, fitted, tmp_path, capsys):
    """Δψ is taken over the poses of a tilt of at least PSI_MIN_TILT_DEG only, in validate's printed
    figures, its report's Table 7 and results.json alike; the output says over which poses."""
    from psu_opt.cli import validation_lines
    from psu_opt.mechanisms.psu_s import PSI_MIN_TILT_DEG

    truth, _, fit = fitted
    fresh = _low_tilt_data(cfg, truth, 80)
    val = validate(fit.model, fresh)
    seen = val.defined[:, 0]
    assert seen.tolist() == (val.measured[:, 1] >= PSI_MIN_TILT_DEG).tolist() and seen.sum() == 10
    assert val.defined[:, 1:].all()  # dtheta and dphi have no rule
    before = val.before.table(val.defined)[0]
    assert before[0] == pytest.approx(np.abs(val.before.angles_deg[seen, 0]).max())
    # the ill-defined poses carry a psi error that the rule leaves out (the old figure)
    assert val.before.max_abs[0] > 5 * before[0]
    lines = "\n".join(validation_lines(val, "m"))
    assert f"before {before[0]:.4g}, " in lines
    assert f"dpsi over the 10 of 13 poses with a tilt theta of at least {PSI_MIN_TILT_DEG:g} deg" in lines
    model, data, rep = tmp_path / "m.yaml", tmp_path / "fresh.csv", tmp_path / "rep"
    fit.model.save(model)
    write_measurements(data, fresh, cfg.tracker.target_names)
    assert main(["validate", str(model), str(data), "--report", str(rep)]) == 0
    res = json.loads((rep / "results.json").read_text())
    text = (rep / "report.md").read_text()
    assert res["before"]["max_abs_deg"]["dpsi"] == pytest.approx(before[0]) and res["before"]["dpsi_poses"] == 10
    assert "Δψ over the 10 of 13 poses with a tilt θ of at least 5°" in text
    assert f"{before[0]:.4g}" in text


def _station_file(tmp_path, name, shift_mm):
    """The paper config with its registration translated by ``shift_mm``, written to ``name``."""
    import yaml

    from tests.conftest import PAPER_CONFIG

    data = yaml.safe_load(PAPER_CONFIG.read_text())
    t = data["tracker"]["registration"]["translation_mm"]
    data["tracker"]["registration"]["translation_mm"] = [float(a + b) for a, b in zip(t, shift_mm)]
    path = tmp_path / name
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def test_a_second_station_says_which_registration_it_used_and_a_gross_one_is_a_warning(cfg, fitted, tmp_path, capsys):
    """At a moved tracker: with the station's --registration it says so and passes; with the model's
    or a wrong --registration the RMS of metres is a warning that names the registration as the
    cause (exit 0, exit 4 under --strict), and the advice fits what was given."""
    from psu_opt.config import load_config

    truth, _, fit = fitted
    station = _station_file(tmp_path, "station.yaml", [4200.0, -3700.0, 0.0])
    wrong = _station_file(tmp_path, "wrong.yaml", [4000.0, -3700.0, 50.0])
    scfg = load_config(station)
    moved = ManipulatorModel(scfg, truth.errors)
    model, data = tmp_path / "m.yaml", tmp_path / "station.csv"
    fit.model.save(model)
    write_measurements(data, simulate(scfg, workspace_poses(cfg, 15, seed=81), moved.eps, np.random.default_rng(82)),
                       cfg.tracker.target_names)

    assert main(["validate", str(model), str(data), "--registration", str(station), "--strict"]) == 0
    out = capsys.readouterr().out
    assert f"tracker registration: as given by {station} (--registration)" in out and "WARNING" not in out

    assert main(["validate", str(model), str(data)]) == 0
    out = capsys.readouterr().out
    assert "tracker registration: the model's" in out
    assert re.search(r"WARNING: the tracker registration is grossly wrong for these readings: RMS [\d.]+e?\+?\d* mm", out)
    assert "give this station's registration (--registration CONFIG" in out
    assert main(["validate", str(model), str(data), "--strict"]) == 4

    assert main(["validate", str(model), str(data), "--registration", str(wrong), "--report", str(tmp_path / "r")]) == 0
    out = capsys.readouterr().out
    assert f"tracker registration: as given by {wrong}" in out and "grossly wrong" in out
    assert "give its registration (--registration)" not in out and "--estimate-registration full" in out
    res = json.loads((tmp_path / "r" / "results.json").read_text())
    assert res["registration"] == "given" and res["registration_estimated_rms"] < 0.1
    assert any("grossly wrong" in w for w in res["warnings"])
    assert main(["validate", str(model), str(data), "--registration", str(wrong), "--estimate-registration",
                 "full", "--strict"]) == 0
    out = capsys.readouterr().out
    assert f"estimated from these readings (rotation and translation, the model's errors held), starting from the " \
           f"registration of {wrong}" in out
