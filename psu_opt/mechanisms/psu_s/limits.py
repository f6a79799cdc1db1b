"""What a set-up can measure: stroke, joint-angle and line-of-sight limits, and pose spacing.

Joint angles are those of the nominal geometry at the pose (the slider values given, for a
calibrated model's commands):

- the central spherical joint's cone: the angle of the platform axis w from the base z axis;
- each U joint (at the platform point A_i): the leg w_i = (A_i - C_i)/l in platform axes, as its
  angle from the platform normal in the limb's radial plane (towards the radial axis) and in its
  tangential plane;
- line of sight: target t is seen where the angle between its nest normal (platform axes, turned
  by R) and the direction from the target to the tracker is within the acceptance angle. The
  tracker sits at the registration's translation (the tracker origin in base coordinates).
  Occlusion by the legs or the platform is not modelled.
"""

from __future__ import annotations

import numpy as np

from psu_opt.setup_records import Config
from psu_opt.mechanisms.psu_s.kinematics import limb_points, platform_origin


def joint_angles_deg(config: Config, R: np.ndarray, d_mm: np.ndarray) -> dict[str, np.ndarray]:
    """Per-pose joint angles (deg): 'cone' (K,), 'u_radial' and 'u_tangential' (K, 3)."""
    g = config.geometry
    b, a0 = limb_points(g)
    A = platform_origin(g, R)[:, None, :] + np.einsum("kij,lj->kli", R, a0)  # (K, 3 limbs, 3)
    C = np.concatenate([np.broadcast_to(b[None, :, :2], (len(R), 3, 2)), d_mm[:, :, None]], axis=2)
    w = (A - C) / g.l_mm
    u = np.einsum("kji,klj->kli", R, w)  # legs in platform axes
    radial = a0 / np.linalg.norm(a0, axis=1, keepdims=True)
    tangential = np.cross([0.0, 0.0, 1.0], radial)
    normal = u[:, :, 2]
    return {
        "cone": np.degrees(np.arccos(np.clip(R[:, 2, 2], -1.0, 1.0))),
        "u_radial": np.degrees(np.arctan2(np.einsum("kli,li->kl", u, radial), normal)),
        "u_tangential": np.degrees(np.arctan2(np.einsum("kli,li->kl", u, tangential), normal)),
    }


def limit_checks(config: Config, R: np.ndarray, d_mm: np.ndarray) -> dict[str, np.ndarray]:
    """(K,) whether each pose keeps each configured stroke and joint-angle limit, by its config key
    (``stroke_mm``, ``spherical_cone_deg``, ``u_joint_deg.radial``, ``u_joint_deg.tangential``);
    only the limits the config sets."""
    lim = config.limits
    out: dict[str, np.ndarray] = {}
    if lim.stroke_mm is not None:
        lo, hi = np.array(lim.stroke_mm).T
        out["stroke_mm"] = np.all((d_mm >= lo) & (d_mm <= hi), axis=1)
    if lim.spherical_cone_deg is None and lim.u_radial_deg is None and lim.u_tangential_deg is None:
        return out
    ang = joint_angles_deg(config, R, d_mm)
    if lim.spherical_cone_deg is not None:
        out["spherical_cone_deg"] = ang["cone"] <= lim.spherical_cone_deg
    for key, rng in (("u_radial", lim.u_radial_deg), ("u_tangential", lim.u_tangential_deg)):
        if rng is not None:
            out["u_joint_deg." + key[2:]] = np.all((ang[key] >= rng[0]) & (ang[key] <= rng[1]), axis=1)
    return out


def within_limits(config: Config, R: np.ndarray, d_mm: np.ndarray) -> np.ndarray:
    """(K,) whether each pose keeps the stroke and joint-angle limits."""
    ok = np.ones(len(R), dtype=bool)
    for keeps in limit_checks(config, R, d_mm).values():
        ok &= keeps
    return ok


def visible_targets(config: Config, R: np.ndarray) -> np.ndarray:
    """(K, T) whether the tracker sees each target (all True without a line-of-sight limit)."""
    lim, T = config.limits, len(config.tracker.target_names)
    if lim.acceptance_deg is None:
        return np.ones((len(R), T), dtype=bool)
    tracker = np.array(config.tracker.registration_translation_mm)
    targets = np.array(config.tracker.targets_mm)
    pos = platform_origin(config.geometry, R)[:, None, :] + np.einsum("kij,tj->kti", R, targets)
    normal = np.einsum("kij,tj->kti", R, np.array(lim.target_normals))
    beam = tracker - pos
    cos = np.einsum("kti,kti->kt", normal, beam) / np.linalg.norm(beam, axis=2)
    return cos >= np.cos(np.radians(lim.acceptance_deg))
