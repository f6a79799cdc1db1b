"""The gross-reading test (issue 27, finding 2): the leverage-corrected statistic against a
Sidak-corrected chi2_3 quantile with a robust two-sided noise scale, the per-pose test, and each
reading's redundancy and minimal detectable bias.

On the hexapod of configs/hexapod.yaml, 50 workspace poses x 3 targets, ``standard`` set. Blunders
of 10 true sigma in a random direction must be caught whether the stated sigma is right, 3x too
large or 3x too small (the noise simulated at 1x, 1/3x and 3x the stated): through ``identify``
on a few seeded repetitions, and through :func:`gross_test` on the fit's whitened Jacobian over
many (the linearised model about the solution, which is what the test itself works in)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from psu_opt.config import load_config
from psu_opt.identification import identify
from psu_opt.identification.calibrate import UNCHECKABLE_REDUNDANCY, gross_test
from psu_opt.identification.problem import CalibrationProblem
from psu_opt.mechanisms import build_catalog, nominal_kinematics, sample_poses
from psu_opt.measurement import simulate
from psu_opt.summaries import calibration_lines

ROOT = Path(__file__).resolve().parents[1]
POSES = 50
#: True noise over the stated: the stated right, 3x too large, 3x too small.
FACTORS = (1.0, 1 / 3, 3.0)


@pytest.fixture(scope="module")
def setup():
    cfg = load_config(ROOT / "configs" / "hexapod.yaml")
    kin = nominal_kinematics(cfg)
    ang = sample_poses(cfg, POSES + 10, np.random.default_rng(270))
    d = kin.inverse_poses(ang[kin.reachable_poses(ang)][:POSES])
    cat = build_catalog(cfg)
    names = cat.subset(cfg.identification.parameters) if isinstance(cfg.identification.parameters, str) else None
    rng = np.random.default_rng(271)
    eps = np.zeros(len(cat))
    for n in names:
        eps[cat.index[n]] = rng.uniform(-1, 1) * cat.identification_scale(n) * cat.entry(n).to_internal
    return cfg, d, eps


def _blunder(meas, k: int, size_mm: float, rng):
    xyz = meas.xyz_mm.copy()
    v = rng.standard_normal(3)
    xyz[k] += size_mm * v / np.linalg.norm(v)
    return dataclasses.replace(meas, xyz_mm=xyz)


@pytest.mark.parametrize("factor", FACTORS)
def test_identify_rejects_a_10_sigma_blunder_and_nothing_else(setup, factor):
    """Today's test (raw norm over 5 stated sigma, a scale that only grows) misses every one at
    a stated sigma 3x too large: 10 true sigma are 3.3 stated."""
    cfg, d, eps = setup
    sigma = cfg.tracker.noise_std_mm
    for rep in range(2):
        rng = np.random.default_rng([272, rep, int(3 * factor)])
        meas = simulate(cfg, d, eps, rng, noise_std_mm=factor * sigma)
        k = int(rng.integers(meas.n_readings))
        fit = identify(cfg, _blunder(meas, k, 10 * factor * sigma, rng))
        assert [f.line for f in fit.rejected] == [int(meas.reading_lines[k])], (factor, rep, fit.rejected)
        assert fit.rejected[0].test == "reading" and fit.rejected[0].redundancy >= 0.2
        assert fit.gross_test.scale == pytest.approx(factor, rel=0.3)


@pytest.fixture(scope="module")
def linearised(setup):
    """The hexapod's whitened Jacobian (base parameters, tolerance-scaled) at the design, with
    the blocks of its readings."""
    cfg, d, eps = setup
    meas = simulate(cfg, d, eps, np.random.default_rng(273), noise_std_mm=0.0)
    fit = identify(cfg, meas)
    pr = CalibrationProblem(cfg, meas)
    base = [pr.names.index(b) for b in fit.identifiability.base]
    J = pr.linear_jacobian()[:, base] * pr.tol[base]
    return J, pr.blocks


def test_catch_rate_and_false_rejections_over_seeded_repetitions(linearised):
    J, blocks = linearised
    n = len(blocks.pose)
    red0 = gross_test(J, np.zeros(J.shape[0]), blocks.main, blocks.pose).redundancy
    eligible = np.flatnonzero(red0 >= 0.2)
    assert len(eligible) == n  # a 50-pose design: every reading has redundancy above 0.2
    reps = 30
    for factor in FACTORS:
        rng = np.random.default_rng([274, int(3 * factor)])
        caught = false = 0
        for _ in range(reps):
            r = factor * rng.standard_normal(J.shape[0])
            k = int(rng.choice(eligible))
            v = rng.standard_normal(3)
            r[3 * k: 3 * k + 3] += 10 * factor * v / np.linalg.norm(v)
            found = gross_test(J, r, blocks.main, blocks.pose).flagged
            caught += k in found
            false += len(set(found) - {k})
        print(f"true/stated {factor:.3g}: caught {caught}/{reps}, false {false}/{reps * (n - 1)}")
        assert caught >= 0.95 * reps, (factor, caught)
        assert false <= 0.01 * reps * (n - 1), (factor, false)


def test_good_readings_alone_are_rarely_rejected(linearised):
    """Family-wise 1 %: over 25 clean repetitions at each stated sigma, few runs flag anything."""
    J, blocks = linearised
    for factor in FACTORS:
        rng = np.random.default_rng([275, int(3 * factor)])
        runs = sum(bool(gross_test(J, factor * rng.standard_normal(J.shape[0]), blocks.main, blocks.pose).flagged)
                   for _ in range(25))
        assert runs <= 2, (factor, runs)


def test_a_pose_shifted_as_a_whole_is_flagged_by_the_per_pose_test(setup):
    """A mis-joined actuator log: pose k's actuator values moved part of the way to another pose's
    row, its readings as taken. Each reading is a few sigma off (below its own threshold, and below
    today's 5 sigma, which flags nothing), the three together are not."""
    cfg, d, eps = setup
    sigma = cfg.tracker.noise_std_mm
    meas = simulate(cfg, d, eps, np.random.default_rng(276))
    k, j = 7, 30
    clean = simulate(cfg, d, eps, np.random.default_rng(0), noise_std_mm=0.0)
    f = 1e-3
    shifted = d.copy()
    shifted[k] = d[k] + f * (d[j] - d[k])
    moved = simulate(cfg, shifted, eps, np.random.default_rng(0), noise_std_mm=0.0)
    at_k = meas.reading_pose == k
    # Scale the step so that the readings move about 3.5 sigma.
    step = np.linalg.norm(moved.xyz_mm[at_k] - clean.xyz_mm[at_k], axis=1).mean()
    f *= 3.5 * sigma / step
    shifted[k] = d[k] + f * (d[j] - d[k])
    mis = dataclasses.replace(meas, d_mm=shifted)
    fit = identify(cfg, mis)
    lines = sorted(int(x) for x in meas.reading_lines[at_k])
    assert sorted(r.line for r in fit.rejected) == lines, fit.rejected
    assert any(r.test == "pose" for r in fit.rejected)
    # The final fit's test: the other poses, each tested jointly (Sidak over them).
    assert fit.gross_test.poses_tested == meas.n_poses - 1
    assert fit.gross_test.alpha_pose == pytest.approx(1 - 0.99 ** (1 / (meas.n_poses - 1)))
    # Each reading alone: below 5 sigma against the fit without the pose.
    assert all(r.sigma < 5 for r in fit.rejected)
    assert any("(its pose as a whole)" in line for line in calibration_lines(fit))


def test_minimal_detectable_bias_is_reported_and_an_unchecked_reading_named(setup):
    """Target T3 read at one pose only: its three position errors rest on that one reading, whose
    redundancy is 0; the fit follows it, and the test names it instead of passing it."""
    cfg, d, eps = setup
    meas = simulate(cfg, d, eps, np.random.default_rng(277))
    t3 = cfg.tracker.target_names.index("T3")
    lone = np.flatnonzero(meas.reading_target == t3)
    only = dataclasses.replace(meas).without_lines(set(int(x) for x in meas.reading_lines[lone[1:]]))
    fit = identify(cfg, only)
    g = fit.gross_test
    by_line = {c.line: c for c in g.readings}
    alone = by_line[int(meas.reading_lines[lone[0]])]
    assert alone.redundancy < UNCHECKABLE_REDUNDANCY and alone.mdb is None
    assert [c.line for c in g.uncheckable] == [alone.line]
    others = [c for c in g.readings if c.line != alone.line]
    assert all(c.mdb is not None and c.redundancy >= UNCHECKABLE_REDUNDANCY for c in others)
    # MDB = s sqrt(lambda0 / redundancy) stated sigma, in mm.
    c = others[0]
    assert c.mdb == pytest.approx(g.scale * np.sqrt(g.noncentrality / c.redundancy) * cfg.tracker.noise_std_mm)
    assert 4 * cfg.tracker.noise_std_mm < min(o.mdb for o in others) < 10 * cfg.tracker.noise_std_mm
    lines = calibration_lines(fit)
    assert any(line.startswith("cannot be checked") and "1 reading(s)" in line and alone.where in line
               for line in lines), lines
    assert any(line.startswith("gross-reading test: noise scale") and "minimal detectable bias" in line
               for line in lines)
    record = fit.record(only)["gross_test"]
    assert record["uncheckable"] == [alone.where] and len(record["readings"]) == only.n_readings


def test_flag_sigma_overrides_the_quantile(setup):
    cfg, d, eps = setup
    meas = simulate(cfg, d, eps, np.random.default_rng(278))
    strict = dataclasses.replace(cfg, identification=dataclasses.replace(cfg.identification, flag_sigma=50.0))
    fit = identify(strict, _blunder(meas, 5, 20 * cfg.tracker.noise_std_mm, np.random.default_rng(0)),
                   reject=False)
    assert fit.gross_test.threshold_from == "flag_sigma" and fit.gross_test.threshold_reading == 2500.0
    assert fit.flagged == []
