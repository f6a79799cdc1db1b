"""The hexapod's first-order error model: the platform twist per unit error at nominal poses.

At a nominal pose (R, p) with legs of length L_i along the unit n_i and arms a_i = R P_i, the
closure of :mod:`.chain` at fixed readings, to first order in the twist (v; w) at O' (base axes)
and in the errors, reads per leg

    n_i . (v + w x a_i) = n_i . dB_i - (R^T n_i) . dP_i + dl_i + 1e-6 L_i dk_i

so J (v; w) = E eps with J the leg Jacobian (rows [n_i^T, (a_i x n_i)^T]) and E the error rows;
Jc = J^-1 E. Target offsets and the registration do not move the platform (their columns are 0).

:meth:`LinearErrorModel.exact_jacobian` is the independent check: automatic differentiation,
through the closure rootfinder, of the exact chain at eps = 0.
"""

from __future__ import annotations

import functools

import casadi as cs
import numpy as np

from psu_opt.mechanisms.gough_stewart.chain import PPM, GoughStewartChain
from psu_opt.mechanisms.gough_stewart.kinematics import as_poses, frames_from_poses, leg_jacobian, legs
from psu_opt.mechanisms.gough_stewart.setup import N_LEGS
from psu_opt.rotation import matrix_from_r9, numeric


def linear_jc(chain: GoughStewartChain) -> cs.Function:
    """CasADi Function: (row-major R, p) -> (Jc (6 x n), E (6 x n)), internal units, twist (v; w) at O'."""
    r9, p = cs.SX.sym("R", 9), cs.SX.sym("p", 3)
    R = matrix_from_r9(r9)
    L, J = leg_jacobian(chain.geometry, R, p)
    q, _ = legs(chain.geometry, R, p)
    E = cs.SX.zeros(N_LEGS, chain.n)
    for k, e in enumerate(chain.catalog.entries):
        if not e.limb:
            continue
        i = e.limb - 1
        n = q[:, i] / L[i]
        if e.transform == "B":
            E[i, k] = n[e.component]
        elif e.transform == "P":
            E[i, k] = -(R.T @ n)[e.component]
        elif e.transform == "l":
            E[i, k] = 1.0
        elif e.transform == "k":
            E[i, k] = PPM * L[i]
    f = cs.Function("linear_jc", [r9, p], [cs.solve(J, E), E], ["R_rowmajor", "p_mm"], ["Jc", "E"])
    assert not f.has_free()
    return f


@functools.lru_cache(maxsize=8)
def _linear_jc_cached(chain: GoughStewartChain) -> cs.Function:
    return linear_jc(chain)


class LinearErrorModel:
    """Jc(pose) in batches, plus the AD check through the exact chain."""

    def __init__(self, chain: GoughStewartChain):
        self.chain = chain
        self.f = _linear_jc_cached(chain)

    def jc(self, poses: np.ndarray, p_mm: np.ndarray | None = None) -> np.ndarray:
        """(N, 6) nominal poses (or rotations (N, 3, 3) with ``p_mm``) -> (N, 6, n) Jc, internal units."""
        R, p = frames_from_poses(as_poses(poses, p_mm))
        n = len(R)
        Jc = np.asarray(self.chain.mapped(self.f, n)(R.reshape(n, 9).T, p.T)[0])
        return Jc.reshape(6, n, self.chain.n).transpose(1, 0, 2)

    def jc_poses(self, poses) -> np.ndarray:
        """:meth:`jc` at poses ((N, 6) or a :class:`PoseFrames`)."""
        return self.jc(as_poses(poses))

    @functools.cached_property
    def _ad(self):
        ch = self.chain
        z0, d, eps = cs.MX.sym("z0", 6), cs.MX.sym("d", N_LEGS), cs.MX.sym("eps", ch.n)
        Rs, ps, _, _ = ch.solve(z0, d, eps)
        return cs.Function("exact_jc", [z0, d, eps], [cs.jacobian(cs.vertcat(Rs, ps), eps), Rs])

    def exact_jacobian(self, d_mm: np.ndarray, poses: np.ndarray) -> np.ndarray:
        """(N, 6, n): AD derivative of the exact platform twist (v; w) w.r.t. eps at eps = 0, at leg
        readings d (N, 6) whose nominal poses are ``poses`` (N, 6)."""
        d = np.atleast_2d(d_mm)
        z0 = self.chain.nominal_joints(poses)
        out = np.zeros((len(d), 6, self.chain.n))
        for k in range(len(d)):
            J, Rs = (np.asarray(v) for v in self._ad(z0[k], d[k], np.zeros(self.chain.n)))
            R0 = Rs.reshape(3, 3)
            out[k, 3:, :] = numeric.vee(J[:9].T.reshape(-1, 3, 3) @ R0.T).T
            out[k, :3, :] = J[9:]
        return out


def linear_model(chain: GoughStewartChain) -> LinearErrorModel:
    return LinearErrorModel(chain)
