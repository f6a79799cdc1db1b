"""Nominal inverse and forward position, screw-theory Jacobians and singularity measure.

Everything is built once per :class:`~psu_opt.setup_records.Geometry` as named CasADi SX Functions and
evaluated in batches through ``Function.map``.
"""

from __future__ import annotations

import functools
import logging
import math

import casadi as cs
import numpy as np

from psu_opt.exceptions import ChainNotClosed, InputError, UnreachablePose, raise_first_bad_row
from psu_opt.mechanisms.interface import PoseFrames, as_pose_frames
from psu_opt.numerics import MapCache, batch_evaluate
from psu_opt.rotation import numeric
from psu_opt.rotation import (angles_from_matrix, angles_text, cayley, matrix_from_angles, matrix_from_r9, r9_from_matrix, skew)
from psu_opt.mechanisms.psu_s.setup import MAX_CONDITION, Geometry, Workspace

log = logging.getLogger(__name__)

#: Angle of limb i about the base normal, beta_i = (i - 1) 2 pi / 3.
BETA = tuple(i * 2.0 * math.pi / 3.0 for i in range(3))
E_Z = cs.DM([0.0, 0.0, 1.0])
#: Seed box used when no workspace is given: the paper's workspace (Table 3) widened by 12 deg.
DEFAULT_SEED_BOUNDS_RAD = np.radians([[-12.0, 372.0], [0.0, 42.0], [-72.0, -3.0]])
#: Margin by which a config's workspace is widened for seeding forward solves, deg. It stops
#: short of 15 deg because the paper's workspace ends 15 deg from the torsion singularity phi = 0,
#: where the mirror branch (phi -> -phi) meets this one.
SEED_MARGIN_DEG = 12.0
#: Least vertical component of a leg's unit vector at a reachable pose: a horizontal leg cannot
#: move its slider (w_iz is the slider's share of Jrho_a).
MIN_LEG_WZ = 1e-3
#: Largest rotation (rad) of one forward Newton step: damps steps near the torsion singularity.
MAX_STEP_RAD = 0.1
def limb_points(geometry: Geometry) -> tuple[np.ndarray, np.ndarray]:
    """(b_i, a_i0): (3, 3) base points B_i in O-xyz and platform points A_i in O'-uvw, mm (Eq. 2)."""
    ang = np.array(BETA)
    unit = np.stack([np.cos(ang), np.sin(ang), np.zeros(3)], axis=1)
    return geometry.b_mm * unit, geometry.a_mm * unit


def platform_origin(geometry: Geometry, R):
    """O' = C4 + h0 w with C4 = h e: the platform origin for orientation R, mm.

    ``R`` is a 3x3 SX (returns a 3x1 SX) or a NumPy array of rotations (..., 3, 3) (returns
    (..., 3)); one formula serves both, so the symbolic chain and the NumPy edges agree exactly.
    """
    if isinstance(R, np.ndarray):
        e_z, w = np.array([0.0, 0.0, 1.0]), R[..., :, 2]
    else:
        e_z, w = E_Z, R[:, 2]
    return geometry.h_mm * e_z + geometry.h0_mm * w


def inverse_from_matrix(geometry: Geometry, R):
    """Closed-form inverse position, Eq. (3), for a symbolic rotation R.

    Returns (d, radicand, w) where d (3,) are the slider positions (minus branch: slider below the
    U joint), radicand (3,) is l^2 - horizontal distance^2 (negative: unreachable) and w (3x3)
    holds the leg unit vectors w_i as columns.
    """
    b, a0 = limb_points(geometry)
    l = geometry.l_mm
    origin = platform_origin(geometry, R)
    d, rad, legs = [], [], []
    for i in range(3):
        A = origin + R @ cs.DM(a0[i])
        dx, dy = A[0] - b[i, 0], A[1] - b[i, 1]
        radicand = l ** 2 - dx ** 2 - dy ** 2
        di = A[2] - cs.sqrt(radicand)
        C = cs.vertcat(b[i, 0], b[i, 1], di)
        d.append(di)
        rad.append(radicand)
        legs.append((A - C) / l)
    return cs.vertcat(*d), cs.vertcat(*rad), cs.horzcat(*legs)


def screw_jacobians(geometry: Geometry, R):
    """Jx, Jrho of Eq. (8)-(9) at orientation R (SX), twists (v; w) at O'.

    Jxa rows are [w_i^T, (a_i x w_i)^T]; Jxc rows are [s^T, (h0v x s)^T] for an orthonormal triad s
    at C4 (the paper's s2,4, n1,4, s1,4 are one such triad; any other gives the same constraint and
    the same singular values). Jrho = diag(Jrho_a, E3) with Jrho_a = diag(s1,i^T w_i).
    """
    _, a0 = limb_points(geometry)
    _, _, W = inverse_from_matrix(geometry, R)
    rows = []
    for i in range(3):
        wi = W[:, i]
        ai = R @ cs.DM(a0[i])
        rows.append(cs.horzcat(wi.T, cs.cross(ai, wi).T))
    h0v = -geometry.h0_mm * R[:, 2]
    for s in (cs.DM([1.0, 0, 0]), cs.DM([0, 1.0, 0]), cs.DM([0, 0, 1.0])):
        rows.append(cs.horzcat(s.T, cs.cross(h0v, s).T))
    Jx = cs.vertcat(*rows)
    Jrho = cs.diagcat(cs.diag(W[2, :].T), cs.SX.eye(3))
    return Jx, Jrho


def omega_map(geometry: Geometry, R):
    """K (3x3) with dd = K omega for a feasible platform angular velocity omega (base axes).

    Feasible twists keep C4 fixed: v = omega x (O' - C4) = omega x (h0 w). From the leg rows of
    Eq. (8): w_iz dd_i = w_i . v + (a_i x w_i) . omega.
    """
    Jx, Jrho = screw_jacobians(geometry, R)
    G = cs.vertcat(-geometry.h0_mm * skew(R[:, 2]), cs.SX.eye(3))
    return cs.solve(Jrho[:3, :3], Jx[:3, :] @ G)


class PsuSKinematics:
    """Nominal kinematics for one geometry: CasADi Functions plus batched NumPy wrappers."""

    #: Poses whose scaled Jx condition number exceeds this are refused as near-singular.
    max_condition = MAX_CONDITION

    def __init__(self, geometry: Geometry, seed_bounds_rad: np.ndarray | None = None):
        self.geometry = geometry
        #: (3, 2) [low, high] of (psi, theta, phi) in rad over which forward solves are seeded.
        self.seed_bounds_rad = (np.array(DEFAULT_SEED_BOUNDS_RAD) if seed_bounds_rad is None
                                else np.asarray(seed_bounds_rad, dtype=float))
        self.mapped = MapCache()
        r9 = cs.SX.sym("R", 9)
        R = matrix_from_r9(r9)
        ang = cs.SX.sym("angles", 3)
        d_target = cs.SX.sym("d", 3)
        omega = cs.SX.sym("omega", 3)

        d, rad, W = inverse_from_matrix(geometry, R)
        Jx, Jrho = screw_jacobians(geometry, R)
        K = omega_map(geometry, R)
        scale = cs.diagcat(cs.SX.eye(3), cs.SX.eye(3) / geometry.a_mm)

        self.ik_matrix = cs.Function("ik_matrix", [r9], [d, rad, W[2, :].T],
                                     ["R_rowmajor"], ["d_mm", "radicand_mm2", "leg_wz"])
        Ra = matrix_from_angles(ang)
        self.rotation = cs.Function("rotation", [ang], [r9_from_matrix(Ra)], ["angles_rad"], ["R_rowmajor"])
        self.angles = cs.Function("angles", [r9], [angles_from_matrix(R)], ["R_rowmajor"], ["angles_rad"])
        d_a, rad_a, _ = inverse_from_matrix(geometry, Ra)
        self.ik = cs.Function("ik", [ang], [d_a, rad_a], ["angles_rad"], ["d_mm", "radicand_mm2"])
        self.jacobians = cs.Function("jacobians", [r9], [Jx, Jrho, K], ["R_rowmajor"], ["Jx", "Jrho", "K"])
        self.scaled_jx = cs.Function("scaled_jx", [r9], [Jx @ scale], ["R_rowmajor"], ["Jx_scaled"])
        # One Newton step of the forward position on SO(3): omega = K^-1 (d* - d(R)), R <- Cay(omega) R.
        step = cs.solve(K, d_target - d)
        step = step * cs.fmin(1.0, MAX_STEP_RAD / (cs.norm_2(step) + 1e-300))
        R_new = cayley(step) @ R
        self.fk_step = cs.Function("fk_step", [r9, d_target], [r9_from_matrix(R_new), d_target - d],
                                   ["R_rowmajor", "d_mm"], ["R_next", "d_residual_mm"])
        # d(Cay(omega) R) as a function of omega, for automatic-differentiation checks.
        d_pert, _, _ = inverse_from_matrix(geometry, cayley(omega) @ R)
        self.ik_perturbed = cs.Function("ik_perturbed", [r9, omega], [d_pert], ["R_rowmajor", "omega_rad"], ["d_mm"])
        for f in (self.ik_matrix, self.rotation, self.angles, self.ik, self.jacobians,
                  self.scaled_jx, self.fk_step, self.ik_perturbed):
            assert not f.has_free(), f.name()

    # ---- batching -------------------------------------------------------------------------

    def batch(self, f: cs.Function, *args: np.ndarray) -> list[np.ndarray]:
        """Evaluate ``f`` over N rows of each (N, k) argument with ``f.map(N)``; outputs (N, ...)."""
        return batch_evaluate(self.mapped, f, *args)

    # ---- public numeric API ---------------------------------------------------------------

    def rotations(self, angles_rad: np.ndarray) -> np.ndarray:
        """(N, 3) angles -> (N, 3, 3) rotation matrices, Eq. (1)."""
        return self.batch(self.rotation, angles_rad)[0].reshape(-1, 3, 3)

    def angles_of(self, R: np.ndarray) -> np.ndarray:
        """(N, 3, 3) rotations -> (N, 3) tilt-and-torsion angles in rad, Eq. (38)."""
        return self.batch(self.angles, np.asarray(R).reshape(-1, 9))[0]

    # ---- poses: the tilt-and-torsion angles with their frames (PoseFrames) ----------------------

    def frames_of_rotations(self, R: np.ndarray) -> PoseFrames:
        """(N, 3, 3) rotations as poses: their angles and O' follow from R, which is kept as it is."""
        R = np.asarray(R, dtype=float).reshape(-1, 3, 3)
        return PoseFrames(numeric.angles_from_matrix(R), R, platform_origin(self.geometry, R))

    def pose_frames(self, poses) -> PoseFrames:
        """(N, 3) angles (or a :class:`PoseFrames`, as it is) with their frames: R of Eq. (1) and O'."""
        return as_pose_frames(poses, self._frames)

    def _frames(self, angles_rad: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        R = self.rotations(angles_rad)
        return R, platform_origin(self.geometry, R)

    def forward_poses(self, d_mm: np.ndarray, labels: list[str] | None = None) -> PoseFrames:
        """The forward position as poses: :meth:`forward`'s rotations, kept, with their angles and O'."""
        return self.frames_of_rotations(self.forward(d_mm, labels))

    def reachable_poses(self, poses) -> np.ndarray:
        """:meth:`reachable` at poses ((N, 3) angles or a :class:`PoseFrames`)."""
        return self.reachable(self.pose_frames(poses).R)

    def reachable(self, R: np.ndarray, min_leg_wz: float = MIN_LEG_WZ) -> np.ndarray:
        """(N,) bool: every leg reaches (radicand > 0) and is not horizontal."""
        _, rad, wz = self.batch(self.ik_matrix, np.asarray(R).reshape(-1, 9))
        return _reaches(rad, wz, min_leg_wz)

    def inverse(self, R: np.ndarray, labels: list[str] | None = None) -> np.ndarray:
        """Closed-form inverse position, Eq. (3): (N, 3, 3) rotations -> (N, 3) slider positions, mm.

        An unreachable pose raises :class:`UnreachablePose` naming the pose (``labels[k]`` or its index).
        """
        R = np.asarray(R, dtype=float).reshape(-1, 3, 3)
        d, rad, wz = self.batch(self.ik_matrix, R.reshape(-1, 9))
        def unreachable(k: int, name: str) -> str:
            limb = int(np.argmin(rad[k])) + 1
            return (f"{name} ({angles_text(self.angles_of(R[k:k + 1])[0])}) is unreachable: "
                    f"leg {limb} cannot span the horizontal distance (l^2 - r^2 = {rad[k, limb - 1]:.1f} mm^2)")

        raise_first_bad_row(~_reaches(rad, wz), labels, unreachable, "more unreachable",
                            lambda text, k, name: UnreachablePose(text, name, k, self.angles_of(R[k:k + 1])[0]))
        return d

    @staticmethod
    def pose_text(angles_rad) -> str:
        """One pose for messages: ``psi=…, theta=…, phi=… deg``."""
        return angles_text(angles_rad)

    def inverse_poses(self, angles_rad, labels: list[str] | None = None) -> np.ndarray:
        """Inverse position from (N, 3) poses: the tilt-and-torsion angles in rad (or a
        :class:`PoseFrames`, whose R is used)."""
        if isinstance(angles_rad, PoseFrames):
            return self.inverse(angles_rad.R, labels)
        return self.inverse(self.rotations(angles_rad), labels)

    def condition_number_poses(self, poses) -> np.ndarray:
        """:meth:`condition_number` at poses ((N, 3) angles or a :class:`PoseFrames`)."""
        return self.condition_number(self.pose_frames(poses).R)

    def forward(self, d_mm: np.ndarray, labels: list[str] | None = None, tol_mm: float = 1e-11,
                max_iter: int = 30, seed_R: np.ndarray | None = None) -> np.ndarray:
        """Forward position: (N, 3) slider positions -> (N, 3, 3) platform rotations.

        Newton's method on SO(3) with the screw-theory velocity map as Jacobian (quadratic
        convergence), seeded from the nearest node of a precomputed inverse-kinematics grid, so the
        solution is the assembly branch that the inverse uses. A pose that does not converge to
        ``tol_mm`` in slider units, or that converges to an unreachable pose, raises
        :class:`ChainNotClosed` naming it (readings beyond any reachable position: :class:`InputError`).
        """
        d = np.atleast_2d(np.asarray(d_mm, dtype=float))
        scale = 10 * max(self.geometry.h_mm + self.geometry.h0_mm, self.geometry.l_mm, self.geometry.b_mm)
        raise_first_bad_row(~np.all(np.isfinite(d) & (np.abs(d) < scale), axis=1), labels, lambda k, name: (
            f"{name} (d = {d[k, 0]:.6g}, {d[k, 1]:.6g}, {d[k, 2]:.6g} mm): slider readings beyond any reachable "
            f"position (more than {scale:g} mm)"))
        if seed_R is None:
            R = self._seed(d)
        else:
            R = np.asarray(seed_R, dtype=float).reshape(-1, 3, 3).copy()
        r9 = R.reshape(-1, 9)
        active = np.arange(len(d))
        for _ in range(max_iter):
            r9_new, res = self.batch(self.fk_step, r9[active], d[active])
            res = np.abs(res).max(axis=1)
            finite = np.isfinite(r9_new).all(axis=1) & np.isfinite(res)
            r9[active[finite]] = r9_new[finite]
            # Poses already converged leave the batch; the others take another step.
            active = active[~(finite & (res < tol_mm))]
            if active.size == 0:
                break
        R = r9.reshape(-1, 3, 3)
        # Re-orthonormalise the last Cayley product (round-off only) with an SVD.
        U, _, Vt = np.linalg.svd(R)
        R = U @ Vt
        _, res_final = self.batch(self.fk_step, R.reshape(-1, 9), d)
        res_final = np.abs(res_final).max(axis=1)
        fine = np.isfinite(res_final) & (res_final < max(10 * tol_mm, 1e-9)) & self.reachable(R)
        raise_first_bad_row(~fine, labels, lambda k, name: (
            f"{name} (d = {d[k, 0]:.4f}, {d[k, 1]:.4f}, {d[k, 2]:.4f} mm): forward position did not "
            f"converge (slider residual {res_final[k]:.3g} mm); the readings are outside the reachable set"),
            error=lambda text, k, name: ChainNotClosed(text, name, k, d[k], res_final[k]))
        return R

    def jacobians_at(self, R: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(Jx, Jrho, K) stacked over (N, 3, 3) rotations: shapes (N, 6, 6), (N, 6, 6), (N, 3, 3)."""
        return tuple(self.batch(self.jacobians, np.asarray(R).reshape(-1, 9)))

    def twist_from_dd(self, R: np.ndarray) -> np.ndarray:
        """(N, 6, 3): platform twist (v; omega) at O' per unit slider motion, $t = Jx^-1 Jrho (dd; 0)."""
        Jx, Jrho, _ = self.jacobians_at(R)
        return np.linalg.solve(Jx, Jrho[:, :, :3])

    def dd_from_twist(self, R: np.ndarray) -> np.ndarray:
        """(N, 3, 6): slider motion per platform twist, dd = Jrho_a^-1 Jxa $t (leg rows of Eq. 8)."""
        Jx, Jrho, _ = self.jacobians_at(R)
        return Jx[:, :3, :] / np.diagonal(Jrho[:, :3, :3], axis1=1, axis2=2)[:, :, None]

    def condition_number(self, R: np.ndarray) -> np.ndarray:
        """(N,) condition number of Jx with the angular columns scaled by the platform radius a.

        The scaling makes Jx dimensionless (a twist (v; a omega) in mm), so the figure does not
        depend on the unit of length. Large values mean near-singular poses.
        """
        J = self.batch(self.scaled_jx, np.asarray(R).reshape(-1, 9))[0]
        return np.linalg.cond(J)

    def horizontal_reach_mm(self, R: np.ndarray) -> np.ndarray:
        """(N,) per pose, the largest horizontal distance from a slider's rail to its U joint, mm:
        a pose is unreachable where it passes the leg length l."""
        b, a0 = limb_points(self.geometry)
        A = platform_origin(self.geometry, R)[:, None, :] + np.einsum("kij,lj->kli", R, a0)
        return np.max(np.hypot(A[:, :, 0] - b[:, 0], A[:, :, 1] - b[:, 1]), axis=1)

    def check_assembles(self) -> None:
        """Refuse a geometry that cannot assemble anywhere in the seed box (a leg that cannot span
        its slider's distance at every pose), naming the geometry: no later step could say better."""
        lo, hi = self.seed_bounds_rad[:, 0], self.seed_bounds_rad[:, 1]
        axes = [np.linspace(lo[k], hi[k], 9) for k in range(3)]
        ang = np.stack([a.ravel() for a in np.meshgrid(*axes, indexing="ij")], axis=1)
        if not np.any(self.reachable(self.rotations(ang))):
            g = self.geometry
            raise InputError(f"geometry (a_mm {g.a_mm:g}, b_mm {g.b_mm:g}, l_mm {g.l_mm:g}, h_mm {g.h_mm:g}, h0_mm "
                             f"{g.h0_mm:g}): the manipulator cannot assemble at any pose of the workspace: no leg "
                             "spans the distance from its slider to its U joint")

    # ---- seeding ----------------------------------------------------------------------------

    def _seed(self, d: np.ndarray) -> np.ndarray:
        tree, R_grid = self._seed_grid
        _, idx = tree.query(d)
        return R_grid[idx].copy()

    @functools.cached_property
    def _seed_grid(self):
        # scipy.spatial costs 0.5 s to import: only a command that solves a forward position pays it.
        # (An exact brute-force nearest node was tried instead: it breaks the k-d tree's ties among
        # the grid's duplicate nodes (psi and psi + 360 deg) otherwise, and the fit's results move.)
        from scipy.spatial import cKDTree

        from psu_opt.disk_cache import cached_arrays

        def nodes() -> dict[str, np.ndarray]:
            lo, hi = self.seed_bounds_rad[:, 0], self.seed_bounds_rad[:, 1]
            step = np.radians([5.0, 2.0, 3.0])
            psi, theta, phi = (np.arange(lo[k], hi[k] + 0.5 * step[k], step[k]) for k in range(3))
            P, T, F = np.meshgrid(psi, theta, phi, indexing="ij")
            ang = np.stack([P.ravel(), T.ravel(), F.ravel()], axis=1)
            R = self.rotations(ang)
            d, rad, wz = self.batch(self.ik_matrix, R.reshape(-1, 9))  # once: the test and the nodes' d
            ok = _reaches(rad, wz, min_leg_wz=0.05)
            return {"d": d[ok], "R": R[ok]}

        # The same every process for this geometry and box: kept on disk (psu_opt.disk_cache).
        grid = cached_arrays("seed_grid_psu_s", (self.geometry, self.seed_bounds_rad.tobytes()), nodes,
                             expect={"d": ("node", 3), "R": ("node", 3, 3)})
        return cKDTree(grid["d"]), grid["R"]


def _reaches(radicand_mm2: np.ndarray, leg_wz: np.ndarray, min_leg_wz: float = MIN_LEG_WZ) -> np.ndarray:
    """(N,) bool from the (N, 3) radicands and leg z components of ``ik_matrix``: the test of
    :meth:`PsuSKinematics.reachable`, shared with :meth:`PsuSKinematics.inverse`."""
    return np.all(radicand_mm2 > 0, axis=1) & np.all(leg_wz > min_leg_wz, axis=1)


def kinematics_for(geometry: Geometry, workspace: Workspace | None = None) -> PsuSKinematics:
    """The cached :class:`PsuSKinematics` for ``geometry``, seeding forward solves over ``workspace``.

    The forward position has mirror branches (torsion phi and about -phi give nearly the same
    slider positions), so the branch is fixed by the workspace the manipulator is used in.
    """
    box = None if workspace is None else workspace.bounds_rad(SEED_MARGIN_DEG)
    return _cached_kinematics(geometry, None if box is None else tuple(map(tuple, box)))


@functools.lru_cache(maxsize=16)
def _cached_kinematics(geometry: Geometry, box: tuple | None) -> PsuSKinematics:
    model = PsuSKinematics(geometry, None if box is None else np.array(box))
    model.check_assembles()
    return model
