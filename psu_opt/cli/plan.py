"""``psu-opt plan``: choose measurement poses by convex experiment design."""

from __future__ import annotations

import os
import sys

import numpy as np

from psu_opt.cli._common import _progress, _read_poses, _unless_interrupted, integer
from psu_opt.exceptions import InputError
from psu_opt.setup_records import CRITERIA


def _cmd_plan(args) -> None:
    import json

    from psu_opt.config import load_config
    from psu_opt.design import PLAN_STEPS, plan_poses
    from psu_opt.design.criteria import percent_at_least
    from psu_opt.io import check_outputs, plain_data, write_csv_atomic, write_text_atomic
    from psu_opt.mechanisms import mechanism_of

    if args.poses < 1:
        raise InputError(f"--poses: expected a positive number of poses, got {args.poses}")
    sidecar = plan_sidecar_path(args.out)
    check_outputs({"CONFIG": args.config, "--from-model": args.from_model, "--fixed": args.fixed},
                  {"--out": args.out, "the certificate OUT.json": sidecar})
    model = None
    if args.from_model is not None:
        from psu_opt.manipulator import load_model

        model = load_model(args.from_model)
        config = model.config
        if args.config is not None and load_config(args.config) != config:
            raise InputError(f"{args.config}: the config differs from the one {args.from_model} was calibrated "
                             "with; give the model alone (--from-model) or recalibrate")
    elif args.config is None:
        raise InputError("plan: give a CONFIG, or a calibrated model with --from-model")
    else:
        config = load_config(args.config)
    _check_plan_size(config, args.candidates)
    fixed, kept = (None, []) if args.fixed is None else _fixed_poses(args.fixed, config, model)
    with _progress(len(PLAN_STEPS) + (model is not None), "planning", args.quiet) as step:
        plan = plan_poses(config, args.poses, args.criterion, np.random.default_rng(args.seed), args.candidates,
                          progress=step, model=model, fixed=fixed)
    # The kept poses exactly as read, then the new ones.
    mech = mechanism_of(config)
    rows = kept + [tuple(a) + tuple(x) for a, x in zip(mech.poses_to_output(plan.poses), plan.d_mm)]
    record = {**plan.sidecar(), "config": str(args.config or args.from_model), "seed": args.seed,
              "poses_file": str(args.out), "fixed_file": args.fixed}
    _unless_interrupted(args)
    write_csv_atomic(args.out, mech.pose_columns + mech.actuator_columns, rows)
    write_text_atomic(sidecar, json.dumps(plain_data(record, nonfinite_as_text=True), indent=2) + "\n")
    better = float(np.mean(plan.value > plan.random_values))
    d = plan.design
    at = "; the Jacobian at the model's estimate" if model is not None else ""
    print(f"{args.criterion}-optimal plan of {args.poses} poses from {args.candidates} candidates "
          f"({len(plan.base)} identifiable parameters, as calibrate counts them{at})")
    print(f"approximate design: certified {percent_at_least(d.efficiency)} {args.criterion}-efficient ({d.solver}, {d.status}"
          + (f"; WARNING: {d.fallback}" if d.fallback else "") + ")")
    nf = len(plan.fixed_d_mm)
    against = f"any {args.poses} poses added to the {nf} kept ones" if nf else f"any {args.poses}-pose design"
    if plan.efficiency is None:
        print(f"the {args.poses} poses: no efficiency bound for {args.criterion} against {against}; the plan's "
              f"criterion beats {better:.0%} of {len(plan.random_values)} random sets")
    else:
        print(f"the {args.poses} poses: at least {percent_at_least(plan.efficiency, 2)} {args.criterion}-efficient "
              f"against {against}; the median of {len(plan.random_values)} random sets is at least "
              f"{percent_at_least(float(np.median(plan.random_efficiency)), 2)}, and the plan's criterion beats "
              f"{better:.0%} of them")
    print(f"cond(H), tolerance-scaled: {plan.condition:.3g}, against {np.median(plan.random_condition):.3g} "
          "for the median random set")
    for line in limits_lines(config, plan.limits_summary):
        print(line)
    print(f"wrote {len(rows)} poses to {args.out}" + (f" ({nf} kept, then {args.poses} new)" if nf else "")
          + f" and the certificate to {sidecar}")


#: Share of this machine's memory that one plan may ask for.
PLAN_MEMORY_SHARE = 0.5


def _check_plan_size(config, candidates: int) -> None:
    """Refuse, before any work, more candidates than memory holds: the design keeps an r x r
    information block per candidate (r parameters of the set) and its Jacobian rows, several times
    over, and draws four times as many poses as it keeps."""
    from psu_opt.mechanisms import build_catalog

    if candidates < 1:
        raise InputError(f"--candidates: expected a positive number of candidates, got {candidates}")
    r = len(build_catalog(config).subset(config.identification.parameters)) + 6  # and the registration
    per_candidate = 8 * 2 * (r * r + 3 * len(config.tracker.target_names) * r + 4 * 3 * 3)
    memory = os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    most = int(PLAN_MEMORY_SHARE * memory // per_candidate)
    if candidates > most:
        raise InputError(f"--candidates: {candidates} candidates need about {_size(candidates * per_candidate)} for "
                         f"the design ({_size(per_candidate)} each for {r} parameters), more than "
                         f"{PLAN_MEMORY_SHARE:.0%} of this machine's {_size(memory)}: at most {most} here")


def _size(n_bytes: float) -> str:
    for unit in ("bytes", "KB", "MB", "GB", "TB", "PB"):
        if n_bytes < 1000 or unit == "PB":
            return f"{n_bytes:.3g} {unit}"
        n_bytes /= 1000


def _fixed_poses(path, config, model):
    """((poses, internal units; d mm), output rows as read) of an already measured poses CSV, for
    ``plan --fixed``."""
    from psu_opt.io import read_header, read_table
    from psu_opt.mechanisms import mechanism_of, nominal_kinematics

    mech = mechanism_of(config)
    header = read_header(path)
    has_poses = all(c in header for c in mech.pose_columns)
    table = (read_table(path, numeric=mech.actuator_columns + mech.pose_columns)
             if has_poses and mech.actuator_columns[0] in header else _read_poses(path, mech))
    labels = table.row_labels()
    kin = nominal_kinematics(config)
    if mech.actuator_columns[0] in table.columns:
        d = table.matrix(mech.actuator_columns)
        if has_poses:
            ang = mech.poses_from_output(table.matrix(mech.pose_columns))
        elif model is None:
            ang = kin.forward_poses(d, labels).poses
        else:
            from psu_opt.compensation import predict_frames

            ang = mech.poses_of(*predict_frames(model, d, labels))
    else:
        from psu_opt.compensation import commands

        ang = mech.poses_from_output(table.matrix(mech.pose_columns))
        d = kin.inverse_poses(ang, labels) if model is None else commands(model, ang, labels,
                                                                           allow_outside_workspace=True)
    if not len(d):
        raise InputError(f"{path}: no poses to keep")
    deg = table.matrix(mech.pose_columns) if has_poses else mech.poses_to_output(ang)

    outside = np.flatnonzero(config.workspace.outside(ang))
    if len(outside):
        print(f"notice: {len(outside)} of the {len(d)} kept poses of {path} lie outside the configured workspace "
              f"(first: {labels[int(outside[0])]}); they are kept as measured", file=sys.stderr)
    return (ang, d), [tuple(a) + tuple(x) for a, x in zip(deg, d)]


def limits_lines(config, summary: dict | None) -> list[str]:
    """The console's per-limit summary of a plan (:attr:`psu_opt.design.planner.Plan.limits_summary`,
    the same counts as POSES.json's ``limits_summary``); none without limits."""
    if summary is None:
        return []
    from psu_opt.compensation import limit_text

    dropped = summary["dropped_by_limit"]
    by_limit = ", ".join(f"{limit_text(config, key)} dropped {n}" for key, n in dropped.items()) or "no stroke or joint limit"
    lines = [f"limits: of {summary['drawn']} random workspace poses, {summary['unreachable']} unreachable and "
             f"{summary['near_singular']} near-singular; of the rest, {by_limit}"
             + (" (a pose may break several)" if len(dropped) > 1 else "")
             + f"; {summary['within_limits']} within them all, {summary['candidates']} taken as candidates"]
    at_model = summary.get("dropped_at_model")
    if at_model:
        lines.append(f"limits at the model's commands: {at_model['unreachable']} candidates unreachable"
                     + "".join(f", {limit_text(config, key)} dropped {n}" for key, n in at_model.items()
                               if key != "unreachable"))
    los = summary.get("line_of_sight")
    if los is not None:
        lines.append(f"line of sight (limits.line_of_sight, acceptance {config.limits.acceptance_deg:g} deg): "
                     f"{los['hidden_candidate_readings']} of {los['candidate_readings']} candidate target readings "
                     f"hidden, {los['candidates_without_sight']} candidates saw no target and were left out; at the planned poses "
                     f"{los['hidden_planned_readings']} of {los['planned_readings']} target readings hidden, at "
                     f"{los['planned_poses_with_hidden']} poses (POSES.json's targets_seen; simulate leaves them out)")
    spacing = summary.get("min_spacing")
    if spacing is not None:
        lines.append(f"spacing (limits.min_spacing_deg {config.limits.min_spacing_deg:g} deg): "
                     f"{spacing['candidates_too_close']} candidates lie closer than that to a planned or kept pose")
    return lines


def plan_sidecar_path(poses: str) -> str:
    """The POSES.json sidecar of a poses file: its name with ``.json`` appended."""
    return f"{poses}.json"



def add_parser(sub) -> None:
    q = sub.add_parser("plan", help="choose measurement poses by convex experiment design")
    q.add_argument("config", nargs="?", default=None,
                   help="config YAML; its identification.parameters set is planned for (optional with --from-model)")
    q.add_argument("--poses", type=integer("a number of poses"), required=True,
                   help="number of poses to plan")
    q.add_argument("--criterion", choices=CRITERIA, default="D",
                   help="optimality criterion: D, A, E, or K (condition number); default D")
    q.add_argument("--out", required=True,
                   help="planned poses CSV: the mechanism's pose columns, then its actuator values (3-PSU&S: "
                   "psi_deg,theta_deg,phi_deg,d1_mm,d2_mm,d3_mm; hexapod: px_mm,py_mm,pz_mm,rx_deg,ry_deg,rz_deg,"
                   "d1_mm..d6_mm); the certificate, solver and fallbacks go to OUT.json")
    q.add_argument("--seed", type=integer("a non-negative integer"), default=0,
                   help="seed of the candidate sample (default 0)")
    q.add_argument("--candidates", type=integer("a number of candidates"), default=300,
                   help="random workspace candidates (default 300)")
    q.add_argument("--from-model", default=None, metavar="MODEL",
                   help="design at a calibrated model's estimate (a second round); its config is used")
    q.add_argument("--fixed", default=None, metavar="POSES",
                   help="poses already measured (CSV): kept, listed first, and N new ones added where they help most")
    q.set_defaults(func=_cmd_plan)

