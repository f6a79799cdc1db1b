"""The ``psu-opt`` command line (contract in psu_opt/data/interfaces.md, the same as docs/interfaces.md).

Every user mistake ends as one line on stderr and a non-zero exit status, never a traceback.
"""

from __future__ import annotations

import os

# One BLAS thread, set before NumPy loads (psu_opt itself does not load it): small SVDs and QRs
# stall with several threads on a loaded machine, and starting the thread pool costs CPU. A value
# the user set is kept; threadpoolctl holds the limit at one thread around every command as well.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import sys  # noqa: E402

#: What an interrupted command prints, and its exit status (128 + SIGINT).
INTERRUPTED, INTERRUPTED_STATUS = "psu-opt: interrupted", 130

# Ctrl-C while these load (NumPy takes a while) is an interrupt like any other: one line, 130.
try:
    import argparse  # noqa: E402
    import contextlib  # noqa: E402
    import logging  # noqa: E402
    import signal  # noqa: E402
    import threading  # noqa: E402
    from pathlib import Path  # noqa: E402

    import numpy as np  # noqa: E402

    from psu_opt import __version__  # noqa: E402
    from psu_opt.exceptions import FitRefused, InputError, NumericalFailure  # noqa: E402
except KeyboardInterrupt:
    print(INTERRUPTED, file=sys.stderr)
    raise SystemExit(INTERRUPTED_STATUS) from None

ANGLE_COLUMNS = ("psi_deg", "theta_deg", "phi_deg")
JOINT_COLUMNS = ("d1_mm", "d2_mm", "d3_mm")


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, as for every other user mistake
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


def _cmd_compensate(args) -> None:
    from psu_opt.compensation import commands
    from psu_opt.io import check_outputs, read_table, write_csv_atomic
    from psu_opt.model import load_model

    check_outputs({"MODEL": args.model, "TARGETS": args.targets}, {"--out": args.out})
    model = load_model(args.model)
    table = read_table(args.targets, numeric=ANGLE_COLUMNS)
    angles_deg = table.matrix(ANGLE_COLUMNS)
    labels = [f"{table.where(k)}" for k in range(len(table))]
    d = commands(model, np.radians(angles_deg), labels, allow_outside_workspace=args.allow_outside_workspace)
    rows = [tuple(a) + tuple(x) for a, x in zip(angles_deg, d)]
    _unless_interrupted(args)
    write_csv_atomic(args.out, ANGLE_COLUMNS + JOINT_COLUMNS, rows)
    if not model.is_nominal:
        delta = np.abs(d - model.kinematics.inverse_angles(np.radians(angles_deg), labels))
        k = np.unravel_index(int(np.argmax(delta)), delta.shape)
        print(f"corrections to the nominal commands (Eq. 3): up to {delta.max():.4g} mm (slider {k[1] + 1}, "
              f"{labels[k[0]]}), {np.sqrt(np.mean(delta ** 2)):.4g} mm RMS")
    print(f"wrote {len(rows)} commands to {args.out} ({model.describe()})")


def _cmd_predict(args) -> None:
    from psu_opt.compensation import predict_angles_deg
    from psu_opt.io import check_outputs, read_table, write_csv_atomic
    from psu_opt.model import load_model

    check_outputs({"MODEL": args.model, "JOINTS": args.joints}, {"--out": args.out})
    model = load_model(args.model)
    table = read_table(args.joints, numeric=JOINT_COLUMNS, optional=ANGLE_COLUMNS)
    d = table.matrix(JOINT_COLUMNS)
    labels = [f"{table.where(k)}" for k in range(len(table))]
    angles_deg = predict_angles_deg(model, d, labels)
    rows = [tuple(x) + tuple(a) for x, a in zip(d, angles_deg)]
    _unless_interrupted(args)
    write_csv_atomic(args.out, JOINT_COLUMNS + ANGLE_COLUMNS, rows)
    from psu_opt.compensation import outside_workspace

    out = np.flatnonzero(outside_workspace(model.config.workspace, np.radians(angles_deg)))
    if out.size:
        print(f"NOTICE: {out.size} of {len(rows)} predicted poses lie outside the configured workspace, where the "
              f"assembly branch is less certain (first: {labels[int(out[0])]})")
    if not model.is_nominal:
        from psu_opt.compensation import predict_rotations
        from psu_opt.kinematics import geodesic_angle_np
        from psu_opt.model import ManipulatorModel

        nominal = predict_rotations(ManipulatorModel.nominal(model.config), d, labels)
        diff = np.degrees(geodesic_angle_np(nominal, predict_rotations(model, d, labels)))
        print(f"against the nominal model's prediction: up to {diff.max():.4g} deg ({labels[int(np.argmax(diff))]}), "
              f"{np.sqrt(np.mean(diff ** 2)):.4g} deg RMS")
    print(f"wrote {len(rows)} predicted poses to {args.out} ({model.describe()})")


def _cmd_calibrate(args) -> None:
    from psu_opt.config import load_config
    from psu_opt.identification import identify
    from psu_opt.io import check_outputs
    from psu_opt.measurement import read_measurements

    check_outputs({"CONFIG": args.config, "DATA": args.data}, {"--out": args.out}, {"--report": args.report})
    config = load_config(args.config)
    meas = read_measurements(args.data, config)
    result = identify(config, meas, method=args.method, reject=not args.keep_all_readings)
    for line in result.lines(verbose=args.verbose):
        print(line)
    verdict = result.verdict
    if not verdict.converged and not args.accept_unconverged:
        raise FitRefused(f"{args.data}: the fit did not converge ({result.solver.status}); no model written "
                         "(--accept-unconverged writes it anyway, marked as not converged)", 3)
    _unless_interrupted(args)
    result.model.save(args.out)
    print(f"wrote calibrated model to {args.out}" + ("" if verdict.converged else " (NOT CONVERGED)"))
    if args.report:
        from psu_opt.experiments.calibration_report import write_calibration_report

        _unless_interrupted(args)
        write_calibration_report(args.report, result, meas, args)
        print(_wrote_report(args.report))
    if args.strict and verdict.warnings:
        raise FitRefused(f"{args.data}: {len(verdict.warnings)} warning(s) under --strict (listed above); "
                         "the model was written", 4)


def _cmd_simulate(args) -> None:
    from psu_opt.config import checked_noise_std_mm, load_config
    from psu_opt.errors.catalog import build_catalog, check_simulated, load_errors
    from psu_opt.kinematics import nominal_model
    from psu_opt.io import check_outputs
    from psu_opt.measurement import simulate, write_measurements

    check_outputs({"CONFIG": args.config, "POSES": args.poses, "--errors": args.errors}, {"--out": args.out})
    if args.noise_mm is not None and args.noise_mm != 0:
        # 0 is noise-free data; any other sigma is held to the config's own range.
        checked_noise_std_mm(args.noise_mm, "simulate", "--noise-mm")
    config = load_config(args.config)
    cat = build_catalog(config)
    errors = load_errors(args.errors, cat)
    check_simulated(errors, args.kind, f"{args.errors}: errors")
    table = _read_poses(args.poses)
    labels = [table.where(k) for k in range(len(table))]
    if "d1_mm" in table.columns:
        d = table.matrix(JOINT_COLUMNS)
    else:
        d = nominal_model(config.geometry, config.workspace).inverse_angles(
            np.radians(table.matrix(ANGLE_COLUMNS)), labels)
    rng = np.random.default_rng(args.seed)
    meas = simulate(config, d, cat.vector(errors), rng, kind=args.kind, noise_std_mm=args.noise_mm,
                    source=str(args.poses), labels=labels)
    _unless_interrupted(args)
    write_measurements(args.out, meas, config.tracker.target_names)
    from psu_opt.identification.records import readings_of

    print(f"wrote {meas.n_readings} {readings_of(args.kind)} at {meas.n_poses} poses to {args.out} "
          f"(seed {args.seed}, {len(errors)} given errors)")


def _cmd_validate(args) -> None:
    from psu_opt.config import load_config
    from psu_opt.io import check_outputs
    from psu_opt.measurement import read_measurements
    from psu_opt.model import load_model
    from psu_opt.validation import validate

    check_outputs({"MODEL": args.model, "DATA": args.data, "--registration": args.registration}, {},
                  {"--report": args.report})
    model = load_model(args.model)
    meas = read_measurements(args.data, model.config)
    station = load_config(args.registration).tracker.registration if args.registration else None
    val = validate(model, meas, args.estimate_registration or "model", station, station_source=args.registration)
    for line in validation_lines(val, model.describe(), verbose=args.verbose):
        print(line)
    if args.report:
        from psu_opt.experiments.validation_report import write_validation_report

        _unless_interrupted(args)
        write_validation_report(args.report, val, model, args)
        print(_wrote_report(args.report))
    if args.strict and val.warnings:
        raise FitRefused(f"{args.data}: {len(val.warnings)} warning(s) under --strict (listed above)", 4)


def validation_lines(val, what: str, verbose: bool = False) -> list[str]:
    """What ``validate`` prints: the data, the before/after figures, the noise check, the verdict."""
    from psu_opt.identification.records import readings_of
    from psu_opt.validation import PSI_MIN_TILT_DEG

    a, b = val.after, val.before
    seen = val.psi_seen
    (b_max, _), (a_max, _) = b.table7(seen), a.table7(seen)
    over = (f"dpsi over the {int(seen.sum())} of {len(seen)} poses with a tilt theta of at least {PSI_MIN_TILT_DEG:g} deg "
            "(below it psi is ill-defined)")
    out = [f"{val.source}: {len(val.pose_ids)} poses of {readings_of(val.kind)}, {what}",
           f"tracker registration: {val.registration_text or val.registration}",
           f"orientation error, measured against predicted: max {b.geodesic_max_deg:.4g} deg with the nominal "
           f"model, {a.geodesic_max_deg:.4g} deg with this one (RMS {b.geodesic_rms_deg:.4g} and {a.geodesic_rms_deg:.4g})",
           f"  max |dpsi|, |dtheta|, |dphi|: before {', '.join(f'{v:.4g}' for v in b_max)}; "
           f"after {', '.join(f'{v:.4g}' for v in a_max)} deg; {over}",
           f"residual RMS {val.rms:.4g} {val.unit} per reading against sigma {val.sigma:.3g} {val.unit} per "
           f"coordinate (chi2/dof {val.chi2_per_dof:.3g})"]
    shown = val.rejected if verbose else val.rejected[:10]
    if val.rejected:
        out.append(f"gross, left out of the figures: {len(val.rejected)} reading(s)")
        out += [f"  {w}: {s:.1f} sigma" for w, s in shown]
        if len(shown) < len(val.rejected):
            out.append(f"  ... {len(val.rejected) - len(shown)} more (-v lists them)")
    out += [f"WARNING: {w}" for w in val.warnings]
    return out


def _cmd_export(args) -> None:
    from psu_opt.export import export_grid, export_model, export_text
    from psu_opt.io import check_outputs, write_text_atomic
    from psu_opt.model import load_model

    check_outputs({"MODEL": args.model}, {"--out": args.out})
    if not (args.max_deviation_deg > 0 and np.isfinite(args.max_deviation_deg)):
        raise InputError(f"--max-deviation-deg: expected a positive number, got {args.max_deviation_deg}")
    model = load_model(args.model)
    export = export_grid(model) if args.format == "grid" else export_model(model)
    _unless_interrupted(args)
    write_text_atomic(args.out, export_text(export, "yaml" if args.format == "yaml" else "json"))
    dev = export["max_deviation_deg"]
    what = "grid of command corrections" if args.format == "grid" else "effective geometry"
    print(f"{what} of {model.describe()}: largest deviation from the full model {dev:.3g} deg "
          f"(sampled over {export['max_deviation_sample'].split(' seeded')[0].split('over ')[1]} workspace poses)")
    if dev > args.max_deviation_deg:
        print(f"WARNING: that exceeds --max-deviation-deg {args.max_deviation_deg:g}"
              + (": the grid is too coarse for it; use compensate's commands where that matters" if args.format == "grid"
                 else ": the form of Eq. (3) cannot represent some identified errors (offset joint axes); "
                      "--format grid carries them, or use compensate's commands"))
    print(f"wrote {args.out} ({export['schema']}, {args.format})")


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


def _cmd_errors(args) -> None:
    from importlib.resources import files

    import numpy as np

    from psu_opt.config import config_from_dict
    from psu_opt.error_model import inactive_errors, linear_model
    from psu_opt.kinematics import uniform_workspace_angles
    from psu_opt.errors.catalog import (DEFAULT_SCALE_DEG, DEFAULT_SCALE_MM, REGISTRATION_NAMES,
                                        REGISTRATION_SCALE_DEG, REGISTRATION_SCALE_MM)
    from psu_opt.io import load_yaml
    from psu_opt.model import ManipulatorModel

    path = args.config or (files("psu_opt") / "data" / "paper_3psu_s.yaml")
    cfg = config_from_dict(load_yaml(path), source=str(args.config or "the built-in config"))
    model = ManipulatorModel.nominal(cfg)
    cat = model.catalog
    names = cat.subset(args.subset, where="--subset")
    if args.subset == "full":  # the listing is the whole catalog; "full" as a fit's set leaves reg_* to the config
        names += [n for n in REGISTRATION_NAMES if n not in names]
    R = model.kinematics.rotations(uniform_workspace_angles(cfg.workspace, 60, np.random.default_rng(0)))
    zero = set(inactive_errors(linear_model(model.chain).jc(R), cat.names))
    print(f"{'name':12s} {'symbol':22s} {'unit':4s} {'tolerance':>9s} {'from':7s}  effect on the platform pose")
    for n in names:
        e = cat.entry(n)
        effect = ("measurement side (target readings only)" if n in REGISTRATION_NAMES
                  else "measurement side (orientation data only)" if n.startswith("frame_")
                  else "measurement side" if e.limb == 0 else "none (zero Jc column)" if n in zero else "acts")
        tol = cat.identification_scale(n)
        print(f"{n:12s} {e.symbol:22s} {e.unit:4s} {tol:>9g} {cat.scale_source(n):7s}  {effect}")
    print(f"{len(names)} entries ({args.subset}) for {cfg.source}"
          f"{' (the registration reg_* included)' if args.subset == 'full' else ''}; tolerance from Table 4, "
          "the config's tolerances, or, where neither gives one, the default scale the prior uses "
          f"({DEFAULT_SCALE_MM:g} mm, {DEFAULT_SCALE_DEG:g} deg; registration {REGISTRATION_SCALE_MM:g} mm, "
          f"{REGISTRATION_SCALE_DEG:g} deg)")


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


def _read_poses(path):
    """A poses CSV: actuator values (d1_mm..d3_mm, angles optional) or angles alone (psi_deg..)."""
    from psu_opt.io import read_header, read_table

    header = read_header(path)
    if "d1_mm" in header:
        return read_table(path, numeric=JOINT_COLUMNS, optional=ANGLE_COLUMNS)
    return read_table(path, numeric=ANGLE_COLUMNS)


def _cmd_plan(args) -> None:
    import json

    from psu_opt.config import load_config
    from psu_opt.design import PLAN_STEPS, plan_poses
    from psu_opt.design.criteria import percent_at_least
    from psu_opt.io import check_outputs, plain_data, write_csv_atomic, write_text_atomic
    from psu_opt.kinematics.rotation import angles_deg_for_output

    if args.poses < 1:
        raise InputError(f"--poses: expected a positive number of poses, got {args.poses}")
    sidecar = plan_sidecar_path(args.out)
    check_outputs({"CONFIG": args.config, "--from-model": args.from_model, "--fixed": args.fixed},
                  {"--out": args.out, "the certificate OUT.json": sidecar})
    model = None
    if args.from_model is not None:
        from psu_opt.model import load_model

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
    with _progress(len(PLAN_STEPS), "planning", args.quiet) as step:
        plan = plan_poses(config, args.poses, args.criterion, np.random.default_rng(args.seed), args.candidates,
                          progress=step, model=model, fixed=fixed)
    # The kept poses exactly as read, then the new ones.
    rows = kept + [tuple(a) + tuple(x) for a, x in zip(angles_deg_for_output(plan.angles_rad), plan.d_mm)]
    record = {**plan.sidecar(), "config": str(args.config or args.from_model), "seed": args.seed,
              "poses_file": str(args.out), "fixed_file": args.fixed}
    _unless_interrupted(args)
    write_csv_atomic(args.out, ANGLE_COLUMNS + JOINT_COLUMNS, rows)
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
    print(f"wrote {len(rows)} poses to {args.out}" + (f" ({nf} kept, then {args.poses} new)" if nf else "")
          + f" and the certificate to {sidecar}")


#: Share of this machine's memory that one plan may ask for.
PLAN_MEMORY_SHARE = 0.5


def _check_plan_size(config, candidates: int) -> None:
    """Refuse, before any work, more candidates than memory holds: the design keeps an r x r
    information block per candidate (r parameters of the set) and its Jacobian rows, several times
    over, and draws four times as many poses as it keeps."""
    from psu_opt.errors.catalog import build_catalog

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
    """((angles rad, d mm), output rows as read) of an already measured poses CSV, for ``plan --fixed``."""
    from psu_opt.kinematics import nominal_model
    from psu_opt.kinematics.rotation import angles_deg_for_output

    from psu_opt.io import read_header, read_table

    header = read_header(path)
    has_angles = all(c in header for c in ANGLE_COLUMNS)
    table = (read_table(path, numeric=JOINT_COLUMNS + ANGLE_COLUMNS) if has_angles and "d1_mm" in header
             else _read_poses(path))
    labels = [table.where(k) for k in range(len(table))]
    kin = nominal_model(config.geometry, config.workspace)
    if "d1_mm" in table.columns:
        d = table.matrix(JOINT_COLUMNS)
        if has_angles:
            ang = np.radians(table.matrix(ANGLE_COLUMNS))
        else:
            from psu_opt.compensation import predict_rotations

            ang = kin.angles_of(kin.forward(d, labels) if model is None else predict_rotations(model, d, labels))
    else:
        from psu_opt.compensation import commands

        ang = np.radians(table.matrix(ANGLE_COLUMNS))
        d = kin.inverse_angles(ang, labels) if model is None else commands(model, ang, labels,
                                                                           allow_outside_workspace=True)
    if not len(d):
        raise InputError(f"{path}: no poses to keep")
    deg = table.matrix(ANGLE_COLUMNS) if has_angles else angles_deg_for_output(ang)
    from psu_opt.compensation import outside_workspace

    outside = np.flatnonzero(outside_workspace(config.workspace, ang))
    if len(outside):
        print(f"notice: {len(outside)} of the {len(d)} kept poses of {path} lie outside the configured workspace "
              f"(first: {labels[int(outside[0])]}); they are kept as measured", file=sys.stderr)
    return (ang, d), [tuple(a) + tuple(x) for a, x in zip(deg, d)]


def plan_sidecar_path(poses: str) -> str:
    """The POSES.json sidecar of a poses file: its name with ``.json`` appended."""
    return f"{poses}.json"


@contextlib.contextmanager
def _progress(total: int, desc: str, quiet: bool):
    """A tqdm bar on stderr whose ``step(name)`` advances it and names the step done (nothing if quiet)."""
    if quiet:
        yield lambda step: None
        return
    from tqdm import tqdm

    with tqdm(total=total, desc=desc, leave=False) as bar:
        def step(name: str) -> None:
            bar.set_postfix_str(name)
            bar.update(1)

        yield step


def _wrote_report(folder) -> str:
    """The line that says where a report went: report.md, and the same as a page for a browser."""
    return f"wrote report to {Path(folder) / 'report.md'} (open {Path(folder) / 'report.html'} in a browser)"


def _cmd_run(args) -> None:
    from psu_opt.experiments import run_experiment

    found: list[str] = []
    out = run_experiment(args.experiment, args.out, progress=not args.quiet, headlines=found, force=args.force,
                         workers=args.workers, scheduler=args.scheduler)
    for line in found:
        print(line)
    print(_wrote_report(out))


class _KeepPaths(argparse.HelpFormatter):
    """Wraps the description at spaces only, so that the contract's path is never cut in two."""

    def _fill_text(self, text, width, indent):
        import textwrap

        return textwrap.fill(" ".join(text.split()), width, initial_indent=indent, subsequent_indent=indent,
                             break_long_words=False, break_on_hyphens=False)


def contract_path() -> str:
    """Where the installed contract (formats and commands) is: psu_opt/data/interfaces.md."""
    from importlib.resources import files

    return str(files("psu_opt") / "data" / "interfaces.md")


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="psu-opt", formatter_class=_KeepPaths, description="Kinematic calibration of the 3-PSU&S "
                "manipulator with a laser tracker. Lengths are in mm and user-facing angles in degrees. The formats "
                f"and commands are documented in {contract_path()} (installed with psu_opt).")
    p.add_argument("-v", "--verbose", action="store_true", help="log solver progress, list everything")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bars")
    p.add_argument("--version", action="version", version=f"psu-opt {__version__}")
    # -v and -q also after the command name; SUPPRESS keeps a flag given before it.
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("-v", "--verbose", action="store_true", default=argparse.SUPPRESS,
                        help="log solver progress, list everything")
    common.add_argument("-q", "--quiet", action="store_true", default=argparse.SUPPRESS, help="no progress bars")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)
    _add = sub.add_parser
    sub.add_parser = lambda *a, **k: _add(*a, parents=[common], **k)

    c = sub.add_parser("compensate", help="actuator commands that reach target orientations")
    c.add_argument("model", help="calibrated model (YAML) or a plain config for the nominal model")
    c.add_argument("targets", help="CSV with psi_deg,theta_deg,phi_deg")
    c.add_argument("--out", required=True, help="commands CSV: psi_deg,theta_deg,phi_deg,d1_mm,d2_mm,d3_mm")
    c.add_argument("--allow-outside-workspace", action="store_true",
                   help="accept targets outside the configured workspace (each command is still checked by a "
                        "forward round trip, so no command of another assembly branch is written)")
    c.set_defaults(func=_cmd_compensate)

    r = sub.add_parser("predict", help="orientation the model predicts for actuator readings")
    r.add_argument("model", help="calibrated model (YAML) or a plain config for the nominal model")
    r.add_argument("joints", help="CSV with d1_mm,d2_mm,d3_mm (a commands CSV works too)")
    r.add_argument("--out", required=True, help="poses CSV: d1_mm,d2_mm,d3_mm,psi_deg,theta_deg,phi_deg")
    r.set_defaults(func=_cmd_predict)

    k = sub.add_parser("calibrate", help="identify the errors from measurements; write the calibrated model")
    k.add_argument("config", help="config YAML (the contract's config format), optionally with an identification "
                   "section")
    k.add_argument("data", help="measurement CSV (target readings or orientation-only rows)")
    k.add_argument("--out", required=True, help="calibrated model YAML")
    k.add_argument("--method", choices=("nonlinear", "iterated", "linear"), default=None,
                   help="identification method (default: the config's, else nonlinear)")
    k.add_argument("--accept-unconverged", action="store_true",
                   help="write the model even if the solve did not converge (it is marked so); else exit 3")
    k.add_argument("--strict", action="store_true", help="exit 4 when the fit has warnings")
    k.add_argument("--keep-all-readings", action="store_true",
                   help="do not reject gross readings (they are still flagged)")
    k.add_argument("--report", default=None,
                   help="directory for report.md, report.html, PNGs and results.json of this calibration")
    k.set_defaults(func=_cmd_calibrate)

    s = sub.add_parser("simulate", help="synthetic measurements from the exact erroneous chain")
    s.add_argument("config", help="config YAML")
    s.add_argument("poses", help="poses CSV: d1_mm,d2_mm,d3_mm (angles optional) or psi_deg,theta_deg,phi_deg")
    s.add_argument("--errors", required=True, help="errors YAML: errors: {catalog name: value}")
    s.add_argument("--out", required=True, help="measurement CSV to write")
    s.add_argument("--seed", type=int, default=0, help="seed of the noise generator (default 0)")
    s.add_argument("--noise-mm", type=float, default=None, help="target noise sigma (default: the config's)")
    s.add_argument("--kind", choices=("points", "orientation", "mixed"), default="points",
                   help="target readings, orientation-only rows fitted to the noisy targets, or both on the same "
                        "rows (mixed, Eq. 35)")
    s.set_defaults(func=_cmd_simulate)

    q = sub.add_parser("plan", help="choose measurement poses by convex experiment design")
    q.add_argument("config", nargs="?", default=None,
                   help="config YAML; its identification.parameters set is planned for (optional with --from-model)")
    q.add_argument("--poses", type=int, required=True, help="number of poses to plan")
    q.add_argument("--criterion", choices=("D", "A", "E", "K"), default="D",
                   help="optimality criterion: D, A, E, or K (condition number); default D")
    q.add_argument("--out", required=True, help="planned poses CSV: psi_deg,theta_deg,phi_deg,d1_mm,d2_mm,d3_mm; "
                   "the certificate, solver and fallbacks go to OUT.json")
    q.add_argument("--seed", type=int, default=0, help="seed of the candidate sample (default 0)")
    q.add_argument("--candidates", type=int, default=300, help="random workspace candidates (default 300)")
    q.add_argument("--from-model", default=None, metavar="MODEL",
                   help="design at a calibrated model's estimate (a second round); its config is used")
    q.add_argument("--fixed", default=None, metavar="POSES",
                   help="poses already measured (CSV): kept, listed first, and N new ones added where they help most")
    q.set_defaults(func=_cmd_plan)

    v = sub.add_parser("validate", help="check a model against new measurements it was not fitted on")
    v.add_argument("model", help="calibrated model (YAML) or a plain config for the nominal model")
    v.add_argument("data", help="measurement CSV (target readings or orientation-only rows)")
    v.add_argument("--report", default=None, help="directory for report.md, report.html, a PNG and results.json")
    v.add_argument("--registration", default=None,
                   help="config whose tracker registration these data were taken with (from psu-opt register)")
    v.add_argument("--estimate-registration", choices=("translation", "full"), default=None,
                   help="estimate this station's registration from the data, the model's errors held")
    v.add_argument("--strict", action="store_true", help="exit 4 when the check has warnings")
    v.set_defaults(func=_cmd_validate)

    x = sub.add_parser("export", help="the calibrated effective geometry a controller runs (generalised Eq. 3)")
    x.add_argument("model", help="calibrated model (YAML) or a plain config for the nominal model")
    x.add_argument("--out", required=True, help="export file to write")
    x.add_argument("--format", choices=("json", "yaml", "grid"), default="json",
                   help="json or yaml: the effective geometry; grid: commands on a psi/theta/phi grid (JSON)")
    x.add_argument("--max-deviation-deg", type=float, default=2e-3,
                   help="warn when the export deviates from the full model by more than this (default 2e-3)")
    x.set_defaults(func=_cmd_export)

    z = sub.add_parser("errors", help="list the error catalog")
    z.add_argument("--subset", default="full", help="full (default), paper-26, paper-18-types")
    z.add_argument("--config", default=None, help="config whose targets and tolerances to use (default: built-in)")
    z.set_defaults(func=_cmd_errors)

    m = sub.add_parser("example", help="copy a config, poses, targets, errors and an experiment into DIR")
    m.add_argument("dir", help="directory to write the example files into")
    m.set_defaults(func=_cmd_example)

    g = sub.add_parser("register", help="best-fit tracker registration from readings of base reference points")
    g.add_argument("config", help="config YAML with tracker.base_points_mm (base-frame coordinates)")
    g.add_argument("readings", help="CSV point,x_mm,y_mm,z_mm of those points in the tracker frame")
    g.add_argument("--out", required=True, help="config YAML to write, with the fitted registration")
    g.set_defaults(func=_cmd_register)

    e = sub.add_parser("run", help="run a YAML experiment and write its report, plots and results")
    e.add_argument("experiment", help="experiment YAML (paths inside resolve relative to it)")
    e.add_argument("--out", required=True, help="output directory (replaced whole on success; a directory "
                   "psu-opt did not write is refused without --force; checked, and locked against a second run, "
                   "before any work)")
    e.add_argument("--force", action="store_true",
                   help="replace DIR even if it is a non-empty directory that psu-opt did not write (never one "
                   "that holds a file the run reads)")
    where = e.add_mutually_exclusive_group()
    where.add_argument("--workers", type=int, default=1,
                       help="run independent trials on N local processes (default 1: in this process)")
    where.add_argument("--scheduler", default=None, metavar="ADDRESS",
                       help="run independent trials on a Dask distributed scheduler, tcp://host:port (e.g. "
                       "tcp://host:8786); it must answer within a few seconds")
    e.set_defaults(func=_cmd_run)
    return p


def main(argv: list[str] | None = None) -> int:
    """Run one command; its exit status. Ctrl-C anywhere, inside CasADi and IPOPT too, is one line
    and status 130."""
    interrupted: list[int] = []
    try:
        with _sigint_recorded(interrupted), contextlib.redirect_stderr(_WithoutCasadiInterrupt(sys.stderr)):
            status = _main(argv, interrupted)
    except KeyboardInterrupt:
        status = INTERRUPTED_STATUS
    except (RuntimeError, SystemError):
        # CasADi turns a KeyboardInterrupt raised inside its callbacks into one of these.
        if not interrupted:
            raise
        status = INTERRUPTED_STATUS
    if interrupted or status == INTERRUPTED_STATUS:
        print(INTERRUPTED, file=sys.stderr)
        return INTERRUPTED_STATUS
    return status


@contextlib.contextmanager
def _sigint_recorded(seen: list[int]):
    """Ctrl-C raises KeyboardInterrupt as usual, and is also recorded in ``seen``: CasADi catches
    the exception inside a solve and raises another, or stops IPOPT as if the user asked."""
    if (threading.current_thread() is not threading.main_thread()
            or signal.getsignal(signal.SIGINT) is not signal.default_int_handler):
        yield  # not the process's own Ctrl-C (a host program's, or ignored as in a background job)
        return

    def handler(signum, frame):
        seen.append(signum)
        signal.default_int_handler(signum, frame)

    previous = signal.signal(signal.SIGINT, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


class _WithoutCasadiInterrupt:
    """``sys.stderr`` less CasADi's own warning about a Ctrl-C it caught (the command says it once)."""

    def __init__(self, stream):
        self._stream = stream
        self._held = ""  # CasADi writes its warnings in pieces: a line of its is held until it ends

    def write(self, text: str) -> int:
        if not self._held and not text.startswith("CasADi - "):
            return self._stream.write(text)
        self._held += text
        while "\n" in self._held:
            line, _, self._held = self._held.partition("\n")
            if "KeyboardInterruptException" not in line:
                self._stream.write(line + "\n")
        return len(text)

    def __getattr__(self, name):
        return getattr(self._stream, name)


def _unless_interrupted(args) -> None:
    """Before an output is written: a Ctrl-C that CasADi caught and turned into a failed solve or
    pose, which the command then went past, still stops it."""
    if getattr(args, "interrupted", None):
        raise KeyboardInterrupt


def _main(argv: list[str] | None, interrupted: list[int]) -> int:
    args = build_parser().parse_args(argv)
    args.interrupted = interrupted
    if getattr(args, "seed", 0) < 0:
        print(f"psu-opt {args.command}: error: --seed: expected a non-negative integer, got {args.seed}", file=sys.stderr)
        return 2
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")
    try:
        # Small SVDs and QRs stall with a multi-threaded BLAS on a loaded machine: one thread.
        from threadpoolctl import threadpool_limits

        with threadpool_limits(limits=1):
            args.func(args)
    except (InputError, NumericalFailure, FitRefused) as exc:
        if interrupted:  # a solve cut short by Ctrl-C, reported as a failure
            return INTERRUPTED_STATUS
        print(f"psu-opt: error: {exc}", file=sys.stderr)
        return exc.exit_status if isinstance(exc, FitRefused) else 2
    except BrokenPipeError:
        # The reader went away (`psu-opt errors | head`): stop quietly, as other tools do.
        sys.stdout = open(os.devnull, "w")
        return 0
    return 0


if __name__ == "__main__":
    sys.exit(main())
