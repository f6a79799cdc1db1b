"""The controller-side model: target orientations to actuator commands, readings to poses.

A *manipulator* is what ``compensate`` and ``predict`` act on:

- a plain config gives the nominal model: commands from the closed-form inverse position, Eq. (3);
- a calibrated model file gives the exact erroneous chain with the identified errors. Its commands
  come from an exact solve: the actuator values d and passive joints z with closure(z, d, eps) = 0
  and the platform at the target, a Newton solve seeded by the nominal inverse. Orientation means
  the frame fitted to the datum targets (INTERFACES.md), so identified target offsets, which tilt
  that frame by a fixed rotation, are compensated too.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path

import casadi as cs
import numpy as np

from psu_opt.config import Config, config_from_dict, load_yaml
from psu_opt.errors.catalog import build_catalog
from psu_opt.errors.chain import CLOSURE_TOL, ErrorChain, error_chain
from psu_opt.exceptions import InputError
from psu_opt.kinematics import nominal_model
from psu_opt.kinematics.rotation import angles_deg_for_output, angles_from_matrix_np, matrix_from_r9, vee_rotation_error
from psu_opt.measurement import measurement_model

#: Poses whose scaled Jx condition number exceeds this are refused as near-singular. Over the
#: paper's workspace it stays in 3..14 and reaches about 50 at phi = -5 deg; it passes 1e3 only
#: close to the torsion singularity (phi = 0 at zero tilt, moving with the tilt).
MAX_CONDITION = 1e3


class _Manipulator:
    """What both manipulators share: the nominal model of the config, target checks, angle output.

    Each subclass gives ``commands`` and ``predict_rotations``.
    """

    config: Config

    @property
    def kinematics(self):
        return nominal_model(self.config.geometry, self.config.workspace)

    def _nominal_commands(self, angles_rad: np.ndarray, labels: list[str] | None) -> tuple[np.ndarray, np.ndarray]:
        """(target rotations, Eq. 3 slider values); refuses unreachable and near-singular targets."""
        kin = self.kinematics
        R = kin.rotations(angles_rad)
        d = kin.inverse(R, labels)
        check_conditioning(kin, R, angles_rad, labels)
        return R, d

    def predict_angles_deg(self, d_mm: np.ndarray, labels: list[str] | None = None) -> np.ndarray:
        """(N, 3) slider readings -> (N, 3) angles in deg (psi in [0, 360), phi in [-180, 180))."""
        return angles_deg_for_output(angles_from_matrix_np(self.predict_rotations(d_mm, labels)))


@dataclass(frozen=True)
class NominalManipulator(_Manipulator):
    """The nominal model of a config: Eq. (3) for commands, Newton forward position for poses."""

    config: Config

    def describe(self) -> str:
        return f"nominal model of {self.config.source}"

    def commands(self, angles_rad: np.ndarray, labels: list[str] | None = None) -> np.ndarray:
        """(N, 3) target angles in rad -> (N, 3) slider commands in mm; refuses bad targets."""
        return self._nominal_commands(angles_rad, labels)[1]

    def predict_rotations(self, d_mm: np.ndarray, labels: list[str] | None = None) -> np.ndarray:
        return self.kinematics.forward(d_mm, labels)


@dataclass(frozen=True)
class CalibratedManipulator(_Manipulator):
    """The exact chain of ``config`` with identified ``errors`` ((name, value in catalog units))."""

    config: Config
    errors: tuple[tuple[str, float], ...]
    source: str = "<memory>"

    def describe(self) -> str:
        return f"calibrated model {self.source} ({len(self.errors)} identified errors)"

    @functools.cached_property
    def eps(self) -> np.ndarray:
        """Full catalog vector, internal units (the same arithmetic in memory and after reload)."""
        return build_catalog(self.config).vector(dict(self.errors), where=f"{self.source}: errors")

    @functools.cached_property
    def measured_frame(self) -> np.ndarray:
        """R_F of the frame_* entries: the measured frame is the fitted target frame times R_F."""
        return measurement_model(self.config).frame_rotation(self.eps)

    @functools.cached_property
    def frame_offset(self) -> np.ndarray:
        """R_off R_F: the measured orientation is R_P R_off R_F (identity without offsets).

        R_off is the fixed tilt that identified target offsets give the fitted frame.
        """
        return measurement_model(self.config).offset_tilt(self.eps) @ self.measured_frame

    def commands(self, angles_rad: np.ndarray, labels: list[str] | None = None) -> np.ndarray:
        """(N, 3) target angles in rad -> (N, 3) actuator commands (mm) of the calibrated chain."""
        R_target, d0 = self._nominal_commands(angles_rad, labels)
        R_platform = R_target @ self.frame_offset.T
        chain = error_chain(self.config)
        z0 = chain.nominal_joints(R_platform)
        d, res = compensation_solve(chain, R_platform, d0, z0, self.eps)
        bad = np.flatnonzero(~(res < CLOSURE_TOL))
        if bad.size:
            k = int(bad[0])
            a = np.degrees(angles_rad[k])
            name = labels[k] if labels is not None else f"pose {k}"
            raise InputError(f"{name} (psi={a[0]:.4f}, theta={a[1]:.4f}, phi={a[2]:.4f} deg): the calibrated "
                             f"model cannot reach this orientation (residual {res[k]:.3g})"
                             + (f"; {bad.size - 1} more" if bad.size > 1 else ""))
        return d

    def predict_rotations(self, d_mm: np.ndarray, labels: list[str] | None = None) -> np.ndarray:
        """(N, 3, 3) orientation of the fitted target frame for actuator readings."""
        return measurement_model(self.config).fitted_rotation(d_mm, self.eps, labels=labels) @ self.measured_frame


@functools.lru_cache(maxsize=8)
def _compensation_function(chain: ErrorChain) -> cs.Function:
    """Newton solve of closure(z, d, eps) = 0 with the platform at R: (R, d0, z0, eps) -> (d, res)."""
    w = cs.SX.sym("w", 21)
    r9 = cs.SX.sym("R", 9)
    eps = cs.SX.sym("eps", chain.n)
    z, d = w[:18], w[18:]
    R_P, _ = chain.platform(z, eps)
    g = cs.vertcat(chain.residual(z, d, eps), vee_rotation_error(matrix_from_r9(r9), matrix_from_r9(R_P)))
    G = cs.Function("compensation_residual", [w, cs.vertcat(r9, eps)], [g])
    solver = cs.rootfinder("compensation_newton", "newton", G,
                           {"abstol": 1e-13, "abstolStep": 1e-15, "max_iter": 40, "error_on_fail": False})
    d0, z0 = cs.MX.sym("d0", 3), cs.MX.sym("z0", 18)
    R_m, eps_m = cs.MX.sym("R", 9), cs.MX.sym("eps", chain.n)
    sol = solver(cs.vertcat(z0, d0), cs.vertcat(R_m, eps_m))
    res = cs.norm_inf(G(sol, cs.vertcat(R_m, eps_m)))
    f = cs.Function("compensated_inverse", [R_m, d0, z0, eps_m], [sol[18:], res],
                    ["R_rowmajor", "d0_mm", "z0", "eps"], ["d_mm", "residual"])
    assert not f.has_free()
    return f


def compensation_solve(chain: ErrorChain, R_platform: np.ndarray, d0: np.ndarray, z0: np.ndarray,
                       eps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Batched exact inverse: (N, 3, 3) platform rotations -> ((N, 3) d_mm, (N,) residual)."""
    n = len(d0)
    f = chain.mapped(_compensation_function(chain), n)
    E = np.broadcast_to(np.asarray(eps, dtype=float), (n, chain.n))
    d, res = f(np.asarray(R_platform).reshape(n, 9).T, np.asarray(d0).T, np.asarray(z0).T, E.T)
    return np.asarray(d).T, np.asarray(res).ravel()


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
    """A calibrated model file (``psu-opt calibrate``), or a plain config meaning the nominal model."""
    data = load_yaml(path)
    if isinstance(data, dict) and "psu_opt_model" in data:
        from psu_opt.identification.model_file import manipulator_from_dict

        return manipulator_from_dict(data, str(path))
    if isinstance(data, dict) and "geometry" in data:
        return NominalManipulator(config_from_dict(data, source=str(path)))
    raise InputError(f"{path}: neither a calibrated model (no 'psu_opt_model' key) nor a config (no 'geometry' section)")
