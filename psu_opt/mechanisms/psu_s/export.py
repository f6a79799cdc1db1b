"""The 3-PSU&S's controller export: the calibrated effective geometry of a generalised Eq. (3).

Per limb i, in the base frame: the rail line through ``rail_point_mm`` a_i (where it crosses the
base plane z = 0) along the unit ``rail_direction`` u_i, the slider's ``home_offset_mm`` h_i and
the ``leg_length_mm`` l_i; in the platform frame, ``platform_point_mm`` p_i, the U-joint centre
relative to the spherical joint's centre c (``center_mm``, base frame). ``frame_rotation`` F turns
the target (measured) frame into the kinematic platform frame. For a target orientation R:

    q_i = c + R F p_i,  w_i = q_i - a_i,
    d_i = u_i.w_i - h_i - sqrt((u_i.w_i)^2 - |w_i|^2 + l_i^2)      (the minus branch)

The nominal machine is exactly Eq. (3). For a calibrated model the form is fitted, in the
least-squares sense over the commands of the full model at seeded workspace poses, and errors it
cannot represent (offset joint axes, for example) leave ``max_deviation_deg``: the largest
orientation error of the full model commanded by the export, searched over a second seeded sample
of the workspace, a grid on the workspace box's boundary and local polishes from the best of these
(:func:`psu_opt.sampled_maximum.sampled_maximum`), with ``max_deviation_deg_at`` the pose where it
lies. It is a sampled maximum, not a bound. The box's faces are theta and phi at their bounds
(psi, a full turn, has none; where its range is less than a turn, its bounds are faces too); on
theta = 0 the rotation is Rz(psi + phi), so that face is a circle of rotations.
"""

from __future__ import annotations

import numpy as np

from psu_opt.exceptions import NoConvergence
from psu_opt.mechanisms.interface import ModelOps
from psu_opt.mechanisms.psu_s.kinematics import BETA
from psu_opt.mechanisms.psu_s.workspace import uniform_workspace_angles
from psu_opt.rotation import angles_deg_for_output, numeric
from psu_opt.sampled_maximum import SampledMaximum, sampled_maximum

SCHEMA = "psu_opt.export/1"
#: Seeded workspace poses the form is fitted on, and those its deviation is measured on.
FIT_POSES, CHECK_POSES = 1500, 4000
FIT_SEED, CHECK_SEED = 20161, 20162
#: Node spacing (deg) in psi, theta and phi of the grid on the workspace box's boundary.
BOUNDARY_STEP_DEG = (15.0, 3.0, 5.0)


def reference_commands(export: dict, R: np.ndarray) -> np.ndarray:
    """Slider commands (N, 3) mm for target rotations R (N, 3, 3), from an export dict alone."""
    c = np.asarray(export["center_mm"], dtype=float)
    F = np.asarray(export["frame_rotation"], dtype=float)
    d = np.zeros((len(R), 3))
    for i, limb in enumerate(export["limbs"]):
        a = np.asarray(limb["rail_point_mm"], dtype=float)
        u = np.asarray(limb["rail_direction"], dtype=float)
        p = np.asarray(limb["platform_point_mm"], dtype=float)
        h, leg = float(limb["home_offset_mm"]), float(limb["leg_length_mm"])
        q = c + (R @ F) @ p          # U-joint centres, base frame
        w = q - a
        uw = w @ u
        d[:, i] = uw - h - np.sqrt(uw ** 2 - np.sum(w * w, axis=1) + leg ** 2)
    return d


def _center(model) -> np.ndarray:
    """C4, the spherical joint's centre, in the model's base frame: (0, 0, h + dh). It is held, not
    fitted: moving c and every rail together, or c up and every home offset down, changes no
    command, so c is where the model puts the joint."""
    dh = dict(model.errors).get("dh", 0.0)
    return np.array([0.0, 0.0, model.config.geometry.h_mm + dh])


def _nominal_params(model) -> np.ndarray:
    """Parameters of the form: c (3), then per limb a_x, a_y, u_x, u_y, h, l, p (3)."""
    g = model.config.geometry
    out = list(_center(model))
    for beta in BETA:
        out += [g.b_mm * np.cos(beta), g.b_mm * np.sin(beta), 0.0, 0.0, 0.0, g.l_mm,
                g.a_mm * np.cos(beta), g.a_mm * np.sin(beta), g.h0_mm]
    return np.array(out)


def _export_dict(x: np.ndarray, F: np.ndarray, base_frame: str, deviation: SampledMaximum | None) -> dict:
    limbs = []
    for i in range(3):
        ax, ay, ux, uy, h, leg, px, py, pz = x[3 + 9 * i: 12 + 9 * i]
        u = np.array([ux, uy, 1.0]) / np.sqrt(1.0 + ux ** 2 + uy ** 2)
        limbs.append({"rail_point_mm": [float(ax), float(ay), 0.0], "rail_direction": u.tolist(),
                      "home_offset_mm": float(h), "leg_length_mm": float(leg),
                      "platform_point_mm": [float(px), float(py), float(pz)]})
    out = {"schema": SCHEMA, "base_frame": base_frame, "center_mm": [float(v) for v in x[:3]],
           "frame_rotation": F.tolist(), "limbs": limbs}
    return out if deviation is None else {**out, **deviation_fields(deviation)}


def deviation_fields(found: SampledMaximum, what: str = "") -> dict:
    """The document's ``max_deviation_deg``, ``max_deviation_deg_at`` (the pose, in the pose
    columns psi_deg, theta_deg, phi_deg) and ``max_deviation_sample`` of a search ``found``."""
    at = angles_deg_for_output(found.at[None, :])[0]
    return {"max_deviation_deg": found.value,
            "max_deviation_deg_at": dict(zip(("psi_deg", "theta_deg", "phi_deg"), (float(v) for v in at))),
            "max_deviation_sample": found.describe(f"{CHECK_POSES} seeded random poses of the configured workspace")
                                    + what}


def _base_frame(model) -> str:
    est = model.config.tracker.registration_estimate
    if model.is_nominal or est == "fixed":
        return "the tracker registration as the config gives it"
    if est == "translation":
        return "the registration's rotation as given, its translation estimated; C4 at its nominal height (gauge dh = 0)"
    return "the mechanism's own: C4 at (0, 0, h), rail 1 at its nominal place and along the base normal (gauge)"


def export_model(model, ops: ModelOps, progress=None) -> dict:
    """The export of ``model`` (see the module docstring); ``progress(step)``, when given, is called
    as each step is done (the fit's commands, the fit, then :func:`search_deviation`'s)."""
    done = progress or (lambda step: None)
    F = np.eye(3) if model.is_nominal else model.frame_offset.T
    x0 = _nominal_params(model)
    if model.is_nominal:
        x = x0
    else:
        from scipy.optimize import least_squares  # only an export fits; every command imports this module
        ang = uniform_workspace_angles(model.config.workspace, FIT_POSES, np.random.default_rng(FIT_SEED))
        R = model.kinematics.rotations(ang)
        ok = model.kinematics.reachable(R)
        R, ang = R[ok], ang[ok]
        target = ops.commands(model, ang)
        done(f"the full model's commands at {len(ang)} fit poses")
        c = x0[:3]

        def residual(limbs: np.ndarray) -> np.ndarray:
            return (reference_commands(_export_dict(np.concatenate([c, limbs]), F, "", None), R) - target).ravel()

        fit = least_squares(residual, x0[3:], method="lm", xtol=1e-15, ftol=1e-15, gtol=1e-15, max_nfev=4000)
        if not fit.success:
            raise NoConvergence(f"{model.source}: export: the effective geometry fit did not converge ({fit.message})",
                                status=str(fit.message))
        x = np.concatenate([c, fit.x])
        done("the effective geometry fit")
    found = search_deviation(model, lambda R, ang: reference_commands(_export_dict(x, F, "", None), R), ops,
                             progress=progress)
    return _export_dict(x, F, _base_frame(model), found)


def _deviations_deg(model, command, ops: ModelOps, ang: np.ndarray) -> np.ndarray:
    """(N,) orientation error (deg) of the full model sent ``command(R, angles_rad)`` at (N, 3)
    target angles (rad); NaN where the pose is not reachable."""
    ang = np.atleast_2d(ang)
    R = model.kinematics.rotations(ang)
    ok = model.kinematics.reachable(R)
    out = np.full(len(ang), np.nan)
    if ok.any():
        reached = ops.predict_rotations(model, command(R[ok], ang[ok]))
        out[ok] = np.degrees(numeric.geodesic_angle(R[ok], reached))
    return out


def search_deviation(model, command, ops: ModelOps, n: int = CHECK_POSES, seed: int = CHECK_SEED,
                     progress=None) -> SampledMaximum:
    """The largest orientation error (deg) of the full model sent ``command(R, angles_rad)`` (N, 3)
    mm, over ``n`` seeded workspace poses, the boundary grid (BOUNDARY_STEP_DEG) and local polishes
    (``progress(step)`` as each is done: :func:`psu_opt.sampled_maximum.sampled_maximum`'s steps)."""
    ws = model.config.workspace
    lo, hi = ws.bounds_rad().T
    periodic = np.array([hi[0] - lo[0] >= 2 * np.pi - 1e-9, False, False])
    levels = tuple(int(np.ceil((b - a) / np.radians(s) - 1e-9)) + (0 if p else 1)
                   for a, b, s, p in zip(lo, hi, BOUNDARY_STEP_DEG, periodic))
    interior = uniform_workspace_angles(ws, n, np.random.default_rng(seed))
    step = None if progress is None else (lambda name: progress(f"deviation search: {name}"))
    return sampled_maximum(lambda a: _deviations_deg(model, command, ops, a), lo, hi, interior, levels, periodic,
                           progress=step)


def max_deviation_deg(model, export: dict, ops: ModelOps, n: int = CHECK_POSES, seed: int = CHECK_SEED) -> float:
    """The largest orientation error of the full model commanded by ``export`` over ``n`` seeded
    workspace poses (deg): the interior sample alone (the export's own figure is
    :func:`search_deviation`'s, which adds the boundary and a local polish)."""
    ang = uniform_workspace_angles(model.config.workspace, n, np.random.default_rng(seed))
    return float(np.nanmax(_deviations_deg(model, lambda R, a: reference_commands(export, R), ops, ang)))


# ---- the grid form (build_export with grid=True) ------------------------------------------------

GRID_SCHEMA = "psu_opt.grid/1"
#: Node spacing of the grid in psi, theta and phi (deg).
GRID_STEP_DEG = (10.0, 2.0, 5.0)


def _axis(lo: float, hi: float, step: float) -> np.ndarray:
    n = max(2, int(np.ceil((hi - lo) / step - 1e-9)) + 1)
    return np.linspace(lo, hi, n)


def grid_commands(grid: dict, angles_deg: np.ndarray, nominal_mm: np.ndarray) -> np.ndarray:
    """Commands (N, 3) mm at (N, 3) target angles in deg: the nominal Eq. (3) commands
    ``nominal_mm`` (N, 3) plus the grid's correction, trilinear between its nodes.

    The correction (calibrated minus nominal command) is small and smooth, where the commands
    themselves swing by hundreds of mm over psi. psi is taken modulo 360 onto the grid's axis when
    the axis spans a full turn; at theta = 0 the nodes of every psi hold the same correction (the
    rotation is Rz(phi) there), so the interpolation needs no special case.
    """
    axes = [np.asarray(grid[k], dtype=float) for k in ("psi_deg", "theta_deg", "phi_deg")]
    d = np.asarray(grid["correction_mm"], dtype=float)
    a = np.atleast_2d(np.asarray(angles_deg, dtype=float)).copy()
    if grid["psi_periodic"]:
        a[:, 0] = axes[0][0] + np.mod(a[:, 0] - axes[0][0], 360.0)
    idx, frac = [], []
    for k, ax in enumerate(axes):
        i = np.clip(np.searchsorted(ax, a[:, k], side="right") - 1, 0, len(ax) - 2)
        idx.append(i)
        frac.append(np.clip((a[:, k] - ax[i]) / (ax[i + 1] - ax[i]), 0.0, 1.0))
    out = np.zeros((len(a), 3))
    for corner in range(8):
        bits = [(corner >> k) & 1 for k in range(3)]
        weight = np.prod([f if b else 1.0 - f for f, b in zip(frac, bits)], axis=0)
        out += weight[:, None] * d[idx[0] + bits[0], idx[1] + bits[1], idx[2] + bits[2]]
    return np.asarray(nominal_mm, dtype=float) + out


def export_grid(model, ops: ModelOps, progress=None) -> dict:
    """Commands of the full model on a psi/theta/phi grid over the workspace, with the sampled
    largest orientation error of the full model commanded by the interpolated grid (searched as
    the geometric form's, :func:`search_deviation`); ``progress(step)`` as :func:`export_model`'s."""
    ws = model.config.workspace
    axes = [_axis(*r, s) for r, s in zip((ws.psi_deg, ws.theta_deg, ws.phi_deg), GRID_STEP_DEG)]
    P, T, Ph = np.meshgrid(*axes, indexing="ij")
    nodes = np.stack([P.ravel(), T.ravel(), Ph.ravel()], axis=1)
    labels = [f"grid node {k}" for k in range(len(nodes))]
    d = ops.commands(model, np.radians(nodes), labels) - model.kinematics.inverse_poses(np.radians(nodes), labels)
    if progress is not None:
        progress(f"the full model's commands at {len(nodes)} grid nodes")
    grid = {"schema": GRID_SCHEMA, "base_frame": _base_frame(model),
            "psi_deg": axes[0].tolist(), "theta_deg": axes[1].tolist(), "phi_deg": axes[2].tolist(),
            "psi_periodic": bool(ws.psi_deg[1] - ws.psi_deg[0] >= 360.0 - 1e-9),
            "interpolation": "command = nominal Eq. (3) + the correction, trilinear in (psi, theta, phi) deg; psi "
                             "modulo 360 where the axis is a full turn",
            "correction_mm": d.reshape(len(axes[0]), len(axes[1]), len(axes[2]), 3).tolist()}
    found = search_deviation(model, lambda R, ang: grid_commands(grid, np.degrees(ang), model.kinematics.inverse(R)),
                             ops, progress=progress)
    grid.update(deviation_fields(found, "; interpolation included"))
    return grid
