"""Pose planning: known optimal designs, invariance, and plans that beat random poses."""

import numpy as np
import pytest

from psu_opt.cli import main
from psu_opt.design import optimal_weights, plan_poses, whiten
from psu_opt.mechanisms import build_catalog
from psu_opt.identification import identify
from psu_opt.measurement import simulate
from tests.conftest import PAPER_CONFIG, TABLE5_GIVEN, random_angles, with_identification


def _quadratic_blocks():
    x = np.linspace(-1, 1, 21)
    F = np.stack([np.ones_like(x), x, x ** 2], axis=1)
    return x, np.einsum("ki,kj->kij", F, F)


@pytest.mark.parametrize("criterion,expected", [("D", (1 / 3, 1 / 3, 1 / 3)), ("A", (0.25, 0.5, 0.25)),
                                                ("E", (0.2, 0.6, 0.2))])
def test_quadratic_regression_designs_are_the_textbook_ones(criterion, expected):
    """Quadratic regression on [-1, 1]: the optimal designs sit at -1, 0, 1 (Pukelsheim, ch. 9)."""
    x, B = _quadratic_blocks()
    w = optimal_weights(B, criterion)
    at = [int(np.argmin(np.abs(x - v))) for v in (-1.0, 0.0, 1.0)]
    assert np.allclose(w[at], expected, atol=2e-3)
    assert w.sum() - w[at].sum() < 5e-3


def test_d_optimal_weights_do_not_depend_on_whitening():
    rng = np.random.default_rng(0)
    A = rng.standard_normal((40, 3, 4)) * [1.0, 10.0, 0.1, 3.0]
    B = np.einsum("kmi,kmj->kij", A, A)
    assert np.allclose(optimal_weights(B, "D"), optimal_weights(whiten(B), "D"), atol=2e-3)


def test_planned_poses_identify_better_than_random_ones(cfg):
    c = with_identification(cfg, parameters="paper-26")
    plan = plan_poses(c, 30, "D", np.random.default_rng(1), candidates=120)
    assert plan.value > plan.random_values.max()
    assert plan.condition < np.median(plan.random_condition)
    # The consequence a user cares about: smaller uncertainties from the same number of poses.
    eps = build_catalog(c).vector(TABLE5_GIVEN)
    from psu_opt.mechanisms.psu_s.kinematics import kinematics_for

    d_random = kinematics_for(c.geometry, c.workspace).inverse_poses(random_angles(c, 30, np.random.default_rng(2)))
    sig = {}
    for name, d in (("planned", plan.d_mm), ("random", d_random)):
        fit = identify(c, simulate(c, d, eps, np.random.default_rng(3)), "iterated")
        sig[name] = np.mean([fit.std[n] for n in fit.std])
    assert sig["planned"] < sig["random"], sig


def test_plan_command_writes_poses_and_refuses_too_few(tmp_path, capsys):
    out = tmp_path / "plan.csv"
    assert main(["plan", str(PAPER_CONFIG), "--poses", "2", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--poses: 2 poses give 18 readings for 51 identifiable parameters" in err
    assert not out.exists()
