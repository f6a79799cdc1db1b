"""Certified pose planning: the bounds are bounds, K is right, the fast D path is exact, and
fallbacks are recorded."""

import itertools
import json

import numpy as np
import pytest

from psu_opt.cli import main
from psu_opt.design import approximate_design, certify, criterion_value, information, round_design, solve_design
from psu_opt.design.criteria import blocks_of, whiten_rows
from psu_opt.design.fast import d_optimal, multiplicative
from psu_opt.design.planner import candidate_rows, criterion_rows, workspace_candidates
from tests.conftest import PAPER_CONFIG, clarabel_fails, with_identification


def _true_efficiency(M, M_best, criterion):
    """The efficiency of M against M_best, in the criterion's own sense."""
    lam, best = np.linalg.eigvalsh(M), np.linalg.eigvalsh(M_best)
    if criterion == "D":
        return float(np.exp((np.sum(np.log(lam)) - np.sum(np.log(best))) / len(lam)))
    if criterion == "A":
        return float(np.sum(1 / best) / np.sum(1 / lam))
    if criterion == "E":
        return float(lam[0] / best[0])
    return float((best[-1] / best[0]) / (lam[-1] / lam[0]))


def _regression_rows(rng, K=10, m=2, r=3):
    return rng.standard_normal((K, m, r)) * [1.0, 3.0, 0.3]


@pytest.fixture(scope="module")
def manipulator_rows(request):
    from psu_opt.config import load_config

    c = with_identification(load_config(PAPER_CONFIG), parameters="paper-26")
    ang = workspace_candidates(c, 14, np.random.default_rng(4))
    return candidate_rows(c, ang)[0]


@pytest.mark.parametrize("case", ["regression", "manipulator"])
@pytest.mark.parametrize("criterion", ["D", "A", "E", "K"])
def test_the_bounds_are_bounds_against_brute_force(criterion, case, manipulator_rows):
    """Over every N-subset of a small candidate set: the approximate optimum is at least the best
    subset, and the efficiency reported for the rounded design is at most its true efficiency."""
    raw = _regression_rows(np.random.default_rng(7)) if case == "regression" else manipulator_rows
    n = 3 if case == "regression" else 8
    rows = criterion_rows(raw, criterion)
    K = len(rows)
    design = approximate_design(rows, criterion)
    subsets = [np.array(s) for s in itertools.combinations(range(K), n)]
    Ms = [information(rows, np.isin(np.arange(K), s) / n) for s in subsets]
    values = np.array([criterion_value(M, criterion) for M in Ms])
    best = int(np.argmax(values))
    approx = criterion_value(information(rows, design.weights), criterion)
    assert approx >= values[best] - 1e-6 * abs(values[best])
    chosen = round_design(rows, design.weights, n, criterion)
    M = information(rows, np.isin(np.arange(K), chosen) / n)
    reported = design.certificate.efficiency(M)
    true = _true_efficiency(M, Ms[best], criterion)
    print(f"{criterion} {case}: reported {reported:.4f} <= true {true:.4f}; approximate {design.efficiency:.5f}")
    assert 0 < reported <= true + 1e-9
    # Every subset, not only the rounded one: the bound holds for any design.
    for s, Mi in zip(subsets[::7], Ms[::7]):
        assert design.certificate.efficiency(Mi) <= _true_efficiency(Mi, Ms[best], criterion) + 1e-9


def test_the_equivalence_bound_is_tight_at_the_optimum_and_loose_away_from_it():
    rows = whiten_rows(_regression_rows(np.random.default_rng(1), K=40))
    opt = d_optimal(rows, 0.99999)
    assert opt.efficiency >= 0.99999
    uniform = certify(rows, np.full(40, 1 / 40), "D")
    true = _true_efficiency(information(rows, np.full(40, 1 / 40)), information(rows, opt.weights), "D")
    assert uniform.efficiency(information(rows, np.full(40, 1 / 40))) <= true < 0.999


def test_k_optimal_design_matches_a_brute_force_minimisation_of_the_condition_number():
    """Quadratic regression (1, x, x^2) at four points: the K-optimal weights against a grid over
    the simplex refined by Nelder-Mead."""
    from scipy.optimize import minimize

    x = np.array([-1.0, -0.3, 0.4, 1.0])
    rows = np.stack([np.ones_like(x), x, x ** 2], axis=1)[:, None, :]
    g = np.arange(0, 101) / 100
    W = np.array([(a, b, c, 1 - a - b - c) for a in g for b in g for c in g if a + b + c <= 1 + 1e-12])
    F = rows[:, 0, :]
    Ms = np.einsum("nk,ki,kj->nij", W, F, F)
    lam = np.linalg.eigvalsh(Ms)
    with np.errstate(divide="ignore", invalid="ignore"):
        conds = np.where(lam[:, 0] > 1e-12, lam[:, -1] / lam[:, 0], np.inf)
    start = W[np.argmin(conds)]

    def cond(z):
        w = np.exp(z) / np.exp(z).sum()
        return np.linalg.cond(information(rows, w))

    brute = minimize(cond, np.log(np.maximum(start, 1e-9)), method="Nelder-Mead",
                     options={"xatol": 1e-10, "fatol": 1e-12, "maxiter": 20000}).fun
    design = approximate_design(rows, "K")
    ours = np.linalg.cond(information(rows, design.weights))
    print(f"K-optimal cond {ours:.6g}, brute force {brute:.6g}, certified lower bound {design.certificate.bound:.6g}")
    assert ours == pytest.approx(brute, rel=1e-4)
    assert design.certificate.bound <= brute * (1 + 1e-9)
    assert design.efficiency > 0.999


def test_the_fast_d_path_and_the_cvxpy_solve_agree_on_80_candidates():
    from psu_opt.config import load_config

    c = with_identification(load_config(PAPER_CONFIG), parameters="paper-26")
    rows = whiten_rows(candidate_rows(c, workspace_candidates(c, 80, np.random.default_rng(5)))[0])
    fast = d_optimal(rows)
    exact = solve_design(blocks_of(rows), "D")
    a = criterion_value(information(rows, fast.weights), "D")
    b = criterion_value(information(rows, exact.weights), "D")
    print(f"log det: fast {a:.8f}, Clarabel {b:.8f}; fast certified {fast.efficiency:.6f}")
    assert a == pytest.approx(b, rel=1e-4)
    assert fast.efficiency >= 0.999
    # The peer reaches the same certificate too, by many more passes over the candidates.
    peer = multiplicative(rows, 0.999)
    assert peer.efficiency >= 0.999 and peer.iterations > fast.rounds


def test_a_forced_clarabel_failure_is_recorded_in_the_sidecar_and_logged(tmp_path, monkeypatch, capsys, caplog):
    clarabel_fails(monkeypatch)
    out = tmp_path / "plan.csv"
    with caplog.at_level("WARNING", logger="psu_opt.design"):
        assert main(["plan", str(PAPER_CONFIG), "--poses", "16", "--criterion", "A", "--candidates", "40",
                     "--out", str(out), "-q"]) == 0
    cap = capsys.readouterr()
    side = json.loads((tmp_path / "plan.csv.json").read_text())
    assert side["approximate_design"]["solver"] == "SCS"
    assert "Clarabel failed" in side["approximate_design"]["fallback"]
    assert any(r.levelname == "WARNING" and "solved with SCS instead" in r.getMessage() for r in caplog.records)
    assert "WARNING: Clarabel failed" in cap.out


def test_a_fast_path_that_misses_its_certificate_falls_back_on_record(monkeypatch, caplog):
    import psu_opt.design.fast as fast

    rows = whiten_rows(_regression_rows(np.random.default_rng(2), K=30))
    monkeypatch.setattr(fast, "ROUNDS", 0)  # no Newton round: the fast path stops uncertified
    monkeypatch.setattr(fast, "MULTIPLICATIVE_START", 1)
    with caplog.at_level("WARNING", logger="psu_opt.design"):
        design = approximate_design(rows, "D")
    assert design.solver == "CLARABEL" and "the fast D path reached" in design.fallback
    assert design.efficiency >= 0.999
    assert any("fast D path" in r.getMessage() for r in caplog.records)


def test_plan_writes_the_certificate_beside_the_poses(tmp_path, capsys):
    out = tmp_path / "plan.csv"
    assert main(["plan", str(PAPER_CONFIG), "--poses", "16", "--candidates", "80", "--out", str(out), "-q",
                 "--seed", "3"]) == 0
    text = capsys.readouterr().out
    side = json.loads((tmp_path / "plan.csv.json").read_text())
    assert out.read_text().splitlines()[0] == "psi_deg,theta_deg,phi_deg,d1_mm,d2_mm,d3_mm"
    assert side["seed"] == 3 and side["criterion"] == "D" and side["poses"] == 16
    eff = side["planned_design"]["efficiency_at_least"]
    assert 0 < eff <= 1 and side["approximate_design"]["certified_efficiency"] >= 0.999
    assert f"at least {np.floor(eff * 1e4) / 1e4:.2%} D-efficient against any 16-pose design" in text
    assert side["random_designs"]["efficiency_at_least_median"] < eff


def test_swap_trials_equal_direct_recomputation_even_where_a_removal_leaves_a_singular_design():
    """The rank-2m trial values against log det / tr inv of each swapped design, computed directly;
    three poses of two rows for five parameters: removing one leaves a singular remainder."""
    from psu_opt.design.rounding import _low_rank_trials

    rng = np.random.default_rng(3)
    checked = 0
    for _ in range(40):
        rows = rng.standard_normal((12, 2, 5))
        chosen = list(rng.choice(12, 3, replace=False))
        M = information(rows, np.isin(np.arange(12), chosen).astype(float))
        G = rows @ np.linalg.inv(M)
        diag = np.einsum("kir,kjr->kij", G, rows)
        rest = np.setdiff1d(np.arange(12), chosen)
        for criterion in ("D", "A"):
            gain = _low_rank_trials(rows, G, diag, chosen[0], rest, criterion)
            for g, k in zip(gain, rest):
                swapped = M - rows[chosen[0]].T @ rows[chosen[0]] + rows[k].T @ rows[k]
                direct = criterion_value(swapped, criterion) - criterion_value(M, criterion)
                if np.isfinite(direct) and np.linalg.cond(swapped) < 1e6:
                    assert g == pytest.approx(direct, rel=1e-5, abs=1e-7)
                    checked += 1
    assert checked > 500


def test_a_fast_path_out_of_rounds_returns_the_weights_it_certifies(monkeypatch):
    import psu_opt.design.fast as fast

    rows = whiten_rows(np.random.default_rng(4).standard_normal((400, 2, 8)))
    monkeypatch.setattr(fast, "ROUNDS", 1)
    out = fast.d_optimal(rows, 0.9999999)
    assert out.weights.sum() == pytest.approx(1.0)
    assert out.efficiency == pytest.approx(certify(rows, out.weights, "D").efficiency(information(rows, out.weights)))
