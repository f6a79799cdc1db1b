"""``psu-opt register``: best-fit tracker registration from readings of base reference points.

Only the registration's ``rotation`` and ``translation_mm`` are written (``tracker.registration``,
or ``tracker.stations.NAME`` with ``--station``), spliced into the config's own text
(:mod:`psu_opt.yaml_splice`): every other line stays as it was, comments included. ``--in-place``
reads and rewrites the config under its lock (:mod:`psu_opt.config_rewrite`). Readings that fit no
rigid motion of the base points (:func:`psu_opt.registration.readings_misfit`), and a fit turned
more than 90 degrees from the registration it replaces, are refused before anything is written.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

from psu_opt.cli._common import _unless_interrupted

#: The largest rotation (deg) from the registration a fit replaces that is taken without
#: ``--allow-large-rotation``.
MAX_TURN_DEG = 90.0

#: Readings' spread over the base points' that a wrong unit gives, and the unit's name.
_UNITS = ((1e-3, "metres"), (1e-2, "decimetres"), (0.1, "centimetres"), (1 / 25.4, "inches"), (1 / 304.8, "feet"),
          (1e3, "micrometres"))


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


def _explained(e, factor: float) -> str:
    import math

    better = f"{factor:.2g} times better"
    if e.cause == "units":
        unit = next((u for f, u in _UNITS if abs(math.log(e.scale / f)) < 0.03), None)
        return (f"the readings' spread is {e.scale:.3g} of the base points' (scaled, they fit {better}): "
                + (f"readings in {unit}? give them in mm" if unit else "readings in another unit? give them in mm"))
    if e.cause == "mirror":
        return f"the points fit a mirror image {better}: a tracker axis flipped, or a left-handed frame?"
    if e.cause == "swapped":
        return f"{e.points[0]} and {e.points[1]} fit {better} swapped: are their names swapped?"
    return (f"without {e.points[0]} the others fit {better}: a wrong reading of {e.points[0]}, or wrong base "
            "coordinates?")


def _misfit_message(m, readings: str, noise_std_mm: float) -> str:
    said = (f"{readings}: the readings fit the base points to an RMS of {m.rms_mm:.3g} mm against {noise_std_mm:g} mm "
            f"noise (chi2/dof {m.chi2_per_dof:.3g})")
    if not m.explanations:
        return (f"{said}, far beyond it: are these readings of tracker.base_points_mm, in mm, and did the base stay "
                "where it was surveyed? (nothing was written)")
    best = m.explanations[0]
    text = f"{said}; {_explained(best, m.rms_mm / max(best.rms_mm, 1e-300))}"
    also = [e for e in m.explanations[1:] if e.rms_mm <= 2 * best.rms_mm and e.cause != "outlier"]
    if also:  # a symmetric set of base points: a swap is a mirror image too
        text += f"; or {_explained(also[0], m.rms_mm / max(also[0].rms_mm, 1e-300))}"
    return text + (" (nothing was written)" if m.refused else "")


def _turn_message(readings: str, angle_deg: float, what: str) -> str:
    return (f"{readings}: the fit turns the registration by {angle_deg:.1f} deg from {what} (more than "
            f"{MAX_TURN_DEG:g}): base points swapped or mirrored? Where the base points are symmetric or lie in one "
            "plane, a swap or a mirror image fits as well as the truth turned half round: add a base point that "
            "breaks the symmetry (off their plane). If the tracker did turn so (a first registration from a "
            "placeholder), give --allow-large-rotation (nothing was written)")


@dataclass(frozen=True)
class _Registered:
    """What one run of register computed from one reading of the config."""

    text: str
    fit: object
    old: object
    what: str
    path: tuple[str, ...]
    names: tuple[str, ...]
    noise_std_mm: float
    estimate: str


def _registered(args, text: str) -> _Registered:
    """The config's ``text`` with the fitted registration spliced in; refusals before anything is written."""
    from psu_opt.config import load_config
    from psu_opt.exceptions import InputError
    from psu_opt.io import load_yaml
    from psu_opt.registration import fit_registration, read_base_point_readings, readings_misfit, registration_move
    from psu_opt.yaml_splice import set_entries

    station_old = None if args.station is None else _station_before(load_yaml(args.config), args.station,
                                                                     args.config)
    config = load_config(args.config)
    old, what = config.tracker.registration, "tracker.registration"
    path = ("tracker", "registration")
    reference = old  # the rotation a fit more than 90 deg from is refused; None: a new station, none
    if args.station is not None:
        path = ("tracker", "stations", args.station)
        if station_old is not None:
            old, what = station_old, f"tracker.stations.{args.station}"
            reference = station_old
        else:
            what, reference = f"tracker.registration ({args.station} had no registration)", None
    names, base, readings = read_base_point_readings(args.readings, config)
    noise = config.tracker.noise_std_mm
    fit = fit_registration(base, readings, noise, names, str(args.readings),
                           f"{args.config}: tracker.base_points_mm ({', '.join(names)})")
    misfit = readings_misfit(fit, base, readings, noise)
    if misfit is not None and misfit.refused:
        raise InputError(_misfit_message(misfit, str(args.readings), noise))
    if misfit is not None:  # one point off: a real set-up may have a nest surveyed worse than the others
        logging.getLogger(__name__).warning("%s", _misfit_message(misfit, str(args.readings), noise))
    if reference is not None and not args.allow_large_rotation:
        angle = registration_move(fit, reference).angle_deg
        if angle > MAX_TURN_DEG:
            raise InputError(_turn_message(str(args.readings), angle, what.split(" (")[0] + "'s"))
    reg = fit.registration
    new_text = set_entries(text, path, {"rotation": [list(r) for r in reg.rotation],
                                        "translation_mm": list(reg.translation_mm)}, str(args.config))
    return _Registered(new_text, fit, old, what, path, names, noise, config.tracker.registration_estimate)


def _cmd_register(args) -> None:
    from psu_opt.config_rewrite import locked_rewrite, utf8_text
    from psu_opt.exceptions import InputError
    from psu_opt.io import MAX_YAML_BYTES, check_outputs, read_bytes, same_file, write_text_atomic
    from psu_opt.registration import fit_lines, move_line, registration_move

    if args.in_place:
        if same_file(args.config, args.readings):
            raise InputError(f"{args.config}: --in-place is the same file as the READINGS input ({args.readings}); "
                             "writing it would replace the input, so nothing was written")
        with locked_rewrite(args.config) as rewrite:  # read, fitted and written under the config's lock
            done = _registered(args, rewrite.text)
            _unless_interrupted(args)
            rewrite.write(done.text)
        out_path = args.config
    else:
        out_path = args.out
        check_outputs({"CONFIG": args.config, "READINGS": args.readings}, {"--out": out_path})
        # The file's own characters (load_config read it as UTF-8): line endings and a byte-order mark stay.
        done = _registered(args, utf8_text(str(args.config), read_bytes(args.config, MAX_YAML_BYTES)))
        _unless_interrupted(args)
        write_text_atomic(out_path, done.text)
    for line in fit_lines(done.fit, done.noise_std_mm):
        print(line)
    print(move_line(registration_move(done.fit, done.old), done.what))
    kept = f"; estimate: {done.estimate}" if args.station is None else ""
    print(f"wrote {out_path} ({'.'.join(done.path)} from {len(done.names)} base points{kept}; every other line as "
          "it was)")


def add_parser(sub) -> None:
    g = sub.add_parser("register", help="best-fit tracker registration from readings of base reference points")
    g.add_argument("config", help="config YAML with tracker.base_points_mm (base-frame coordinates)")
    g.add_argument("readings", help="CSV point,x_mm,y_mm,z_mm of those points in the tracker frame")
    where = g.add_mutually_exclusive_group(required=True)
    where.add_argument("--out", help="config YAML to write: CONFIG with only the registration's rotation and "
                       "translation_mm rewritten, every other line (comments included) as it was")
    where.add_argument("--in-place", action="store_true",
                       help="rewrite CONFIG itself (atomically, under a lock beside it; through a symbolic link "
                            "to its target, its mode kept) instead of writing --out")
    g.add_argument("--station", metavar="NAME",
                   help="write the fit to tracker.stations.NAME (another tracker station) instead of "
                        "tracker.registration; NAME may not be tracker.base_station")
    g.add_argument("--allow-large-rotation", action="store_true",
                   help=f"take a fit turned more than {MAX_TURN_DEG:g} deg from the registration it replaces "
                        "(refused by default: swapped or mirrored base points fit so); for a first registration "
                        "from a placeholder")
    g.set_defaults(func=_cmd_register)
