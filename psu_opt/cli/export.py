"""``psu-opt export``: the calibrated effective geometry a controller runs."""

from __future__ import annotations

import numpy as np

from psu_opt.cli._common import _progress, _unless_interrupted
from psu_opt.exceptions import InputError
from psu_opt.setup_records import EXPORT_FORMATS


def _cmd_export(args) -> None:
    from psu_opt.export import build_export
    from psu_opt.io import check_outputs, write_text_atomic
    from psu_opt.manipulator import load_model
    from psu_opt.mechanisms import mechanism_of

    check_outputs({"MODEL": args.model}, {"--out": args.out})
    if not (args.max_deviation_deg > 0 and np.isfinite(args.max_deviation_deg)):
        raise InputError(f"--max-deviation-deg: expected a positive number, got {args.max_deviation_deg}")
    model = load_model(args.model)
    mech = mechanism_of(model.config)
    # How many steps depends on the model (the polishes the deviation search makes): a count, not a bar.
    with _progress(None, "exporting", args.quiet) as step:
        export = build_export(model, grid=args.format == "grid", progress=step)
    _unless_interrupted(args)
    write_text_atomic(args.out, export.text("yaml" if args.format == "yaml" else "json"))
    dev = export.max_deviation_deg
    what = "grid of command corrections" if args.format == "grid" else "effective geometry"
    mm = export.document.get("max_deviation_mm")
    at = export.deviation_at
    where = "; ".join((f"{unit} " if len(at) > 1 else "") + "at " + ", ".join(f"{k} {v:.4g}" for k, v in pose.items())
                      for unit, pose in at.items())
    print(f"{what} of {model.describe()}: largest deviation from the full model {dev:.3g} deg"
          + ("" if mm is None else f" and {mm:.3g} mm") + f" (sampled over {export.sample_poses} workspace poses)"
          + " and the workspace box's boundary, polished locally above round-off: a sampled maximum, not a bound, "
          + where)
    if dev > args.max_deviation_deg:
        print(f"WARNING: that exceeds --max-deviation-deg {args.max_deviation_deg:g}"
              + (": the grid is too coarse for it; use compensate's commands where that matters" if args.format == "grid"
                 else f": {mech.export_limitation}"))
    print(f"wrote {args.out} ({export.schema}, {args.format})")



def add_parser(sub) -> None:
    x = sub.add_parser("export", help="the calibrated effective geometry a controller runs (3-PSU&S: generalised "
                                      "Eq. 3; hexapod: joint centres and leg zeros)")
    x.add_argument("model", help="calibrated model (YAML) or a plain config for the nominal model")
    x.add_argument("--out", required=True, help="export file to write")
    x.add_argument("--format", choices=EXPORT_FORMATS, default="json",
                   help="json or yaml: the effective geometry; grid (3-PSU&S only): commands on a "
                        "psi/theta/phi grid (JSON)")
    x.add_argument("--max-deviation-deg", type=float, default=2e-3,
                   help="warn when the export deviates from the full model by more than this (default 2e-3)")
    x.set_defaults(func=_cmd_export)

