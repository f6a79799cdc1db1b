"""``psu-opt example``: copy the example files into DIR."""

from __future__ import annotations

import os
from pathlib import Path

from psu_opt.cli._common import _unless_interrupted
from psu_opt.exceptions import InputError


#: What ``psu-opt example DIR`` copies: the built-in config, poses, targets, errors and an experiment.
EXAMPLE_FILES = ("paper_3psu_s.yaml", "poses_54.csv", "targets_12.csv", "table5_errors.yaml", "compensation.yaml")


def _cmd_example(args) -> None:
    from importlib.resources import files

    from psu_opt.io import check_outputs, write_text_atomic

    target = Path(args.dir)
    # Any entry at all, a dangling symbolic link too: it is the user's, and is not replaced.
    clash = [n for n in EXAMPLE_FILES if os.path.lexists(target / n)]
    if clash:
        raise InputError(f"{target / clash[0]}: exists; psu-opt example writes into a directory without these "
                         f"files ({', '.join(EXAMPLE_FILES)})")
    check_outputs({}, {f"DIR/{n}": target / n for n in EXAMPLE_FILES})
    data = files("psu_opt") / "data"
    _unless_interrupted(args)
    for name in EXAMPLE_FILES:
        write_text_atomic(target / name, (data / name).read_text(encoding="utf-8"))
    print(f"wrote {', '.join(EXAMPLE_FILES)} to {target}; try: cd {target} && psu-opt simulate paper_3psu_s.yaml "
          "poses_54.csv --errors table5_errors.yaml --out data.csv && psu-opt calibrate paper_3psu_s.yaml data.csv "
          "--out model.yaml")



def add_parser(sub) -> None:
    m = sub.add_parser("example", help="copy a config, poses, targets, errors and an experiment into DIR")
    m.add_argument("dir", help="directory to write the example files into")
    m.set_defaults(func=_cmd_example)

