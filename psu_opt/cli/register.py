"""``psu-opt register``: best-fit tracker registration from readings of base reference points.

Only the registration's ``rotation`` and ``translation_mm`` are written (``tracker.registration``,
or ``tracker.stations.NAME`` with ``--station``), spliced into the config's own text
(:mod:`psu_opt.yaml_splice`): every other line stays as it was, comments included.
"""

from __future__ import annotations

from pathlib import Path

from psu_opt.cli._common import _unless_interrupted


def _station_before(doc, name: str, source: str):
    """The registration ``tracker.stations.NAME`` had (None: none), and a refusal of the base station."""
    from psu_opt.config import registration_from_dict
    from psu_opt.exceptions import InputError

    if not name.strip() or name != name.strip() or not name.isprintable() or "," in name:
        # What tracker.stations reads back (non-empty, no commas), printable as import --station's.
        raise InputError(f"--station: expected a station name (printable text without commas, no leading or "
                         f"trailing spaces), got {name!r}")
    tracker = doc.get("tracker") if isinstance(doc, dict) else None
    tracker = tracker if isinstance(tracker, dict) else {}
    if "base_station" in tracker and str(tracker["base_station"]) == name:
        raise InputError(f"{source}: tracker.base_station: {name} is the base station, whose registration is "
                         "tracker.registration; register it without --station")
    stations = tracker.get("stations")
    if isinstance(stations, dict) and stations.get(name) is not None:
        return registration_from_dict(stations[name], source, f"tracker.stations.{name}")[0]
    return None


def _cmd_register(args) -> None:
    from psu_opt.config import load_config
    from psu_opt.io import check_outputs, load_yaml, write_text_atomic
    from psu_opt.registration import (fit_lines, fit_registration, move_line, read_base_point_readings,
                                      registration_move)
    from psu_opt.yaml_splice import set_entries

    out_path = args.config if args.in_place else args.out
    inputs = {"READINGS": args.readings} if args.in_place else {"CONFIG": args.config, "READINGS": args.readings}
    check_outputs(inputs, {"--in-place" if args.in_place else "--out": out_path})
    station_old = None if args.station is None else _station_before(load_yaml(args.config), args.station,
                                                                     args.config)
    config = load_config(args.config)
    old, what = config.tracker.registration, "tracker.registration"
    path = ("tracker", "registration")
    if args.station is not None:
        path = ("tracker", "stations", args.station)
        if station_old is not None:
            old, what = station_old, f"tracker.stations.{args.station}"
        else:
            what = f"tracker.registration ({args.station} had no registration)"
    names, base, readings = read_base_point_readings(args.readings, config)
    fit = fit_registration(base, readings, config.tracker.noise_std_mm, names, str(args.readings),
                           f"{args.config}: tracker.base_points_mm ({', '.join(names)})")
    # The file's own characters (load_config read it as UTF-8): line endings and a byte-order mark stay.
    text = Path(args.config).read_bytes().decode("utf-8")
    reg = fit.registration
    new_text = set_entries(text, path, {"rotation": [list(r) for r in reg.rotation],
                                        "translation_mm": list(reg.translation_mm)}, str(args.config))
    _unless_interrupted(args)
    write_text_atomic(out_path, new_text)
    for line in fit_lines(fit, config.tracker.noise_std_mm):
        print(line)
    print(move_line(registration_move(fit, old), what))
    block = ".".join(path)
    kept = (f"; estimate: {config.tracker.registration_estimate}" if args.station is None else "")
    print(f"wrote {out_path} ({block} from {len(names)} base points{kept}; every other line as it was)")


def add_parser(sub) -> None:
    g = sub.add_parser("register", help="best-fit tracker registration from readings of base reference points")
    g.add_argument("config", help="config YAML with tracker.base_points_mm (base-frame coordinates)")
    g.add_argument("readings", help="CSV point,x_mm,y_mm,z_mm of those points in the tracker frame")
    where = g.add_mutually_exclusive_group(required=True)
    where.add_argument("--out", help="config YAML to write: CONFIG with only the registration's rotation and "
                       "translation_mm rewritten, every other line (comments included) as it was")
    where.add_argument("--in-place", action="store_true",
                       help="rewrite CONFIG itself (atomically) instead of writing --out")
    g.add_argument("--station", metavar="NAME",
                   help="write the fit to tracker.stations.NAME (another tracker station) instead of "
                        "tracker.registration; NAME may not be tracker.base_station")
    g.set_defaults(func=_cmd_register)
