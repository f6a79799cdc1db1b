"""``psu-opt compensate``: actuator commands that reach target poses."""

from __future__ import annotations

import numpy as np

from psu_opt.cli._common import _unless_interrupted


def _cmd_compensate(args) -> None:
    from psu_opt.compensation import OUTSIDE_LIMITS_COLUMN, breaches_text, commands, outside_any, refuse_outside_limits
    from psu_opt.io import check_outputs, read_table, write_csv_atomic
    from psu_opt.manipulator import load_model
    from psu_opt.mechanisms import mechanism_of

    check_outputs({"MODEL": args.model, "TARGETS": args.targets}, {"--out": args.out})
    model = load_model(args.model)
    mech = mechanism_of(model.config)
    table = read_table(args.targets, numeric=mech.pose_columns)
    targets = table.matrix(mech.pose_columns)
    poses = mech.poses_from_output(targets)
    labels = table.row_labels()
    d = commands(model, poses, labels, allow_outside_workspace=args.allow_outside_workspace)
    # Refused by row, before anything is written, unless --allow-outside-limits.
    breaches = refuse_outside_limits(model.config, poses, d, labels, args.allow_outside_limits)
    columns, extra = tuple(mech.pose_columns) + tuple(mech.actuator_columns), np.zeros((len(d), 0))
    if args.predicted_error:
        from psu_opt.accuracy import PREDICTED_COLUMNS, predicted_accuracy

        # The model file's parameter covariance propagated to each command's pose (psu_opt.accuracy).
        acc = predicted_accuracy(model, d_mm=d)
        parts = [acc.orientation_deg] + ([acc.position_mm] if acc.position_mm is not None else [])
        columns, extra = columns + PREDICTED_COLUMNS[:len(parts)], np.stack(parts, axis=1)
    rows = [tuple(a) + tuple(x) + tuple(e) for a, x, e in zip(targets, d, extra)]
    if args.allow_outside_limits:
        # The limits each row breaks (their keys in the config's limits), empty where it keeps them all.
        columns += (OUTSIDE_LIMITS_COLUMN,)
        rows = [r + (";".join(key for key, bad in breaches.items() if bad[k]),) for k, r in enumerate(rows)]
    _unless_interrupted(args)
    write_csv_atomic(args.out, columns, rows)
    if breaches:
        print(f"NOTICE: the commands of {int(outside_any(breaches, len(d)).sum())} of {len(d)} targets are outside "
              f"the configured limits: {breaches_text(model.config, breaches, labels)}; written as asked "
              f"(--allow-outside-limits), each marked in the {OUTSIDE_LIMITS_COLUMN} column")
    if not model.is_nominal:
        delta = np.abs(d - model.kinematics.inverse_poses(poses, labels))
        k = np.unravel_index(int(np.argmax(delta)), delta.shape)
        print(f"corrections to the nominal commands ({mech.nominal_inverse_name}): up to {delta.max():.4g} mm ({mech.actuator_columns[k[1]]}, "
              f"{labels[k[0]]}), {np.sqrt(np.mean(delta ** 2)):.4g} mm RMS")
    print(f"wrote {len(rows)} commands to {args.out} ({model.describe()})")



def add_parser(sub) -> None:
    c = sub.add_parser("compensate", help="actuator commands that reach target poses")
    c.add_argument("model", help="calibrated model (YAML) or a plain config for the nominal model")
    c.add_argument("targets", help="CSV with the mechanism's pose columns (3-PSU&S: psi_deg,theta_deg,phi_deg; "
                                   "hexapod: px_mm,py_mm,pz_mm,rx_deg,ry_deg,rz_deg)")
    c.add_argument("--out", required=True, help="commands CSV: the target columns, then the actuator values "
                                                "d1_mm,...")
    c.add_argument("--allow-outside-workspace", action="store_true",
                   help="accept targets outside the configured workspace (each command is still checked by a "
                        "forward round trip, so no command of another assembly branch is written)")
    c.add_argument("--allow-outside-limits", action="store_true",
                   help="write commands beyond the config's stroke or joint limits (limits: stroke_mm, the joint "
                        "angles) instead of refusing them; a notice counts them, and a last column "
                        "outside_limits names the limits each row breaks (empty where it keeps them all)")
    c.add_argument("--predicted-error", action="store_true",
                   help="add each command's predicted 1-sigma error from the model's parameter covariance: "
                        "predicted_orientation_error_deg (and predicted_position_error_mm on the hexapod)")
    c.set_defaults(func=_cmd_compensate)

