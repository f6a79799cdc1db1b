"""Compensation with a calibrated model, held-out validation and leave-one-pose-out."""

import dataclasses

import numpy as np
import pytest

from psu_opt.cli import main
from psu_opt.mechanisms import build_catalog
from psu_opt.identification import identify
from psu_opt.identification.problem import identification_scales
from psu_opt.mechanisms.psu_s.kinematics import kinematics_for
from psu_opt.rotation import numeric
from psu_opt.measurement import simulate
from psu_opt.manipulator import ManipulatorModel
from psu_opt.validation import compensation_errors, leave_one_out, measured_rotations
from tests.conftest import PAPER_CONFIG, assert_one_line as _one_line, random_angles, workspace_poses


def _errors(cfg, names, scale, seed):
    cat = build_catalog(cfg)
    rng = np.random.default_rng(seed)
    s = scale * identification_scales(cat, names) / cat.scales(names)
    return dict(zip(names, (s * rng.choice([-1.0, 1.0], len(names)) * rng.uniform(0.5, 1.0, len(names))).tolist()))


def test_compensating_with_the_true_errors_is_exact(cfg):
    cat = build_catalog(cfg)
    names = cat.subset("paper-18-types") + ["dd_1", "dd_2", "dd_3", "lc_T2_x", "lc_T3_z"]
    truth = _errors(cfg, names, 3.0, seed=1)
    ang = random_angles(cfg, 100, np.random.default_rng(2))
    true_model = ManipulatorModel(cfg, tuple(truth.items()))
    exact = compensation_errors(true_model, true_model, ang)
    nominal = compensation_errors(true_model, ManipulatorModel.nominal(cfg), ang)
    assert np.radians(exact.geodesic_deg.max()) < 1e-9
    assert nominal.geodesic_deg.max() > 0.1


def _calibrated(cfg, scale, seeds, noise_mm, prior="tolerance"):
    """(the true manipulator, the fit from 54 simulated poses) for paper-18-type errors."""
    cfg = dataclasses.replace(cfg, identification=dataclasses.replace(cfg.identification, prior=prior))
    truth = _errors(cfg, build_catalog(cfg).subset("paper-18-types"), scale, seed=seeds[0])
    eps = build_catalog(cfg).vector(truth)
    meas = simulate(cfg, workspace_poses(cfg, 54, seed=seeds[1]), eps, np.random.default_rng(seeds[2]),
                    noise_std_mm=noise_mm)
    return ManipulatorModel(cfg, tuple(truth.items())), identify(cfg, meas, "nonlinear", "full")


def test_errors_identified_from_noise_free_data_compensate_to_1e6_rad(cfg):
    # Noise-free data recovered exactly: plain least squares (a prior would shrink what the data
    # barely see, and the test is about exactness).
    truth, fit = _calibrated(cfg, 3.0, (3, 4, 0), 0.0, prior="none")
    held = compensation_errors(truth, fit.model, random_angles(cfg, 100, np.random.default_rng(5)))
    assert np.radians(held.geodesic_deg.max()) < 1e-6


def test_realistic_noise_improves_the_held_out_maximum_50_fold(cfg):
    truth, fit = _calibrated(cfg, 5.0, (0, 6, 7), 0.015)
    ang = random_angles(cfg, 200, np.random.default_rng(8))
    before = compensation_errors(truth, ManipulatorModel.nominal(cfg), ang).geodesic_deg.max()
    after = compensation_errors(truth, fit.model, ang).geodesic_deg.max()
    print(f"held-out max geodesic: before {before:.4f} deg, after {after:.5f} deg, {before / after:.0f}x")
    assert before / after >= 50


def test_unreachable_targets_name_the_row_and_write_nothing(cfg, tmp_path, capsys):
    truth = _errors(cfg, ["dl_1", "dd_2", "dh"], 3.0, seed=9)
    meas = simulate(cfg, workspace_poses(cfg, 20, seed=10), build_catalog(cfg).vector(truth), np.random.default_rng(0),
                    noise_std_mm=0.0)
    fit = identify(cfg, meas, "iterated", ["dl_1", "dd_2", "dh"])
    model = tmp_path / "model.yaml"
    fit.model.save(model)
    targets = tmp_path / "t.csv"
    targets.write_text("psi_deg,theta_deg,phi_deg\n10,10,-30\n45,20,120\n")
    out = tmp_path / "cmds.csv"
    assert main(["compensate", str(model), str(targets), "--out", str(out), "--allow-outside-workspace"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "t.csv:3 (psi=45.0000, theta=20.0000, phi=120.0000 deg) is unreachable" in err
    assert not out.exists()


@pytest.fixture(scope="module")
def orientation_case(cfg):
    # Leave-one-out against the deletion formula of least squares: no prior.
    cfg = dataclasses.replace(cfg, identification=dataclasses.replace(cfg.identification, method="iterated",
                                                                       prior="none"))
    names = ["frame_g", "dd_1", "dd_2", "dd_3", "dl_1", "dl_2", "dl_3"]
    truth = {"frame_g": 0.8, "dd_1": 0.5, "dd_2": -0.3, "dd_3": 0.2, "dl_1": 0.6, "dl_2": -0.4, "dl_3": 0.3}
    return cfg, names, build_catalog(cfg).vector(truth), workspace_poses(cfg, 12, seed=11)


def test_leave_one_out_is_exact_when_the_model_is(orientation_case):
    cfg, names, eps, d = orientation_case
    meas = simulate(cfg, d, eps, np.random.default_rng(0), kind="orientation", noise_std_mm=0.0)
    cv = leave_one_out(cfg, meas, names)
    assert cv.held_out.geodesic_deg.max() < 1e-7 and cv.in_sample.geodesic_deg.max() < 1e-7


def test_leave_one_out_matches_the_deletion_formula(orientation_case):
    """Held-out residuals equal (I - H_kk)^-1 r_k from the full fit's hat matrix, to first order."""
    cfg, names, eps, d = orientation_case
    meas = simulate(cfg, d, eps, np.random.default_rng(1), kind="orientation", noise_std_mm=0.015)
    cv = leave_one_out(cfg, meas, names)
    full = cv.fits[0]
    from psu_opt.identification import CalibrationProblem

    pr = CalibrationProblem(cfg, meas, names)
    x = np.array([full.values[n] for n in pr.names]) * pr.user_scale
    ev = pr.evaluate(x)
    J = pr.jacobian(x, ev)
    H = J @ np.linalg.solve(J.T @ J, J.T)
    R_meas = measured_rotations(cfg, meas)
    R_pred = kinematics_for(cfg.geometry, cfg.workspace).rotations(np.radians(cv.predicted))
    # Whitened as the fit whitens orientation rows: by the frame fit's 3x3 covariance.
    from psu_opt.measurement.kinds import whiten_np
    from psu_opt.measurement.tracker import orientation_covariances

    L = np.linalg.cholesky(orientation_covariances(cfg, meas.d_mm)).reshape(meas.n_poses, 9)
    held = whiten_np(L, numeric.vee(np.swapaxes(R_meas, 1, 2) @ R_pred))
    r = ev.r.reshape(-1, 3)
    for k in range(meas.n_poses):
        Hkk = H[3 * k: 3 * k + 3, 3 * k: 3 * k + 3]
        expected = np.linalg.solve(np.eye(3) - Hkk, r[k])
        assert np.allclose(held[k], expected, rtol=2e-3, atol=2e-3 * np.abs(expected).max())
    # Held-out errors exceed in-sample ones: the honest figure is the larger.
    assert cv.held_out.geodesic_rms_deg > cv.in_sample.geodesic_rms_deg


def test_targets_outside_the_workspace_are_refused_by_row(tmp_path, capsys):
    t = tmp_path / "t.csv"
    t.write_text("psi_deg,theta_deg,phi_deg\n10,10,-30\n30,21,0\n")
    _one_line(capsys, main(["compensate", str(PAPER_CONFIG), str(t), "--out", str(tmp_path / "o.csv")]),
              r"t\.csv:3 \(psi=30\.0000, theta=21\.0000, phi=0\.0000 deg\) is outside the configured workspace")
    assert not (tmp_path / "o.csv").exists()


@pytest.mark.parametrize("row", ["30,15,10", "30,21,0", "30,10,-1000000", "200,25,-30"])
def test_outside_the_workspace_a_command_is_right_or_refused_never_another_branch(tmp_path, capsys, row):
    """With --allow-outside-workspace, what is written goes where it was asked (predict brings the
    command back to the target); a command of the mirror branch is an error instead."""
    import numpy as np

    from psu_opt.io import read_table

    t, cmds, back = tmp_path / "t.csv", tmp_path / "c.csv", tmp_path / "p.csv"
    t.write_text(f"psi_deg,theta_deg,phi_deg\n{row}\n")
    code = main(["compensate", str(PAPER_CONFIG), str(t), "--out", str(cmds), "--allow-outside-workspace"])
    err = capsys.readouterr().err
    if code != 0:
        assert code == 2 and err.count("\n") == 1 and not cmds.exists(), err
        return
    assert main(["predict", str(PAPER_CONFIG), str(cmds), "--out", str(back)]) == 0
    want = np.radians(read_table(t, numeric=["psi_deg", "theta_deg", "phi_deg"]).matrix(["psi_deg", "theta_deg", "phi_deg"]))
    got = np.radians(read_table(back, numeric=["d1_mm", "d2_mm", "d3_mm", "psi_deg", "theta_deg", "phi_deg"]).matrix(
        ["psi_deg", "theta_deg", "phi_deg"]))
    from psu_opt.rotation import numeric

    assert np.degrees(numeric.geodesic_angle(numeric.matrix_from_angles(want), numeric.matrix_from_angles(got))).max() < 1e-6
