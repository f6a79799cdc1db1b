"""Nominal kinematics of the 3-PSU&S manipulator: rotations, inverse, forward, Jacobians, workspace sample."""

from psu_opt.kinematics.model import NominalModel, nominal_model
from psu_opt.kinematics.rotation import (
    angles_from_matrix_np,
    geodesic_angle_np,
    matrix_from_angles_np,
)
from psu_opt.kinematics.workspace import uniform_workspace_angles

__all__ = [
    "NominalModel",
    "nominal_model",
    "angles_from_matrix_np",
    "geodesic_angle_np",
    "matrix_from_angles_np",
    "uniform_workspace_angles",
]
