"""The hexapod's exact erroneous chain: the six leg-length equations with every catalog error.

The pose unknowns are the platform pose itself, z = (p, r): O' in the base frame and the angles
r = (rx, ry, rz) of R = Rz Ry Rx (internal units; regular within any workspace, which keeps
|ry| < 85 deg). The platform frame is the nominal P_i frame: the joints sit at P_i + dP_i in it.
(The datum targets, and their offsets, are the measurement model's.) For leg readings d and
errors eps the closure is, per leg,

    |p + R (P_i + dP_i) - (B_i + dB_i)| - ((1 + 1e-6 dk_i) d_i + dl_i) = 0      (mm)

solved by Newton's method (CasADi ``rootfinder``) from the nominal forward solution. The exact
inverse is closed form: d_i = (|p + R (P_i + dP_i) - B_i - dB_i| - dl_i) / (1 + 1e-6 dk_i).
"""

from __future__ import annotations

import functools
import logging

import casadi as cs
import numpy as np

from psu_opt.catalog import Catalog
from psu_opt.mechanisms.gough_stewart.catalog import SPEC
from psu_opt.mechanisms.gough_stewart.kinematics import as_poses, kinematics_for, matrix_from_zyx, zyx_from_matrix_np
from psu_opt.mechanisms.gough_stewart.setup import N_LEGS, Geometry, Workspace
from psu_opt.numerics import MapCache, closure_functions, solve_closures
from psu_opt.rotation import matrix_from_r9, r9_from_matrix

log = logging.getLogger(__name__)

#: Scale of the dk entries: ppm.
PPM = 1e-6


def erroneous_joints(geometry: Geometry, catalog: Catalog, eps):
    """(B' (3 x 6), P' (3 x 6), dl (6), dk (6) in ppm) of SX: the joints and encoders with the errors of eps."""
    B, P = geometry.base_array(), geometry.platform_array()
    Bs = [[cs.SX(B[i, c]) for c in range(3)] for i in range(N_LEGS)]
    Ps = [[cs.SX(P[i, c]) for c in range(3)] for i in range(N_LEGS)]
    dl, dk = [cs.SX(0)] * N_LEGS, [cs.SX(0)] * N_LEGS
    for k, e in enumerate(catalog.entries):
        if not e.limb:
            continue
        i = e.limb - 1
        if e.transform == "B":
            Bs[i][e.component] = Bs[i][e.component] + eps[k]
        elif e.transform == "P":
            Ps[i][e.component] = Ps[i][e.component] + eps[k]
        elif e.transform == "l":
            dl[i] = dl[i] + eps[k]
        elif e.transform == "k":
            dk[i] = dk[i] + eps[k]
    return (cs.horzcat(*[cs.vertcat(*b) for b in Bs]), cs.horzcat(*[cs.vertcat(*p) for p in Ps]),
            cs.vertcat(*dl), cs.vertcat(*dk))


class GoughStewartChain:
    """Symbolic exact chain for one geometry and catalog, with the closure rootfinder."""

    #: The pose unknowns (p, r) of the closure, and the six legs.
    n_joints = 6
    n_actuators = N_LEGS

    def __init__(self, geometry: Geometry, catalog: Catalog, workspace: Workspace | None = None):
        self.geometry = geometry
        #: Workspace whose forward-solve seeds fix the assembly (None: the default box).
        self.workspace = workspace
        self.catalog = catalog
        self.n = len(catalog)
        eps = cs.SX.sym("eps", self.n)
        z = cs.SX.sym("z", 6)
        d = cs.SX.sym("d", N_LEGS)
        Bq, Pq, dl, dk = erroneous_joints(geometry, catalog, eps)
        R, p = matrix_from_zyx(z[3:]), z[:3]
        length = cs.vertcat(*[cs.norm_2(p + R @ Pq[:, i] - Bq[:, i]) for i in range(N_LEGS)])
        residual = length - ((1 + PPM * dk) * d + dl)
        self.residual, self.platform, self.solver, self.solve, self.batch_solve = closure_functions(
            z, d, eps, residual, r9_from_matrix(R), p)
        r9, pf = cs.SX.sym("R", 9), cs.SX.sym("p", 3)
        Rf = matrix_from_r9(r9)
        d_inv = (cs.vertcat(*[cs.norm_2(pf + Rf @ Pq[:, i] - Bq[:, i]) for i in range(N_LEGS)]) - dl) / (1 + PPM * dk)
        self.inverse = cs.Function("exact_inverse", [r9, pf, eps], [d_inv], ["R_rowmajor", "p_mm", "eps"], ["d_mm"])
        for f in (self.residual, self.platform, self.solve, self.inverse):
            assert not f.has_free(), f.name()
        self.mapped = MapCache()

    # ---- numeric API ----------------------------------------------------------------------

    def nominal_joints(self, poses: np.ndarray, p_mm: np.ndarray | None = None) -> np.ndarray:
        """(N, 6) pose unknowns z of the nominal machine at poses (N, 6), or at rotations (N, 3, 3)
        with ``p_mm`` (N, 3): the pose itself, z = (p, rx, ry, rz). A rotation alone is refused."""
        return as_poses(poses, p_mm).copy()

    def joints_from_poses(self, poses) -> np.ndarray:
        """(N, 6) pose unknowns z at poses ((N, 6) or a :class:`PoseFrames`): the poses themselves."""
        return as_poses(poses).copy()

    def pose(self, d_mm: np.ndarray, eps: np.ndarray, z0: np.ndarray | None = None,
             labels: list[str] | None = None, check: bool = True):
        """Exact platform pose for leg readings d (N, 6) and errors eps ((n,) or (N, n), internal units).

        Returns (R (N, 3, 3), origin O' (N, 3) mm, z (N, 6)). Seeds from the nominal forward solution
        unless ``z0`` is given. A solve whose closure residual stays above CLOSURE_TOL raises
        :class:`ChainNotClosed` naming the pose (``check=False`` returns NaN rows instead).
        """
        d = np.atleast_2d(np.asarray(d_mm, dtype=float))
        n = len(d)
        E = np.broadcast_to(np.asarray(eps, dtype=float), (n, self.n))
        if z0 is None:
            z0 = kinematics_for(self.geometry, self.workspace).forward(d, labels)
        z0 = np.broadcast_to(np.asarray(z0, dtype=float), (n, 6))
        return solve_closures(self.mapped, self.batch_solve, z0, d, E, (8,), labels, check, "mm")

    def exact_inverse_frames(self, R: np.ndarray, p_mm: np.ndarray, eps: np.ndarray) -> np.ndarray:
        """(N, 6) leg readings that put the erroneous platform frame at (R (N, 3, 3), p (N, 3)), closed form."""
        R = np.asarray(R, dtype=float).reshape(-1, 3, 3)
        n = len(R)
        E = np.broadcast_to(np.asarray(eps, dtype=float), (n, self.n))
        out = self.mapped(self.inverse, n)(R.reshape(n, 9).T, np.asarray(p_mm, dtype=float).reshape(n, 3).T, E.T)
        return np.asarray(out).T

    def exact_inverse(self, R_platform: np.ndarray, d0: np.ndarray, z0: np.ndarray,
                      eps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The exact inverse in the :class:`~psu_opt.mechanisms.interface.ExactChain` form:
        ((N, 6) d_mm, (N,) closure residual) that put the platform at rotations ``R_platform`` and
        at the positions of ``z0`` (N, 6), the pose unknowns of the target (``nominal_joints``); ``d0``
        is not needed (the inverse is closed form). The residual is the closure's at the target
        pose, round-off (the rotation is ``R_platform``'s, the position ``z0``'s)."""
        R = np.asarray(R_platform, dtype=float).reshape(-1, 3, 3)
        z0 = as_poses(z0)
        z = np.concatenate([z0[:, :3], zyx_from_matrix_np(R)], axis=1)
        d = self.exact_inverse_frames(R, z0[:, :3], eps)
        n = len(d)
        E = np.broadcast_to(np.asarray(eps, dtype=float), (n, self.n))
        res = np.asarray(self.mapped(self.residual, n)(z.T, d.T, E.T)).T
        return d, np.abs(res).max(axis=1)



@functools.lru_cache(maxsize=8)
def chain_for(geometry: Geometry, target_names: tuple[str, ...], workspace: Workspace | None) -> GoughStewartChain:
    """The exact chain of one geometry and catalog layout, cached on exactly what it depends on.

    Tolerances do not change the chain, so its catalog carries the default tolerances; whoever
    scales by tolerances takes the config's catalog (:func:`psu_opt.mechanisms.build_catalog`).
    """
    return GoughStewartChain(geometry, Catalog(SPEC, target_names), workspace)


def chain_of(config) -> GoughStewartChain:
    """The cached exact chain of a config (geometry, target names, workspace seeds)."""
    return chain_for(config.geometry, config.tracker.target_names, config.workspace)
