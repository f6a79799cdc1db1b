"""The 6-UPS Gough-Stewart platform (hexapod): six legs of variable length between base joints B_i
(U joints) and platform joints P_i (S joints).

The package holds everything the framework knows about this machine, in the layout of the
3-PSU&S's (docs/mechanisms.md):

- :mod:`.setup`: the geometry (joint centres, optional joint axes), the 6-D workspace box and the
  set-up limits, as records and as config sections;
- :mod:`.kinematics`: the closed-form inverse, the Newton forward position, the leg Jacobian and
  its condition number;
- :mod:`.chain`: the exact erroneous chain (the six leg-length equations with every error);
- :mod:`.catalog`: dB, dP, dl (the classic 42 parameters) and the optional encoder scales dk;
- :mod:`.screw_model`: the first-order error model;
- :mod:`.limits`: stroke, joint-cone and line-of-sight limits;
- :mod:`.workspace`: the seeded uniform sample of the workspace;
- :mod:`.export`: the controller export (``psu_opt.export.gough_stewart/1``).

A pose is (px, py, pz, rx, ry, rz), mm and rad inside (the pose columns: mm and deg), with
R = Rz(rz) Ry(ry) Rx(rx). Where the interface passes rotations R (N, 3, 3) as the pose (the
3-PSU&S's pose is its orientation), this package's methods take poses (N, 6), or R with ``p_mm``.
"""

from __future__ import annotations

import numpy as np

from psu_opt.mechanisms.gough_stewart import catalog, chain, export, kinematics, limits, screw_model, setup, workspace
from psu_opt.mechanisms.gough_stewart.kinematics import as_poses, frames_from_poses, poses_from_frames
from psu_opt.mechanisms.interface import CoordinateRule, Mechanism, PoseFrames
from psu_opt.rotation import wrap_deg


class GoughStewart(Mechanism):
    """The 6-UPS Gough-Stewart hexapod through the mechanism interface."""

    name = "gough_stewart"
    title = "Gough–Stewart hexapod"
    nominal_inverse_name = "the closed-form leg lengths"
    export_limitation = ("the geometric export is exact for this model, so a deviation this large is a failed "
                         "check: use compensate's commands and report it")
    pose_columns = setup.POSE_KEYS
    actuator_columns = tuple(f"d{i}_mm" for i in range(1, setup.N_LEGS + 1))
    actuator_zero_errors = tuple(f"dl{i}" for i in range(1, setup.N_LEGS + 1))
    command_columns = ("px_cmd_mm", "py_cmd_mm", "pz_cmd_mm", "rx_cmd_deg", "ry_cmd_deg", "rz_cmd_deg")
    measurement_kinds = ("points",)
    measurement_reason = ("a hexapod pose has a position as well as an orientation, which an orientation alone "
                          "does not determine, and orientation readings beside target readings (mixed) are not "
                          "supported for this mechanism; use target readings")
    catalog = catalog.SPEC
    #: The classic model (dB, dP, dl and the target offsets); the encoder scales dk are ``full``'s.
    default_parameters = "standard"
    #: The base side: the base joints' centres (dB).
    base_side_transforms = ("B",)

    def gauge(self, config):
        """Base joint 1 (and, with ``full``, three components of two more joints) at the nominal place,
        chosen from the geometry: :func:`.catalog.gauge`."""
        return catalog.gauge(config.geometry)

    def null_families(self, config, names):
        """The rigid motions of the platform frame's definition (dP_i = a + w x P_i with
        dT_j = a + w x T_j: the targets define the platform frame), and of the base joints
        (dB_i = a + w x B_i, which the registration's change absorbs where it is estimated)."""
        return catalog.null_families(config.geometry, config.tracker.targets_array(), config.tracker.target_names,
                                     names)

    setup_keys = (frozenset({"geometry", "workspace"}), frozenset({"limits"}))

    def read_setup(self, reader, top, target_names):
        g = setup.read_geometry(reader, top["geometry"])
        w = setup.read_workspace(reader, top["workspace"])
        lim = (setup.read_limits(reader, top["limits"], target_names) if top.get("limits") is not None
               else setup.SetupLimits())
        kin = kinematics.kinematics_for(g, w)
        setup.check_workspace(reader, g, w, lim, kin.frames, kin.condition_number)
        return {"geometry": g, "workspace": w, "limits": lim}

    def setup_to_dict(self, config):
        out = setup.setup_to_dict(config.geometry, config.workspace)
        if config.limits.any():
            out["limits"] = setup.limits_to_dict(config.limits, config.tracker.target_names)
        return out

    has_position = True
    pose_symbols = ("px", "py", "pz", "rx", "ry", "rz")
    error_names = ("dpx", "dpy", "dpz", "drx", "dry", "drz")
    error_symbols = ("Δpx", "Δpy", "Δpz", "Δrx", "Δry", "Δrz")
    error_units = ("mm", "mm", "mm", "deg", "deg", "deg")
    #: Every coordinate's error means something at every pose: the workspace keeps ry at least 5 deg
    #: from +/-90 (setup refuses it otherwise), where rx and rz would turn about the same axis.
    coordinate_rules: dict[str, CoordinateRule] = {}

    def poses_to_output(self, poses):
        x = np.array(np.atleast_2d(np.asarray(poses, dtype=float)))
        x[:, 3:] = np.degrees(x[:, 3:])
        return x

    def poses_from_output(self, values):
        x = np.array(np.atleast_2d(np.asarray(values, dtype=float)))
        x[:, 3:] = np.radians(x[:, 3:])
        return x

    def frames_of(self, kin, poses):
        """The pose is the frame itself (p, and R = Rz Ry Rx): the nominal kinematics ``kin`` is not needed
        (a :class:`PoseFrames` gives its own)."""
        if isinstance(poses, PoseFrames):
            return poses.R, poses.p
        return frames_from_poses(poses)

    def poses_of(self, R, p_mm):
        return poses_from_frames(R, p_mm)

    def coordinate_errors(self, R_target, p_target, R_reached, p_reached):
        target = self.poses_to_output(poses_from_frames(R_target, p_target))
        reached = self.poses_to_output(poses_from_frames(R_reached, p_reached))
        out = reached - target
        out[:, 3:] = wrap_deg(out[:, 3:])
        return out

    def coordinate_defined(self, poses):
        return np.ones(np.atleast_2d(np.asarray(poses)).shape, dtype=bool)

    def pose_view(self, workspace):
        """The ``pairs`` layout: px against py coloured by pz, and rx against ry coloured by rz."""
        return {"columns": self.pose_columns, "symbols": self.pose_symbols, "units": ("mm",) * 3 + ("deg",) * 3,
                "layout": "pairs", "pairs": ((0, 1, 2), (3, 4, 5))}

    def sample_poses(self, workspace, n, rng, margin_deg=0.0):
        return workspace_sample(workspace, n, rng, margin_deg)

    def kinematics(self, geometry, workspace=None):
        return kinematics.kinematics_for(geometry, workspace)

    def chain(self, config):
        return chain.chain_of(config)

    def linear_model(self, chain_):
        return screw_model.linear_model(chain_)

    def platform_origin(self, geometry, R, p_mm=None):
        """O' of poses (N, 6), or of rotations with ``p_mm``: the pose's own position (a rotation alone
        does not fix it, and is refused)."""
        return as_poses(R, p_mm)[:, :3].copy()

    def limits_to_dict(self, config):
        return setup.limits_to_dict(config.limits, config.tracker.target_names)

    def export(self, model, grid, ops, progress=None):
        """The geometric export, exact for the model: it needs nothing of ``ops`` (it evaluates the
        model's own exact chain)."""
        return export.export(model, grid, progress), export.CHECK_POSES

    def within_limits(self, config, frames, d_mm):
        return limits.within_limits(config, frames.poses, d_mm)

    def limit_checks(self, config, frames, d_mm):
        return limits.limit_checks(config, frames.poses, d_mm)

    def visible_targets(self, config, frames):
        return limits.visible_targets(config, frames.poses)


workspace_sample = workspace.uniform_workspace_poses

#: The one instance, to be registered in :mod:`psu_opt.mechanisms`.
GOUGH_STEWART = GoughStewart()
