"""``psu-opt example``: copy the example files into DIR."""

from __future__ import annotations

import os
from pathlib import Path

from psu_opt.cli._common import _unless_interrupted
from psu_opt.exceptions import InputError


#: What ``psu-opt example DIR`` copies: the built-in config, poses, targets, errors and an experiment.
EXAMPLE_FILES = ("paper_3psu_s.yaml", "poses_54.csv", "targets_12.csv", "table5_errors.yaml", "compensation.yaml")
#: Per ``--mechanism``: the files, and the command line that tries them (config, poses, errors).
EXAMPLES = {
    "psu_s": (EXAMPLE_FILES, ("paper_3psu_s.yaml", "poses_54.csv", "table5_errors.yaml")),
    "gough_stewart": (("hexapod.yaml", "hexapod_poses_60.csv", "hexapod_targets_12.csv", "hexapod_errors.yaml",
                       "hexapod_calibration.yaml"), ("hexapod.yaml", "hexapod_poses_60.csv", "hexapod_errors.yaml")),
}


def _cmd_example(args) -> None:
    from importlib.resources import files

    from psu_opt.io import check_outputs, write_text_atomic

    target = Path(args.dir)
    names, (config, poses, errors) = EXAMPLES[args.mechanism]
    # Any entry at all, a dangling symbolic link too: it is the user's, and is not replaced.
    clash = [n for n in names if os.path.lexists(target / n)]
    if clash:
        raise InputError(f"{target / clash[0]}: exists; psu-opt example writes into a directory without these "
                         f"files ({', '.join(names)})")
    check_outputs({}, {f"DIR/{n}": target / n for n in names})
    data = files("psu_opt") / "data"
    _unless_interrupted(args)
    for name in names:
        write_text_atomic(target / name, (data / name).read_text(encoding="utf-8"))
    print(f"wrote {', '.join(names)} to {target}; try: cd {target} && psu-opt simulate {config} "
          f"{poses} --errors {errors} --out data.csv && psu-opt calibrate {config} data.csv "
          "--out model.yaml")



def add_parser(sub) -> None:
    m = sub.add_parser("example", help="copy a config, poses, targets, errors and an experiment into DIR")
    m.add_argument("dir", help="directory to write the example files into")
    m.add_argument("--mechanism", choices=tuple(EXAMPLES), default="psu_s",
                   help="whose example: psu_s (the paper's 3-PSU&S, default) or gough_stewart (a lab hexapod)")
    m.set_defaults(func=_cmd_example)

