"""The tolerance prior (MAP): the design tolerances as a Gaussian prior on the base parameters,
its weight chosen by the evidence."""


import numpy as np

from psu_opt.summaries import calibration_lines
import pytest

from psu_opt.mechanisms import build_catalog
from psu_opt.identification import CalibrationProblem, identify
from psu_opt.identification.linear import SVDSystem
from psu_opt.identification.problem import identification_scales
from psu_opt.measurement import simulate
from psu_opt.manipulator import ManipulatorModel
from psu_opt.validation import compensation_errors
from tests.conftest import random_angles, with_identification, workspace_poses


def _truth(cfg, seed, scale=1.0):
    """Every paper-18-type error drawn from N(0, (scale tolerance)^2): what the prior assumes."""
    cat = build_catalog(cfg)
    names = cat.subset("paper-18-types")
    s = scale * identification_scales(cat, names) / cat.scales(names)
    return dict(zip(names, (s * np.random.default_rng(seed).normal(size=len(names))).tolist()))


def _set(cfg, prior, names=None):
    names = names or build_catalog(cfg).subset("paper-18-types")
    return with_identification(cfg, prior=prior, parameters=tuple(names))


@pytest.mark.parametrize("scale", [1.0, 3.0])
def test_with_few_poses_the_prior_beats_plain_least_squares_and_tikhonov(cfg, scale):
    held = {"linear": [], "none": [], "tolerance": []}
    for seed in range(3):
        truth = _truth(cfg, seed, scale)
        true_model = ManipulatorModel(cfg, tuple(truth.items()))
        meas = simulate(cfg, workspace_poses(cfg, 20, seed=100 + seed), true_model.eps, np.random.default_rng(seed))
        ang = random_angles(cfg, 100, np.random.default_rng(200 + seed))
        for key, method, prior in (("linear", "linear", "none"), ("none", "nonlinear", "none"),
                                   ("tolerance", "nonlinear", "tolerance")):
            fit = identify(_set(cfg, prior), meas, method)
            held[key].append(compensation_errors(true_model, fit.model, ang).geodesic_max_deg)
    mean = {k: float(np.mean(v)) for k, v in held.items()}
    print(f"20 poses, errors {scale} tolerances: mean held-out max {mean}")
    assert mean["tolerance"] < mean["none"] and mean["tolerance"] <= mean["linear"]


def test_with_more_poses_the_prior_matters_less(cfg):
    """The MAP estimate's shift from the least-squares one, RMS over the base parameters in
    tolerance units, falls as the data grow (about as 1/poses: here 22 at 30 poses, 6.8 at 120).
    In sigma units it stays of order one for the directions the data barely see, where the prior
    keeps a share however many poses there are."""
    truth = _truth(cfg, 7)
    eps = build_catalog(cfg).vector(truth)
    shift = {}
    for n in (30, 120):
        meas = simulate(cfg, workspace_poses(cfg, n, seed=8), eps, np.random.default_rng(9))
        plain, map_ = identify(_set(cfg, "none"), meas, "iterated"), identify(_set(cfg, "tolerance"), meas, "iterated")
        base = plain.identifiability.base
        cat = build_catalog(cfg)
        tol = identification_scales(cat, base) / cat.scales(base)
        shift[n] = float(np.sqrt(np.mean([((map_.values[k] - plain.values[k]) / t) ** 2 for k, t in zip(base, tol)])))
    print(f"RMS MAP - least-squares shift, tolerance units: {shift}")
    assert shift[120] < 0.5 * shift[30]


def test_noise_free_data_are_recovered_up_to_the_bias_the_weight_implies(cfg):
    """For noise-free data the MAP estimate misses the truth by lambda (J^T J + lambda I)^-1 x
    (tolerance units, J at the truth), the shrinkage the chosen weight implies; the test states
    that bound and holds the estimate to it within 2 % of the largest shrinkage. The weight is chosen
    jointly with the noise scale, which noise-free data put near 0: the weight, and so the
    shrinkage, are then tiny, and the estimate is the truth."""
    truth = _truth(cfg, 11)
    c = _set(cfg, "tolerance")
    meas = simulate(c, workspace_poses(cfg, 54, seed=12), build_catalog(cfg).vector(truth), np.random.default_rng(0),
                    noise_std_mm=0.0)
    fit = identify(c, meas, "iterated")
    base = fit.identifiability.base
    lam = fit.solver.prior_weight
    pr = CalibrationProblem(c, meas)
    idx = np.array([pr.names.index(n) for n in base])
    scale = pr.tol[idx] / pr.user_scale[idx]
    x_true = np.array([truth.get(n, 0.0) for n in base]) / scale
    eps = np.zeros(len(pr.names))
    eps[idx] = x_true * pr.tol[idx]
    J = pr.jacobian(eps, pr.evaluate(eps))[:, idx] * pr.tol[idx]
    predicted = -lam * np.linalg.solve(J.T @ J + lam * np.eye(len(base)), x_true)
    got = np.array([fit.values[n] for n in base]) / scale - x_true
    assert lam > 0 and fit.residuals.noise_scale < 1e-3  # the data show no noise...
    assert np.abs(got - predicted).max() < 0.02 * np.abs(predicted).max() + 1e-9  # ...the bias is the stated one
    assert np.abs(got).max() < 1e-6


def test_the_weight_is_the_evidence_maximum_and_sigma_is_reported_with_and_without_it(cfg):
    truth = _truth(cfg, 13)
    meas = simulate(cfg, workspace_poses(cfg, 30, seed=14), build_catalog(cfg).vector(truth), np.random.default_rng(1))
    c = _set(cfg, "tolerance")
    fit = identify(c, meas, "iterated")
    lines = "\n".join(calibration_lines(fit))
    assert f"tolerance prior: weight {fit.solver.prior_weight:.3g} by the evidence" in lines
    assert all(fit.std[n] <= fit.std_without_prior[n] * (1 + 1e-9) for n in fit.identifiability.base)
    assert fit.model.to_dict()["std_without_prior"] == fit.std_without_prior
    # The evidence of a linear Gaussian model peaks where its derivative in log alpha vanishes.
    # (With data that barely see x the evidence grows without bound with alpha: the prior alone.)
    rng = np.random.default_rng(2)
    A = rng.normal(size=(60, 8)) * np.logspace(0, -1, 8)
    x = rng.normal(size=8) * 2.0
    system = SVDSystem(A, A @ x + rng.normal(size=60))
    a = system.alpha_evidence()
    grid = np.logspace(-8, 8, 401) * system.s[0] ** 2
    assert system.log_evidence(a) >= max(system.log_evidence(g) for g in grid) - 1e-9
    assert system.log_evidence(a) > system.log_evidence(a * 10) and system.log_evidence(a) > system.log_evidence(a / 10)
