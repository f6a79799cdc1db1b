"""``psu-opt import``: a tracker software's own point export (Leica CSV, SpatialAnalyzer ASCII) as a
measurements file for the config's mechanism."""

from __future__ import annotations

from psu_opt.cli._common import _unless_interrupted


def _uncertainties_in_range(export) -> None:
    """Each reading's 1-sigma uncertainty within the config's noise range, as the measurements
    reader holds it (a U(95) of 1e-200 mm would be written as 0.000000000, which it refuses)."""
    from psu_opt.config import NOISE_RANGE_MM
    from psu_opt.exceptions import InputError

    low, high = NOISE_RANGE_MM
    for r in export.readings:
        bad = next((v for v in r.u_mm or () if not low <= v <= high), None)
        if bad is not None:
            raise InputError(f"{export.source}:{r.line}: a reading's 1-sigma uncertainty (from its U(95)) must lie in "
                             f"[{low:g}, {high:g}] mm, got {bad:g} mm")


def _cmd_import(args) -> None:
    from psu_opt.config import load_config
    from psu_opt.io import check_outputs, write_text_atomic
    from psu_opt.mechanisms import mechanism_of
    from psu_opt.tracker_import import import_export, read_actuator_log, read_export

    check_outputs({"CONFIG": args.config, "READINGS": args.readings, "--actuators": args.actuators},
                  {"--out": args.out})
    config = load_config(args.config)
    mech = mechanism_of(config)
    export = read_export(args.readings, args.unit)
    _uncertainties_in_range(export)
    log = read_actuator_log(args.actuators, mech.actuator_columns)
    order = None if args.order is None else [t.strip() for t in args.order.split(",") if t.strip()]
    imported = import_export(export, log, config.tracker.target_names, names=args.names, order=order,
                             station=args.station, skip_unmatched=args.skip_unmatched)
    _unless_interrupted(args)
    write_text_atomic(args.out, imported.text())
    for line in imported.lines:
        print(line)
    print(f"wrote {len(imported.rows)} target readings at {imported.n_poses} poses to {args.out}"
          + (f" (station {args.station})" if args.station is not None else ""))


def add_parser(sub) -> None:
    g = sub.add_parser("import", help="turn a tracker's own point export (Leica CSV, SpatialAnalyzer ASCII) into a "
                                      "measurements file")
    g.add_argument("config", help="config YAML (its mechanism's actuator columns and its targets are checked)")
    g.add_argument("readings", help="the tracker's export: a Leica CSV (X [mm],Y [mm],Z [mm],U(95) X [mm],...) or a "
                                    "SpatialAnalyzer ASCII point export (Collection Group Target X Y Z, Target X Y "
                                    "Z, or name x y z rows without a header); UTF-8, "
                                    "UTF-16 with a byte-order mark, or Windows-1252/Latin-1")
    how = g.add_mutually_exclusive_group(required=True)
    how.add_argument("--names", metavar="REGEX",
                     help="Python regular expression with named groups pose and target, matched against each whole "
                          r"point name, e.g. 'P(?P<pose>\d+)_(?P<target>T\d)' (at most 1000 characters, groups nested "
                          "20 deep, repeat counts of 1000; each name matched within 1 s)")
    how.add_argument("--order", metavar="TARGETS",
                     help="T1,T2,T3: the rows are the poses of --actuators in order, each reading these targets "
                          "in this order (for an export without point names)")
    g.add_argument("--actuators", required=True, metavar="FILE",
                   help="the controller's log: CSV pose,d1_mm,... (the mechanism's actuator columns), joined on "
                        "pose (numeric ids as numbers: 007 is 7)")
    g.add_argument("--out", required=True, metavar="DATA", help="measurements CSV to write")
    g.add_argument("--unit", choices=("mm", "m", "in"), default=None,
                   help="unit of the coordinate columns whose header states none (required then)")
    g.add_argument("--station", metavar="NAME", default=None, help="write a station column with this name")
    g.add_argument("--skip-unmatched", action="store_true",
                   help="with --names: read past points whose name does not match (and say how many)")
    g.set_defaults(func=_cmd_import)
