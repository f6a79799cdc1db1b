"""Mixed data, the paper's Eq. (35): target readings and the pose's measured orientation together."""

import dataclasses

import numpy as np
import pytest

import psu_opt.identification.calibrate as calibrate
from psu_opt.cli import main
from psu_opt.mechanisms import build_catalog
from psu_opt.exceptions import InputError
from psu_opt.identification import identify
from psu_opt.rotation import angles_deg_for_output, numeric
from psu_opt.measurement import (MixedMeasurements, OrientationMeasurements, measurement_model, orientation_std_rad,
                                 read_measurements, simulate, write_measurements)
from tests.conftest import workspace_poses

TRUTH = {"dd_1": 0.4, "dd_2": -0.3, "dd_3": 0.2, "dl_1": -0.25, "dl_2": 0.3, "dl_3": 0.15,
         "frame_a": 0.05, "frame_b": -0.04, "frame_g": 0.08}


def _mixed(cfg, seed=2, n=30):
    """Target readings from the exact chain, and each pose's orientation as the measured frame
    (the platform turned by the measured-frame rotation) with its own noise."""
    cat = build_catalog(cfg)
    eps = cat.vector(TRUTH)
    rng = np.random.default_rng(seed)
    d = workspace_poses(cfg, n, seed)
    points = simulate(cfg, d, eps, rng)
    model = measurement_model(cfg)
    _, R, _ = model.predict(d, eps)
    R_seen = R @ model.frame_rotation(eps)
    s = orientation_std_rad(cfg)
    noisy = np.array([Rk @ numeric.matrix_from_angle("x", a) @ numeric.matrix_from_angle("y", b) @ numeric.matrix_from_angle("z", c)
                      for Rk, (a, b, c) in zip(R_seen, rng.normal(0, s, (n, 3)))])
    orientation = OrientationMeasurements(source=points.source, pose_ids=points.pose_ids, pose_lines=points.pose_lines,
                                          d_mm=points.d_mm, angles_deg=angles_deg_for_output(numeric.angles_from_matrix(noisy)),
                                          actuator_columns=points.actuator_columns)
    return MixedMeasurements(points, orientation)


def test_mixed_data_recover_the_errors_both_parts_see(cfg):
    c = dataclasses.replace(cfg, identification=dataclasses.replace(cfg.identification, parameters=tuple(TRUTH)))
    meas = _mixed(c)
    fit = identify(c, meas, "nonlinear")
    assert fit.solver.success
    z = [(fit.values[n] - TRUTH[n]) / fit.std[n] for n in TRUTH if n in fit.std]
    print("errors in sigma:", np.round(z, 2), "orientation RMS", fit.residuals.orientation_rms_deg)
    assert len(z) == len(TRUTH) and max(abs(v) for v in z) < 4
    # The measured-frame rotation is seen only through the orientation rows: points alone refuse it.
    points_only = meas.points
    with pytest.raises(InputError, match="frame_a: the measured-frame rotation acts on orientation-only data only"):
        identify(c, points_only, "iterated")
    assert fit.residuals.orientation_rms_deg == pytest.approx(np.degrees(orientation_std_rad(c)) * np.sqrt(3), rel=0.5)


def test_the_bounded_ipopt_solve_takes_the_orientation_rows_too(cfg, monkeypatch):
    c = dataclasses.replace(cfg, identification=dataclasses.replace(cfg.identification, parameters=tuple(TRUTH)))
    meas = _mixed(c, seed=5)
    fast = identify(c, meas, "nonlinear")
    monkeypatch.setattr(calibrate, "_fast_path", lambda *a, **k: None)
    slow = identify(c, meas, "nonlinear")
    assert fast.solver.route == "gauss-newton" and slow.solver.route == "ipopt"
    for n in TRUTH:
        assert fast.values[n] == pytest.approx(slow.values[n], rel=1e-6, abs=1e-9)


def test_a_mixed_file_round_trips_and_calibrates(cfg, tmp_path, write_config, config_dict, capsys):
    meas = _mixed(cfg)
    path = tmp_path / "mixed.csv"
    write_measurements(path, meas, cfg.tracker.target_names)
    back = read_measurements(path, cfg)
    assert isinstance(back, MixedMeasurements)
    assert np.allclose(back.orientation.angles_deg, meas.orientation.angles_deg, atol=1e-8)
    assert np.allclose(back.points.xyz_mm, meas.points.xyz_mm)
    cfg_file = write_config({**config_dict, "identification": {"parameters": list(TRUTH)}})
    assert main(["calibrate", str(cfg_file), str(path), "--out", str(tmp_path / "m.yaml")]) == 0
    # One pose with two different orientations on its rows is refused by line.
    lines = path.read_text().splitlines()
    parts = lines[2].split(",")
    parts[-1] = str(float(parts[-1]) + 1.0)
    lines[2] = ",".join(parts)
    path.write_text("\n".join(lines) + "\n")
    capsys.readouterr()
    assert main(["calibrate", str(cfg_file), str(path), "--out", str(tmp_path / "m2.yaml")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "mixed.csv:3" in err and "a pose has one measured orientation" in err


def test_simulate_writes_mixed_data_that_calibrate_reads(cfg, tmp_path, write_config, config_dict):
    from tests.conftest import PAPER_CONFIG, ROOT

    errors = tmp_path / "errors.yaml"
    errors.write_text("errors: {dd_1: 0.4, dl_2: 0.3, frame_g: 0.08}\n")
    data = tmp_path / "mixed.csv"
    assert main(["simulate", str(PAPER_CONFIG), str(ROOT / "experiments" / "poses_54.csv"), "--errors", str(errors),
                 "--out", str(data), "--kind", "mixed", "--seed", "4"]) == 0
    meas = read_measurements(data, cfg)
    assert isinstance(meas, MixedMeasurements) and meas.n_poses == 54
    cfg_file = write_config({**config_dict, "identification": {"parameters": ["dd_1", "dl_2", "frame_g"]}})
    out = tmp_path / "m.yaml"
    assert main(["calibrate", str(cfg_file), str(data), "--out", str(out)]) == 0
    from psu_opt.manipulator import load_model

    m = load_model(out)
    values = dict(m.errors)
    assert values["frame_g"] == pytest.approx(0.08, abs=0.01) and values["dd_1"] == pytest.approx(0.4, abs=0.02)
