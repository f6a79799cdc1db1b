"""The hexapod's nominal kinematics: closed-form inverse, Newton forward, leg Jacobian, conditioning.

A pose is x = (px, py, pz, rx, ry, rz) in internal units (mm, rad): O' in the base frame and
R = Rz(rz) Ry(ry) Rx(rx). Leg i joins the base joint B_i (base frame) to the platform joint P_i
(platform frame); its nominal length is

    d_i = |p + R P_i - B_i|                                         (closed-form inverse)

and the unit leg n_i = (p + R P_i - B_i) / d_i. For a platform twist (v; w) at O' (base axes),
dd_i = n_i . v + ((R P_i) x n_i) . w: the rows of the leg Jacobian J. The forward position is
Newton's method on the six length equations in the pose coordinates, seeded from the nearest node
(in leg-length space) of a grid over the workspace, or from a given seed.

Everything is built once per :class:`~psu_opt.mechanisms.gough_stewart.setup.Geometry` as named
CasADi SX Functions and evaluated in batches through ``Function.map``.

Pose arguments: where the 3-PSU&S's kinematics take rotations R (N, 3, 3), these methods take
poses (N, 6), or rotations together with ``p_mm`` (N, 3): a rotation alone does not fix a hexapod's
pose.
"""

from __future__ import annotations

import functools
import logging
import math

import casadi as cs
import numpy as np

from psu_opt.exceptions import ChainNotClosed, InputError, UnreachablePose, raise_first_bad_row
from psu_opt.mechanisms.interface import PoseFrames, as_pose_frames
from psu_opt.mechanisms.gough_stewart.setup import MAX_CONDITION, N_LEGS, Geometry, Workspace
from psu_opt.numerics import MapCache, batch_evaluate
from psu_opt.rotation import matrix_from_angle, matrix_from_r9, r9_from_matrix
from psu_opt.rotation import numeric

log = logging.getLogger(__name__)

#: A leg shorter than this (mm) is no leg: the pose is unreachable.
MIN_LEG_MM = 1.0
#: Seeds of forward solves: the workspace widened by these margins, and nodes per coordinate.
SEED_MARGIN_DEG, SEED_MARGIN_MM, SEED_NODES = 2.0, 5.0, 5
#: The box seeds are drawn over without a workspace: O' 500 mm above the base, +/-10 deg.
DEFAULT_SEED_BOUNDS = ((-20.0, 20.0), (-20.0, 20.0), (480.0, 520.0)) + ((-math.radians(10), math.radians(10)),) * 3
#: Largest Newton step of the forward position (mm and rad, as one vector).
MAX_STEP = 50.0


# ---- rotations: R = Rz(rz) Ry(ry) Rx(rx) -------------------------------------------------------

def matrix_from_zyx(r):
    """Rz(r[2]) Ry(r[1]) Rx(r[0]) of a 3-vector of angles in rad (SX)."""
    return matrix_from_angle("z", r[2]) @ matrix_from_angle("y", r[1]) @ matrix_from_angle("x", r[0])


def zyx_from_matrix(R):
    """(rx, ry, rz) of R = Rz Ry Rx (SX), for |ry| < 90 deg."""
    return cs.vertcat(cs.atan2(R[2, 1], R[2, 2]), cs.atan2(-R[2, 0], cs.sqrt(R[0, 0] ** 2 + R[1, 0] ** 2)),
                      cs.atan2(R[1, 0], R[0, 0]))


def matrix_from_zyx_np(r: np.ndarray) -> np.ndarray:
    """(N, 3) angles (rx, ry, rz) in rad -> (N, 3, 3) Rz Ry Rx: the numeric twin of :func:`matrix_from_zyx`."""
    r = np.atleast_2d(np.asarray(r, dtype=float))
    return numeric.matrix_from_angle("z", r[:, 2]) @ numeric.matrix_from_angle("y", r[:, 1]) @ numeric.matrix_from_angle("x", r[:, 0])


def zyx_from_matrix_np(R: np.ndarray) -> np.ndarray:
    """(N, 3, 3) rotations -> (N, 3) angles (rx, ry, rz) in rad: the twin of :func:`zyx_from_matrix`."""
    R = np.asarray(R, dtype=float).reshape(-1, 3, 3)
    return np.stack([np.arctan2(R[:, 2, 1], R[:, 2, 2]), np.arctan2(-R[:, 2, 0], np.hypot(R[:, 0, 0], R[:, 1, 0])),
                     np.arctan2(R[:, 1, 0], R[:, 0, 0])], axis=1)


def frames_from_poses(poses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N, 6) poses, internal units -> (R (N, 3, 3), p (N, 3) mm)."""
    x = np.atleast_2d(np.asarray(poses, dtype=float))
    return matrix_from_zyx_np(x[:, 3:]), x[:, :3].copy()


def poses_from_frames(R: np.ndarray, p_mm: np.ndarray) -> np.ndarray:
    """The inverse of :func:`frames_from_poses`: (N, 6) poses of frames (R, p)."""
    return np.concatenate([np.atleast_2d(np.asarray(p_mm, dtype=float)), zyx_from_matrix_np(R)], axis=1)


def as_poses(x: np.ndarray, p_mm: np.ndarray | None = None) -> np.ndarray:
    """(N, 6) poses from poses (N, 6), from a :class:`PoseFrames` or from rotations (N, 3, 3) with
    ``p_mm`` (N, 3).

    A rotation alone does not fix a hexapod pose: without ``p_mm`` it is refused.
    """
    if isinstance(x, PoseFrames):
        return np.atleast_2d(np.asarray(x.poses, dtype=float))
    a = np.asarray(x, dtype=float)
    if a.ndim >= 2 and a.shape[-2:] == (3, 3):
        if p_mm is None:
            raise ValueError("a hexapod pose needs the platform position as well as its rotation: pass poses (N, 6) "
                             "or the rotations with p_mm (N, 3)")
        return poses_from_frames(a.reshape(-1, 3, 3), np.asarray(p_mm, dtype=float).reshape(-1, 3))
    a = np.atleast_2d(a)
    if a.shape[-1] != 6:
        raise ValueError(f"expected hexapod poses (N, 6), got shape {a.shape}")
    return a


def pose_text(pose) -> str:
    """``px, py, pz = ... mm, rx, ry, rz = ... deg`` of one pose (internal units), for messages."""
    x = np.asarray(pose, dtype=float)
    return (f"px, py, pz = {x[0]:.4g}, {x[1]:.4g}, {x[2]:.4g} mm, rx, ry, rz = "
            f"{math.degrees(x[3]):.4g}, {math.degrees(x[4]):.4g}, {math.degrees(x[5]):.4g} deg")


# ---- the legs --------------------------------------------------------------------------------

def legs(geometry: Geometry, R, p):
    """Leg vectors p + R P_i - B_i (3 x 6 SX) and the platform arms R P_i (3 x 6)."""
    B, P = geometry.base_array(), geometry.platform_array()
    arms = [R @ cs.DM(P[i]) for i in range(N_LEGS)]
    q = [p + arms[i] - cs.DM(B[i]) for i in range(N_LEGS)]
    return cs.horzcat(*q), cs.horzcat(*arms)


def leg_jacobian(geometry: Geometry, R, p):
    """(d (6), J (6 x 6)): nominal lengths and the leg Jacobian, rows [n_i^T, ((R P_i) x n_i)^T],
    so that dd = J (v; w) for a twist at O' in base axes."""
    q, arms = legs(geometry, R, p)
    d = cs.vertcat(*[cs.norm_2(q[:, i]) for i in range(N_LEGS)])
    rows = []
    for i in range(N_LEGS):
        n = q[:, i] / d[i]
        rows.append(cs.horzcat(n.T, cs.cross(arms[:, i], n).T))
    return d, cs.vertcat(*rows)


class GoughStewartKinematics:
    """Nominal kinematics for one geometry: CasADi Functions plus batched NumPy wrappers."""

    max_condition = MAX_CONDITION

    def __init__(self, geometry: Geometry, seed_bounds: np.ndarray | None = None):
        self.geometry = geometry
        #: (6, 2) [low, high] of the pose (mm, rad) over which forward solves are seeded.
        self.seed_bounds = (np.array(DEFAULT_SEED_BOUNDS) if seed_bounds is None
                            else np.asarray(seed_bounds, dtype=float))
        self.mapped = MapCache()
        x = cs.SX.sym("pose", 6)
        r9 = cs.SX.sym("R", 9)
        p = cs.SX.sym("p", 3)
        d_target = cs.SX.sym("d", N_LEGS)
        R = matrix_from_r9(r9)
        Rx = matrix_from_zyx(x[3:])
        scale = cs.diagcat(cs.SX.eye(3), cs.SX.eye(3) / geometry.platform_radius_mm)

        d_x, J_x = leg_jacobian(geometry, Rx, x[:3])
        d_f, J_f = leg_jacobian(geometry, R, p)
        self.ik = cs.Function("ik", [x], [d_x], ["pose"], ["d_mm"])
        self.ik_frame = cs.Function("ik_frame", [r9, p], [d_f, J_f], ["R_rowmajor", "p_mm"], ["d_mm", "J"])
        self.rotation = cs.Function("rotation", [x[3:]], [r9_from_matrix(matrix_from_zyx(x[3:]))],
                                    ["angles_rad"], ["R_rowmajor"])
        self.angles = cs.Function("angles", [r9], [zyx_from_matrix(R)], ["R_rowmajor"], ["angles_rad"])
        # J scaled to (v; w / rho): columns in mm per mm, so the condition number has no unit.
        self.scaled_jacobian = cs.Function("scaled_jacobian", [x], [J_x @ scale],
                                           ["pose"], ["J_scaled"])
        # One Newton step on the six length equations in the pose coordinates.
        dd_dx = cs.jacobian(d_x, x)
        step = cs.solve(dd_dx, d_target - d_x)
        step = step * cs.fmin(1.0, MAX_STEP / (cs.norm_2(step) + 1e-300))
        self.fk_step = cs.Function("fk_step", [x, d_target], [x + step, d_target - d_x], ["pose", "d_mm"],
                                   ["pose_next", "d_residual_mm"])
        for f in (self.ik, self.ik_frame, self.rotation, self.angles, self.scaled_jacobian, self.fk_step):
            assert not f.has_free(), f.name()

    # ---- batching -------------------------------------------------------------------------

    def batch(self, f: cs.Function, *args: np.ndarray) -> list[np.ndarray]:
        """Evaluate ``f`` over N rows of each (N, k) argument with ``f.map(N)``; outputs (N, ...)."""
        return batch_evaluate(self.mapped, f, *args)

    # ---- poses ------------------------------------------------------------------------------

    def rotations(self, poses: np.ndarray) -> np.ndarray:
        """(N, 6) poses -> (N, 3, 3) R = Rz Ry Rx."""
        x = as_poses(poses)
        return self.batch(self.rotation, x[:, 3:])[0].reshape(-1, 3, 3)

    def frames(self, poses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N, 6) poses -> (R (N, 3, 3), p (N, 3) mm)."""
        x = as_poses(poses)
        return self.rotations(x), x[:, :3].copy()

    def pose_frames(self, poses) -> PoseFrames:
        """(N, 6) poses (or a :class:`PoseFrames`, as it is) with their frames (R = Rz Ry Rx, p)."""
        return as_pose_frames(poses, frames_from_poses)

    def forward_poses(self, d_mm: np.ndarray, labels: list[str] | None = None) -> PoseFrames:
        """The forward position (:meth:`forward`) as poses with their frames."""
        return self.pose_frames(self.forward(d_mm, labels))

    def condition_number_poses(self, poses) -> np.ndarray:
        """:meth:`condition_number` at poses ((N, 6) or a :class:`PoseFrames`)."""
        return self.condition_number(as_poses(poses))

    def reachable_poses(self, poses) -> np.ndarray:
        """:meth:`reachable` at poses ((N, 6) or a :class:`PoseFrames`)."""
        return self.reachable(as_poses(poses))

    def poses_of(self, R: np.ndarray, p_mm: np.ndarray) -> np.ndarray:
        """(N, 6) poses of frames (R, p)."""
        ang = self.batch(self.angles, np.asarray(R, dtype=float).reshape(-1, 9))[0]
        return np.concatenate([np.asarray(p_mm, dtype=float).reshape(-1, 3), ang], axis=1)

    # ---- inverse ----------------------------------------------------------------------------

    def lengths(self, poses: np.ndarray, p_mm: np.ndarray | None = None) -> np.ndarray:
        """(N, 6) nominal leg lengths |p + R P_i - B_i| at poses (no reachability check)."""
        return self.batch(self.ik, as_poses(poses, p_mm))[0]

    def reachable(self, poses: np.ndarray, p_mm: np.ndarray | None = None) -> np.ndarray:
        """(N,) bool: every leg has a length (at least MIN_LEG_MM) and the legs are not near-singular."""
        x = as_poses(poses, p_mm)
        d = self.lengths(x)
        ok = np.all(np.isfinite(d) & (d > MIN_LEG_MM), axis=1)
        ok[ok] = self.condition_number(x[ok]) < self.max_condition
        return ok

    def inverse(self, poses: np.ndarray, labels: list[str] | None = None, p_mm: np.ndarray | None = None) -> np.ndarray:
        """Closed-form inverse: (N, 6) poses (or rotations with ``p_mm``) -> (N, 6) leg lengths, mm.

        An unreachable pose raises :class:`UnreachablePose` naming it (``labels[k]`` or its index).
        """
        x = as_poses(poses, p_mm)
        d = self.lengths(x)
        ok = self.reachable(x)

        def unreachable(k: int, name: str) -> str:
            short = int(np.argmin(d[k]))
            why = (f"leg {short + 1} would be {d[k, short]:.3g} mm long" if not d[k, short] > MIN_LEG_MM else
                   f"the legs are near-singular (condition {self.condition_number(x[k:k + 1])[0]:.3g})")
            return f"{name} ({pose_text(x[k])}) is unreachable: {why}"

        raise_first_bad_row(~ok, labels, unreachable, "more unreachable",
                            lambda text, k, name: UnreachablePose(text, name, k, x[k]))
        return d

    def inverse_poses(self, poses: np.ndarray, labels: list[str] | None = None) -> np.ndarray:
        """The interface's inverse from pose coordinates (N, 6): :meth:`inverse`."""
        return self.inverse(poses, labels)

    def pose_text(self, pose: np.ndarray) -> str:
        """One pose (internal units) for messages: :func:`pose_text`."""
        return pose_text(pose)

    def inverse_frames(self, R: np.ndarray, p_mm: np.ndarray, labels: list[str] | None = None) -> np.ndarray:
        """Inverse from frames: (N, 3, 3) rotations and (N, 3) positions -> (N, 6) mm."""
        return self.inverse(R, labels, p_mm=p_mm)

    # ---- forward ----------------------------------------------------------------------------

    def forward(self, d_mm: np.ndarray, labels: list[str] | None = None, tol_mm: float = 1e-11,
                max_iter: int = 30, seed: np.ndarray | None = None) -> np.ndarray:
        """Forward position: (N, 6) leg lengths -> (N, 6) poses (internal units).

        Newton on the six length equations, seeded from ``seed`` (N, 6) or from the nearest node of
        an inverse-kinematics grid over the workspace, so the solution is the workspace's assembly.
        A pose that does not converge to ``tol_mm``, or converges to an unreachable pose, raises
        :class:`ChainNotClosed` naming it (readings beyond any reachable length: :class:`InputError`).
        """
        d = np.atleast_2d(np.asarray(d_mm, dtype=float))
        B, P = self.geometry.base_array(), self.geometry.platform_array()
        scale = 10 * (np.abs(self.seed_bounds[:3]).max() + np.linalg.norm(B, axis=1).max()
                      + np.linalg.norm(P, axis=1).max())
        raise_first_bad_row(~np.all(np.isfinite(d) & (d > 0) & (d < scale), axis=1), labels, lambda k, name: (
            f"{name} (d = {', '.join(f'{v:.6g}' for v in d[k])} mm): leg readings beyond any reachable length "
            f"(expected 0 to {scale:g} mm)"))
        x = self._seed(d) if seed is None else as_poses(seed).copy()
        active = np.arange(len(d))
        for _ in range(max_iter):
            x_new, res = self.batch(self.fk_step, x[active], d[active])
            res = np.abs(res).max(axis=1)
            finite = np.isfinite(x_new).all(axis=1) & np.isfinite(res)
            x[active[finite]] = x_new[finite]
            active = active[~(finite & (res < tol_mm))]
            if active.size == 0:
                break
        res_final = np.abs(self.lengths(x) - d).max(axis=1)
        fine = np.isfinite(res_final) & (res_final < max(10 * tol_mm, 1e-9)) & self.reachable(x)
        raise_first_bad_row(~fine, labels, lambda k, name: (
            f"{name} (d = {', '.join(f'{v:.4f}' for v in d[k])} mm): forward position did not converge (leg "
            f"residual {res_final[k]:.3g} mm); the readings are outside the reachable set"),
            error=lambda text, k, name: ChainNotClosed(text, name, k, d[k], res_final[k]))
        return x

    def forward_frames(self, d_mm: np.ndarray, labels: list[str] | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Forward position as frames: (R (N, 3, 3), p (N, 3) mm)."""
        return self.frames(self.forward(d_mm, labels))

    # ---- Jacobians ----------------------------------------------------------------------------

    def jacobian(self, poses: np.ndarray, p_mm: np.ndarray | None = None) -> np.ndarray:
        """(N, 6, 6) leg Jacobian J: dd = J (v; w), the twist at O' in base axes (mm, rad)."""
        R, p = frames_from_poses(as_poses(poses, p_mm))
        return self.batch(self.ik_frame, R.reshape(-1, 9), p)[1]

    def twist_from_dd(self, poses: np.ndarray, p_mm: np.ndarray | None = None) -> np.ndarray:
        """(N, 6, 6): platform twist (v; w) at O' per unit leg length, J^-1."""
        return np.linalg.inv(self.jacobian(poses, p_mm))

    def condition_number(self, poses: np.ndarray, p_mm: np.ndarray | None = None) -> np.ndarray:
        """(N,) condition number of J with the angular columns scaled by the platform radius.

        The scaling makes J dimensionless (a twist (v; rho w) in mm), so the figure does not depend
        on the unit of length. Large values mean near-singular poses.
        """
        x = as_poses(poses, p_mm)
        if len(x) == 0:
            return np.zeros(0)
        return np.linalg.cond(self.batch(self.scaled_jacobian, x)[0])

    # ---- seeding ------------------------------------------------------------------------------

    def _seed(self, d: np.ndarray) -> np.ndarray:
        tree, grid = self._seed_grid
        _, idx = tree.query(d)
        return grid[idx].copy()

    @functools.cached_property
    def _seed_grid(self):
        from scipy.spatial import cKDTree  # here, not at import: scipy would load with every command
        lo, hi = self.seed_bounds[:, 0], self.seed_bounds[:, 1]
        axes = [np.linspace(lo[k], hi[k], SEED_NODES) for k in range(6)]
        grid = np.stack([a.ravel() for a in np.meshgrid(*axes, indexing="ij")], axis=1)
        d = self.lengths(grid)
        ok = np.all(np.isfinite(d) & (d > MIN_LEG_MM), axis=1)
        if not ok.any():
            raise InputError("geometry: the hexapod has no leg lengths anywhere in its workspace")
        return cKDTree(d[ok]), grid[ok]


def kinematics_for(geometry: Geometry, workspace: Workspace | None = None) -> GoughStewartKinematics:
    """The cached :class:`GoughStewartKinematics` of ``geometry``, seeding forward solves over ``workspace``."""
    box = None if workspace is None else workspace.bounds(SEED_MARGIN_DEG, SEED_MARGIN_MM)
    return _cached_kinematics(geometry, None if box is None else tuple(map(tuple, box)))


@functools.lru_cache(maxsize=16)
def _cached_kinematics(geometry: Geometry, box: tuple | None) -> GoughStewartKinematics:
    return GoughStewartKinematics(geometry, None if box is None else np.array(box))
