"""The hexapod's controller export: the calibrated joint centres, leg zeros and target frame.

Schema ``psu_opt.export.gough_stewart/1`` (docs/interfaces.md, "Mechanisms"). In the model's base
frame: ``base_joints_mm`` B'_i = B_i + dB_i; in the platform frame, ``platform_joints_mm``
P'_i = P_i + dP_i; per leg ``leg_zero_mm`` dl_i and ``leg_scale_ppm`` dk_i (0 unless estimated).
``frame_rotation`` F and ``frame_offset_mm`` o give the platform frame from the target frame (the
frame fitted to the targets, which every pose means): for a target pose (p_T, R_T),
R = R_T F and p = p_T + R_T o. The inverse kinematics is then

    d_i = (|p + R P'_i - B'_i| - dl_i) / (1 + 1e-6 dk_i)     (d_i = |p + R P'_i - B'_i| - dl_i for dk = 0)

which is the exact chain's inverse: the form is exact for this model, so ``max_deviation_mm`` and
``max_deviation_deg`` are round-off. Each is the largest pose error of the full model commanded by
the export over seeded workspace poses and a grid on the workspace box's boundary (its 12 faces,
their edges and its 64 corners), polished locally where it is above round-off
(:func:`psu_opt.sampled_maximum.sampled_maximum`): a sampled maximum, not a bound, with the pose
where it lies in ``max_deviation_mm_at`` and ``max_deviation_deg_at`` (the pose columns).
"""

from __future__ import annotations

import numpy as np

from psu_opt.exceptions import InputError
from psu_opt.mechanisms.gough_stewart.catalog import gauge, gauge_text
from psu_opt.mechanisms.gough_stewart.chain import PPM
from psu_opt.mechanisms.gough_stewart.kinematics import frames_from_poses
from psu_opt.mechanisms.gough_stewart.setup import N_LEGS, POSE_KEYS
from psu_opt.mechanisms.gough_stewart.workspace import uniform_workspace_poses
from psu_opt.rotation import numeric
from psu_opt.sampled_maximum import SampledMaximum, sampled_maximum

SCHEMA = "psu_opt.export.gough_stewart/1"
#: Seeded workspace poses the deviation is sampled over.
CHECK_POSES, CHECK_SEED = 1000, 20162
#: Nodes per axis of the grid on the workspace box's boundary: 3 puts one at each face's centre,
#: edge's midpoint and corner (3^6 - 1 = 728 poses).
BOUNDARY_LEVELS = 3


def reference_commands(export: dict, poses: np.ndarray) -> np.ndarray:
    """Leg commands (N, 6) mm for target poses (N, 6) (px, py, pz mm, rx, ry, rz rad), from an export dict alone."""
    R_T, p_T = frames_from_poses(poses)
    F = np.asarray(export["frame_rotation"], dtype=float)
    o = np.asarray(export["frame_offset_mm"], dtype=float)
    R, p = R_T @ F, p_T + R_T @ o
    B = np.asarray(export["base_joints_mm"], dtype=float)
    P = np.asarray(export["platform_joints_mm"], dtype=float)
    dl = np.asarray(export["leg_zero_mm"], dtype=float)
    dk = np.asarray(export.get("leg_scale_ppm", [0.0] * N_LEGS), dtype=float)
    q = p[:, None, :] + np.einsum("nij,lj->nli", R, P) - B
    return (np.linalg.norm(q, axis=2) - dl) / (1.0 + PPM * dk)


def _kabsch(nominal: np.ndarray, moved: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(R, c): the least-squares rigid map x -> c + R x carrying (T, 3) ``nominal`` onto ``moved``."""
    cn, cm = nominal.mean(axis=0), moved.mean(axis=0)
    U, _, Vt = np.linalg.svd((moved - cm).T @ (nominal - cn))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    R = U @ D @ Vt
    return R, cm - R @ cn


def target_frame(model) -> tuple[np.ndarray, np.ndarray]:
    """(F, o): the platform frame from the target frame, R = R_T F and p = p_T + R_T o.

    The target offsets lc_* put the targets at t_j + dt_j in the platform frame; the frame fitted to
    them is (R_off, c_off) there, so R_T = R R_off, p_T = p + R c_off: F = R_off^T, o = -F c_off.
    """
    cat, eps = model.catalog, model.eps
    t = np.array(model.config.tracker.targets_mm, dtype=float)
    off = np.array([[eps[cat.index[f"lc_{n}_{ax}"]] for ax in "xyz"] for n in cat.target_names])
    R_off, c_off = _kabsch(t, t + off)
    F = R_off.T
    return F, -F @ c_off


def _base_frame(model) -> str:
    est = model.config.tracker.registration_estimate
    if model.is_nominal or est == "fixed":
        return "the tracker registration as the config gives it"
    fixed = gauge_text(gauge(model.config.geometry)[est])
    if est == "translation":
        return f"the registration's rotation as given, its translation estimated; {fixed} (gauge)"
    return f"the mechanism's own: {fixed} (gauge)"


def export_model(model, progress=None) -> dict:
    """The export of ``model`` (see the module docstring); ``progress(step)``, when given, is called
    as each of :func:`search_deviation`'s steps is done."""
    g, cat, eps = model.config.geometry, model.catalog, model.eps

    def per_leg(fmt: str) -> np.ndarray:
        return np.array([[eps[cat.index[fmt.format(i=i + 1, ax=ax)]] for ax in "xyz"] for i in range(N_LEGS)])

    B = g.base_array() + per_leg("dB{i}_{ax}")
    P = g.platform_array() + per_leg("dP{i}_{ax}")
    dl = [float(eps[cat.index[f"dl{i}"]]) for i in range(1, N_LEGS + 1)]
    dk = [float(eps[cat.index[f"dk{i}"]]) for i in range(1, N_LEGS + 1)]
    F, o = target_frame(model)
    out = {"schema": SCHEMA, "base_frame": _base_frame(model), "base_joints_mm": B.tolist(),
           "platform_joints_mm": P.tolist(), "leg_zero_mm": dl, "leg_scale_ppm": dk, "frame_rotation": F.tolist(),
           "frame_offset_mm": o.tolist()}
    mm, deg = search_deviation(model, out, progress=progress)
    interior = f"{CHECK_POSES} seeded random poses of the configured workspace"
    out.update({"max_deviation_mm": mm.value, "max_deviation_mm_at": _pose_columns(mm.at),
                "max_deviation_deg": deg.value, "max_deviation_deg_at": _pose_columns(deg.at),
                "max_deviation_sample": f"mm: {mm.describe(interior)}; deg: {deg.describe(interior)}"})
    return out


def _pose_columns(pose: np.ndarray) -> dict:
    """One pose (6,) in internal units (mm, rad) as the pose columns px_mm .. rz_deg."""
    return dict(zip(POSE_KEYS, [float(v) for v in pose[:3]] + [float(v) for v in np.degrees(pose[3:])]))


def _deviations(model, export: dict, poses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N,) position (mm) and orientation (deg) errors of the target frame of the full model (its
    exact chain) commanded by ``export`` at (N, 6) target poses."""
    d = reference_commands(export, poses)
    R, p, _ = model.chain.pose(d, model.eps)
    F, o = target_frame(model)
    R_T = R @ F.T
    p_T = p - R_T @ o
    R_goal, p_goal = frames_from_poses(poses)
    return np.linalg.norm(p_T - p_goal, axis=1), np.degrees(numeric.geodesic_angle(R_goal, R_T))


def search_deviation(model, export: dict, n: int = CHECK_POSES, seed: int = CHECK_SEED,
                     progress=None) -> tuple[SampledMaximum, SampledMaximum]:
    """The largest position (mm) and orientation (deg) error of :func:`_deviations`, each over ``n``
    seeded workspace poses, the boundary grid (BOUNDARY_LEVELS) and, above round-off, local polishes
    (``progress(step)`` as each is done: :func:`psu_opt.sampled_maximum.sampled_maximum`'s steps, by unit)."""
    lo, hi = model.config.workspace.bounds().T
    interior = uniform_workspace_poses(model.config.workspace, n, np.random.default_rng(seed))
    levels = (BOUNDARY_LEVELS,) * 6
    def step(unit: str):
        return None if progress is None else (lambda name: progress(f"{unit} deviation search: {name}"))

    return tuple(sampled_maximum(lambda x, k=k: _deviations(model, export, np.atleast_2d(x))[k], lo, hi, interior,
                                 levels, progress=step(unit)) for k, unit in ((0, "mm"), (1, "deg")))


def max_deviation(model, export: dict, n: int = CHECK_POSES, seed: int = CHECK_SEED) -> tuple[float, float]:
    """The largest position (mm) and orientation (deg) error of the target frame of the full model
    (its exact chain) commanded by ``export``, over ``n`` seeded workspace poses: the interior
    sample alone (the export's own figures are :func:`search_deviation`'s)."""
    mm, deg = _deviations(model, export, uniform_workspace_poses(model.config.workspace, n, np.random.default_rng(seed)))
    return float(mm.max()), float(deg.max())


def export(model, grid: bool, progress=None) -> dict:
    if grid:
        raise InputError(f"{model.source}: export --format grid: the hexapod has no grid form: its geometric export "
                         "(json or yaml) is exact for this model; use --format json or yaml")
    return export_model(model, progress)
