"""``psu-opt validate``: check a model against new measurements it was not fitted on."""

from __future__ import annotations

from psu_opt.cli._common import _progress, _unless_interrupted, _wrote_report
from psu_opt.exceptions import FitRefused, InputError
from psu_opt.setup_records import REGISTRATION_ESTIMATES


def _cmd_validate(args) -> None:
    from psu_opt.config import load_config
    from psu_opt.io import check_outputs
    from psu_opt.measurement import read_station_files
    from psu_opt.manipulator import load_model
    from psu_opt.validation import VALIDATE_STEPS, validate

    data = list(args.data)
    check_outputs({"MODEL": args.model, **{("DATA" if len(data) == 1 else f"DATA {p}"): p for p in data},
                   "--registration": args.registration}, {}, {"--report": args.report})
    model = load_model(args.model)
    meas = read_station_files(data, model.config)
    args.data = data[0] if len(data) == 1 else meas.source
    if getattr(meas, "pose_station", None) is not None:
        if len(meas.stations) == 1 and (args.registration or args.estimate_registration):
            # One named station (a file from import --station, say) with its registration given or
            # estimated here: one station's data, whatever the model knows of that name.
            meas = meas.at_station(meas.stations[0])
        else:
            return _validate_stations(args, model, meas)
    station = load_config(args.registration).tracker.registration if args.registration else None
    with _progress(len(VALIDATE_STEPS), "validating", args.quiet) as step:
        val = validate(model, meas, args.estimate_registration or "model", station, station_source=args.registration,
                       progress=step)
    for line in validation_lines(val, model.describe(), verbose=args.verbose):
        print(line)
    from psu_opt.accuracy import accuracy_check

    # The model file's predicted accuracy at these poses beside the measured error, less the readings' noise.
    accuracy = accuracy_check(model, meas, val)
    for line in accuracy.lines() if accuracy is not None else []:
        print(line)
    if args.report:
        from psu_opt.experiments.validation_report import VALIDATION_REPORT_STEPS, write_validation_report

        _unless_interrupted(args)
        with _progress(len(VALIDATION_REPORT_STEPS), "writing the report", args.quiet) as step:
            write_validation_report(args.report, val, model, model_file=args.model, data_file=args.data,
                                    registration_from=args.registration,
                                    estimate_registration=args.estimate_registration, accuracy=accuracy,
                                    progress=step)
        print(_wrote_report(args.report))
    if args.strict and val.warnings:
        raise FitRefused(f"{args.data}: {len(val.warnings)} warning(s) under --strict (listed above)", 4)


def _validate_stations(args, model, meas) -> None:
    """``validate`` of data from named stations: each station through the model's registration of
    it, then the residuals by station."""
    from psu_opt.validation import VALIDATE_STEPS, station_table, validate_by_station

    if args.registration or args.estimate_registration:
        raise InputError(f"{args.data}: --registration and --estimate-registration are for one station's data; these "
                         f"have stations {', '.join(meas.stations)} (give one station's file, without a station column)")
    with _progress(len(VALIDATE_STEPS) * len(meas.stations), "validating", args.quiet) as step:
        vals = validate_by_station(model, meas, progress=step)
    warnings = []
    from psu_opt.accuracy import accuracy_check

    for name, val in vals:
        print(f"station {name}:")
        at = model.at_station(name) if model.stations else model
        for line in validation_lines(val, at.describe(), verbose=args.verbose):
            print("  " + line)
        # The model file's predicted accuracy at this station's poses beside the measured error.
        accuracy = accuracy_check(at, meas.at_station(name), val)
        for line in accuracy.lines() if accuracy is not None else []:
            print("  " + line)
        warnings += val.warnings
    unit = vals[0][1].unit
    print("residuals by station: " + "; ".join(
        f"{n}: {p} poses, {k} readings, RMS {r:.4g} {unit}, chi2/dof {c:.3g}, orientation error RMS {g:.4g} deg"
        for n, p, k, r, c, g in station_table(vals)))
    if args.report:
        from psu_opt.experiments.validation_report import write_station_validation_report

        _unless_interrupted(args)
        with _progress(len(vals) + 1, "writing the report", args.quiet) as step:
            write_station_validation_report(args.report, vals, model, model_file=args.model, data_file=args.data,
                                            progress=step)
        print(_wrote_report(args.report))
    if args.strict and warnings:
        raise FitRefused(f"{args.data}: {len(warnings)} warning(s) under --strict (listed above)", 4)


def validation_lines(val, what: str, verbose: bool = False) -> list[str]:
    """What ``validate`` prints: the data, the before/after figures, the noise check, the verdict."""
    import numpy as np

    from psu_opt.identification.records import readings_of
    from psu_opt.mechanisms import MECHANISMS
    from psu_opt.validation import rule_text

    from psu_opt.exceptions import flag

    registration, warnings = val.spelled(flag)
    a, b = val.after, val.before
    (b_max, _), (a_max, _) = b.table(val.defined), a.table(val.defined)
    out = [f"{val.source}: {len(val.pose_ids)} poses of {readings_of(val.kind)}, {what}",
           f"tracker registration: {registration or val.registration}",
           f"orientation error, measured against predicted: max {b.geodesic_max_deg:.4g} deg with the nominal "
           f"model, {a.geodesic_max_deg:.4g} deg with this one (RMS {b.geodesic_rms_deg:.4g} and {a.geodesic_rms_deg:.4g})"]
    if a.position_mm is not None and b.position_mm is not None:
        out.append(f"position error of O', measured against predicted: max {b.position_mm.max():.4g} mm with the "
                   f"nominal model, {a.position_mm.max():.4g} mm with this one (RMS "
                   f"{np.sqrt(np.mean(b.position_mm ** 2)):.4g} and {np.sqrt(np.mean(a.position_mm ** 2)):.4g})")
    rules = rule_text(MECHANISMS[val.mechanism], val.defined, plain=True)
    for unit in dict.fromkeys(a.units):
        cols = [j for j, u in enumerate(a.units) if u == unit]
        out.append(f"  max |{'|, |'.join(a.names[j] for j in cols)}|: before {', '.join(f'{b_max[j]:.4g}' for j in cols)}; "
                   f"after {', '.join(f'{a_max[j]:.4g}' for j in cols)} {unit}" + (f"; {rules}" if rules else ""))
    out += [f"residual RMS {val.rms:.4g} {val.unit} per reading against sigma {val.sigma:.3g} {val.unit} per "
           f"coordinate (chi2/dof {val.chi2_per_dof:.3g})"]
    shown = val.rejected if verbose else val.rejected[:10]
    if val.rejected:
        out.append(f"gross, left out of the figures: {len(val.rejected)} reading(s)")
        out += [f"  {w}: {s:.1f} sigma" for w, s in shown]
        if len(shown) < len(val.rejected):
            out.append(f"  ... {len(val.rejected) - len(shown)} more (-v lists them)")
    out += [f"WARNING: {w}" for w in warnings]
    return out



def add_parser(sub) -> None:
    v = sub.add_parser("validate", help="check a model against new measurements it was not fitted on")
    v.add_argument("model", help="calibrated model (YAML) or a plain config for the nominal model")
    v.add_argument("data", nargs="+", help="measurement CSV (target readings or orientation-only rows); several files "
                   "of target readings, each without a station column one tracker station")
    v.add_argument("--report", default=None, help="directory for report.md, report.html, a PNG and results.json")
    v.add_argument("--registration", default=None,
                   help="config whose tracker registration these data were taken with (from psu-opt register)")
    v.add_argument("--estimate-registration", choices=tuple(e for e in REGISTRATION_ESTIMATES if e != "fixed"), default=None,
                   help="estimate this station's registration from the data, the model's errors held")
    v.add_argument("--strict", action="store_true", help="exit 4 when the check has warnings")
    v.set_defaults(func=_cmd_validate)

