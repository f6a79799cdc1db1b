"""The tracker registration: estimated with the errors under a stated gauge, and fitted from base
reference points by ``psu-opt register``."""

import dataclasses

import numpy as np

from psu_opt.summaries import calibration_lines
import pytest
import yaml

from psu_opt.cli import main
from psu_opt.config import config_to_dict, load_config
from psu_opt.mechanisms import build_catalog
from psu_opt.exceptions import InputError
from psu_opt.identification import identify
from psu_opt.identification.problem import identification_scales
from psu_opt.rotation import numeric
from psu_opt.measurement import simulate
from psu_opt.manipulator import ManipulatorModel, load_model
from psu_opt.registration import fit_registration
from psu_opt.validation import held_out_errors, measured_errors
from tests.conftest import (PAPER_CONFIG, assert_refused as _refused, random_angles, with_identification,
                            with_registration, workspace_poses)

ROTATION_ERROR_DEG = 0.05


def _with_parameters(cfg, names, estimate, prior="tolerance"):
    cfg = with_identification(with_registration(cfg, estimate), prior=prior)
    return dataclasses.replace(cfg, identification=dataclasses.replace(cfg.identification, parameters=tuple(names)))


def _moved(cfg, R_delta, t_delta):
    """``cfg`` whose tracker stands turned by R_delta about its own origin and shifted by t_delta."""
    tr = cfg.tracker
    R = R_delta @ np.array(tr.registration_rotation)
    t = np.array(tr.registration_translation_mm) + t_delta
    return dataclasses.replace(cfg, tracker=dataclasses.replace(
        tr, registration_rotation=tuple(map(tuple, R.tolist())), registration_translation_mm=tuple(t.tolist())))


@pytest.fixture(scope="module")
def lab(cfg):
    """A manipulator with every paper-18-type error and home offset at up to 3 tolerances, 54
    measured poses and 100 held-out ones."""
    cat = build_catalog(cfg)
    rng = np.random.default_rng(1)
    names = cat.subset("paper-18-types") + ["dd_1", "dd_2", "dd_3"]
    s = 3 * identification_scales(cat, names) / cat.scales(names)
    truth = dict(zip(names, (s * rng.choice([-1, 1], len(names)) * rng.uniform(0.5, 1, len(names))).tolist()))
    return names, truth, workspace_poses(cfg, 54, seed=2), random_angles(cfg, 100, np.random.default_rng(3))


def _calibrate(cfg, true_cfg, lab, estimate, seed=4, prior="tolerance"):
    names, truth, d, ang = lab
    true_model = ManipulatorModel(true_cfg, tuple(truth.items()))
    meas = simulate(true_cfg, d, true_model.eps, np.random.default_rng(seed))
    fit = identify(_with_parameters(cfg, names, estimate, prior), meas)
    return true_model, fit


def test_translation_leaves_only_the_registration_rotation(cfg, lab):
    """A registration off by 0.05 deg (the tracker turned about its own origin, 2.5 m away, which
    shifts the base about 2 mm sideways) and 0.5 mm: estimating the translation leaves the rotation
    as the floor, where keeping the registration fixed distorts the geometry to explain the shift."""
    true_cfg = _moved(cfg, numeric.matrix_from_angle("z", np.radians(ROTATION_ERROR_DEG)), np.array([0.3, 0.4, 0.0]))
    scores = {}
    for estimate in ("fixed", "translation"):
        true_model, fit = _calibrate(cfg, true_cfg, lab, estimate)
        scores[estimate] = held_out_errors(true_model, fit.model, lab[3])[0].geodesic_max_deg
        assert fit.solver.success
    print(f"held-out max, true base frame: {scores}")
    assert scores["translation"] <= 1.3 * ROTATION_ERROR_DEG
    assert scores["fixed"] > 3 * ROTATION_ERROR_DEG


def test_full_is_at_the_noise_floor_in_the_frame_its_gauge_defines(cfg, lab):
    """All six off; scored as the tracker sees the platform through the model's own registration.

    The floor is the same data taken with an exactly known registration, fitted with it fixed, by
    the same estimator. The tolerance prior does better still in both cases, but less so with the
    gauge: the gauge moves base-side errors (rail 1's, onto the others) away from the prior's
    centre, so the comparison is made with plain least squares, and the prior must not hurt."""
    R_delta = numeric.matrix_from_angle("x", np.radians(0.03)) @ numeric.matrix_from_angle("y", np.radians(-0.04)) @ numeric.matrix_from_angle("z", np.radians(0.05))
    moved = _moved(cfg, R_delta, np.array([0.3, -0.4, 0.2]))
    seen = {}
    for prior in ("none", "tolerance"):
        true_model, fit = _calibrate(cfg, moved, lab, "full", prior=prior)
        seen[("full", prior)] = measured_errors(true_model, fit.model, lab[3]).geodesic_max_deg
        clean_model, clean = _calibrate(cfg, cfg, lab, "fixed", prior=prior)
        seen[("fixed", prior)] = measured_errors(clean_model, clean.model, lab[3]).geodesic_max_deg
    print(f"held-out max as measured: {seen}")
    assert seen[("full", "none")] <= 1.25 * seen[("fixed", "none")]
    assert seen[("full", "tolerance")] <= seen[("full", "none")]
    assert fit.identifiability.gauge == ["dh", "dy01_1", "da01_1", "db01_1"]


@pytest.mark.parametrize("seed", [11, 12, 13])
def test_estimating_the_translation_costs_nothing_when_the_registration_is_exact(cfg, lab, seed):
    _, truth, d, ang = lab
    scores = {}
    for estimate in ("fixed", "translation"):
        true_model, fit = _calibrate(cfg, cfg, lab, estimate, seed=seed)
        scores[estimate] = held_out_errors(true_model, fit.model, ang)[0].geodesic_max_deg
    # Three more parameters among 48 against 162 readings: at most a noise-sized difference.
    assert scores["translation"] <= 1.2 * scores["fixed"], scores


def test_the_registration_and_the_errors_are_recovered_in_the_gauge_frame(cfg):
    """Truth with base-side errors and a registration error: the identified base parameters match
    the truth carried into the gauge frame (the first-order absorption), within a few sigma."""
    cat = build_catalog(cfg)
    rng = np.random.default_rng(4)
    names = cat.subset("paper-18-types") + ["dd_1", "dd_2", "dd_3"]
    truth = dict(zip(names, (identification_scales(cat, names) / cat.scales(names) * rng.uniform(-1, 1, len(names))).tolist()))
    truth.update(reg_x=0.4, reg_y=-0.3, reg_z=0.5, reg_a=0.03, reg_b=-0.02, reg_g=0.04)
    meas = simulate(cfg, workspace_poses(cfg, 54, seed=5), cat.vector(truth), np.random.default_rng(5))
    # Plain least squares, so that the spread is the stated sigma's (a prior would add its bias).
    fit = identify(_with_parameters(cfg, names, "full", prior="none"), meas)
    idf = fit.identifiability
    recoverable = idf.absorbed_truth(truth)
    z = {n: (fit.values[n] - recoverable[n]) / fit.std[n] for n in idf.base}
    assert max(abs(v) for v in z.values()) < 3.5, z
    assert float(np.sqrt(np.mean(np.square(list(z.values()))))) < 1.5
    assert {f"reg_{a}" for a in "xyzabg"} <= set(idf.base)


def test_the_report_names_the_gauge_and_what_the_registration_takes_up(cfg):
    meas = simulate(cfg, workspace_poses(cfg, 30, seed=6), np.zeros(len(build_catalog(cfg))), np.random.default_rng(0))
    fit = identify(cfg, meas, "iterated", "paper-26")
    lines = "\n".join(calibration_lines(fit, verbose=True))
    assert "registration: translation estimated, rotation as given; gauge: dh = 0" in lines
    assert "dh acts only together with [-1·dd_1 -1·dd_2 -1·dd_3 +1·reg_z]; the gauge" in lines
    record = fit.model.to_dict()
    assert record["registration"]["estimate"] == "translation" and record["identifiability"]["gauge"] == ["dh"]
    assert set(fit.names) >= {"reg_x", "reg_y", "reg_z"}


def test_orientation_data_keep_the_registration_fixed(cfg):
    meas = simulate(cfg, workspace_poses(cfg, 20, seed=7), np.zeros(len(build_catalog(cfg))),
                    np.random.default_rng(0), kind="orientation")
    fit = identify(with_registration(cfg, "full"), meas, "iterated", ["dd_1", "dl_2", "frame_g"])
    assert fit.registration_estimate == "fixed" and not any(n.startswith("reg_") for n in fit.names)


def test_listing_registration_entries_is_refused(cfg):
    meas = simulate(cfg, workspace_poses(cfg, 20, seed=7), np.zeros(len(build_catalog(cfg))), np.random.default_rng(0))
    with pytest.raises(InputError, match="reg_z: the registration is estimated as tracker.registration.estimate says"):
        identify(cfg, meas, "iterated", ["dd_1", "reg_z"])


def test_a_model_keeps_its_estimated_registration_through_save_and_load(cfg, tmp_path):
    truth = {"dl_1": 0.4, "reg_x": 1.5, "reg_y": -2.0}
    meas = simulate(cfg, workspace_poses(cfg, 20, seed=8), build_catalog(cfg).vector(truth), np.random.default_rng(0),
                    noise_std_mm=0.0)
    fit = identify(with_identification(cfg, prior="none"), meas, "iterated", ["dl_1", "dd_1"])
    assert abs(fit.values["reg_x"] - 1.5) < 1e-8 and abs(fit.values["reg_y"] + 2.0) < 1e-8
    path = tmp_path / "m.yaml"
    fit.model.save(path)
    assert dict(load_model(path).errors) == dict(fit.model.errors)


# ---- psu-opt register ------------------------------------------------------------------------

BASE_POINTS = {"B1": [300.0, 0.0, 0.0], "B2": [-150.0, 259.8, 0.0], "B3": [-150.0, -259.8, 0.0],
               "B4": [0.0, 0.0, 120.0], "B5": [200.0, 200.0, 40.0]}


def _tracker_readings(R, t, rng, sigma, names=BASE_POINTS):
    base = np.array([BASE_POINTS[n] for n in names])
    return (base - t) @ R + sigma * rng.standard_normal(base.shape)


def test_register_recovers_a_known_transform_within_its_sigma():
    R = numeric.matrix_from_euler_xyz(*np.radians([1.0, -2.0, 30.0]))
    t = np.array([-2400.0, 770.0, -245.0])
    base = np.array(list(BASE_POINTS.values()))
    sigma = 0.015
    rng = np.random.default_rng(9)
    rot_err, trans_err, fits = [], [], []
    for _ in range(400):
        fit = fit_registration(base, _tracker_readings(R, t, rng, sigma), sigma, tuple(BASE_POINTS))
        R_fit = np.array(fit.registration.rotation)
        rot_err.append(numeric.rotation_vector_from_matrix(R_fit @ R.T)[0])
        trans_err.append(np.array(fit.registration.translation_mm) - t)
        fits.append(fit)
    rot_err, trans_err = np.array(rot_err), np.array(trans_err)
    # The stated sigma matches the spread of repeated fits, axis by axis (400 draws: within 15 %).
    assert np.allclose(rot_err.std(axis=0) / fits[0].rotation_std_rad, 1.0, atol=0.15)
    assert np.allclose(trans_err.std(axis=0) / fits[0].translation_std_mm, 1.0, atol=0.15)
    # And each single fit is within 4 sigma of the truth, with chi2/dof near 1 on average.
    assert np.all(np.abs(rot_err) < 4 * fits[0].rotation_std_rad)
    assert abs(np.mean([f.chi2_per_dof for f in fits]) - 1.0) < 0.1


def _register_files(tmp_path, cfg, names=BASE_POINTS, body=None):
    doc = config_to_dict(cfg)
    doc["tracker"]["base_points_mm"] = BASE_POINTS
    config = tmp_path / "cfg.yaml"
    config.write_text(yaml.safe_dump(doc))
    readings = tmp_path / "base.csv"
    if body is None:
        R = numeric.matrix_from_euler_xyz(*np.radians([0.2, -0.1, 5.0]))
        pts = _tracker_readings(R, np.array([-2400.0, 770.0, -245.0]), np.random.default_rng(1), 0.015, names)
        body = "point,x_mm,y_mm,z_mm\n" + "".join(f"{n},{x:.4f},{y:.4f},{z:.4f}\n" for n, (x, y, z) in zip(names, pts))
    readings.write_text(body)
    return config, readings


def test_register_writes_a_config_with_the_fitted_registration(cfg, tmp_path, capsys):
    config, readings = _register_files(tmp_path, cfg)
    out = tmp_path / "registered.yaml"
    assert main(["register", str(config), str(readings), "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "registration from 5 base points" in text and text.count("residual (") == 5
    new = load_config(out)
    R = np.array(new.tracker.registration_rotation)
    assert np.degrees(np.abs(numeric.rotation_vector_from_matrix(R @ numeric.matrix_from_euler_xyz(*np.radians([0.2, -0.1, 5.0])).T))).max() < 0.01
    assert np.abs(np.array(new.tracker.registration_translation_mm) - [-2400.0, 770.0, -245.0]).max() < 0.1
    assert new.geometry == cfg.geometry and new.tracker.base_points_mm == load_config(config).tracker.base_points_mm


@pytest.mark.parametrize("names,body,match", [
    (("B1", "B2"), None, r"base.csv: 2 points; at least three non-collinear base points are needed"),
    (None, "point,x_mm,y_mm,z_mm\nB1,0,0,0\nB2,1,0,0\nB3,2,0,0\n", r"3 points that are collinear"),
    (None, "point,x_mm,y_mm,z_mm\nB1,0,0,0\nB9,1,0,0\nB3,2,1,0\n", r"base.csv:3: unknown base point 'B9'"),
    (None, "point,x_mm,y_mm,z_mm\nB1,0,0,0\nB1,1,0,0\nB3,2,1,0\n", r"base.csv:3: base point B1 was already read at line 2"),
])
def test_register_bad_input_is_one_line_and_writes_nothing(cfg, tmp_path, capsys, names, body, match):
    import re

    config, readings = _register_files(tmp_path, cfg, names or BASE_POINTS, body)
    out = tmp_path / "registered.yaml"
    assert main(["register", str(config), str(readings), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and re.search(match, err), err
    assert not out.exists()


def test_register_needs_the_base_points(tmp_path, capsys):
    readings = tmp_path / "base.csv"
    readings.write_text("point,x_mm,y_mm,z_mm\nB1,0,0,0\n")
    assert main(["register", str(PAPER_CONFIG), str(readings), "--out", str(tmp_path / "o.yaml")]) == 2
    assert "tracker.base_points_mm: missing" in capsys.readouterr().err


@pytest.mark.parametrize("key,value,match", [
    ("estimate", "rotation", r"tracker.registration.estimate: expected one of fixed, translation, full"),
    ("base_points_mm", {"B1": [1, 2]}, r"tracker.base_points_mm.B1: expected a list of 3 numbers"),
])
def test_registration_keys_are_checked(config_dict, write_config, key, value, match):
    from psu_opt.config import load_config as load

    if key == "estimate":
        config_dict["tracker"]["registration"]["estimate"] = value
    else:
        config_dict["tracker"][key] = value
    with pytest.raises(InputError, match=match):
        load(write_config(config_dict))


def test_a_new_station_is_registered_from_its_own_readings_with_the_errors_held(cfg, lab):
    """Calibrated at one station, measured again after the tracker moved by 0.1 deg and 5 mm: read
    through the old registration the model looks wrong; with the station's registration fitted
    from the new readings (errors held) it is at the noise floor again."""
    from psu_opt.identification.calibrate import identify_registration

    true_model, fit = _calibrate(cfg, cfg, lab, "translation")
    names, truth, d, ang = lab
    R_delta = numeric.matrix_from_angle("x", np.radians(0.1)) @ numeric.matrix_from_angle("z", np.radians(-0.1))
    moved = ManipulatorModel(_moved(cfg, R_delta, np.array([5.0, -3.0, 2.0])), tuple(truth.items()))
    new = simulate(moved.config, workspace_poses(cfg, 20, seed=31), moved.eps, np.random.default_rng(32))
    station, solver, residuals = identify_registration(fit.model, new, "full")
    assert solver.success and residuals.chi2_per_dof < 1.5
    stale = measured_errors(moved, fit.model, ang).geodesic_max_deg
    fresh = measured_errors(moved, station, ang).geodesic_max_deg
    floor = measured_errors(true_model, fit.model, ang).geodesic_max_deg
    print(f"held-out max as measured: old registration {stale:.4f}, station registration {fresh:.4f}, "
          f"at the calibration's own station {floor:.4f} deg")
    assert stale > 0.1 and fresh <= 1.3 * floor
    # The errors themselves were held: only the registration entries changed.
    assert {n: v for n, v in station.errors if not n.startswith("reg_")} == \
        {n: v for n, v in fit.model.errors if not n.startswith("reg_")}


def test_register_refuses_collinear_base_coordinates_naming_the_config(tmp_path, capsys):
    """tracker.base_points_mm on one line, read at three non-collinear places: only the readings
    were checked for collinearity, so register wrote a registration whose rotation about that line
    is arbitrary (exit 0, 147 degrees from the given one). The refusal of collinear readings did not
    name the file ("register: 4 points ...")."""
    text = PAPER_CONFIG.read_text()
    text = text.replace("  noise_std_mm:", "  base_points_mm:\n    B1: [0.0, 0.0, 0.0]\n    B2: [100.0, 0.0, 0.0]\n"
                                           "    B3: [200.0, 0.0, 0.0]\n  noise_std_mm:", 1)
    (tmp_path / "c.yaml").write_text(text)
    (tmp_path / "r.csv").write_text("point,x_mm,y_mm,z_mm\nB1,2400,-770,245\nB2,2700,-770,245\nB3,2550,-510,245\n")
    _refused(capsys, ["register", tmp_path / "c.yaml", tmp_path / "r.csv", "--out", tmp_path / "o.yaml"],
             r"c\.yaml: tracker\.base_points_mm \(B1, B2, B3\): 3 base coordinates that are collinear")
    (tmp_path / "r.csv").write_text("point,x_mm,y_mm,z_mm\nB1,2400,-770,245\nB2,2500,-770,245\nB3,2600,-770,245\n")
    _refused(capsys, ["register", tmp_path / "c.yaml", tmp_path / "r.csv", "--out", tmp_path / "o.yaml"],
             r"r\.csv: 3 points that are collinear")
    assert not (tmp_path / "o.yaml").exists()


@pytest.mark.parametrize("name", ["", " ", "\t", "a,b", " B", "a\nb"])
def test_register_refuses_a_station_name_the_config_cannot_hold(tmp_path, capsys, name):
    """register --station '' (or ' ', a tab, 'a,b') wrote tracker.stations with that key, exit 0:
    a config that every later command refused ("station names must be non-empty text without
    commas"); 'a\\nb' was refused as "an anchor or alias on it?"."""
    text = PAPER_CONFIG.read_text().replace("  noise_std_mm:", "  base_points_mm:\n    B1: [300.0, 0.0, 0.0]\n"
                                            "    B2: [-150.0, 259.8, 0.0]\n    B3: [-150.0, -259.8, 0.0]\n"
                                            "  noise_std_mm:", 1)
    (tmp_path / "c.yaml").write_text(text)
    (tmp_path / "r.csv").write_text("point,x_mm,y_mm,z_mm\nB1,2700,-770,245\nB2,2250,-510.2,245\nB3,2250,-1029.8,245\n")
    _refused(capsys, ["register", tmp_path / "c.yaml", tmp_path / "r.csv", "--out", tmp_path / "o.yaml",
                      "--station", name], r"--station: expected a station name \(printable text without commas")
    assert not (tmp_path / "o.yaml").exists()
    assert main(["-q", "register", str(tmp_path / "c.yaml"), str(tmp_path / "r.csv"), "--out", str(tmp_path / "o.yaml"),
                 "--station", "B"]) == 0
