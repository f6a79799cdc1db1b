"""Linear screw-theory error model (Eq. 11, 15, 18-23): Jc maps errors to the platform twist.

Columns are built from the adjoint formula of Eq. (11)/(15) at the nominal joint values: an error
of frame j (relative to frame j-1, about frame j's origin o_j) moves everything downstream by the
twist (dp + dtheta x (O' - o_j); dtheta) in base axes. Projecting each limb's error twist on the
wrenches reciprocal to its passive joints (the leg force (w_i; a_i x w_i), and three forces
through C4) gives Ee eps = Jx $t (Eq. 22), so Jc = Jx^-1 Ee (Eq. 23-24).

:func:`exact_jacobian` is the independent check: automatic differentiation, through the
closure rootfinder, of the exact chain of :mod:`psu_opt.mechanisms.psu_s.chain` at eps = 0.
"""

from __future__ import annotations

import functools

import casadi as cs
import numpy as np

from psu_opt.mechanisms.psu_s.chain import S_BASE, PsuSChain, psu_base, psu_steps, s_steps
from psu_opt.mechanisms.psu_s.kinematics import BETA, inverse_from_matrix, kinematics_for, platform_origin, screw_jacobians
from psu_opt.rotation import matrix_from_angle, matrix_from_r9, numeric

def _limb_frames(chain: PsuSChain, R, z):
    """Nominal frames (rotation, origin) of every limb: {(limb, transform): (R_prev, o_frame)}.

    The frames are those of the exact chain (:func:`psu_opt.mechanisms.psu_s.chain.psu_steps` and
    :func:`~psu_opt.mechanisms.psu_s.chain.s_steps`) at zero error, with the sliders at the nominal inverse.
    """
    g = chain.geometry
    frames = {}
    origin = platform_origin(g, R)
    d_all, _, _ = inverse_from_matrix(g, R)
    for i in range(3):
        T = psu_base(i)
        for tr, Tj in psu_steps(g, d_all[i], z[3 + 5 * i: 8 + 5 * i]):
            R_prev = T[:3, :3]
            if tr == "12":
                # The home offset moves the slider along the axis of the frame before the slider joint.
                frames[(i + 1, "d")] = (R_prev, None)
            T = T @ Tj
            frames[(i + 1, tr)] = (R_prev, T[:3, 3])
        R_O7 = R @ matrix_from_angle("z", BETA[i])
        frames[(i + 1, "76")] = (R_O7, T[:3, 3])  # frame 6 origin = A_i
    T = S_BASE
    for tr, Tj in s_steps(g, z[0:3]):
        R_prev = T[:3, :3]
        T = T @ Tj
        frames[(4, tr)] = (R_prev, T[:3, 3])
    return frames, origin


def screw_jc(chain: PsuSChain):
    """CasADi Function: row-major R -> (Jc (6 x n), Ee (6 x n)), internal units, twist (v; w) at O'."""
    r9 = cs.SX.sym("R", 9)
    R = matrix_from_r9(r9)
    z = chain.seed(r9)
    frames, origin = _limb_frames(chain, R, z)
    Jx, _ = screw_jacobians(chain.geometry, R)
    cols_E = []
    for e in chain.catalog.entries:
        if e.limb == 0:
            cols_E.append(cs.SX.zeros(6, 1))
            continue
        if e.transform == "d":
            R_prev, _ = frames[(e.limb, "d")]
            twist = cs.vertcat(R_prev[:, 2], cs.SX.zeros(3, 1))
        else:
            R_prev, o = frames[(e.limb, e.transform)]
            unit = [0.0] * 6
            unit[e.component] = e.sign
            dp = R_prev @ cs.DM(unit[:3])
            dth = R_prev @ cs.DM(unit[3:])
            twist = cs.vertcat(dp + cs.cross(dth, origin - o), dth)
            if e.transform == "76":
                twist = -twist
        row = cs.SX.zeros(6, 1)
        if e.limb <= 3:
            row[e.limb - 1] = cs.dot(Jx[e.limb - 1, :].T, twist)
        else:
            for k in range(3):
                row[3 + k] = cs.dot(Jx[3 + k, :].T, twist)
        cols_E.append(row)
    Ee = cs.horzcat(*cols_E)
    Jc = cs.solve(Jx, Ee)
    f = cs.Function("screw_jc", [r9], [Jc, Ee], ["R_rowmajor"], ["Jc", "Ee"])
    assert not f.has_free()
    return f


@functools.lru_cache(maxsize=8)
def _screw_jc_cached(chain: PsuSChain):
    return screw_jc(chain)


class ScrewErrorModel:
    """Jc(pose) in batches, plus the AD check through the exact chain."""

    def __init__(self, chain: PsuSChain):
        self.chain = chain
        self.f = _screw_jc_cached(chain)

    def jc(self, R: np.ndarray) -> np.ndarray:
        """(N, 3, 3) nominal rotations -> (N, 6, n) Jc, internal units (mm and rad per mm or rad)."""
        R = np.asarray(R).reshape(-1, 9)
        n = len(R)
        Jc = np.asarray(self.chain.mapped(self.f, n)(R.T)[0])
        return Jc.reshape(6, n, self.chain.n).transpose(1, 0, 2)

    def jc_poses(self, poses) -> np.ndarray:
        """:meth:`jc` at poses ((N, 3) angles, or a :class:`PoseFrames` whose R is used)."""
        return self.jc(kinematics_for(self.chain.geometry, self.chain.workspace).pose_frames(poses).R)

    @functools.cached_property
    def _ad(self):
        ch = self.chain
        z0 = cs.MX.sym("z0", 18)
        d = cs.MX.sym("d", 3)
        eps = cs.MX.sym("eps", ch.n)
        Rs, ps, _, _ = ch.solve(z0, d, eps)
        J = cs.jacobian(cs.vertcat(Rs, ps), eps)
        return cs.Function("exact_jc", [z0, d, eps], [J, Rs, ps])

    def exact_jacobian(self, d_mm: np.ndarray, R_nominal: np.ndarray) -> np.ndarray:
        """(N, 6, n): AD derivative of the exact platform twist w.r.t. eps at eps = 0."""
        d = np.atleast_2d(d_mm)
        R_nominal = np.asarray(R_nominal).reshape(-1, 3, 3)
        z0 = self.chain.nominal_joints(R_nominal)
        out = np.zeros((len(d), 6, self.chain.n))
        for k in range(len(d)):
            J, Rs, _ = self._ad(z0[k], d[k], np.zeros(self.chain.n))
            J = np.asarray(J)
            R0 = np.asarray(Rs).reshape(3, 3)
            # dR R0^T per column: (n, 3, 3), skew; its vee is the angular rate.
            W = J[:9].T.reshape(-1, 3, 3) @ R0.T
            out[k, 3:, :] = numeric.vee(W).T
            out[k, :3, :] = J[9:]
        return out


def linear_model(chain: PsuSChain) -> ScrewErrorModel:
    return ScrewErrorModel(chain)
