"""Measurement model and data I/O: predictions against an independent computation, CSV contract."""

import re

import numpy as np
import pytest

from psu_opt.mechanisms import build_catalog
from psu_opt.exceptions import InputError
from psu_opt.identification import CalibrationProblem
from psu_opt.rotation import numeric
from psu_opt.mechanisms.psu_s.kinematics import platform_origin
from psu_opt.measurement import (fit_rotation_np, measurement_model, measurements_text, orientation_noise_cov,
                                 read_measurements, simulate, write_measurements)
from tests.conftest import TABLE5_GIVEN, workspace_poses


def test_noise_free_nominal_readings_match_the_nominal_kinematics(cfg, kin):
    d = workspace_poses(cfg, 20, seed=1)
    meas = simulate(cfg, d, np.zeros(len(build_catalog(cfg))), np.random.default_rng(0), noise_std_mm=0.0)
    R = kin.forward(d)
    O = np.array([np.asarray(platform_origin(cfg.geometry, r)).ravel() for r in R])
    tr = cfg.tracker
    expected = (O[:, None, :] + np.einsum("nij,tj->nti", R, tr.targets_array()) - tr.registration.translation_array()) \
        @ tr.registration.rotation_array()
    got, _ = meas.points_array(3)
    assert np.abs(got - expected).max() < 1e-9


def test_target_offset_moves_only_its_target(cfg):
    d = workspace_poses(cfg, 5, seed=2)
    cat = build_catalog(cfg)
    model = measurement_model(cfg)
    base, _, _ = model.predict(d, np.zeros(len(cat)))
    moved, R, _ = model.predict(d, cat.vector({"lc_T2_z": 0.5}))
    delta = moved - base
    assert np.abs(delta[:, [0, 2]]).max() < 1e-12
    # 0.5 mm along the platform w axis, seen in the tracker frame (identity registration here).
    assert np.allclose(delta[:, 1], 0.5 * R[:, :, 2], atol=1e-9)


def test_exact_jacobian_matches_finite_differences_and_the_screw_model(cfg):
    d = workspace_poses(cfg, 12, seed=3)
    cat = build_catalog(cfg)
    eps = cat.vector(TABLE5_GIVEN)
    meas = simulate(cfg, d, eps, np.random.default_rng(0), noise_std_mm=0.0)
    pr = CalibrationProblem(cfg, meas, "paper-26")
    x = eps[pr.index]
    ev = pr.evaluate(x)
    J = pr.jacobian(x, ev)
    h = 1e-3 * pr.tol
    for k in (0, 3, 12, 22, 25):
        xp, xm = x.copy(), x.copy()
        xp[k] += h[k]
        xm[k] -= h[k]
        fd = (pr.evaluate(xp).r - pr.evaluate(xm).r) / (2 * h[k])
        assert np.abs(fd - J[:, k]).max() < 1e-6 * np.abs(J[:, k]).max()
    # At zero errors the exact Jacobian is the screw-theory H of Eq. (31-35).
    ev0 = pr.evaluate(np.zeros(len(x)))
    J0 = pr.jacobian(np.zeros(len(x)), ev0)
    H = pr.linear_jacobian()
    assert np.abs(J0 - H).max() < 1e-9 * np.abs(H).max()


def test_fit_rotation_recovers_a_rotation_and_the_noise_model_holds():
    rng = np.random.default_rng(4)
    targets = np.array([[120.0, 0, 20], [-60, 103.923, 20], [-60, -103.923, 20]])
    R = numeric.matrix_from_angles(np.array([[0.7, 0.3, -0.5]]))[0]
    obs = (targets @ R.T + [10.0, -5.0, 300.0])[None]
    assert np.abs(fit_rotation_np(targets, obs)[0] - R).max() < 1e-12
    sigma = 0.015
    noisy = obs + sigma * rng.standard_normal((4000, 3, 3))
    fits = fit_rotation_np(targets, noisy)
    W = np.einsum("ji,njk->nik", R, fits)
    w = 0.5 * np.stack([W[:, 2, 1] - W[:, 1, 2], W[:, 0, 2] - W[:, 2, 0], W[:, 1, 0] - W[:, 0, 1]], axis=1)
    emp = np.cov(w.T)
    pred = orientation_noise_cov(targets, sigma)
    assert np.allclose(np.diag(emp), np.diag(pred), rtol=0.1)


def test_csv_round_trip(cfg, tmp_path):
    d = workspace_poses(cfg, 6, seed=5)
    meas = simulate(cfg, d, np.zeros(len(build_catalog(cfg))), np.random.default_rng(0))
    path = tmp_path / "m.csv"
    write_measurements(path, meas, cfg.tracker.target_names)
    back = read_measurements(path, cfg)
    assert back.pose_ids == meas.pose_ids
    assert np.abs(back.d_mm - meas.d_mm).max() < 1e-9 and np.abs(back.xyz_mm - meas.xyz_mm).max() < 1e-9
    assert (back.reading_target == meas.reading_target).all()


def test_commanded_angles_become_nominal_actuator_values(cfg, kin, tmp_path):
    ang = np.array([[30.0, 12.0, -30.0], [200.0, 25.0, -45.0]])
    rows = [f"{k},{a[0]},{a[1]},{a[2]},{t},1,2,3" for k, a in enumerate(ang) for t in ("T1", "T2", "T3")]
    p = tmp_path / "c.csv"
    p.write_text("pose,psi_cmd_deg,theta_cmd_deg,phi_cmd_deg,target,x_mm,y_mm,z_mm\n" + "\n".join(rows) + "\n")
    meas = read_measurements(p, cfg)
    assert np.allclose(meas.d_mm, kin.inverse_poses(np.radians(ang)), atol=1e-12)
    assert np.allclose(meas.commanded_deg, ang)


HEADER = "pose,d1_mm,d2_mm,d3_mm,target,x_mm,y_mm,z_mm\n"


@pytest.mark.parametrize("body,match", [
    ("pose,d1_mm,d2_mm,d3_mm,target,x_mm,y_mm\n0,1,2,3,T1,1,2\n", r"m\.csv:1: missing column 'z_mm'"),
    (HEADER + "0,380,380,380,T1,1,2,3\n0,380,380,380,T2,1,nan,3\n", r"m\.csv:3: column 'y_mm': 'nan' is not a finite number"),
    (HEADER + "0,380,380,380,T1,1,2,3\n0,380,380,380,T1,1,2,3\n", r"m\.csv:3: pose 0, target T1 was already read at line 2"),
    (HEADER + "0,380,380,380,T9,1,2,3\n", r"m\.csv:2: unknown target 'T9' \(the config has: T1, T2, T3\)"),
    (HEADER + "0,380,380,380,T1,1,2,3\n0,380,381,380,T2,1,2,3\n", r"m\.csv:3: pose 0 has d1_mm, d2_mm, d3_mm = 380, 381, 380, but line 2 gave 380, 380, 380"),
    ("pose,psi_cmd_deg,theta_cmd_deg,phi_cmd_deg,target,x_mm,y_mm,z_mm\n0,45,20,120,T1,1,2,3\n", r"m\.csv:2 \(pose 0\) .* is unreachable"),
    ("pose,d1_mm,d2_mm,d3_mm,psi_deg,theta_deg,phi_deg\n0,380,380,380,1,2,3\n0,380,380,380,1,2,3\n", r"m\.csv:3: pose 0 appears twice"),
])
def test_bad_measurement_files(cfg, tmp_path, body, match):
    p = tmp_path / "m.csv"
    p.write_text(body)
    with pytest.raises(InputError) as exc:
        read_measurements(p, cfg)
    msg = str(exc.value)
    assert "\n" not in msg and re.search(match, msg), msg


def test_measurements_text_lists_every_reading(cfg):
    d = workspace_poses(cfg, 3, seed=6)
    meas = simulate(cfg, d, np.zeros(len(build_catalog(cfg))), np.random.default_rng(0), kind="orientation")
    lines = measurements_text(meas, cfg.tracker.target_names).strip().split("\n")
    assert lines[0] == "pose,d1_mm,d2_mm,d3_mm,psi_deg,theta_deg,phi_deg" and len(lines) == 4


def test_chunked_jacobians_are_the_same_doubles(monkeypatch):
    import psu_opt.measurement.tracker as tracker
    from psu_opt.config import load_config
    from psu_opt.measurement import measurement_model
    from tests.conftest import PAPER_CONFIG, workspace_poses

    cfg = load_config(PAPER_CONFIG)
    model = measurement_model(cfg)
    d = workspace_poses(cfg, 11, seed=1)
    eps = np.zeros(model.chain.n)
    z = model.predict(d, eps)[2]
    whole = model.jacobians(z, d, eps)
    monkeypatch.setattr(tracker, "JACOBIAN_CHUNK", 5)  # 5 + 5 + 1
    parts = model.jacobians(z, d, eps)
    assert all(np.array_equal(a, b) for a, b in zip(whole, parts))
