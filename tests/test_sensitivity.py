"""Sensitivity indices against brute force on the exact chain, scaling, axes, joint analysis."""

import json

import numpy as np
import pytest

from psu_opt.cli import main
from psu_opt.mechanisms.psu_s.screw_model import linear_model
from psu_opt.catalog import Catalog
from psu_opt.mechanisms.psu_s.catalog import SPEC
from psu_opt.mechanisms.psu_s.chain import PsuSChain, chain_of
from psu_opt.rotation import angle_errors_deg, numeric
from psu_opt.sensitivity import SIGMA_PER_TOLERANCE, paper_indices
from tests.conftest import ROOT, random_angles


@pytest.fixture(scope="module")
def setup(cfg, kin):
    chain = chain_of(cfg)
    R = kin.rotations(random_angles(cfg, 25, np.random.default_rng(31)))
    return chain, linear_model(chain), R


def test_indices_match_brute_force_exact_chain(cfg, kin, setup):
    """Same seeded draws through the exact chain: the maxima agree to the linearisation error.

    The draws are at most ~4 sigma = 2/3 tolerance (<= 0.27 mm, 0.033 deg); the second-order
    remainder relative to the first-order term is about error / lever arm ~ 0.27 / 75 < 0.4 %,
    so 1 % is a bound that still catches a wrong column, sign or sigma (factors of 2 or more).
    """
    chain, lin, R = setup
    cat = chain.catalog
    types, n_draws = ("dl", "dx01", "dh", "dz23_s"), 40
    ind = paper_indices(cat, lin.jc(R), types, [1], n_draws, np.random.default_rng(7))
    rng = np.random.default_rng(7)
    d = kin.inverse(R)
    z0 = chain.nominal_joints(R)
    p0 = cfg.geometry.h_mm * np.array([0, 0, 1.0]) + cfg.geometry.h0_mm * R[:, :, 2]
    for k, t in enumerate(types):
        names = ind.members[t]
        eps_draws = rng.normal(size=(n_draws, len(names))) * cat.tolerances_internal(names) * SIGMA_PER_TOLERANCE
        mu_r = mu_a = 0.0
        for e in eps_draws:
            Rs, p, _ = chain.pose(d, cat.vector(dict(zip(names, e / cat.scales(names)))), z0=z0)
            mu_r = max(mu_r, np.linalg.norm(p - p0, axis=1).max())
            mu_a = max(mu_a, numeric.geodesic_angle(R, Rs).max())
        assert abs(ind.mu_r[k] - mu_r) <= 1e-2 * mu_r
        assert abs(ind.mu_alpha[k] - mu_a) <= 1e-2 * mu_a


def test_doubling_a_tolerance_doubles_its_indices(cfg, setup):
    chain, lin, R = setup
    Jc = lin.jc(R)
    types = ("dl", "dh", "dx23")
    base = paper_indices(chain.catalog, Jc, types, [1], 200, np.random.default_rng(3))
    cat2 = Catalog(SPEC, cfg.tracker.target_names, {"dl_1": 0.4})  # Table 4 says 0.2
    twice = paper_indices(cat2, Jc, types, [1], 200, np.random.default_rng(3))
    assert twice.mu_r[0] == pytest.approx(2 * base.mu_r[0], rel=1e-12)
    assert twice.mu_alpha[0] == pytest.approx(2 * base.mu_alpha[0], rel=1e-12)
    assert np.array_equal(twice.mu_r[1:], base.mu_r[1:]) and np.array_equal(twice.mu_alpha[1:], base.mu_alpha[1:])


def test_error_that_cannot_move_the_platform_has_zero_index(cfg, kin, setup):
    _, _, R = setup
    # Give the S-joint frame rotation 1delta alpha2,1 a tolerance: it turns a spherical-joint frame
    # about its own centre, which the passive joints absorb.
    cat = Catalog(SPEC, cfg.tracker.target_names, {"da12_1": 0.1})
    chain = PsuSChain(cfg.geometry, cat)
    Jc = linear_model(chain).jc(R)
    ind = paper_indices(cat, Jc, ("da12", "dl"), [1], 100, np.random.default_rng(1))
    assert ind.mu_alpha[0] < 1e-12 * ind.mu_alpha[1] + 1e-15
    assert ind.mu_r[0] < 1e-12 * ind.mu_r[1] + 1e-15


def test_rotation_about_platform_normal_is_torsion(cfg, kin):
    R = kin.rotations(random_angles(cfg, 50, np.random.default_rng(4)))
    k = 1e-3
    R_err = numeric.cayley(k * R[:, :, 2]) @ R  # small rotation about w, in base axes
    a = angle_errors_deg(R, R_err)
    assert np.abs(a[:, 1]).max() < 1e-10 and np.abs(a[:, 0]).max() < 1e-8
    assert np.allclose(a[:, 2], np.degrees(2 * np.arctan(k / 2)), rtol=1e-9)
    # And a rotation about a horizontal axis normal to w's azimuth is pure tilt.
    psi = np.radians(kin.angles_of(R)[:, 0])
    axis = np.stack([-np.sin(kin.angles_of(R)[:, 0]), np.cos(kin.angles_of(R)[:, 0]), 0 * psi], 1)
    a2 = angle_errors_deg(R, numeric.cayley(k * axis) @ R)
    assert np.abs(a2[:, 1] - np.degrees(2 * np.arctan(k / 2))).max() < 1e-6 * np.degrees(k)


def test_joint_analysis_linear_agrees_with_exact(tmp_path):
    out = tmp_path / "s"
    exp = tmp_path / "e.yaml"
    exp.write_text(f"kind: sensitivity\nconfig: {ROOT / 'configs' / 'paper_3psu_s.yaml'}\nseed: 5\n"
                   "options:\n  workspace_sample: {mode: grid, count: 64}\n  draws: 50\n"
                   "  joint: {poses: 400, exact_subsample: 200}\n")
    assert main(["run", str(exp), "--out", str(out), "-q"]) == 0
    j = json.loads((out / "results.json").read_text())["joint"]
    lin_q, ex_q = np.array(j["geodesic_linear_subsample_deg"]), np.array(j["geodesic_exact_deg"])
    # Same draws, linear versus exact: quantiles within 2 % (second-order terms ~ 0.4 %).
    assert np.all(np.abs(lin_q - ex_q) <= 0.02 * ex_q)
    shares = j["variance_share"]
    assert abs(sum(shares.values()) - 1) < 1e-9 and max(shares, key=shares.get) in ("dl", "dz76")


def test_the_orientation_threshold_interval_is_computed_from_the_indices():
    """The paper's split is reproduced by a threshold on mu_alpha exactly when its negligible types
    are the smallest; the interval is between the largest of them and the smallest of the rest."""
    from types import SimpleNamespace

    from psu_opt.sensitivity import reproducing_thresholds

    ind = SimpleNamespace(types=["a", "b", "c", "d"], mu_alpha=np.array([1.0, 0.2, 0.5, 0.1]))
    assert reproducing_thresholds(ind, ["b", "d"]) == (0.2, 0.5)
    assert reproducing_thresholds(ind, ["c", "d"]) is None  # b is kept but smaller than c
