"""``psu-opt calibrate``: identify the errors from measurements; write the calibrated model."""

from __future__ import annotations

import dataclasses

from psu_opt.cli._common import _progress, _unless_interrupted, _wrote_report
from psu_opt.exceptions import FitRefused
from psu_opt.setup_records import METHODS


def _cmd_calibrate(args) -> None:
    from psu_opt.config import load_config
    from psu_opt.summaries import calibration_lines
    from psu_opt.identification import identify
    from psu_opt.io import check_outputs, dump_yaml, text_digest, write_text_atomic
    from psu_opt.identification.calibrate import station_lines
    from psu_opt.measurement import read_station_files

    data = list(args.data)
    check_outputs({"CONFIG": args.config, **{("DATA" if len(data) == 1 else f"DATA {p}"): p for p in data}},
                  {"--out": args.out}, {"--report": args.report})
    config = load_config(args.config)
    meas = read_station_files(data, config)
    args.data = data[0] if len(data) == 1 else meas.source
    result = identify(config, meas, method=args.method, reject=not args.keep_all_readings)
    for line in calibration_lines(result, verbose=args.verbose) + station_lines(result):
        print(line)
    # The parameter covariance propagated to the pose over a seeded workspace sample (psu_opt.accuracy);
    # the model file keeps the summary and the covariance, for compensate --predicted-error and validate.
    from psu_opt.accuracy import FIELD, covariance_record, predicted_accuracy, workspace_sample

    sample = workspace_sample(config)
    accuracy = predicted_accuracy(result, sample)
    print(accuracy.line())
    result.model = dataclasses.replace(result.model, record={**result.model.record,
                                                             FIELD: covariance_record(result, accuracy)})
    if result.solver.std_is:
        # The linear method's sigma in the model file is Tikhonov's, not the data alone's.
        print(f"sigma in the model file: {result.solver.std_is}")
    verdict = result.verdict
    if not verdict.converged and not args.accept_unconverged:
        raise FitRefused(f"{args.data}: the fit did not converge ({result.solver.status}); no model written "
                         "(--accept-unconverged writes it anyway, marked as not converged)", 3)
    # The model is renamed into place last, after every other output: a model file on disk means the
    # run finished, and the report it came with names its digest.
    model_text = dump_yaml(result.model.to_dict())  # what ManipulatorModel.save writes
    if args.report:
        from psu_opt.experiments.calibration_report import write_calibration_report

        _unless_interrupted(args)
        # How many steps depends on the data (stations, figures): a count, not a bar.
        with _progress(None, "writing the report", args.quiet) as step:
            write_calibration_report(args.report, result, meas, config_file=args.config, data_file=args.data,
                                     accuracy=(sample, accuracy), progress=step,
                                     model={"file": str(args.out), "sha256": text_digest(model_text)})
    _unless_interrupted(args)
    write_text_atomic(args.out, model_text)
    print(f"wrote calibrated model to {args.out}" + ("" if verdict.converged else " (NOT CONVERGED)"))
    if args.report:
        print(_wrote_report(args.report))
    if args.strict and verdict.warnings:
        raise FitRefused(f"{args.data}: {len(verdict.warnings)} warning(s) under --strict (listed above); "
                         "the model was written", 4)



def add_parser(sub) -> None:
    k = sub.add_parser("calibrate", help="identify the errors from measurements; write the calibrated model")
    k.add_argument("config", help="config YAML (the contract's config format), optionally with an identification "
                   "section")
    k.add_argument("data", nargs="+", help="measurement CSV (target readings or orientation-only rows); several "
                   "files of target readings are one fit, each file without a station column one tracker station")
    k.add_argument("--out", required=True, help="calibrated model YAML")
    k.add_argument("--method", choices=METHODS, default=None,
                   help="identification method (default: the config's, else nonlinear)")
    k.add_argument("--accept-unconverged", action="store_true",
                   help="write the model even if the solve did not converge (it is marked so); else exit 3")
    k.add_argument("--strict", action="store_true", help="exit 4 when the fit has warnings")
    k.add_argument("--keep-all-readings", action="store_true",
                   help="do not reject gross readings (they are still flagged)")
    k.add_argument("--report", default=None,
                   help="directory for report.md, report.html, PNGs and results.json of this calibration")
    k.set_defaults(func=_cmd_calibrate)

