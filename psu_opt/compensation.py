"""The controller-side model: target orientations to actuator commands, readings to poses.

A *manipulator* is what ``compensate`` and ``predict`` act on. A plain config gives the nominal
model, whose commands come from the closed-form inverse position, Eq. (3).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from psu_opt.config import Config, config_from_dict, load_yaml
from psu_opt.exceptions import InputError
from psu_opt.kinematics import nominal_model
from psu_opt.kinematics.rotation import wrap_deg

#: Poses whose scaled Jx condition number exceeds this are refused as near-singular. Over the
#: paper's workspace it stays in 3..14 and reaches about 50 at phi = -5 deg; it passes 1e3 only
#: close to the torsion singularity (phi = 0 at zero tilt, moving with the tilt).
MAX_CONDITION = 1e3


@dataclass(frozen=True)
class NominalManipulator:
    """The nominal model of a config: Eq. (3) for commands, Newton forward position for poses."""

    config: Config

    def describe(self) -> str:
        return f"nominal model of {self.config.source}"

    @property
    def kinematics(self):
        return nominal_model(self.config.geometry, self.config.workspace)

    def commands(self, angles_rad: np.ndarray, labels: list[str] | None = None) -> np.ndarray:
        """(N, 3) target angles in rad -> (N, 3) slider commands in mm; refuses bad targets."""
        kin = self.kinematics
        R = kin.rotations(angles_rad)
        d = kin.inverse(R, labels)
        check_conditioning(kin, R, angles_rad, labels)
        return d

    def predict_angles_deg(self, d_mm: np.ndarray, labels: list[str] | None = None) -> np.ndarray:
        """(N, 3) slider readings -> (N, 3) angles in deg (psi in [0, 360), phi in [-180, 180))."""
        R = self.kinematics.forward(d_mm, labels)
        return angles_deg_for_output(self.kinematics.angles_of(R))


def angles_deg_for_output(angles_rad: np.ndarray) -> np.ndarray:
    out = np.degrees(angles_rad)
    out[:, 0] = wrap_deg(out[:, 0], 0.0)
    out[:, 2] = wrap_deg(out[:, 2], -180.0)
    return out


def check_conditioning(kin, R: np.ndarray, angles_rad: np.ndarray, labels: list[str] | None) -> None:
    """Raise :class:`InputError` naming the first pose whose Jx condition exceeds MAX_CONDITION."""
    cond = kin.condition_number(R)
    bad = np.flatnonzero(~(cond < MAX_CONDITION))
    if bad.size:
        k = int(bad[0])
        a = np.degrees(angles_rad[k])
        name = labels[k] if labels is not None else f"pose {k}"
        raise InputError(f"{name} (psi={a[0]:.4f}, theta={a[1]:.4f}, phi={a[2]:.4f} deg) is near a "
                         f"singular configuration (cond(Jx) = {cond[k]:.3g} > {MAX_CONDITION:.0e})")


def load_manipulator(path: str | Path):
    """A plain config (INTERFACES.md) as MODEL means the nominal model."""
    data = load_yaml(path)
    if isinstance(data, dict) and "geometry" in data:
        return NominalManipulator(config_from_dict(data, source=str(path)))
    raise InputError(f"{path}: not a config (no 'geometry' section)")
