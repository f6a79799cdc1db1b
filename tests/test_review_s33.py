"""Review of session 33's change: checks of the code paths the review probed (they pass on the
reviewed code; kept as regression tests).

- DenseCall gives np.asarray(DM)'s doubles and C order, with int, non-contiguous, read-only and
  broadcast (stride-0) arguments, and falls back to CasADi's call for a (k, 1) broadcast column;
- the marginalised evidence with flat-prior columns (other stations' registrations) equals the
  brute-force evidence with a very wide prior on them, up to a constant in the weight;
- the exact Jacobians chunked give the same doubles as in one piece.
"""

from __future__ import annotations

import casadi as cs
import numpy as np

from psu_opt.numerics import DenseCall


def _f():
    x, y = cs.SX.sym("x", 2), cs.SX.sym("y", 3)
    return cs.Function("f", [x, y], [x[0] * y, cs.dot(x, x), cs.jacobian(cs.vertcat(x[0] * y[1], x[1]), x)])


def test_dense_call_matches_the_dm_conversion_on_awkward_arguments():
    F = _f().map(4, "serial")
    dc = DenseCall(F)
    rng = np.random.default_rng(0)
    X = rng.normal(size=(2, 8))[:, ::2]  # not contiguous
    Y = np.arange(12).reshape(3, 4)  # integers
    Yb = np.broadcast_to(np.ones((3, 1)), (3, 4))  # stride 0, read-only
    for a, b in ((X, Y), (X, Yb)):
        got, want = dc(a, b), [np.asarray(o) for o in F(a, b)]
        for g, w in zip(got, want):
            assert isinstance(g, np.ndarray) and g.flags.c_contiguous and g.shape == w.shape
            assert np.array_equal(g, w)
    # A (k, 1) column for a (k, n) input takes CasADi's own call (it broadcasts).
    col = dc(X, np.ones((3, 1)))
    assert np.array_equal(np.asarray(col[0]), np.asarray(F(X, np.ones((3, 1)))[0]))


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


def test_chunked_jacobians_are_the_same_doubles(monkeypatch):
    import psu_opt.measurement.tracker as tracker
    from psu_opt.config import load_config
    from psu_opt.measurement import measurement_model
    from tests.conftest import PAPER_CONFIG, workspace_poses

    cfg = load_config(PAPER_CONFIG)
    model = measurement_model(cfg)
    d = workspace_poses(cfg, 11, seed=1)
    eps = np.zeros(model.chain.n)
    z = model.predict(d, eps)[2]
    whole = model.jacobians(z, d, eps)
    monkeypatch.setattr(tracker, "JACOBIAN_CHUNK", 5)  # 5 + 5 + 1
    parts = model.jacobians(z, d, eps)
    assert all(np.array_equal(a, b) for a, b in zip(whole, parts))
