"""``psu-opt register``: best-fit tracker registration from readings of base reference points."""

from __future__ import annotations

from psu_opt.cli._common import _unless_interrupted


def _cmd_register(args) -> None:
    from psu_opt.config import config_to_dict, load_config
    from psu_opt.io import check_outputs, dump_yaml, write_text_atomic
    from psu_opt.registration import fit_lines, fit_registration, read_base_point_readings, registered_config

    check_outputs({"CONFIG": args.config, "READINGS": args.readings}, {"--out": args.out})
    config = load_config(args.config)
    names, base, readings = read_base_point_readings(args.readings, config)
    fit = fit_registration(base, readings, config.tracker.noise_std_mm, names)
    out = registered_config(config, fit)
    _unless_interrupted(args)
    write_text_atomic(args.out, f"# registration fitted by psu-opt register from {args.readings}\n"
                      + dump_yaml(config_to_dict(out)))
    for line in fit_lines(fit, config.tracker.noise_std_mm):
        print(line)
    print(f"wrote {args.out} (tracker.registration from {len(names)} base points; "
          f"estimate: {out.tracker.registration_estimate})")



def add_parser(sub) -> None:
    g = sub.add_parser("register", help="best-fit tracker registration from readings of base reference points")
    g.add_argument("config", help="config YAML with tracker.base_points_mm (base-frame coordinates)")
    g.add_argument("readings", help="CSV point,x_mm,y_mm,z_mm of those points in the tracker frame")
    g.add_argument("--out", required=True, help="config YAML to write, with the fitted registration")
    g.set_defaults(func=_cmd_register)

