"""Orientation rows are weighted by the covariance of the frame fitted to the targets (issue 27,
item 6), and mixed data whose orientation is that frame do not count the readings twice (item 7).

The orientation data here are made independently of the covariance formula: frames fitted
(Kabsch) to noisy target readings of the exact chain, as the tracker gives them in Sec. 6."""

import dataclasses

import numpy as np
import pytest

from psu_opt.exceptions import InputError, OptionError
from psu_opt.identification import identify
from psu_opt.mechanisms import build_catalog
from psu_opt.measurement import (ORIENTATIONS, MixedMeasurements, OrientationMeasurements, fit_rotation_np,
                                 measurement_model, orientation_std_rad, read_measurements, simulate,
                                 write_measurements)
from psu_opt.rotation import angles_deg_for_output, numeric
from psu_opt.setup_records import TrackerNoise
from tests.conftest import workspace_poses

ORIENT_TRUTH = {"frame_a": 0.05, "frame_b": -0.04, "frame_g": 0.08, "dd_1": 0.4, "dd_2": -0.3, "dd_3": 0.2,
                "dl_1": -0.25, "dl_2": 0.3, "dl_3": 0.15}
MIXED_TRUTH = {"dd_1": 0.4, "dd_2": -0.3, "dd_3": 0.2, "dl_1": -0.25, "dl_2": 0.3, "dl_3": 0.15, "lc_T1_z": 0.05}


def _vee(M):
    return numeric.vee(M.reshape(-1, 3, 3)).reshape(M.shape[:-2] + (3,))


def _with(cfg, **ident):
    return dataclasses.replace(cfg, identification=dataclasses.replace(cfg.identification, **ident))


def _fitted_frames(cfg, d, eps, rng, reps=1):
    """(reps, P, 3, 3) measured frames: Kabsch fits to noisy readings (noise_std_mm, tracker frame),
    in the base frame, turned by the measured-frame rotation; and the noise-free ones (P, 3, 3)."""
    model = measurement_model(cfg)
    clean = model.predict(d, eps)[0]
    tr = cfg.tracker
    to_base = lambda Y: Y @ tr.registration.rotation_array().T + tr.registration.translation_array()  # noqa: E731
    RF = model.frame_rotation(eps)
    exact = fit_rotation_np(tr.targets_array(), to_base(clean)) @ RF
    noisy = clean[None] + tr.noise_std_mm * rng.standard_normal((reps,) + clean.shape)
    fits = fit_rotation_np(tr.targets_array(), to_base(noisy.reshape(-1, *clean.shape[1:]))).reshape(reps, -1, 3, 3)
    return fits @ RF, exact


def test_the_orientation_covariance_is_the_spread_of_fitted_frames_per_axis(cfg):
    d = workspace_poses(cfg, 3, 7)
    eps = build_catalog(cfg).vector({"frame_a": 0.02, "dd_1": 0.3})
    fits, exact = _fitted_frames(cfg, d, eps, np.random.default_rng(11), reps=4000)
    # The residual the fit whitens: vee(R_meas^T R_seen), body axes.
    w = _vee(np.swapaxes(fits, -1, -2) @ exact[None])                     # (reps, P, 3)
    meas = OrientationMeasurements(source="<t>", pose_ids=("0", "1", "2"), pose_lines=np.arange(3), d_mm=d,
                                   angles_deg=np.zeros((3, 3)))
    cov = ORIENTATIONS.covariances(cfg, meas, 3)[:, 0]
    for k in range(3):
        ratio = np.sqrt(np.diag(np.cov(w[:, k].T)) / np.diag(cov[k]))
        print("pose", k, "spread / stated sigma per axis:", np.round(ratio, 3))
        assert np.all(np.abs(ratio - 1.0) < 0.05)
    # x and y 1.095, z 0.775 of the one RMS sigma, for the paper's three targets.
    s = orientation_std_rad(cfg)
    np.testing.assert_allclose(np.sqrt(np.diag(cov[0])) / s, [np.sqrt(1.2), np.sqrt(1.2), np.sqrt(0.6)], rtol=1e-6)


def test_orientation_only_sigma_matches_the_repetition_spread_per_parameter(cfg):
    # The measured-frame rotation alone: each of its three angles is seen about one body axis.
    truth = {n: ORIENT_TRUTH[n] for n in ("frame_a", "frame_b", "frame_g")}
    c = _with(cfg, prior="none", parameters=tuple(truth))
    cat = build_catalog(c)
    eps = cat.vector(truth)
    d = workspace_poses(c, 16, 3)
    rng = np.random.default_rng(5)
    reps = 150
    fits, _ = _fitted_frames(c, d, eps, rng, reps=reps)
    z = []
    for r in range(reps):
        meas = OrientationMeasurements(source="<rep>", pose_ids=tuple(str(k) for k in range(len(d))),
                                       pose_lines=np.arange(len(d)) + 2, d_mm=d,
                                       angles_deg=angles_deg_for_output(numeric.angles_from_matrix(fits[r])))
        fit = identify(c, meas, "iterated", reject=False)
        assert fit.solver.success
        z.append([(fit.values[n] - truth[n]) / fit.std[n] for n in truth])
    ratio = np.std(z, axis=0, ddof=1)
    print("spread / reported sigma (frame_a, frame_b, frame_g):", np.round(ratio, 3))
    # 150 repetitions: the ratio's sampling error is about 6 %; one scalar sigma gives about 0.78
    # for frame_g (and 1.1 for frame_a, frame_b).
    assert np.all(np.abs(ratio - 1.0) < 0.15)


def test_the_tracker_model_gives_each_pose_its_frame_fit_covariance(cfg):
    noise = TrackerNoise(radial_mm=0.004, transverse_mm=0.01, transverse_per_m_mm=0.01)
    c = dataclasses.replace(cfg, tracker=dataclasses.replace(cfg.tracker, noise=noise))
    d = workspace_poses(c, 2, 9)
    model = measurement_model(c)
    clean = model.predict(d, np.zeros(model.chain.n))[0]
    L = np.linalg.cholesky(noise.covariances(clean))
    rng = np.random.default_rng(2)
    reps = 4000
    noisy = clean[None] + np.einsum("ptij,rptj->rpti", L, rng.standard_normal((reps,) + clean.shape))
    R0 = model.frame_of_readings(clean)
    R = model.frame_of_readings(noisy.reshape(-1, *clean.shape[1:])).reshape(reps, len(d), 3, 3)
    w = _vee(np.swapaxes(R, -1, -2) @ R0[None])
    meas = OrientationMeasurements(source="<t>", pose_ids=("0", "1"), pose_lines=np.arange(2), d_mm=d,
                                   angles_deg=np.zeros((2, 3)))
    cov = ORIENTATIONS.covariances(c, meas, 3)[:, 0]
    for k in range(len(d)):
        emp = np.cov(w[:, k].T)
        ratio = np.sqrt(np.diag(emp) / np.diag(cov[k]))
        print("pose", k, "spread / sigma per axis:", np.round(ratio, 3))
        assert np.all(np.abs(ratio - 1.0) < 0.05)


def test_a_stated_orientation_sigma_is_one_isotropic_sigma(cfg):
    c = _with(cfg, orientation_noise_deg=0.01)
    meas = OrientationMeasurements(source="<t>", pose_ids=("0",), pose_lines=np.arange(1),
                                   d_mm=workspace_poses(c, 1, 1), angles_deg=np.zeros((1, 3)))
    np.testing.assert_allclose(ORIENTATIONS.covariances(c, meas, 3)[0, 0], np.radians(0.01) ** 2 * np.eye(3))


# ---- mixed data: orientation_source ---------------------------------------------------------------

def _mixed(cfg, source, seed=3, n=20):
    eps = build_catalog(cfg).vector(MIXED_TRUTH)
    return simulate(cfg, workspace_poses(cfg, n, seed), eps, np.random.default_rng(seed), kind="mixed",
                    orientation_source=source)


def test_orientations_from_the_targets_add_no_information(cfg):
    c = _with(cfg, parameters=tuple(MIXED_TRUTH))
    own = _mixed(c, "targets")
    assert own.from_targets.all()
    # The simulated orientation is the frame fitted to the pose's own readings.
    model = measurement_model(c)
    Y, _ = own.points.points_array(3)
    seen = model.frame_of_readings(Y) @ model.frame_rotation(np.zeros(model.chain.n))
    R_file = angles_deg_for_output(numeric.angles_from_matrix(seen))
    np.testing.assert_allclose(own.orientation.angles_deg, R_file, atol=1e-9)
    alone = identify(c, own.points, "nonlinear")
    mixed = identify(c, own, "nonlinear")
    assert alone.solver.success and mixed.solver.success
    for n in MIXED_TRUTH:
        assert mixed.std[n] == pytest.approx(alone.std[n], rel=1e-8), n
        assert mixed.values[n] == pytest.approx(alone.values[n], rel=1e-8, abs=1e-12), n
    assert mixed.residuals.dof == alone.residuals.dof
    # The same readings with the orientation as an independent measurement: it adds information.
    indep = identify(c, MixedMeasurements(own.points, own.orientation), "nonlinear")
    ratios = np.array([indep.std[n] / alone.std[n] for n in MIXED_TRUTH])
    print("independent / readings alone sigma:", dict(zip(MIXED_TRUTH, np.round(ratios, 3))))
    assert np.all(ratios <= 1.0 + 1e-9) and ratios.min() < 0.95


def test_orientation_source_round_trips_and_bad_values_name_the_line(cfg, tmp_path, caplog):
    meas = _mixed(cfg, "targets", n=4)
    path = tmp_path / "mixed.csv"
    write_measurements(path, meas, cfg.tracker.target_names)
    header = path.read_text().splitlines()[0]
    assert header.endswith(",orientation_source")
    with caplog.at_level("WARNING"):
        back = read_measurements(path, cfg)
    assert back.from_targets.tolist() == [True] * 4
    assert "left out of the fit" in caplog.text and "ignoring column" not in caplog.text
    # A file without the column: independent, as before.
    plain = tmp_path / "plain.csv"
    write_measurements(plain, MixedMeasurements(meas.points, meas.orientation), cfg.tracker.target_names)
    assert "orientation_source" not in plain.read_text() and read_measurements(plain, cfg).from_targets is None
    lines = path.read_text().splitlines()
    bad = tmp_path / "bad.csv"
    bad.write_text("\n".join([lines[0], lines[1].replace(",targets", ",tracker")] + lines[2:]) + "\n")
    with pytest.raises(InputError, match=r"bad\.csv:2: column 'orientation_source': expected one of independent, "
                                         r"targets, got 'tracker'"):
        read_measurements(bad, cfg)
    bad.write_text("\n".join(lines[:2] + [lines[2].replace(",targets", ",independent")] + lines[3:]) + "\n")
    with pytest.raises(InputError, match=r"bad\.csv:3: pose 0 has orientation_source independent, but line 2 gave targets"):
        read_measurements(bad, cfg)


def test_only_mixed_data_take_an_orientation_source(cfg):
    with pytest.raises(OptionError, match="orientation_source: targets applies to mixed data only"):
        simulate(cfg, workspace_poses(cfg, 2, 1), np.zeros(len(build_catalog(cfg))), np.random.default_rng(0),
                 kind="points", orientation_source="targets")
    with pytest.raises(OptionError, match="orientation_source: expected one of independent, targets"):
        simulate(cfg, workspace_poses(cfg, 2, 1), np.zeros(len(build_catalog(cfg))), np.random.default_rng(0),
                 kind="mixed", orientation_source="probe")
