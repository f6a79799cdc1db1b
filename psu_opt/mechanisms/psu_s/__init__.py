"""The paper's 3-PSU&S rotational parallel manipulator: three PSU limbs and a central S limb.

The package holds everything the framework knows about this machine (docs/mechanisms.md walks
through it as the worked example of a mechanism):

- :mod:`.setup`: the geometry (Table 3), the tilt-and-torsion workspace and the set-up limits, as
  records and as config sections;
- :mod:`.kinematics`: the nominal inverse (Eq. 3) and forward position, the screw-theory
  Jacobians (Eq. 8-9) and the singularity measure;
- :mod:`.chain`: the exact erroneous chain, the virtual prototype (Eq. 10-17);
- :mod:`.catalog`: the geometric error entries and the paper's subsets;
- :mod:`.screw_model`: the linear screw-theory error model (Eq. 18-24);
- :mod:`.limits`: stroke, joint-angle and line-of-sight limits;
- :mod:`.workspace`: the seeded uniform sample of the workspace.
"""

from __future__ import annotations

import numpy as np

from psu_opt.mechanisms.interface import CoordinateRule, Mechanism, PoseFrames
from psu_opt.rotation import angle_errors_deg, angles_deg_for_output, numeric
from psu_opt.mechanisms.psu_s import catalog, chain, export, kinematics, limits, screw_model, setup, workspace


class PsuS(Mechanism):
    """The 3-PSU&S through the mechanism interface."""

    name = "psu_s"
    nominal_inverse_name = "Eq. 3"
    export_limitation = ("the form of Eq. (3) cannot represent some identified errors (offset joint axes); "
                         "--format grid carries them, or use compensate's commands")
    #: The unscaled K SDP, with which its published plans were made (issue 26 keeps them byte for byte;
    #: its K certificate is as weak there as the hexapod's was: ~10% at 150 candidates).
    k_design_whitened = False
    title = "3-PSU&S"
    pose_columns = ("psi_deg", "theta_deg", "phi_deg")
    actuator_columns = ("d1_mm", "d2_mm", "d3_mm")
    actuator_zero_errors = ("dd_1", "dd_2", "dd_3")
    command_columns = ("psi_cmd_deg", "theta_cmd_deg", "phi_cmd_deg")
    measurement_kinds = ("points", "orientation", "mixed")
    catalog = catalog.SPEC
    #: With ``translation``: C4 at its nominal height (dh = 0), so the registration's z takes up the
    #: S joint's height; with ``full`` also the first limb's rail, tangential position (dy01_1) and
    #: direction (da01_1, db01_1), which fix the base frame's yaw and tilt.
    default_parameters = "full"
    #: The base side: each rail's frame 1 on the base (dx01, dy01, da01, db01) and C4's height (dh).
    base_side_transforms = ("01",)

    def gauge(self, config):
        return {"fixed": (), "translation": ("dh",), "full": ("dh", "dy01_1", "da01_1", "db01_1")}
    setup_keys = (frozenset({"geometry", "workspace_deg"}), frozenset({"limits"}))

    def read_setup(self, reader, top, target_names):
        return {"geometry": setup.read_geometry(reader, top["geometry"]),
                "workspace": setup.read_workspace(reader, top["workspace_deg"]),
                "limits": (setup.read_limits(reader, top["limits"], target_names)
                           if top.get("limits") is not None else setup.SetupLimits())}

    def setup_to_dict(self, config):
        out = setup.setup_to_dict(config.geometry, config.workspace)
        if config.limits.any():
            out["limits"] = setup.limits_to_dict(config.limits, config.tracker.target_names)
        return out

    has_position = False
    pose_symbols = ("ψ", "θ", "φ")
    error_names = ("dpsi", "dtheta", "dphi")
    error_symbols = ("Δψ", "Δθ", "Δφ")
    error_units = ("deg", "deg", "deg")

    @property
    def coordinate_rules(self):
        """dpsi only at a tilt of PSI_MIN_TILT_DEG or more: below it psi and phi turn about nearly the
        same axis and only their sum is well defined."""
        return {"dpsi": CoordinateRule(f"θ ≥ {PSI_MIN_TILT_DEG:g}°", f"with a tilt theta of at least {PSI_MIN_TILT_DEG:g} deg",
                                       f"with a tilt θ of at least {PSI_MIN_TILT_DEG:g}°", "below it psi is ill-defined")}

    def pose_view(self, workspace):
        """The paper's Fig. 8: tilt direction ψ around, tilt θ outwards, coloured by torsion φ."""
        return {"columns": self.pose_columns, "symbols": self.pose_symbols, "units": ("deg",) * 3,
                "layout": "polar", "radius_max": workspace.theta_deg[1]}

    def poses_to_output(self, poses):
        return angles_deg_for_output(np.asarray(poses, dtype=float))

    def poses_from_output(self, values):
        return np.radians(np.asarray(values, dtype=float))

    def frames_of(self, kin, poses):
        if isinstance(poses, PoseFrames):
            return poses.R, poses.p
        R = kin.rotations(poses)
        return R, kinematics.platform_origin(kin.geometry, R)

    def poses_of(self, R, p_mm):
        return numeric.angles_from_matrix(np.asarray(R, dtype=float))

    def coordinate_errors(self, R_target, p_target, R_reached, p_reached):
        return angle_errors_deg(R_target, R_reached)

    def coordinate_defined(self, poses):
        poses = np.atleast_2d(np.asarray(poses, dtype=float))
        out = np.ones(poses.shape, dtype=bool)
        out[:, 0] = np.degrees(poses[:, 1]) >= PSI_MIN_TILT_DEG
        return out

    def sample_poses(self, workspace, n, rng, margin_deg=0.0) -> np.ndarray:
        return workspace_sample(workspace, n, rng, margin_deg)

    def kinematics(self, geometry, workspace=None):
        return kinematics.kinematics_for(geometry, workspace)

    def chain(self, config):
        return chain.chain_of(config)

    def linear_model(self, chain_):
        return screw_model.linear_model(chain_)

    def platform_origin(self, geometry, R):
        return kinematics.platform_origin(geometry, R)

    def limits_to_dict(self, config):
        return setup.limits_to_dict(config.limits, config.tracker.target_names)

    def export(self, model, grid, ops, progress=None):
        document = export.export_grid(model, ops, progress) if grid else export.export_model(model, ops, progress)
        return document, export.CHECK_POSES

    def within_limits(self, config, frames, d_mm):
        return limits.within_limits(config, frames.R, d_mm)

    def limit_checks(self, config, frames, d_mm):
        return limits.limit_checks(config, frames.R, d_mm)

    def visible_targets(self, config, frames):
        return limits.visible_targets(config, frames.R)


workspace_sample = workspace.uniform_workspace_angles
#: Below this tilt, psi and phi are nearly the same rotation (only psi + phi is well defined), so
#: a psi error says nothing there; reports and plots show dpsi only at tilts of at least this.
PSI_MIN_TILT_DEG = 5.0

#: The one instance, registered in :mod:`psu_opt.mechanisms`.
PSU_S = PsuS()
