"""Issue 27, item 2: the noise scale is estimated, not taken as stated.

The noise covariance is s^2 times the stated one; the evidence chooses the tolerance prior's weight
jointly with s^2, every fit reports s = sqrt(chi2/dof) with its degrees of freedom and the band the
stated noise allows, and the parameter sigma come with both scales (``std``: stated,
``std_estimated_scale``: estimated). Coverage is counted over seeded repetitions on one design (30
poses of the 3-PSU&S, the paper-18-types set), with the true errors drawn at each repetition on the
base parameters (the dependent ones zero, so that each base estimate has a well-defined target).
"""

import numpy as np
import pytest

from psu_opt.identification import identify
from psu_opt.identification.linear import SVDSystem
from psu_opt.identification.problem import identification_scales
from psu_opt.mechanisms import build_catalog
from psu_opt.measurement import simulate
from psu_opt.catalog import REGISTRATION_NAMES
from psu_opt.summaries import calibration_lines
from tests.conftest import with_identification, workspace_poses

#: Real noise over the stated: right, 3x larger, 3x smaller.
FACTORS = (1.0, 3.0, 1.0 / 3.0)
REPS = 6
Z95 = 1.959964


@pytest.fixture(scope="module")
def design(cfg):
    """The poses, the set and its base parameters (the design's: the same for every noise draw)."""
    cat = build_catalog(cfg)
    names = tuple(cat.subset("paper-18-types"))
    d = workspace_poses(cfg, 30, seed=5)
    c = with_identification(cfg, parameters=names)
    base = identify(c, simulate(c, d, np.zeros(len(cat.names)), np.random.default_rng(0), noise_std_mm=0.0),
                    "linear").identifiability.base
    drawn = [n for n in base if n not in REGISTRATION_NAMES]
    tol = identification_scales(cat, drawn) / cat.scales(drawn)
    return cat, names, d, base, drawn, tol


def _repetitions(cfg, design, prior: str, factor: float, reps: int, seed: int):
    """Per repetition: (error / std, error / std_estimated_scale, s / factor, fit) over the base."""
    cat, names, d, base, drawn, tol = design
    c = with_identification(cfg, prior=prior, parameters=names)
    out = []
    for rep in range(reps):
        rng = np.random.default_rng([seed, rep])
        truth = dict(zip(drawn, (tol * rng.normal(size=len(drawn))).tolist()))
        meas = simulate(c, d, cat.vector(truth), rng, noise_std_mm=factor * cfg.tracker.noise_std_mm)
        fit = identify(c, meas, "iterated")
        assert fit.identifiability.base == base
        err = np.array([fit.values[n] - truth.get(n, 0.0) for n in base])
        out.append((err / np.array([fit.std[n] for n in base]),
                    err / np.array([fit.std_estimated_scale[n] for n in base]),
                    fit.residuals.noise_scale / factor, fit))
    return out


@pytest.mark.parametrize("factor", FACTORS)
def test_without_the_prior_the_estimated_scale_covers_whatever_the_stated_noise(cfg, design, factor):
    """prior: none: 95 % intervals with the estimated scale cover about 95 % when the stated noise is
    right, 3x too small or 3x too large; those with the stated scale cover far less when the real
    noise is 3x the stated one (today's std alone: about 55 %). The estimated sigma tracks the true."""
    reps = _repetitions(cfg, design, "none", factor, REPS, seed=int(100 * factor))
    stated = float(np.mean(np.concatenate([np.abs(z) <= Z95 for z, _, _, _ in reps])))
    estimated = float(np.mean(np.concatenate([np.abs(z) <= Z95 for _, z, _, _ in reps])))
    ratio = np.array([q for _, _, q, _ in reps])
    print(f"real noise {factor:.3g} x stated: coverage stated {stated:.3f}, estimated {estimated:.3f}; "
          f"s / true {np.round(ratio, 3)}")
    assert 0.88 <= estimated <= 0.99
    assert abs(float(np.mean(ratio)) - 1.0) < 0.10 and np.all(np.abs(ratio - 1.0) < 0.2)
    if factor > 1:
        assert stated < 0.75
    fit = reps[0][3]
    r = fit.residuals
    # s is sqrt(chi2/dof), its dof m - n without the prior; std_estimated_scale is s times std.
    assert r.noise_scale == pytest.approx(np.sqrt(r.chi2_per_dof), rel=1e-12)
    assert all(fit.std_estimated_scale[n] == pytest.approx(r.noise_scale * fit.std[n]) for n in fit.std)
    lo, hi = r.noise_scale_band
    assert lo < 1.0 < hi
    lines = "\n".join(calibration_lines(fit))
    assert (f"noise: estimated sigma {r.sigma_estimated:.3g} mm, {r.noise_scale:.3g} times the stated "
            f"{r.sigma:.3g} mm ({r.dof:.4g} degrees of freedom, the stated noise allows {lo:.3g}-{hi:.3g})") in lines
    outside = not lo <= r.noise_scale <= hi
    # One test, one warning: the chi2 warning names the estimated sigma and its band.
    named = [w for w in fit.verdict.warnings if w.startswith("chi2/dof")]
    assert len(named) == int(outside)
    if outside:
        assert f"estimated sigma {r.sigma_estimated:.3g} mm" in named[0] and "std_estimated_scale" in named[0]
    assert fit.model.to_dict()["std_estimated_scale"] == fit.std_estimated_scale
    assert fit.model.to_dict()["residuals"]["noise_scale"] == r.noise_scale


def test_with_the_prior_the_weight_follows_the_noise_and_the_prior_sigma_stays(cfg, design):
    """prior: tolerance, the true errors drawn from the prior (one tolerance): the evidence's weight
    lambda = s^2 / prior sigma^2 scales with the real noise squared, so the prior sigma it implies,
    s / sqrt(lambda), stays near one tolerance whatever the stated noise (with the stated noise
    taken as true, lambda fell about 60x for noise 3x the stated one); the estimated-scale intervals
    cover about 95 % in each case."""
    prior_sigma, cover = {}, {}
    for factor in FACTORS:
        reps = _repetitions(cfg, design, "tolerance", factor, 3, seed=7 + int(10 * factor))
        prior_sigma[factor] = float(np.median([f.residuals.noise_scale * f.solver.prior_weight ** -0.5
                                               for _, _, _, f in reps]))
        cover[factor] = float(np.mean(np.concatenate([np.abs(z) <= Z95 for _, z, _, _ in reps])))
        assert all(f.solver.prior_weight_edge is None for _, _, _, f in reps)
        assert all(abs(q - 1.0) < 0.2 for _, _, q, _ in reps)
    print(f"prior sigma (tolerances) by real/stated noise: {prior_sigma}; coverage {cover}")
    assert all(0.6 < v < 1.6 for v in prior_sigma.values())
    assert max(prior_sigma.values()) / min(prior_sigma.values()) < 1.6
    assert all(0.85 <= v <= 0.99 for v in cover.values())


def test_a_weight_at_the_end_of_the_evidence_search_is_reported(cfg, design):
    """Readings of a machine without errors: the evidence grows with the weight to the end of its
    search (the prior alone); the fit says so, in its record, its summary and its verdict."""
    cat, names, d, _, _, _ = design
    c = with_identification(cfg, prior="tolerance", parameters=names)
    meas = simulate(c, d[:20], np.zeros(len(cat.names)), np.random.default_rng(3))
    fit = identify(c, meas, "iterated")
    sv = fit.solver
    assert sv.prior_weight_edge == "upper"
    assert any(f"weight {sv.prior_weight:.3g} lies at the upper end of the evidence's search" in w
               for w in fit.verdict.warnings), fit.verdict.warnings
    assert "at the upper end of the evidence's search" in "\n".join(calibration_lines(fit))
    assert fit.model.to_dict()["solver"]["prior_weight_edge"] == "upper"
    assert not fit.trusted()


def test_the_joint_evidence_is_profiled_in_closed_form():
    """The joint evidence at each alpha is the known-noise one at the s^2 of noise_variance, and
    s^2 there maximises it; at the joint maximum s^2 equals |r|^2 / (m - gamma) (MacKay)."""
    rng = np.random.default_rng(4)
    A = rng.normal(size=(80, 6)) * np.logspace(0, -1, 6)
    b = A @ (rng.normal(size=6) * 2.0) + 3.0 * rng.normal(size=80)
    system = SVDSystem(A, b)

    def full(alpha, s2):  # log N(b; 0, s2 (I + A A^T / alpha)), up to the constant -m/2 log 2 pi
        C = s2 * (np.eye(80) + A @ A.T / alpha)
        return -0.5 * (b @ np.linalg.solve(C, b) + np.linalg.slogdet(C)[1])

    for alpha in (0.1, 1.0, 10.0):
        s2 = system.noise_variance(alpha)
        assert system.log_evidence_joint(alpha) - 40.0 == pytest.approx(full(alpha, s2), rel=1e-10)
        assert full(alpha, s2) > max(full(alpha, s2 * 1.05), full(alpha, s2 / 1.05))
    a, edge = system.alpha_evidence_joint()
    assert edge is None
    x = system.solve(a)
    gamma = float(np.sum(system.filters(a)))
    assert system.noise_variance(a) == pytest.approx(system.residual_sq(a) / (80 - gamma), rel=1e-4)
    assert system.noise_variance(a) == pytest.approx(9.0, rel=0.3)
    assert system.fit_sq(a) == pytest.approx(system.residual_sq(a) + a * float(x @ x), rel=1e-10)
    # Data with nothing in the range of A: the evidence runs to the upper end of its search, and says so.
    U = np.linalg.svd(A, full_matrices=True)[0]
    assert SVDSystem(A, U[:, 6:] @ rng.normal(size=74)).alpha_evidence_joint()[1] == "upper"
