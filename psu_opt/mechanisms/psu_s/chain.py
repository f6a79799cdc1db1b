"""The exact erroneous kinematic chain: the virtual prototype (Eq. 10, 12, 14 with Eq. 13, 17).

Every limb is a serial chain of homogeneous transforms from the base to the platform frame, and
every catalog error is applied as an exact rigid displacement (see :mod:`psu_opt.catalog`
for the convention). For actuator readings d and an error vector eps, the closure solve finds the
18 passive joint values (3 in the S limb, 5 in each PSU limb) that close all four limbs on one
platform, by Newton's method (CasADi ``rootfinder``), seeded from the nominal joint values.

The platform frame O'-uvw is the end of the S limb (frame 4,4 turned back by Rot(z, pi)); the
PSU limbs close on it through R7,i = platform Rot(z, beta_i).
"""

from __future__ import annotations

import functools
import logging
import math

import casadi as cs
import numpy as np

from psu_opt.catalog import Catalog
from psu_opt.mechanisms.psu_s.catalog import SPEC
from psu_opt.mechanisms.psu_s.kinematics import BETA, kinematics_for, platform_origin
from psu_opt.numerics import MapCache, closure_functions, newton_rootfinder, solve_closures
from psu_opt.rotation.symbolic import (matrix_from_angle, matrix_from_euler_xyz, matrix_from_r9, r9_from_matrix,
                                      vee_rotation_error)
from psu_opt.setup_records import Config
from psu_opt.mechanisms.psu_s.setup import Geometry, Workspace

log = logging.getLogger(__name__)

HALF_PI = math.pi / 2
def _h(R, p):
    return cs.vertcat(cs.horzcat(R, p), cs.horzcat(cs.SX.zeros(1, 3), cs.SX.ones(1, 1)))


def _rt(T):
    return T[:3, :3], T[:3, 3]


def _inv(T):
    R, p = _rt(T)
    return _h(R.T, -R.T @ p)


def _trans(axis: str, v):
    p = [0, 0, 0]
    p["xyz".index(axis)] = v
    return _h(cs.SX.eye(3), cs.vertcat(*p))


def _rot(axis: str, a):
    return _h(matrix_from_angle(axis, a), cs.SX.zeros(3, 1))


def _perturb(T, delta):
    """Actual transform: rotation Rx(da) Ry(db) Rz(dg) R, origin r + dp (frame j-1 axes)."""
    R, r = _rt(T)
    Rerr = matrix_from_euler_xyz(delta[3], delta[4], delta[5])
    return _h(Rerr @ R, r + cs.vertcat(delta[0], delta[1], delta[2]))


def psu_base(i: int):
    """Frame 0 of PSU limb i (0-based): the base turned by beta_i about z."""
    return _rot("z", BETA[i])


def psu_steps(geometry: Geometry, d_mm, q) -> list[tuple[str, object]]:
    """Nominal transforms of PSU limb frames 1..6, each relative to the one before, Eq. (12).

    ``d_mm`` is the slider position, ``q`` = (theta2..theta6) the passive joints. Each transform
    is named as the catalog names the errors acting on it ("01" .. "56").
    """
    g = geometry
    return [("01", _trans("x", g.b_mm)),
            ("12", _trans("z", d_mm) @ _rot("z", HALF_PI + q[0])),
            ("23", _rot("x", HALF_PI) @ _rot("z", -HALF_PI + q[1])),
            ("34", _rot("x", HALF_PI) @ _rot("z", q[2])),
            ("45", _trans("x", g.l_mm) @ _rot("z", q[3])),
            ("56", _rot("x", HALF_PI) @ _rot("z", HALF_PI + q[4]))]


def platform_to_u_joint(geometry: Geometry):
    """T6,7: the platform frame R7,i seen from the U-joint frame 6 of its limb (nominal)."""
    return _trans("z", -geometry.a_mm) @ _rot("x", HALF_PI) @ _rot("z", HALF_PI)


#: Frame 0 of the S limb: the base turned by pi about z.
S_BASE = _rot("z", math.pi)


def s_steps(geometry: Geometry, q) -> list[tuple[str, object]]:
    """Nominal transforms of S-limb frames 1..4, each relative to the one before, Eq. (14)."""
    g = geometry
    return [("01", _trans("z", g.h_mm) @ _rot("z", HALF_PI + q[0])),
            ("12", _rot("x", HALF_PI) @ _rot("z", HALF_PI + q[1])),
            ("23", _rot("x", HALF_PI) @ _rot("z", HALF_PI + q[2])),
            ("34", _trans("y", -g.h0_mm) @ _rot("x", HALF_PI))]


class PsuSChain:
    """Symbolic exact chain for one geometry and catalog, with the closure rootfinder."""

    #: Passive joints of the closure: 3 in the S limb, then 5 in each PSU limb; one actuator per PSU limb.
    n_joints = 18
    n_actuators = 3

    def __init__(self, geometry: Geometry, catalog: Catalog, workspace: Workspace | None = None):
        self.geometry = geometry
        #: Workspace whose forward-solve seeds fix the assembly branch (None: the paper's).
        self.workspace = workspace
        self.catalog = catalog
        self.n = len(catalog)
        eps = cs.SX.sym("eps", self.n)
        z = cs.SX.sym("z", 18)
        d = cs.SX.sym("d", 3)
        deltas = self._deltas(eps)

        T_P = self.s_limb(z[0:3], deltas)
        R_P, p_P = _rt(T_P)
        res = []
        for i in range(3):
            T7 = self.psu_limb(i, d[i] + deltas[(i + 1, "d")], z[3 + 5 * i: 8 + 5 * i], deltas)
            target = T_P @ _rot("z", BETA[i])
            R7, p7 = _rt(T7)
            Rt, pt = _rt(target)
            res += [p7 - pt, vee_rotation_error(Rt, R7)]
        self.residual, self.platform, self.solver, self.solve, self.batch_solve = closure_functions(
            z, d, eps, cs.vertcat(*res), r9_from_matrix(R_P), p_P)
        r9 = cs.SX.sym("R", 9)
        self.seed = cs.Function("nominal_joints", [r9], [self._nominal_joints(cs.reshape(r9, 3, 3).T)],
                                ["R_rowmajor"], ["z"])
        for f in (self.residual, self.platform, self.seed):
            assert not f.has_free()
        self.mapped = MapCache()

    # ---- the chain ------------------------------------------------------------------------

    def _deltas(self, eps):
        """{(limb, transform): 6-vector of SX} from the catalog; (limb, "d") the home error."""
        out: dict = {}
        for k, e in enumerate(self.catalog.entries):
            if e.limb == 0:
                continue
            if e.transform == "d":
                out[(e.limb, "d")] = eps[k]
                continue
            vec = out.setdefault((e.limb, e.transform), [cs.SX(0)] * 6)
            vec[e.component] = e.sign * eps[k]
        zero = [cs.SX(0)] * 6
        for limb in (1, 2, 3):
            out.setdefault((limb, "d"), cs.SX(0))
            for tr in ("01", "12", "23", "34", "45", "56", "76"):
                out.setdefault((limb, tr), zero)
        for tr in ("01", "12", "23", "34"):
            out.setdefault((4, tr), zero)
        return out

    def psu_limb(self, i: int, d_actual, q, deltas):
        """T from O to R7,i for PSU limb i (0-based) with passive joints q = (theta2..theta6), Eq. (12)."""
        L = i + 1
        T = psu_base(i)
        for tr, Tj in psu_steps(self.geometry, d_actual, q):
            T = T @ _perturb(Tj, deltas[(L, tr)])
        T76 = _perturb(_inv(platform_to_u_joint(self.geometry)), deltas[(L, "76")])
        return T @ _inv(T76)

    def s_limb(self, q, deltas):
        """Platform frame O'-uvw from the S limb with joints q = (theta1..theta3), Eq. (14)."""
        T = S_BASE
        for tr, Tj in s_steps(self.geometry, q):
            T = T @ _perturb(Tj, deltas[(4, tr)])
        return T @ _rot("z", -math.pi)

    def _nominal_joints(self, R):
        """Nominal passive joint values for platform orientation R (closed form, SX)."""
        g = self.geometry
        ez = cs.DM([0, 0, 1.0])
        Rx90 = matrix_from_angle("x", HALF_PI)

        def next_axis_angle(Rprev, z_next):
            # Rprev Rz(alpha) Rx(pi/2) e_z = z_next  ->  alpha
            q = Rprev.T @ z_next
            return cs.atan2(q[0], -q[1])

        def unit(v):
            return v / cs.norm_2(v)

        origin = platform_origin(g, R)
        out = []
        # S limb: z3 = -v of the platform, z2 normal to z1 = e_z and z3.
        R_O4 = R @ matrix_from_angle("z", math.pi)
        z3 = R_O4 @ Rx90.T @ ez
        z2 = unit(cs.cross(z3, ez))
        R0 = matrix_from_angle("z", math.pi)
        a1 = next_axis_angle(R0, z2)
        R1 = R0 @ matrix_from_angle("z", a1)
        a2 = next_axis_angle(R1 @ Rx90, z3)
        R2 = R1 @ Rx90 @ matrix_from_angle("z", a2)
        M = (R2 @ Rx90).T @ R_O4 @ Rx90.T
        a3 = cs.atan2(M[1, 0], M[0, 0])
        out += [a1 - HALF_PI, a2 - HALF_PI, a3 - HALF_PI]
        for i in range(3):
            c, s = math.cos(BETA[i]), math.sin(BETA[i])
            A = origin + R @ cs.DM([g.a_mm * c, g.a_mm * s, 0])
            dx, dy = A[0] - g.b_mm * c, A[1] - g.b_mm * s
            C = cs.vertcat(g.b_mm * c, g.b_mm * s, A[2] - cs.sqrt(g.l_mm ** 2 - dx ** 2 - dy ** 2))
            w = (A - C) / g.l_mm
            R_O7 = R @ matrix_from_angle("z", BETA[i])
            z6 = R_O7[:, 0]
            z4 = unit(cs.cross(w, z6))
            z3 = unit(cs.cross(ez, z4))
            R1 = matrix_from_angle("z", BETA[i])
            a2 = next_axis_angle(R1, z3)
            R2 = R1 @ matrix_from_angle("z", a2)
            a3 = next_axis_angle(R2 @ Rx90, z4)
            R3 = R2 @ Rx90 @ matrix_from_angle("z", a3)
            qv = (R3 @ Rx90).T @ w
            t4 = cs.atan2(qv[1], qv[0])
            R4 = R3 @ Rx90 @ matrix_from_angle("z", t4)
            t5 = next_axis_angle(R4, z6)
            R5 = R4 @ matrix_from_angle("z", t5)
            F7 = matrix_from_angle("x", HALF_PI) @ matrix_from_angle("z", HALF_PI)
            M = (R5 @ Rx90).T @ R_O7 @ F7.T
            a6 = cs.atan2(M[1, 0], M[0, 0])
            out += [a2 - HALF_PI, a3 + HALF_PI, t4, t5, a6 - HALF_PI]
        return cs.vertcat(*out)

    # ---- numeric API ----------------------------------------------------------------------

    def nominal_joints(self, R: np.ndarray) -> np.ndarray:
        """(N, 3, 3) platform rotations -> (N, 18) nominal passive joint values."""
        R = np.asarray(R).reshape(-1, 9)
        return np.asarray(self.mapped(self.seed, len(R))(R.T)).T

    def joints_from_poses(self, poses) -> np.ndarray:
        """:meth:`nominal_joints` at poses ((N, 3) angles, or a :class:`PoseFrames` whose R is used)."""
        return self.nominal_joints(kinematics_for(self.geometry, self.workspace).pose_frames(poses).R)

    def pose(self, d_mm: np.ndarray, eps: np.ndarray, z0: np.ndarray | None = None,
             labels: list[str] | None = None, check: bool = True):
        """Exact platform pose for readings d (N, 3) and errors eps ((n,) or (N, n), internal units).

        Returns (R (N, 3, 3), origin (N, 3) mm, z (N, 18)). Seeds from the nominal forward solution
        unless ``z0`` is given. A solve whose closure residual stays above CLOSURE_TOL raises
        :class:`ChainNotClosed` naming the pose (``check=False`` returns NaN rows instead).
        """
        d = np.atleast_2d(np.asarray(d_mm, dtype=float))
        n = len(d)
        E = np.broadcast_to(np.asarray(eps, dtype=float), (n, self.n))
        if z0 is None:
            R0 = kinematics_for(self.geometry, self.workspace).forward(d, labels)
            z0 = self.nominal_joints(R0)
        return solve_closures(self.mapped, self.batch_solve, z0, d, E, (4, 16), labels, check)

    def exact_inverse(self, R_platform: np.ndarray, d0: np.ndarray, z0: np.ndarray,
                      eps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The exact inverse, batched: the slider values that put the platform at (N, 3, 3) rotations
        ``R_platform`` with errors ``eps``, by Newton from the nominal commands ``d0`` and joints ``z0``:
        ((N, 3) d_mm, (N,) closure residual; above CLOSURE_TOL the orientation is not reached)."""
        n = len(d0)
        f = self.mapped(self._inverse, n)
        E = np.broadcast_to(np.asarray(eps, dtype=float), (n, self.n))
        d, res = f(np.asarray(R_platform).reshape(n, 9).T, np.asarray(d0).T, np.asarray(z0).T, E.T)
        return np.asarray(d).T, np.asarray(res).ravel()

    @functools.cached_property
    def _inverse(self) -> cs.Function:
        return _inverse_function(self)



def _inverse_function(chain: "PsuSChain") -> cs.Function:
    """Newton solve of closure(z, d, eps) = 0 with the platform at R: (R, d0, z0, eps) -> (d, res)."""
    w = cs.SX.sym("w", 21)
    r9 = cs.SX.sym("R", 9)
    eps = cs.SX.sym("eps", chain.n)
    z, d = w[:18], w[18:]
    R_P, _ = chain.platform(z, eps)
    g = cs.vertcat(chain.residual(z, d, eps), vee_rotation_error(matrix_from_r9(r9), matrix_from_r9(R_P)))
    G = cs.Function("compensation_residual", [w, cs.vertcat(r9, eps)], [g])
    solver = newton_rootfinder("compensation_newton", G)
    d0, z0 = cs.MX.sym("d0", 3), cs.MX.sym("z0", 18)
    R_m, eps_m = cs.MX.sym("R", 9), cs.MX.sym("eps", chain.n)
    sol = solver(cs.vertcat(z0, d0), cs.vertcat(R_m, eps_m))
    res = cs.norm_inf(G(sol, cs.vertcat(R_m, eps_m)))
    f = cs.Function("compensated_inverse", [R_m, d0, z0, eps_m], [sol[18:], res],
                    ["R_rowmajor", "d0_mm", "z0", "eps"], ["d_mm", "residual"])
    assert not f.has_free()
    return f


@functools.lru_cache(maxsize=8)
def chain_for(geometry: Geometry, target_names: tuple[str, ...], workspace: Workspace | None) -> PsuSChain:
    """The exact chain of one geometry and catalog layout, cached on exactly what it depends on.

    Tolerances do not change the chain, so its catalog carries the Table 4 values; whoever scales
    by tolerances takes the config's catalog (:func:`psu_opt.mechanisms.build_catalog`).
    """
    return PsuSChain(geometry, Catalog(SPEC, target_names), workspace)


def chain_of(config: Config) -> PsuSChain:
    """The cached exact chain of a config (geometry, target names, workspace seeds)."""
    return chain_for(config.geometry, config.tracker.target_names, config.workspace)
