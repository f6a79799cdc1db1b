"""The controller side of a model: target orientations to actuator commands, readings to poses.

Both act on a :class:`~psu_opt.manipulator.ManipulatorModel`:

- the nominal model (no errors): commands from the closed-form inverse position, Eq. (3), and
  poses from the Newton forward position;
- a calibrated model: the exact erroneous chain with the identified errors. Its commands come from
  an exact solve: the actuator values d and passive joints z with closure(z, d, eps) = 0 and the
  platform at the target, a Newton solve seeded by the nominal inverse. Orientation means the
  frame fitted to the datum targets (docs/interfaces.md), so identified target offsets, which tilt that
  frame by a fixed rotation, are compensated too.

Commands and readings are held to the config's stroke and joint limits (``limits``) by
:func:`limit_breaches`, at the nominal geometry at the pose (as ``plan`` holds its candidates):
``compensate`` refuses the rows that break one (:func:`refuse_outside_limits`), ``predict`` gives
notice of them.
"""

from __future__ import annotations


import numpy as np

from psu_opt.numerics import CLOSURE_TOL
from psu_opt.exceptions import OptionError, UnreachablePose, raise_first_bad_row
from psu_opt.mechanisms import mechanism_of, nominal_kinematics
from psu_opt.mechanisms.interface import NominalKinematics, PoseFrames
from psu_opt.rotation import numeric
from psu_opt.manipulator import ManipulatorModel


def nominal_commands(kin: NominalKinematics, poses: np.ndarray,
                     labels: list[str] | None = None) -> tuple[PoseFrames, np.ndarray]:
    """(the target poses with their frames, nominal actuator values (N, a), for the 3-PSU&S Eq. 3);
    refuses unreachable and near-singular targets."""
    frames = kin.pose_frames(poses)
    d = kin.inverse_poses(frames, labels)
    check_conditioning(kin, frames, poses, labels)
    return frames, d


#: A command whose forward solution misses its target by more than this (deg, and mm where poses
#: have a position) is on another branch.
ROUND_TRIP_DEG, ROUND_TRIP_MM = 1e-6, 1e-6


def commands(model: ManipulatorModel, poses: np.ndarray, labels: list[str] | None = None,
             allow_outside_workspace: bool = False) -> np.ndarray:
    """(N, k) target poses (the mechanism's, internal units) -> (N, a) actuator commands in mm that
    make ``model`` reach them.

    Targets outside the configured workspace are refused unless ``allow_outside_workspace``; every
    command is checked by a forward round trip, and one whose forward solution is another
    assembly branch (predict(compensate(T)) != T) is an error, never an output.
    """
    poses = np.atleast_2d(np.asarray(poses, dtype=float))
    kin = model.kinematics
    if not allow_outside_workspace:
        ws = model.config.workspace

        def outside(k: int, name: str) -> str:
            return (f"{name} ({kin.pose_text(poses[k])}) is outside the configured workspace ({ws.describe()}); "
                    "{allow_outside_workspace} lifts this")

        raise_first_bad_row(ws.outside(poses), labels, outside, "more outside",
                            error=lambda text, k, name: OptionError(text, ("allow_outside_workspace",)))
    target, d = _commands(model, poses, labels)
    if mechanism_of(model.config).has_position:
        R_reached, p_reached = predict_frames(model, d, labels)
        miss_mm = np.linalg.norm(p_reached - target.p, axis=1)
    else:
        R_reached, miss_mm = predict_rotations(model, d, labels), np.zeros(len(d))
    miss = np.degrees(numeric.geodesic_angle(target.R, R_reached))

    def branch(k: int, name: str) -> str:
        far = f"{miss[k]:.3g} deg" + (f" and {miss_mm[k]:.3g} mm" if miss_mm[k] else "")
        return (f"{name} ({kin.pose_text(poses[k])}): the command reaches another "
                f"assembly branch ({far} away from the target); no command is written for it")

    raise_first_bad_row(~((miss < ROUND_TRIP_DEG) & (miss_mm < ROUND_TRIP_MM)), labels, branch,
                        error=_unreachable(poses))
    return d


def _commands(model: ManipulatorModel, poses: np.ndarray, labels: list[str] | None) -> tuple[PoseFrames, np.ndarray]:
    """(the target poses with their frames, the commands (N, a))."""
    kin = model.kinematics
    target, d0 = nominal_commands(kin, poses, labels)
    if model.is_nominal:
        return target, d0
    mech = mechanism_of(model.config)
    # The target is the frame fitted to the targets; the platform frame is it turned back by the
    # model's frame offset R_off R_F (and, with a position, moved back by the fitted frame's origin
    # offset c_off: the fitted frame is (R_P R_off, O' + R_P c_off)).
    R_platform = target.R @ model.frame_offset.T
    if mech.has_position:
        p_platform = target.p - R_platform @ model.measurement.offset_origin(model.eps)
    else:
        p_platform = mech.platform_origin(model.config.geometry, R_platform)
    chain = model.chain
    z0 = chain.joints_from_poses(PoseFrames(mech.poses_of(R_platform, p_platform), R_platform, p_platform))
    d, res = chain.exact_inverse(R_platform, d0, z0, model.eps)

    def unreachable(k: int, name: str) -> str:
        return (f"{name} ({kin.pose_text(poses[k])}): the calibrated model cannot "
                f"reach this orientation (residual {res[k]:.3g})")

    raise_first_bad_row(~(res < CLOSURE_TOL), labels, unreachable, error=_unreachable(poses))
    return target, d


def _unreachable(poses: np.ndarray):
    """The :class:`UnreachablePose` of row k of ``poses``, for :func:`raise_first_bad_row`."""
    return lambda text, k, name: UnreachablePose(text, name, k, poses[k])


def predict_rotations(model: ManipulatorModel, d_mm: np.ndarray, labels: list[str] | None = None) -> np.ndarray:
    """(N, 3) actuator readings -> (N, 3, 3) orientation of the fitted target frame."""
    if model.is_nominal:
        return model.kinematics.forward(d_mm, labels)
    return model.measurement.fitted_rotation(d_mm, model.eps, labels=labels) @ model.measured_frame


def predict_frames(model: ManipulatorModel, d_mm: np.ndarray,
                   labels: list[str] | None = None) -> tuple[np.ndarray, np.ndarray | None]:
    """(N, a) actuator readings -> the fitted target frame: (R (N, 3, 3), its origin p (N, 3) mm),
    p only where the mechanism's poses have a position (None otherwise: the 3-PSU&S's follows from R)."""
    mech = mechanism_of(model.config)
    if not mech.has_position:
        return predict_rotations(model, d_mm, labels), None
    if model.is_nominal:
        nominal = model.kinematics.forward_poses(d_mm, labels)
        return nominal.R, nominal.p
    measurement = model.measurement
    pts = measurement.predict(d_mm, model.eps, labels=labels)[0]
    R_fit = measurement.frame_of_readings(pts, model.eps)
    return R_fit @ model.measured_frame, measurement.origin_of_readings(pts, R_fit, model.eps)


def predict_poses(model: ManipulatorModel, d_mm: np.ndarray, labels: list[str] | None = None) -> np.ndarray:
    """(N, a) actuator readings -> (N, k) predicted poses in the mechanism's pose columns and units
    (for the 3-PSU&S psi in [0, 360), theta, phi in [-180, 180) deg)."""
    mech = mechanism_of(model.config)
    return mech.poses_to_output(mech.poses_of(*predict_frames(model, d_mm, labels)))


def check_conditioning(kin: NominalKinematics, frames: PoseFrames, poses: np.ndarray, labels: list[str] | None) -> None:
    """Raise :class:`InputError` naming the first pose whose Jx condition exceeds the mechanism's
    ``max_condition`` (``frames``: the poses with their frames)."""
    cond = kin.condition_number_poses(frames)
    max_condition = kin.max_condition

    def singular(k: int, name: str) -> str:
        return (f"{name} ({kin.pose_text(poses[k])}) is near a singular "
                f"configuration (cond(Jx) = {cond[k]:.3g} > {max_condition:.0e})")

    raise_first_bad_row(~(cond < max_condition), labels, singular)


def limit_breaches(config, poses: np.ndarray, d_mm: np.ndarray) -> dict[str, np.ndarray]:
    """Which rows break each of the config's stroke and joint limits: (N,) bool per limit that some row
    breaks, by its key in the config's ``limits`` (``stroke_mm``, ``u_joint_deg.radial``, ...; the
    mechanism's :meth:`~psu_opt.mechanisms.interface.Mechanism.limit_checks`), for actuator values
    ``d_mm`` (N, a) at poses (N, k) (the mechanism's, internal units), with the nominal geometry's
    joint angles there. Empty where every row keeps every limit, or the config sets none."""
    if not config.limits.any() or not len(d_mm):
        return {}
    frames = nominal_kinematics(config).pose_frames(np.atleast_2d(np.asarray(poses, dtype=float)))
    checks = mechanism_of(config).limit_checks(config, frames, np.atleast_2d(np.asarray(d_mm, dtype=float)))
    return {key: ~keeps for key, keeps in checks.items() if not keeps.all()}


#: With ``compensate --allow-outside-limits``, the commands CSV's last column: the limits (their keys
#: in the config's ``limits``, ``;``-separated) each row's command breaks, empty where it keeps them all.
OUTSIDE_LIMITS_COLUMN = "outside_limits"
#: Rows named in a limits message, per limit; the rest are counted.
LIMIT_ROWS_NAMED = 3


def limit_text(config, key: str) -> str:
    """``limits.stroke_mm [300, 480] mm``: a limit of the config by its key (dotted where nested), with
    its value as the config's ``limits`` section reloads it (one range where every actuator has the same)."""
    value = mechanism_of(config).limits_to_dict(config)
    for part in key.split("."):
        value = value.get(part) if isinstance(value, dict) else None
    if isinstance(value, list) and value and isinstance(value[0], list) and all(v == value[0] for v in value):
        value = value[0]
    if value is None:
        return f"limits.{key}"
    unit = next((u for u in ("mm", "deg") if key.split(".")[0].endswith("_" + u)), "")
    return f"limits.{key} {_numbers_text(value)}" + (f" {unit}" if unit else "")


def _numbers_text(value) -> str:
    """A number or (nested) list of numbers as ``[300, 480]``."""
    if isinstance(value, list):
        return f"[{', '.join(_numbers_text(v) for v in value)}]"
    return f"{value:g}" if isinstance(value, (int, float)) else str(value)


def breaches_text(config, breaches: dict[str, np.ndarray], labels: list[str] | None) -> str:
    """One clause per broken limit: ``limits.stroke_mm [300, 480] mm at 28 (a, b, c and 25 more)``,
    joined by ``; `` (``labels``: the rows' names; ``row k`` without)."""
    parts = []
    for key, bad in breaches.items():
        rows = np.flatnonzero(bad)
        names = [labels[k] if labels is not None else f"row {k}" for k in rows[:LIMIT_ROWS_NAMED]]
        more = f" and {rows.size - len(names)} more" if rows.size > len(names) else ""
        parts.append(f"{limit_text(config, key)} at {rows.size} ({', '.join(names)}{more})")
    return "; ".join(parts)


def outside_any(breaches: dict[str, np.ndarray], n: int) -> np.ndarray:
    """(n,) whether a row breaks any of ``breaches``' limits."""
    out = np.zeros(n, dtype=bool)
    for bad in breaches.values():
        out |= bad
    return out


def refuse_outside_limits(config, poses: np.ndarray, d_mm: np.ndarray, labels: list[str] | None,
                          allow_outside_limits: bool = False) -> dict[str, np.ndarray]:
    """:func:`limit_breaches` of commands ``d_mm`` for target ``poses``; unless ``allow_outside_limits``, an
    :class:`OptionError` naming the rows that break a limit, and which, where any does."""
    breaches = limit_breaches(config, poses, d_mm)
    if breaches and not allow_outside_limits:
        n = int(outside_any(breaches, len(d_mm)).sum())
        raise OptionError(f"the commands of {n} of {len(d_mm)} targets are outside the configured limits: "
                          f"{breaches_text(config, breaches, labels)}; no command is written "
                          "({allow_outside_limits} writes them)", ("allow_outside_limits",))
    return breaches
