"""Validation on held-out poses: how close the commanded platform gets, before and after calibration.

Orientation errors are reported as the geodesic angle (the honest single number) and as
(dpsi, dtheta, dphi) like the paper's Tables 6-7; dpsi is ill-conditioned at small tilt.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from psu_opt.compensation import commands, predict_rotations
from psu_opt.identification import identify
from psu_opt.kinematics import geodesic_angle_np, nominal_model
from psu_opt.kinematics.rotation import angle_errors_deg, angles_deg_for_output, angles_from_matrix_np
from psu_opt.measurement import OrientationMeasurements
from psu_opt.model import ManipulatorModel


@dataclass
class PoseErrors:
    """Per-pose errors: geodesic (N,) and (dpsi, dtheta, dphi) (N, 3), degrees; and the reached
    orientations (N, 3, 3) they were measured from."""

    geodesic_deg: np.ndarray
    angles_deg: np.ndarray
    reached: np.ndarray

    @property
    def geodesic_max_deg(self) -> float:
        return float(self.geodesic_deg.max())

    @property
    def geodesic_rms_deg(self) -> float:
        return float(np.sqrt(np.mean(self.geodesic_deg ** 2)))

    @property
    def max_abs_deg(self) -> np.ndarray:
        """(3,) max |dpsi|, |dtheta|, |dphi|."""
        return np.abs(self.angles_deg).max(axis=0)

    @property
    def rms_deg(self) -> np.ndarray:
        """(3,) RMS of dpsi, dtheta, dphi."""
        return np.sqrt(np.mean(self.angles_deg ** 2, axis=0))

    def summary(self) -> dict:
        """The figures above, for a results file."""
        a = np.abs(self.angles_deg)
        return {"geodesic_max_deg": float(self.geodesic_deg.max()),
                "geodesic_rms_deg": float(np.sqrt(np.mean(self.geodesic_deg ** 2))),
                "max_abs_deg": dict(zip(("dpsi", "dtheta", "dphi"), a.max(axis=0).tolist())),
                "rms_deg": dict(zip(("dpsi", "dtheta", "dphi"), np.sqrt(np.mean(self.angles_deg ** 2, axis=0)).tolist()))}


def pose_errors(R_target: np.ndarray, R_reached: np.ndarray) -> PoseErrors:
    return PoseErrors(np.degrees(geodesic_angle_np(R_target, R_reached)), angle_errors_deg(R_target, R_reached),
                      np.asarray(R_reached))


def held_out_errors(truth: ManipulatorModel, model: ManipulatorModel, angles_rad: np.ndarray,
                    labels: list[str] | None = None) -> tuple[PoseErrors, PoseErrors]:
    """Command each target with ``model``; measure where the ``truth`` manipulator goes.

    Returns the errors of the frame fitted to the targets (what the tracker reports) and of the
    platform frame itself, against the platform orientation the model aimed for (the target turned
    back by the model's frame offset R_off R_F). One command and one exact solve serve both.
    """
    d = commands(model, angles_rad, labels)
    R_target = truth.kinematics.rotations(angles_rad)
    measurement = truth.measurement
    pts, R_platform, _ = measurement.predict(d, truth.eps)
    R_fitted = measurement.frame_of_readings(pts, truth.eps)
    offset = np.eye(3) if model.is_nominal else model.frame_offset
    return pose_errors(R_target, R_fitted), pose_errors(R_target @ offset.T, R_platform)


def measured_errors(truth: ManipulatorModel, model: ManipulatorModel, angles_rad: np.ndarray,
                    labels: list[str] | None = None) -> PoseErrors:
    """Command each target with ``model``; read the ``truth`` manipulator's targets with the tracker,
    and refer the readings to the base frame with the *model's* registration.

    This is what a lab can check from new measurements, and it scores the model in the base frame
    that its own registration and gauge define (the true base frame is not observable when the
    registration is estimated).
    """
    d = commands(model, angles_rad, labels)
    pts, _, _ = truth.measurement.predict(d, truth.eps)
    seen = model.measurement.frame_of_readings(pts, model.eps)
    return pose_errors(model.kinematics.rotations(angles_rad), seen)


def compensation_errors(truth: ManipulatorModel, model: ManipulatorModel, angles_rad: np.ndarray,
                        labels: list[str] | None = None) -> PoseErrors:
    """The fitted-frame errors of :func:`held_out_errors`."""
    return held_out_errors(truth, model, angles_rad, labels)[0]


@dataclass
class CrossValidation:
    """Leave-one-pose-out: each pose predicted by a model fitted to the others, and in-sample."""

    held_out: PoseErrors
    in_sample: PoseErrors
    predicted_deg: np.ndarray
    fits: list


def measured_rotations(config, meas: OrientationMeasurements) -> np.ndarray:
    """(P, 3, 3) measured orientations of orientation-only data."""
    return nominal_model(config.geometry, config.workspace).rotations(np.radians(meas.angles_deg))


def leave_one_out(config, meas: OrientationMeasurements, names, method: str = "iterated") -> CrossValidation:
    """Predict each pose's measured orientation from a model identified on the other poses.

    ``meas`` are orientation-only data; ``names`` the parameter set (a subset name or list).
    The in-sample errors use one model fitted to every pose, for comparison: held-out errors are
    the honest figure of what compensation with such a model would leave.
    """
    if not isinstance(meas, OrientationMeasurements):
        raise ValueError("leave_one_out works on orientation-only data")
    R_meas = measured_rotations(config, meas)
    P = meas.n_poses
    predicted = np.zeros((P, 3, 3))
    fits = []
    for k in range(P):
        train = meas.subset(np.array([j for j in range(P) if j != k]))
        fit = identify(config, train, method, names)
        fits.append(fit)
        predicted[k] = predict_rotations(fit.model, meas.d_mm[k:k + 1])[0]
    full = identify(config, meas, method, names)
    in_pred = predict_rotations(full.model, meas.d_mm)
    return CrossValidation(held_out=pose_errors(R_meas, predicted), in_sample=pose_errors(R_meas, in_pred),
                           predicted_deg=angles_deg_for_output(angles_from_matrix_np(predicted)), fits=[full] + fits)
