"""The ``psu-opt`` command line (contract in INTERFACES.md).

Every user mistake ends as one line on stderr and a non-zero exit status, never a traceback.
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

import numpy as np

from psu_opt.exceptions import InputError

ANGLE_COLUMNS = ("psi_deg", "theta_deg", "phi_deg")
JOINT_COLUMNS = ("d1_mm", "d2_mm", "d3_mm")


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, as for every other user mistake
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


def _cmd_compensate(args) -> None:
    from psu_opt.compensation import load_manipulator
    from psu_opt.io import read_table, write_csv_atomic

    manip = load_manipulator(args.model)
    table = read_table(args.targets, numeric=ANGLE_COLUMNS)
    angles_deg = table.matrix(ANGLE_COLUMNS)
    labels = [f"{table.where(k)}" for k in range(len(table))]
    d = manip.commands(np.radians(angles_deg), labels)
    rows = [tuple(a) + tuple(x) for a, x in zip(angles_deg, d)]
    write_csv_atomic(args.out, ANGLE_COLUMNS + JOINT_COLUMNS, rows)
    print(f"wrote {len(rows)} commands to {args.out} ({manip.describe()})")


def _cmd_predict(args) -> None:
    from psu_opt.compensation import load_manipulator
    from psu_opt.io import read_table, write_csv_atomic

    manip = load_manipulator(args.model)
    table = read_table(args.joints, numeric=JOINT_COLUMNS, optional=ANGLE_COLUMNS)
    d = table.matrix(JOINT_COLUMNS)
    labels = [f"{table.where(k)}" for k in range(len(table))]
    angles_deg = manip.predict_angles_deg(d, labels)
    rows = [tuple(x) + tuple(a) for x, a in zip(d, angles_deg)]
    write_csv_atomic(args.out, JOINT_COLUMNS + ANGLE_COLUMNS, rows)
    print(f"wrote {len(rows)} predicted poses to {args.out} ({manip.describe()})")


def _cmd_run(args) -> None:
    from psu_opt.experiments import run_experiment

    out = run_experiment(args.experiment, args.out, progress=not args.quiet)
    print(f"wrote report to {Path(out) / 'report.md'}")


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="psu-opt", description="Kinematic calibration of the 3-PSU&S manipulator "
                "with a laser tracker. Lengths are in mm and user-facing angles in degrees.")
    p.add_argument("-v", "--verbose", action="store_true", help="log solver progress")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)

    c = sub.add_parser("compensate", help="actuator commands that reach target orientations")
    c.add_argument("model", help="calibrated model (YAML) or a plain config for the nominal model")
    c.add_argument("targets", help="CSV with psi_deg,theta_deg,phi_deg")
    c.add_argument("--out", required=True, help="commands CSV: psi_deg,theta_deg,phi_deg,d1_mm,d2_mm,d3_mm")
    c.set_defaults(func=_cmd_compensate)

    r = sub.add_parser("predict", help="orientation the model predicts for actuator readings")
    r.add_argument("model", help="calibrated model (YAML) or a plain config for the nominal model")
    r.add_argument("joints", help="CSV with d1_mm,d2_mm,d3_mm (a commands CSV works too)")
    r.add_argument("--out", required=True, help="poses CSV: d1_mm,d2_mm,d3_mm,psi_deg,theta_deg,phi_deg")
    r.set_defaults(func=_cmd_predict)

    e = sub.add_parser("run", help="run a YAML experiment and write its report, plots and results")
    e.add_argument("experiment", help="experiment YAML (paths inside resolve relative to it)")
    e.add_argument("--out", required=True, help="output directory (replaced whole on success)")
    e.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    e.set_defaults(func=_cmd_run)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")
    try:
        args.func(args)
    except InputError as exc:
        print(f"psu-opt: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("psu-opt: interrupted", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
