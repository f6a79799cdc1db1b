"""What a hexapod set-up can measure: leg stroke, joint cone angles and line of sight.

Joint angles are those of the nominal geometry at the pose:

- the base joint's cone: the angle of the leg n_i = (p + R P_i - B_i)/|...| from the joint's
  axis (``geometry.base_axes``, default the base's +z);
- the platform joint's cone: the angle of the leg seen from the platform joint, -n_i in platform
  axes, from that joint's axis (``geometry.platform_axes``, default the platform's -z);
- line of sight: target t is seen where the angle between its nest normal (platform axes, turned
  by R) and the direction from the target to the tracker is within the acceptance angle. The
  tracker sits at the registration's translation. Occlusion by the legs is not modelled.

Poses: (K, 6), or rotations (K, 3, 3) with ``p_mm``; :func:`within_limits` also takes rotations
alone, the positions then following from the leg lengths by the nominal forward position.
"""

from __future__ import annotations

import numpy as np

from psu_opt.mechanisms.gough_stewart.kinematics import as_poses, frames_from_poses, kinematics_for


def joint_angles_deg(geometry, poses: np.ndarray) -> dict[str, np.ndarray]:
    """Per-pose joint cone angles (deg): 'base' and 'platform', each (K, 6)."""
    R, p = frames_from_poses(poses)
    q = p[:, None, :] + np.einsum("kij,lj->kli", R, geometry.platform_array()) - geometry.base_array()
    n = q / np.linalg.norm(q, axis=2, keepdims=True)
    at_platform = -np.einsum("kji,klj->kli", R, n)  # -n_i in platform axes
    cos_b = np.einsum("kli,li->kl", n, geometry.base_axes_array())
    cos_p = np.einsum("kli,li->kl", at_platform, geometry.platform_axes_array())
    return {"base": np.degrees(np.arccos(np.clip(cos_b, -1.0, 1.0))),
            "platform": np.degrees(np.arccos(np.clip(cos_p, -1.0, 1.0)))}


def limit_checks(config, poses: np.ndarray, d_mm: np.ndarray, p_mm: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """(K,) whether each pose keeps each configured stroke and joint-cone limit, by its config key
    (``stroke_mm``, ``joint_cone_deg.base``, ``joint_cone_deg.platform``); only the limits the
    config sets. ``d_mm`` (K, 6) are its leg readings; poses as :func:`within_limits` takes them."""
    lim = config.limits
    d = np.atleast_2d(np.asarray(d_mm, dtype=float))
    a = np.asarray(poses, dtype=float)
    if a.ndim >= 2 and a.shape[-2:] == (3, 3) and p_mm is None:
        x = kinematics_for(config.geometry, config.workspace).forward(d)
    else:
        x = as_poses(a, p_mm)
    out: dict[str, np.ndarray] = {}
    if lim.stroke_mm is not None:
        lo, hi = np.array(lim.stroke_mm).T
        out["stroke_mm"] = np.all((d >= lo) & (d <= hi), axis=1)
    if lim.base_cone_deg is not None or lim.platform_cone_deg is not None:
        ang = joint_angles_deg(config.geometry, x)
        for key, cone in (("base", lim.base_cone_deg), ("platform", lim.platform_cone_deg)):
            if cone is not None:
                out["joint_cone_deg." + key] = np.all(ang[key] <= cone, axis=1)
    return out


def within_limits(config, poses: np.ndarray, d_mm: np.ndarray, p_mm: np.ndarray | None = None) -> np.ndarray:
    """(K,) whether each pose keeps the stroke and joint-cone limits (``d_mm`` (K, 6) its leg readings)."""
    ok = np.ones(len(np.atleast_2d(np.asarray(d_mm, dtype=float))), dtype=bool)
    for keeps in limit_checks(config, poses, d_mm, p_mm).values():
        ok &= keeps
    return ok


def visible_targets(config, poses: np.ndarray, p_mm: np.ndarray | None = None) -> np.ndarray:
    """(K, T) whether the tracker sees each target (all True without a line-of-sight limit)."""
    lim, T = config.limits, len(config.tracker.target_names)
    x = as_poses(poses, p_mm)
    if lim.acceptance_deg is None:
        return np.ones((len(x), T), dtype=bool)
    R, p = frames_from_poses(x)
    tracker = np.array(config.tracker.registration_translation_mm)
    targets = np.array(config.tracker.targets_mm)
    normals = np.array(lim.target_normals)
    normals = normals / np.linalg.norm(normals, axis=1, keepdims=True)
    pos = p[:, None, :] + np.einsum("kij,tj->kti", R, targets)
    normal = np.einsum("kij,tj->kti", R, normals)
    beam = tracker - pos
    cos = np.einsum("kti,kti->kt", normal, beam) / np.linalg.norm(beam, axis=2)
    return cos >= np.cos(np.radians(lim.acceptance_deg))
