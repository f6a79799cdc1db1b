"""Identification: known truths recovered, uncertainties that match the spread, honest rank."""

import numpy as np

from psu_opt.summaries import calibration_lines
import pytest

from psu_opt.compensation import commands, predict_poses
from psu_opt.mechanisms import build_catalog
from psu_opt.exceptions import InputError
from psu_opt.identification import identify
from psu_opt.identification.linear import SVDSystem, tikhonov
from psu_opt.identification.problem import identification_scales
from psu_opt.measurement import simulate
from psu_opt.manipulator import load_model
from tests.conftest import TABLE5_GIVEN, with_identification, with_registration, workspace_poses


@pytest.fixture(scope="module")
def cfg(cfg):
    """The paper's setting: the registration is known (tests/test_registration.py estimates it),
    and the fits are plain least squares (tests/test_prior.py adds the tolerance prior)."""
    return with_identification(with_registration(cfg, "fixed"), prior="none")


@pytest.fixture(scope="module")
def poses54(cfg):
    return workspace_poses(cfg, 54, seed=11)


def _sim(cfg, d, given, noise, seed=0, kind="points"):
    eps = build_catalog(cfg).vector(given)
    return simulate(cfg, d, eps, np.random.default_rng(seed), kind=kind, noise_std_mm=noise)


def _worst_error(res, given):
    """Largest |identified - recoverable truth| / max(|truth|, scale) over the base parameters."""
    truth = res.identifiability.absorbed_truth(given)
    cat = build_catalog(res.config)
    scale = dict(zip(res.identifiability.base,
                     identification_scales(cat, res.identifiability.base) / cat.scales(res.identifiability.base)))
    return max(abs(res.values[k] - truth[k]) / max(abs(truth[k]), scale[k]) for k in truth)


@pytest.mark.parametrize("scale", [1.0, 10.0])
@pytest.mark.parametrize("method", ["iterated", "nonlinear"])
def test_noise_free_recovery(cfg, poses54, method, scale):
    given = {k: scale * v for k, v in TABLE5_GIVEN.items()}
    c = with_identification(cfg, bound_multiple=200.0)
    res = identify(c, _sim(c, poses54, given, 0.0), method, "paper-26")
    assert res.identifiability.rank == 26 and res.solver.success, res.solver
    assert _worst_error(res, given) < 1e-6
    assert res.residuals.rms < 1e-8


@pytest.mark.parametrize("scale", [1.0, 10.0])
def test_one_shot_linear_is_within_its_stated_bias(cfg, poses54, scale):
    given = {k: scale * v for k, v in TABLE5_GIVEN.items()}
    res = identify(cfg, _sim(cfg, poses54, given, 0.0), "linear", "paper-26")
    truth = res.identifiability.absorbed_truth(given)
    bias = res.linearisation_bias
    err = {k: abs(res.values[k] - truth[k]) for k in truth}
    assert all(err[k] <= 1.001 * bias[k] + 1e-9 for k in truth)
    # The bias is real: the one-shot estimate is not exact, and grows with the error size.
    assert max(err.values()) > 1e-4 * scale


def test_full_set_recovers_its_base_parameters(cfg, poses54):
    cat = build_catalog(cfg)
    base = identify(cfg, _sim(cfg, poses54, {}, 0.0), "iterated", "full").identifiability.base
    assert len(base) == 49
    rng = np.random.default_rng(5)
    scales = identification_scales(cat, base) / cat.scales(base)
    # Dependent entries are left at zero: their dependence is exact only to first order (a
    # frame rotation about a spherical joint's own centre still acts at second order, about
    # 1e-6 mm at three tolerances), so no linear combination of them is exactly recoverable.
    given = dict(zip(base, (3 * scales * rng.uniform(-1, 1, len(base))).tolist()))
    res = identify(cfg, _sim(cfg, poses54, given, 0.0), "nonlinear", "full")
    assert res.identifiability.base == base
    assert _worst_error(res, given) < 1e-6


@pytest.mark.parametrize("seeds,mean_bounds,per_bounds", [
    # 10 seeds in the default run. Bounds re-derived for 10: the fit's own correlation matrix
    # (28 base parameters) gives Var(mean of one seed's z^2) = 2 sum(rho^2) / 28^2 = 0.185, about
    # 10.8 independent normals a seed, so the 10-seed mean has sd 0.136: 1 +/- 0.43 is the same
    # 3.2 sd as the 30-seed run's +/- 0.25 (sd 0.079). Per parameter chi2(10)/10 lies in
    # [0.10, 3.4] with 99% probability over all 28 together. A sigma off by a factor of 2 gives a
    # mean of 4 or 0.25, outside both.
    pytest.param(10, (0.57, 1.43), (0.10, 3.4), id="10-seeds"),
    # The 30-seed run (python -m pytest -m slow): 1 +/- 0.25; chi2(30)/30 in [0.45, 1.8] with
    # 99.8% probability per parameter, widened to [0.35, 2.1] for the 28 together.
    pytest.param(30, (0.75, 1.25), (0.35, 2.1), id="30-seeds", marks=pytest.mark.slow),
])
def test_noise_spread_matches_reported_sigma(cfg, poses54, seeds, mean_bounds, per_bounds):
    """Seeded repetitions: the normalised errors (x - truth) / sigma have unit variance."""
    c = with_identification(cfg, parameters="paper-26")
    z2 = []
    for seed in range(seeds):
        res = identify(c, _sim(c, poses54, TABLE5_GIVEN, 0.015, seed=100 + seed), "iterated")
        truth = res.identifiability.absorbed_truth(TABLE5_GIVEN)
        z2.append([(res.values[k] - truth[k]) ** 2 / res.std[k] ** 2 for k in truth])
    z2 = np.array(z2)
    print(f"mean normalised squared error {z2.mean():.3f}, per parameter {z2.mean(axis=0).min():.2f}..{z2.mean(axis=0).max():.2f}")
    assert mean_bounds[0] < z2.mean() < mean_bounds[1], z2.mean()
    per = z2.mean(axis=0)
    assert per.min() > per_bounds[0] and per.max() < per_bounds[1], per


def test_nonlinear_and_iterated_reach_the_same_point(cfg, poses54):
    meas = _sim(cfg, poses54, TABLE5_GIVEN, 0.015, seed=7)
    a = identify(cfg, meas, "iterated", "paper-26")
    b = identify(cfg, meas, "nonlinear", "paper-26")
    assert max(abs(a.values[k] - b.values[k]) / a.std[k] for k in a.std) < 1e-3
    assert np.allclose([a.std[k] for k in a.std], [b.std[k] for k in a.std], rtol=1e-3)


def _synthetic(rng, m=200, n=30, decay=0.8):
    U, _ = np.linalg.qr(rng.standard_normal((m, n)))
    V, _ = np.linalg.qr(rng.standard_normal((n, n)))
    s = 10.0 * decay ** np.arange(n)
    A = (U * s) @ V.T
    x = V @ (rng.standard_normal(n) * s / s.max())
    return A, x


def test_gcv_alpha_is_within_a_decade_of_the_best(cfg):
    rng = np.random.default_rng(8)
    for _ in range(5):
        A, x = _synthetic(rng)
        b = A @ x + rng.standard_normal(len(A))
        sys = SVDSystem(A, b)
        grid = sys.alpha_grid()
        err = [np.linalg.norm(sys.solve(a) - x) for a in grid]
        best = grid[int(np.argmin(err))]
        assert abs(np.log10(tikhonov(A, b, "gcv").alpha / best)) <= 1.0
        # The L-curve corner is the coarser rule; it stays within two decades here.
        assert abs(np.log10(tikhonov(A, b, "lcurve").alpha / best)) <= 2.0


def test_tikhonov_covariance_matches_monte_carlo():
    rng = np.random.default_rng(9)
    A, x = _synthetic(rng, m=80, n=10, decay=0.6)
    alpha = 0.05
    draws = np.array([tikhonov(A, A @ x + rng.standard_normal(len(A)), alpha).x for _ in range(3000)])
    cov = tikhonov(A, A @ x, alpha).covariance
    assert np.allclose(np.cov(draws.T).diagonal(), cov.diagonal(), rtol=0.12)


def _first_target_only(meas):
    import dataclasses

    keep = meas.reading_target == 0
    return dataclasses.replace(meas, reading_pose=meas.reading_pose[keep], reading_target=meas.reading_target[keep],
                               xyz_mm=meas.xyz_mm[keep], reading_lines=meas.reading_lines[keep])


def test_identifiability_names_the_w_shift_combination(cfg, poses54):
    one = _first_target_only(_sim(cfg, poses54, {}, 0.0))
    res = identify(cfg, one, "iterated", "paper-26")
    idf = res.identifiability
    assert idf.rank == 25 and len(idf.dependent) == 1
    group = {idf.dependent[0]} | {n for n, _ in idf.combinations[idf.dependent[0]]}
    assert group == {"dh0", "lc_T1_z", "dz76_1", "dz76_2", "dz76_3"}
    # The dependent parameter is not reported as a value.
    assert idf.dependent[0] not in res.std
    # Without dh0, or with all three targets, the set is fully identifiable.
    names = [n for n in build_catalog(cfg).subset("paper-26") if n != "dh0"]
    assert identify(cfg, one, "iterated", names).identifiability.rank == 25 == len(names)
    assert identify(cfg, _sim(cfg, poses54, {}, 0.0), "iterated", "paper-26").identifiability.rank == 26


@pytest.mark.parametrize("loss", ["cauchy", "huber"])
def test_outlier_is_flagged_and_the_robust_loss_resists_it(cfg, poses54, loss):
    meas = _sim(cfg, poses54, TABLE5_GIVEN, 0.015, seed=12)
    clean = identify(cfg, meas, "nonlinear", "paper-26")
    assert clean.flagged == []
    k = int(np.flatnonzero((meas.reading_pose == 7) & (meas.reading_target == 1))[0])
    xyz = meas.xyz_mm.copy()
    xyz[k, 2] += 2.0
    import dataclasses

    bad = dataclasses.replace(meas, xyz_mm=xyz)
    # With every reading kept (no rejection), the fit flags the outlier and the robust loss resists it.
    plain = identify(cfg, bad, "nonlinear", "paper-26", reject=False)
    assert [(f.pose, f.target) for f in plain.flagged] == [("7", "T2")]
    assert "pose 7, target T2" in plain.flagged[0].where
    robust = identify(with_identification(cfg, robust_loss=loss), bad, "nonlinear", "paper-26", reject=False)
    shift = max(abs(robust.values[n] - clean.values[n]) / clean.std[n] for n in clean.std)
    plain_shift = max(abs(plain.values[n] - clean.values[n]) / clean.std[n] for n in clean.std)
    print(f"outlier shift: plain {plain_shift:.2f} sigma, robust {shift:.2f} sigma")
    assert shift < 3.0 and plain_shift > shift, (shift, plain_shift)


def test_reload_predicts_exactly(cfg, poses54, tmp_path):
    meas = _sim(cfg, poses54, TABLE5_GIVEN, 0.015, seed=13)
    res = identify(cfg, meas, "nonlinear", "paper-26")
    path = tmp_path / "model.yaml"
    res.model.save(path)
    mem, disk = res.model, load_model(path)
    d = workspace_poses(cfg, 10, seed=14)
    assert np.array_equal(predict_poses(mem, d), predict_poses(disk, d))
    ang = np.radians([[30.0, 12.0, -30.0], [250.0, 25.0, -50.0]])
    assert np.array_equal(commands(mem, ang), commands(disk, ang))


def test_too_few_poses_is_a_clear_error(cfg, poses54):
    meas = _sim(cfg, poses54[:4], {}, 0.0)
    # The minimum follows from the set's identifiable rank (49 of 90 over the workspace), not its size.
    with pytest.raises(InputError, match=r"too few poses for the chosen parameters: 36 residual rows \(4 poses\) "
                                         r"for 90 parameters, of which 49 are identifiable; measure at least 6 poses"):
        identify(cfg, meas, "iterated", "full")
    # and 6 poses (54 rows, fewer than 90 but more than 49) are fitted, with the rank those poses give
    fit = identify(cfg, _sim(cfg, poses54[:6], {}, 0.0), "iterated", "full")
    assert 0 < fit.identifiability.rank <= 49


def test_orientation_only_data_recover_their_identifiable_part(cfg, poses54):
    # Orientation-only data see the frame fitted to the targets, taken as the platform frame, so
    # the truth here has no target offsets (which would tilt the fitted frame; see measurement).
    # The dependent ones (dd_3, dh0) are zero too: their absorption into the base set is exact
    # only to first order (a tilted rail turns part of a common lift sideways, into dy01).
    geometric = {k: v for k, v in TABLE5_GIVEN.items() if not k.startswith("lc_") and k not in ("dd_3", "dh0")}
    meas = _sim(cfg, poses54, geometric, 0.0, kind="orientation")
    res = identify(cfg, meas, "nonlinear", "paper-26")
    idf = res.identifiability
    assert not any(n.startswith("lc_") for n in res.names)
    # A common slider offset lifts the platform without turning it; so does dh0 against dz76.
    assert idf.dependent == ["dd_3", "dh0"] and idf.rank == 21
    assert _worst_error(res, geometric) < 1e-6


def test_a_bound_that_binds_is_reported(cfg, poses54):
    c = with_identification(cfg, bound_multiple=2.0)
    res = identify(c, _sim(c, poses54, TABLE5_GIVEN, 0.0), "nonlinear", "paper-26")
    assert "dl_1" in res.solver.at_bound
    assert any("at a bound" in line for line in calibration_lines(res))


def test_measured_frame_rotation_is_recovered_from_orientation_data(cfg, poses54):
    truth = {"frame_a": -0.3, "frame_g": 1.7, "dd_1": 0.5, "dl_2": -0.4}
    meas = _sim(cfg, poses54, truth, 0.0, kind="orientation")
    res = identify(cfg, meas, "nonlinear", list(truth))
    assert res.identifiability.rank == 4
    assert max(abs(res.values[k] - v) for k, v in truth.items()) < 1e-8
    # Target readings cannot see it: asking for it there is an error, not a silent zero.
    with pytest.raises(InputError, match="frame_a: the measured-frame rotation acts on orientation-only data only"):
        identify(cfg, _sim(cfg, poses54, {}, 0.0), "iterated", ["frame_a", "dd_1"])


def test_the_vectorised_alpha_searches_equal_the_scalar_formulas():
    """GCV and the evidence over the whole alpha grid in one array operation, as each alpha alone."""
    rng = np.random.default_rng(0)
    A = rng.standard_normal((60, 20)) * np.logspace(0, -4, 20)
    system = SVDSystem(A, rng.standard_normal(60))
    grid = system.alpha_grid()
    assert np.allclose(system.gcv_grid(grid), [system.gcv(a) for a in grid], rtol=1e-12, atol=0)
    assert np.allclose(system.log_evidence_grid(grid), [system.log_evidence(a) for a in grid], rtol=1e-12, atol=0)
    k = int(np.argmin([system.gcv(a) for a in grid]))
    assert grid[max(k - 1, 0)] <= system.alpha_gcv() <= grid[min(k + 1, len(grid) - 1)]


def test_marginalised_evidence_equals_the_wide_prior_limit():
    from psu_opt.identification.calibrate import _range_basis
    from psu_opt.identification.linear import SVDSystem

    rng = np.random.default_rng(1)
    m = 40
    J1, J2 = rng.normal(size=(m, 5)), rng.normal(size=(m, 3))
    b = 0.3 * J1 @ rng.normal(size=5) + 5 * J2 @ rng.normal(size=3) + 0.1 * rng.normal(size=m)
    Q = _range_basis(J2)
    proj = lambda A: A - Q @ (Q.T @ A)
    system = SVDSystem(proj(J1), proj(b), rows=m - Q.shape[1])

    def brute(alpha, tau=1e4):  # b ~ N(0, s2 (I + J1 J1^T / alpha) + tau^2 J2 J2^T), maximised over s2
        def neg(log_s2):
            C = np.exp(log_s2) * (np.eye(m) + J1 @ J1.T / alpha) + tau ** 2 * J2 @ J2.T
            return 0.5 * (b @ np.linalg.solve(C, b) + np.linalg.slogdet(C)[1])
        grid = np.linspace(np.log(1e-4), np.log(10.0), 801)
        k = int(np.argmin([neg(g) for g in grid]))
        lo, hi = grid[max(k - 1, 0)], grid[min(k + 1, len(grid) - 1)]
        for _ in range(60):  # golden-section refinement
            a, c = lo + 0.382 * (hi - lo), lo + 0.618 * (hi - lo)
            lo, hi = (lo, c) if neg(a) < neg(c) else (a, hi)
        return -neg(0.5 * (lo + hi))

    diffs = [system.log_evidence_joint(a) - brute(a) for a in (0.1, 1.0, 10.0)]
    assert np.ptp(diffs) < 1e-4, diffs
