"""psu_opt.numerics: DenseCall, a CasADi Function called on numpy arrays through their buffers, gives
the doubles and the C order of np.asarray(DM) on awkward arguments, and CasADi's own call where it
broadcasts."""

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
