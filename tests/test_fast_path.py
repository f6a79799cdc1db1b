"""The nonlinear fit's fast path: Gauss-Newton with the exact Jacobian where no bound is active,
IPOPT where one is, and the same optimum either way."""

import dataclasses

import numpy as np
import pytest

import psu_opt.identification.calibrate as calibrate
from psu_opt.mechanisms import build_catalog
from psu_opt.identification import identify
from psu_opt.identification.problem import identification_scales
from psu_opt.measurement import simulate
from tests.conftest import with_identification, workspace_poses


def _case(cfg, scale=3.0, seed=1, parameters="paper-26", poses=54):
    c = with_identification(cfg, parameters=parameters)
    cat = build_catalog(c)
    names = cat.subset(parameters)
    rng = np.random.default_rng(seed)
    s = scale * identification_scales(cat, names) / cat.scales(names)
    truth = dict(zip(names, (s * rng.choice([-1, 1], len(names)) * rng.uniform(0.5, 1, len(names))).tolist()))
    return c, simulate(c, workspace_poses(c, poses, seed), cat.vector(truth), rng)


@pytest.mark.parametrize("prior", ["tolerance", "none"])
def test_the_fast_path_reaches_ipopts_optimum(cfg, monkeypatch, prior):
    c, meas = _case(cfg)
    c = dataclasses.replace(c, identification=dataclasses.replace(c.identification, prior=prior))
    fast = identify(c, meas, "nonlinear")
    assert fast.solver.route == "gauss-newton" and fast.solver.success
    monkeypatch.setattr(calibrate, "_fast_path", lambda *a, **k: None)
    slow = identify(c, meas, "nonlinear")
    assert slow.solver.route == "ipopt"
    a = np.array([fast.values[n] / fast.std[n] for n in fast.identifiability.base])
    b = np.array([slow.values[n] / slow.std[n] for n in slow.identifiability.base])
    rel = np.linalg.norm(a - b) / np.linalg.norm(b)
    cost = abs(fast.residuals.chi2 - slow.residuals.chi2) / slow.residuals.chi2
    print(f"prior {prior}: parameters differ by {rel:.2e} relative (in σ units), chi2 by {cost:.2e}")
    assert rel < 1e-8 and cost < 1e-8


def test_where_a_bound_binds_ipopt_is_used_and_the_record_says_so(cfg):
    # 20 poses (60 readings for 26 parameters): errors of 3 tolerances against bounds of 1 bind as at 54.
    c, meas = _case(cfg, scale=3.0, poses=20)
    tight = dataclasses.replace(c, identification=dataclasses.replace(c.identification, bound_multiple=1.0, prior="none"))
    fit = identify(tight, meas, "nonlinear")
    assert fit.solver.route == "ipopt"
    assert "a bound is active" in fit.solver.ipopt_because
    assert fit.solver.at_bound
    assert fit.solver.to_dict()["route"] == "ipopt"


def test_a_robust_loss_goes_to_ipopt(cfg):
    c, meas = _case(cfg, scale=1.0)
    robust = dataclasses.replace(c, identification=dataclasses.replace(c.identification, robust_loss="huber"))
    fit = identify(robust, meas, "nonlinear")
    assert fit.solver.route == "ipopt" and fit.solver.ipopt_because == "robust loss huber"
