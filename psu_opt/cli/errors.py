"""``psu-opt errors``: list the error catalog."""

from __future__ import annotations


def _cmd_errors(args) -> None:
    from importlib.resources import files

    import numpy as np

    from psu_opt.config import config_from_dict
    from psu_opt.mechanisms import mechanism_of
    from psu_opt.numerics import inactive_errors
    from psu_opt.mechanisms import sample_poses
    from psu_opt.catalog import (DEFAULT_SCALE_DEG, DEFAULT_SCALE_MM, REGISTRATION_NAMES, REGISTRATION_SCALE_DEG, REGISTRATION_SCALE_MM)
    from psu_opt.io import load_yaml
    from psu_opt.manipulator import ManipulatorModel

    path = args.config or (files("psu_opt") / "data" / "paper_3psu_s.yaml")
    cfg = config_from_dict(load_yaml(path), source=str(args.config or "the built-in config"))
    model = ManipulatorModel.nominal(cfg)
    cat = model.catalog
    names = cat.subset(args.subset, where="--subset")
    if args.subset == "full":  # the listing is the whole catalog; "full" as a fit's set leaves reg_* to the config
        names += [n for n in REGISTRATION_NAMES if n not in names]
    frames = model.kinematics.pose_frames(sample_poses(cfg, 60, np.random.default_rng(0)))
    zero = set(inactive_errors(mechanism_of(cfg).linear_model(model.chain).jc_poses(frames), cat.names))
    print(f"{'name':12s} {'symbol':22s} {'unit':4s} {'tolerance':>9s} {'from':7s}  effect on the platform pose")
    for n in names:
        e = cat.entry(n)
        effect = ("measurement side (target readings only)" if n in REGISTRATION_NAMES
                  else "measurement side (orientation data only)" if n.startswith("frame_")
                  else "measurement side" if e.limb == 0 else "none (zero Jc column)" if n in zero else "acts")
        tol = cat.identification_scale(n)
        print(f"{n:12s} {e.symbol:22s} {e.unit:4s} {tol:>9g} {cat.scale_source(n):7s}  {effect}")
    print(f"{len(names)} entries ({args.subset}) for {cfg.source}"
          f"{' (the registration reg_* included)' if args.subset == 'full' else ''}; tolerance from "
          f"{cat.spec.tolerance_source}, "
          "the config's tolerances, or, where neither gives one, the default scale the prior uses "
          f"({DEFAULT_SCALE_MM:g} mm, {DEFAULT_SCALE_DEG:g} deg; registration {REGISTRATION_SCALE_MM:g} mm, "
          f"{REGISTRATION_SCALE_DEG:g} deg)")



def add_parser(sub) -> None:
    z = sub.add_parser("errors", help="list the error catalog")
    z.add_argument("--subset", default="full", help="full (default) or a named set of the config's mechanism "
                   "(the 3-PSU&S: paper-26, paper-18-types; the hexapod: standard)")
    z.add_argument("--config", default=None, help="config whose targets and tolerances to use (default: built-in)")
    z.set_defaults(func=_cmd_errors)

