"""One object per measurement kind: its residual (CasADi) against an independent NumPy computation,
its whitening by the reading covariances, the composition of mixed data, and that nothing outside
the kinds module asks which kind a record is."""

import dataclasses
import re
from pathlib import Path

import numpy as np
import pytest

from psu_opt.mechanisms import build_catalog
from psu_opt.identification.problem import CalibrationProblem
from psu_opt.rotation import numeric
from psu_opt.measurement import (KINDS, MIXED, ORIENTATIONS, TARGETS, MixedMeasurements, OrientationMeasurements,
                                 PointMeasurements, measurements_text, orientation_noise_cov, orientation_std_rad, read_measurements, simulate,
                                 whiten_np, write_measurements)
from tests.conftest import workspace_poses

TRUTH = {"dd_1": 0.4, "dl_2": 0.3, "dx01_3": -0.2, "lc_T1_x": 0.05, "frame_a": 0.05, "frame_g": -0.03}
PACKAGE = Path(__file__).resolve().parents[1] / "psu_opt"


def _data(cfg, kind, n=8, seed=4):
    cat = build_catalog(cfg)
    truth = {k: v for k, v in TRUTH.items() if not (kind == "points" and k.startswith("frame_"))
             and not (kind == "orientation" and k.startswith("lc_"))}
    return simulate(cfg, workspace_poses(cfg, n, seed), cat.vector(truth), np.random.default_rng(seed), kind=kind)


def _numpy_residual(cfg, pr, eps_set):
    """The whitened residual written out in NumPy, independently of the kinds module."""
    eps = pr.full(eps_set)
    pts, R, _ = pr.model.predict(pr.meas.d_mm, eps)
    parts = []
    points = pr.meas.points if isinstance(pr.meas, MixedMeasurements) else pr.meas
    if isinstance(points, PointMeasurements):
        Y, mask = points.points_array(pr.model.n_targets)
        parts.append(((pts - Y)[mask] / cfg.tracker.noise_std_mm).ravel())
    angles = pr.meas.orientation if isinstance(pr.meas, MixedMeasurements) else pr.meas
    if isinstance(angles, OrientationMeasurements):
        R_meas = pr.start.kinematics.rotations(np.radians(angles.angles_deg))
        R_seen = R @ numeric.matrix_from_euler_xyz(*eps[pr.model.frame_index])
        # Whitened by the frame fit's covariance, sigma^2 (sum_t [c_t]x^T [c_t]x)^-1 (isotropic target noise).
        L = np.linalg.cholesky(orientation_noise_cov(cfg.tracker.targets_array(), cfg.tracker.noise_std_mm))
        parts.append(np.linalg.solve(L, numeric.vee(np.swapaxes(R_meas, 1, 2) @ R_seen).T).T.ravel())
    return np.concatenate(parts)


@pytest.mark.parametrize("kind", ["points", "orientation", "mixed"])
def test_the_casadi_residual_of_each_kind_is_the_numpy_one(cfg, kind):
    meas = _data(cfg, kind)
    pr = CalibrationProblem(cfg, meas, [n for n in TRUTH if n not in meas.kind_spec.unseen(list(TRUTH))])
    x = np.random.default_rng(1).normal(0, 0.5, len(pr.names)) * pr.tol
    ev = pr.evaluate(x)
    assert ev.r.shape == (pr.m,)
    np.testing.assert_allclose(ev.r, _numpy_residual(cfg, pr, x), rtol=1e-10, atol=1e-10)


@pytest.mark.parametrize("kind", ["points", "orientation", "mixed"])
def test_the_gauss_newton_jacobian_is_the_residuals_derivative(cfg, kind):
    meas = _data(cfg, kind)
    pr = CalibrationProblem(cfg, meas, [n for n in TRUTH if n not in meas.kind_spec.unseen(list(TRUTH))])
    x = np.random.default_rng(2).normal(0, 0.5, len(pr.names)) * pr.tol
    ev = pr.evaluate(x)
    J = pr.jacobian(x, ev)
    for k in range(len(pr.names)):
        h = 1e-4 * pr.tol[k]
        up, dn = x.copy(), x.copy()
        up[k] += h
        dn[k] -= h
        fd = (pr.evaluate(up, z0=ev.z).r - pr.evaluate(dn, z0=ev.z).r) / (2 * h)
        np.testing.assert_allclose(J[:, k], fd, rtol=1e-5, atol=1e-6 * np.abs(fd).max())


def test_isotropic_covariances_whiten_as_a_division_by_sigma(cfg):
    # A stated orientation sigma is isotropic (the frame fit's own covariance is not).
    cfg = dataclasses.replace(cfg, identification=dataclasses.replace(
        cfg.identification, orientation_noise_deg=float(np.degrees(orientation_std_rad(cfg)))))
    meas = _data(cfg, "mixed")
    T = len(cfg.tracker.target_names)
    cov = MIXED.covariances(cfg, meas, T)
    assert cov.shape == (meas.n_poses, T + 1, 3, 3)
    assert np.array_equal(cov[:, :T], np.broadcast_to(cfg.tracker.noise_std_mm ** 2 * np.eye(3), cov[:, :T].shape))
    assert np.array_equal(cov[:, T], np.broadcast_to(orientation_std_rad(cfg) ** 2 * np.eye(3), cov[:, T].shape))
    data = MIXED.pose_data(cfg, meas, T, lambda a: np.broadcast_to(np.eye(3), (len(a), 3, 3)))
    E = np.random.default_rng(0).normal(size=(meas.n_poses, 3 * (T + 1), 4))
    sigma = np.repeat([cfg.tracker.noise_std_mm] * T + [orientation_std_rad(cfg)], 3)
    assert np.array_equal(whiten_np(data.L, E), E / sigma[None, :, None])
    # The residual Function takes the same factors: for target readings, (predicted - measured) / sigma.
    from psu_opt.measurement import measurement_model

    model = measurement_model(cfg)
    tdata = TARGETS.pose_data(cfg, meas.points, T, None)
    rng = np.random.default_rng(1)
    readings = rng.normal(size=3 * T)
    rows = np.asarray(TARGETS.residual(model)(readings, np.eye(3).ravel(), np.zeros(model.chain.n), tdata.y[0],
                                              tdata.L[0])).ravel()
    assert np.array_equal(rows, (readings - tdata.y[0]) / cfg.tracker.noise_std_mm)


def test_a_general_covariance_whitens_to_its_mahalanobis_norm():
    rng = np.random.default_rng(3)
    A = rng.normal(size=(5, 2, 3, 3))
    C = A @ np.swapaxes(A, 2, 3) + 0.1 * np.eye(3)
    L = np.linalg.cholesky(C).reshape(5, 18)
    e = rng.normal(size=(5, 6))
    r = whiten_np(L, e).reshape(5, 2, 3)
    maha = np.einsum("pgi,pgij,pgj->pg", e.reshape(5, 2, 3), np.linalg.inv(C), e.reshape(5, 2, 3))
    np.testing.assert_allclose((r ** 2).sum(axis=2), maha, rtol=1e-10)


def test_mixed_data_compose_both_kinds_and_are_no_point_data(cfg, tmp_path):
    meas = _data(cfg, "mixed")
    assert not isinstance(meas, PointMeasurements)
    assert isinstance(meas.points, PointMeasurements) and isinstance(meas.orientation, OrientationMeasurements)
    assert meas.kind_spec is MIXED and meas.points.kind_spec is TARGETS and meas.orientation.kind_spec is ORIENTATIONS
    assert meas.n_poses == meas.orientation.n_poses and meas.n_readings == meas.points.n_readings
    drop = {int(meas.points.reading_lines[k]) for k in range(len(cfg.tracker.target_names))}  # every reading of pose 0
    kept = meas.without_lines(drop)
    assert kept.pose_ids == meas.pose_ids[1:] and kept.orientation.pose_ids == meas.pose_ids[1:]
    path = tmp_path / "m.csv"
    write_measurements(path, meas, cfg.tracker.target_names)
    back = read_measurements(path, cfg)
    assert back.kind == "mixed" and measurements_text(back, cfg.tracker.target_names) == path.read_text()


@pytest.mark.parametrize("kind", ["points", "orientation"])
def test_each_kind_round_trips_its_own_columns(cfg, tmp_path, kind):
    meas = _data(cfg, kind)
    path = tmp_path / f"{kind}.csv"
    write_measurements(path, meas, cfg.tracker.target_names)
    back = read_measurements(path, cfg)
    assert back.kind_spec is KINDS[kind] and back.n_readings == meas.n_readings
    assert measurements_text(back, cfg.tracker.target_names) == path.read_text()


def test_each_kind_says_what_it_cannot_see(cfg):
    names = ["dd_1", "lc_T1_x", "frame_a"]
    assert TARGETS.unseen(names) == ["frame_a"]
    assert ORIENTATIONS.unseen(names) == ["lc_T1_x"]
    assert MIXED.unseen(names) == []
    assert ORIENTATIONS.registration_estimate(cfg) == "fixed"
    assert TARGETS.registration_estimate(cfg) == cfg.tracker.registration_estimate


def test_no_module_outside_the_kinds_module_branches_on_the_kind():
    pattern = re.compile(r"isinstance\([^)]*(Point|Orientation|Mixed)Measurements|\.kind\s*(==|!=|in\b)|"
                         r"\.(orientation|mixed)\s+(and|or|else)\b|if\s+\w+\.(orientation|mixed)\b")
    kinds = PACKAGE / "measurement" / "kind_specs.py"
    offenders = [f"{f.relative_to(PACKAGE)}:{k + 1}: {line.strip()}"
                 for f in sorted(PACKAGE.rglob("*.py")) if f != kinds
                 for k, line in enumerate(f.read_text().splitlines()) if pattern.search(line)]
    assert not offenders, "\n".join(offenders)
