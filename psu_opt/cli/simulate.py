"""``psu-opt simulate``: synthetic measurements from the exact erroneous chain."""

from __future__ import annotations

import numpy as np

from psu_opt.cli._common import _read_poses, _unless_interrupted, integer
from psu_opt.exceptions import InputError


def _cmd_simulate(args) -> None:
    from psu_opt.config import checked_noise_std_mm, load_config
    from psu_opt.catalog import check_simulated, load_errors
    from psu_opt.mechanisms import build_catalog, mechanism_of, nominal_kinematics
    from psu_opt.io import check_outputs
    from psu_opt.measurement import simulate, write_measurements

    check_outputs({"CONFIG": args.config, "POSES": args.poses, "--errors": args.errors}, {"--out": args.out})
    if args.noise_mm is not None and args.noise_mm != 0:
        # 0 is noise-free data; any other sigma is held to the config's own range.
        checked_noise_std_mm(args.noise_mm, "simulate", "--noise-mm")
    config = load_config(args.config)
    cat = build_catalog(config)
    errors = load_errors(args.errors, cat)
    check_simulated(errors, args.kind, f"{args.errors}: errors")
    mech = mechanism_of(config)
    if args.kind not in mech.measurement_kinds:
        raise InputError(f"--kind {args.kind}: the {mech.title} takes {', '.join(mech.measurement_kinds)} data only"
                         + (f": {mech.measurement_reason}" if mech.measurement_reason else ""))
    table = _read_poses(args.poses, mech)
    labels = table.row_labels()
    if mech.actuator_columns[0] in table.columns:
        d = table.matrix(mech.actuator_columns)
    else:
        d = nominal_kinematics(config).inverse_poses(mech.poses_from_output(table.matrix(mech.pose_columns)), labels)
    rng = np.random.default_rng(args.seed)
    eps = cat.vector(errors)
    station = args.station
    if station is not None:
        config, eps = _at_station(config, eps, station, args.kind)
    meas = simulate(config, d, eps, rng, kind=args.kind, noise_std_mm=args.noise_mm,
                    source=str(args.poses), labels=labels)
    meas = _leave_out_hidden(meas, _planned_sight(args.poses, config, len(d)), args.poses)
    if station is not None:
        import dataclasses

        meas = dataclasses.replace(meas, stations=(station,), pose_station=np.zeros(meas.n_poses, dtype=int))
    _unless_interrupted(args)
    write_measurements(args.out, meas, config.tracker.target_names)
    from psu_opt.identification.records import readings_of

    print(f"wrote {meas.n_readings} {readings_of(args.kind)} at {meas.n_poses} poses to {args.out} "
          f"(seed {args.seed}, {len(errors)} given errors)")


def _planned_sight(poses_path, config, n_rows: int) -> np.ndarray | None:
    """(N, T) which targets the tracker sees at each row of a planned poses file, as its POSES.json
    sidecar (``plan``'s certificate) records them (``kept_targets_seen`` for the kept rows, listed
    first, then ``targets_seen``); None where the file has no sidecar, or the sidecar no such record."""
    import json
    from pathlib import Path

    from psu_opt.cli.plan import plan_sidecar_path
    from psu_opt.io import read_text

    sidecar = plan_sidecar_path(str(poses_path))
    if not Path(sidecar).is_file():
        return None
    try:
        record = json.loads(read_text(sidecar))
    except json.JSONDecodeError as exc:
        raise InputError(f"{sidecar}: the plan certificate beside {poses_path} is not JSON ({exc.msg}, line {exc.lineno})")
    if not isinstance(record, dict) or record.get("schema") != "psu_opt.plan/1":
        raise InputError(f"{sidecar}: beside {poses_path} but not a plan certificate (schema psu_opt.plan/1); "
                         "move it away to simulate every target")
    seen, kept = record.get("targets_seen"), record.get("kept_targets_seen")
    if seen is None:
        return None
    n_kept = int(record.get("kept_poses") or 0)
    rows = (kept if kept is not None else [list(config.tracker.target_names)] * n_kept) + list(seen)
    if len(rows) != n_rows:
        raise InputError(f"{sidecar}: the plan lists the targets seen at {len(rows)} poses, {poses_path} has "
                         f"{n_rows} rows; plan again, or move the sidecar away to simulate every target")
    names = config.tracker.target_names
    out = np.zeros((n_rows, len(names)), dtype=bool)
    for k, row in enumerate(rows):
        for t in row:
            if t not in names:
                raise InputError(f"{sidecar}: targets_seen of pose {k + 1}: unknown target {t!r} (the config has: "
                                 f"{', '.join(names)})")
            out[k, names.index(t)] = True
    return out


def _leave_out_hidden(meas, seen: np.ndarray | None, poses_path):
    """``meas`` without the target readings the plan's line of sight hides (``seen``, from
    :func:`_planned_sight`), said in one line; as it is where nothing is hidden."""
    if seen is None or seen.all():
        return meas
    points = meas.kind_spec.target_readings(meas)
    hidden = ~seen
    if points is None:
        print(f"notice: the plan beside {poses_path} hides {int(hidden.sum())} target readings from the tracker; "
              "these data have no target readings to leave out, so every pose is written as fitted to all targets")
        return meas
    lines = points.reading_lines[hidden[points.reading_pose, points.reading_target]]
    out = meas.without_lines(lines)
    gone = meas.n_poses - out.n_poses
    print(f"left out {len(lines)} target readings the plan's line of sight hides (targets_seen in the "
          f"POSES.json beside {poses_path}), at {int(hidden.any(axis=1).sum())} poses"
          + (f"; {gone} poses with no target in sight are left out whole" if gone else ""))
    return out


def _at_station(config, eps, station: str, kind: str):
    """The config and errors as read from ``station``: another station's registration
    (``tracker.stations``) in place of the base station's, whose correction ``reg_*`` does not
    apply there; the base station (``tracker.base_station``, or any name not in
    ``tracker.stations`` when that is unset) reads through ``tracker.registration``."""
    import dataclasses

    from psu_opt.catalog import REGISTRATION_NAMES
    from psu_opt.mechanisms import build_catalog

    if not station.strip() or station != station.strip() or not station.isprintable() or "," in station:
        # The measurements reader refuses an empty station cell; tracker.stations a name with a comma.
        raise InputError(f"--station: expected a station name (printable text without commas, no leading or "
                         f"trailing spaces), got {station!r}")
    if kind != "points":
        raise InputError(f"--station {station}: --kind {kind}: a station column is taken for target readings only")
    tracker = config.tracker
    reg = tracker.station_registration(station)
    if reg is None:
        if tracker.base_station is not None and station != tracker.base_station:
            raise InputError(f"--station {station}: not a station of {config.source} (tracker.base_station is "
                             f"{tracker.base_station}; tracker.stations has: {', '.join(n for n, _ in tracker.stations) or 'none'})")
        return config, eps
    cat = build_catalog(config)
    eps = eps.copy()
    eps[[cat.index[n] for n in REGISTRATION_NAMES]] = 0.0
    return dataclasses.replace(config, tracker=dataclasses.replace(
        tracker, registration_rotation=reg.rotation, registration_translation_mm=reg.translation_mm)), eps


def add_parser(sub) -> None:
    s = sub.add_parser("simulate", help="synthetic measurements from the exact erroneous chain")
    s.add_argument("config", help="config YAML")
    s.add_argument("poses", help="poses CSV: the actuator values d1_mm,... of the config's mechanism (pose columns "
                                  "optional) or its pose columns (3-PSU&S: psi_deg,theta_deg,phi_deg; hexapod: "
                                  "px_mm,py_mm,pz_mm,rx_deg,ry_deg,rz_deg); a planned poses file's POSES.json "
                                  "sidecar, where there is one, leaves out the target readings the plan's line of "
                                  "sight hides")
    s.add_argument("--errors", required=True, help="errors YAML: errors: {catalog name: value}")
    s.add_argument("--out", required=True, help="measurement CSV to write")
    s.add_argument("--seed", type=integer("a non-negative integer"), default=0,
                   help="seed of the noise generator (default 0)")
    s.add_argument("--noise-mm", type=float, default=None, help="target noise sigma (default: the config's)")
    s.add_argument("--kind", choices=("points", "orientation", "mixed"), default="points",
                   help="target readings, orientation-only rows fitted to the noisy targets, or both on the same "
                        "rows (mixed, Eq. 35); the hexapod takes target readings only")
    s.add_argument("--station", default=None,
                   help="read through this tracker station's registration (tracker.stations.NAME; the base station's "
                        "is tracker.registration) and write it in a station column")
    s.set_defaults(func=_cmd_simulate)

