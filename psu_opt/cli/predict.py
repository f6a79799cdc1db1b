"""``psu-opt predict``: the pose the model predicts for actuator readings."""

from __future__ import annotations

import numpy as np

from psu_opt.cli._common import _unless_interrupted


def _cmd_predict(args) -> None:
    from psu_opt.compensation import OUTSIDE_LIMITS_COLUMN, predict_poses
    from psu_opt.io import check_outputs, read_table, write_csv_atomic
    from psu_opt.manipulator import load_model
    from psu_opt.mechanisms import mechanism_of

    check_outputs({"MODEL": args.model, "JOINTS": args.joints}, {"--out": args.out})
    model = load_model(args.model)
    mech = mechanism_of(model.config)
    table = read_table(args.joints, numeric=mech.actuator_columns,
                       optional=mech.pose_columns + (OUTSIDE_LIMITS_COLUMN,))
    d = table.matrix(mech.actuator_columns)
    labels = table.row_labels()
    poses = predict_poses(model, d, labels)
    rows = [tuple(x) + tuple(a) for x, a in zip(d, poses)]
    _unless_interrupted(args)
    write_csv_atomic(args.out, mech.actuator_columns + mech.pose_columns, rows)

    out = np.flatnonzero(model.config.workspace.outside(mech.poses_from_output(poses)))
    if out.size:
        print(f"NOTICE: {out.size} of {len(rows)} predicted poses lie outside the configured workspace, where the "
              f"assembly branch is less certain (first: {labels[int(out[0])]})")
    from psu_opt.compensation import breaches_text, limit_breaches, outside_any

    breaches = limit_breaches(model.config, mech.poses_from_output(poses), d)
    if breaches:
        print(f"NOTICE: {int(outside_any(breaches, len(d)).sum())} of {len(rows)} actuator readings are outside the "
              f"configured limits (at the predicted poses): {breaches_text(model.config, breaches, labels)}")
    if not model.is_nominal:
        from psu_opt.compensation import predict_frames
        from psu_opt.rotation import numeric
        from psu_opt.manipulator import ManipulatorModel

        (R_nom, p_nom), (R, p) = predict_frames(ManipulatorModel.nominal(model.config), d, labels), predict_frames(
            model, d, labels)
        diff = np.degrees(numeric.geodesic_angle(R_nom, R))
        print(f"against the nominal model's prediction: up to {diff.max():.4g} deg ({labels[int(np.argmax(diff))]}), "
              f"{np.sqrt(np.mean(diff ** 2)):.4g} deg RMS"
              + ("" if p is None else _position_text(np.linalg.norm(p - p_nom, axis=1), labels, "O'")))
    print(f"wrote {len(rows)} predicted poses to {args.out} ({model.describe()})")



def _position_text(dist: np.ndarray, labels: list[str], point: str) -> str:
    """``; the position of O' up to ... mm (row), ... mm RMS`` for a prediction's position differences."""
    return (f"; the position of {point} up to {dist.max():.4g} mm ({labels[int(np.argmax(dist))]}), "
            f"{np.sqrt(np.mean(dist ** 2)):.4g} mm RMS")


def add_parser(sub) -> None:
    r = sub.add_parser("predict", help="pose the model predicts for actuator readings")
    r.add_argument("model", help="calibrated model (YAML) or a plain config for the nominal model")
    r.add_argument("joints", help="CSV with the actuator values d1_mm,... of the model's mechanism (a commands "
                                  "CSV works too)")
    r.add_argument("--out", required=True, help="poses CSV: the actuator values, then the mechanism's pose "
                                                "columns (3-PSU&S: psi_deg,theta_deg,phi_deg; hexapod: "
                                                "px_mm,py_mm,pz_mm,rx_deg,ry_deg,rz_deg)")
    r.set_defaults(func=_cmd_predict)

