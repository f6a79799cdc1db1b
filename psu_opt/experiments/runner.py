"""Load an experiment YAML, validate it once, dispatch to its kind, write the report."""

from __future__ import annotations

import contextlib
import hashlib
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

from psu_opt import __version__
from psu_opt.config import Config, config_from_dict, config_to_dict, load_yaml
from psu_opt.exceptions import InputError
from psu_opt.experiments.options import options_dict, read_options
from psu_opt.experiments.sweep import (Engine, connect_scheduler, quiet_distributed, run_trials, scheduler_wait,
                                      stream_temporary)
from psu_opt.io import check_output_directory, check_private_folder, directory_lock, dump_yaml
from psu_opt.mechanisms import DEFAULT_MECHANISM, mechanism_of

#: Beside an output DIR, the folder where a run's finished trials stream, so that a run stopped
#: part-way resumes; the run's own stream files are removed once the output is written (and the
#: folder, when nothing else is in it).
TRIALS_SUFFIX = ".psu_opt_trials"


@dataclass(frozen=True)
class Context:
    """What an experiment kind gets: its options record, the config, a seeded generator."""

    name: str
    source: Path
    config: Config
    #: The kind's frozen options record (e.g. ``CalibrationOptions``), checked when the file was read.
    options: Any
    seed: int
    progress: bool
    #: Runs another experiment file with the same progress setting: (resolved spec, its report).
    #: The runner provides it, so that a kind that composes experiments (the study) needs no
    #: import of the runner.
    run_part: Callable[[Path], tuple[dict[str, Any], Any]] | None = None
    #: Where independent trials run (workers, scheduler) and where they stream (resume).
    engine: Engine = Engine()

    def trials(self, fn: Callable, trials: list, desc: str = "trials") -> dict[str, dict]:
        """Run independent trials on the engine: {key text: record}, resumable (sweep.run_trials)."""
        return run_trials(self.engine, fn, trials, desc)

    def rng(self) -> np.random.Generator:
        return np.random.default_rng(self.seed)

    def progress_bar(self, total: int, desc: str):
        """(tick, close) of a tqdm bar, or no-ops when progress is off (``run -q``)."""
        if not self.progress:
            return (lambda: None), (lambda: None)
        from tqdm import tqdm

        bar = tqdm(total=total, desc=desc, leave=False)
        return (lambda: bar.update(1)), bar.close

    def path(self, relative: str) -> Path:
        """Resolve a path given in the experiment relative to the experiment file."""
        p = Path(relative)
        return p if p.is_absolute() else (self.source.parent / p).resolve()


def _kinds() -> dict[str, tuple[type, Callable]]:
    """Each experiment kind: (its options record, its run function)."""
    from psu_opt.experiments import (calibration, compensation, linear_nonlinear, planning, sensitivity, study, verify,
                                     workspace)

    return {
        "pose_planning": (planning.PlanningOptions, planning.run),
        "linear_vs_nonlinear": (linear_nonlinear.LinearNonlinearOptions, linear_nonlinear.run),
        "study": (study.StudyOptions, study.run),
        "compensation": (compensation.CompensationOptions, compensation.run_simulated),
        "paper_data": (compensation.PaperDataOptions, compensation.run_paper),
        "simulate_calibration": (calibration.CalibrationOptions, calibration.run),
        "workspace": (workspace.WorkspaceOptions, workspace.run),
        "verify_error_model": (verify.VerifyOptions, verify.run),
        "sensitivity": (sensitivity.SensitivityOptions, sensitivity.run),
    }


#: The kinds that are the paper's study of the 3-PSU&S and serve it only, with why.
PAPER_KINDS = {
    "compensation": "the paper's Tables 6-7 form, with its dpsi at a tilt of 5 deg or more",
    "paper_data": "the paper's own Table 6 measurements",
    "workspace": "the 3-PSU&S's tilt-and-torsion workspace study",
    "verify_error_model": "the paper's Sec. 3.2 check of its screw-theory model",
    "sensitivity": "the paper's Sec. 4 indices over its error types",
}


def _read(path: str | Path) -> tuple[dict[str, Any], Any, Config]:
    """Validate an experiment file: (resolved spec, options record, config)."""
    src = Path(path)
    spec = load_yaml(src)
    if not isinstance(spec, dict):
        raise InputError(f"{src}: expected a mapping with keys kind, config, seed, options")
    allowed = {"kind", "title", "config", "seed", "options"}
    for k in spec:
        if k not in allowed:
            raise InputError(f"{src}: {k}: unknown key (allowed: {', '.join(sorted(allowed))})")
    for k in ("kind", "config"):
        if k not in spec:
            raise InputError(f"{src}: {k}: required key is missing")
    kinds = _kinds()
    if not isinstance(spec["kind"], str) or spec["kind"] not in kinds:
        raise InputError(f"{src}: kind: unknown experiment kind {spec['kind']!r} (known: {', '.join(sorted(kinds))})")
    seed = spec.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise InputError(f"{src}: seed: expected a non-negative integer, got {seed!r}")
    if not isinstance(spec["config"], str):
        raise InputError(f"{src}: config: expected a path to a config file")
    cfg_path = Path(spec["config"])
    if not cfg_path.is_absolute():
        cfg_path = (src.parent / cfg_path).resolve()
    config = config_from_dict(load_yaml(cfg_path), source=str(cfg_path))
    if spec["kind"] in PAPER_KINDS and config.mechanism != DEFAULT_MECHANISM:
        others = ", ".join(k for k in kinds if k not in PAPER_KINDS)
        raise InputError(f"{src}: kind: {spec['kind']} is the 3-PSU&S's ({PAPER_KINDS[spec['kind']]}), and "
                         f"{cfg_path} is a {mechanism_of(config).title}'s config; for it use {others}")
    record_type, _ = kinds[spec["kind"]]
    options = read_options(str(src), record_type, spec.get("options"))
    resolved = {
        "kind": spec["kind"],
        "title": str(spec.get("title", spec["kind"])),
        "config": str(cfg_path),
        "seed": seed,
        "options": options_dict(options),
    }
    return resolved, options, config


def load_experiment(path: str | Path) -> tuple[dict[str, Any], Config]:
    """Validate an experiment file; returns the resolved spec (its options as plain data) and the
    loaded config."""
    resolved, _, config = _read(path)
    return resolved, config


def trials_stream(trials_dir: Path, resolved: dict[str, Any], config: Config) -> Path:
    """The stream file of an experiment's trials: one per resolved experiment, config contents and
    version, so that a changed experiment or an edited config file never reuses trials."""
    digest = hashlib.sha256(json.dumps([__version__, resolved, config_to_dict(config)], sort_keys=True,
                                       default=str).encode()).hexdigest()
    return trials_dir / f"{resolved['kind']}-{digest[:16]}.jsonl"


def _run(path: str | Path, progress: bool, nested: bool = False, engine: Engine = Engine(),
         trials_dir: Path | None = None, streams: list[Path] | None = None):
    """(resolved spec, config, report) of the experiment in ``path``; ``streams`` receives the
    stream files it uses."""
    resolved, options, config = _read(path)
    if nested and resolved["kind"] == "study":
        raise InputError("is itself a study; studies do not nest")
    _, run = _kinds()[resolved["kind"]]
    stream = None if trials_dir is None else trials_stream(trials_dir, resolved, config)
    if stream is not None and streams is not None:
        streams += [stream, stream_temporary(stream)]
    ctx = Context(name=resolved["title"], source=Path(path).resolve(), config=config,
                  options=options, seed=resolved["seed"], progress=progress,
                  run_part=lambda part: _run_part(part, progress, engine, trials_dir, streams),
                  engine=engine.with_stream(stream))
    return resolved, config, run(ctx)


def _run_part(path: Path, progress: bool, engine: Engine = Engine(), trials_dir: Path | None = None,
              streams: list[Path] | None = None):
    resolved, _, report = _run(path, progress, nested=True, engine=engine, trials_dir=trials_dir, streams=streams)
    return resolved, report


def experiment_inputs(path: str | Path, depth: int = 0, resolved: dict[str, Any] | None = None) -> list[Path]:
    """The files a run of the experiment in ``path`` reads: the experiment file, its config, every
    option that names an existing file (relative to the experiment), and a study's parts with
    theirs. ``resolved``: the experiment, when it is already loaded. A part that does not load adds
    only itself; the run reports it."""
    src = Path(path)
    found = [src]
    if resolved is None:
        try:
            resolved, _ = load_experiment(src)
        except InputError:
            return found
    found.append(Path(resolved["config"]))

    def walk(value):
        if isinstance(value, dict):
            for v in value.values():
                yield from walk(v)
        elif isinstance(value, list):
            for v in value:
                yield from walk(v)
        elif isinstance(value, str) and value.strip() and len(value) < 4096:
            p = Path(value) if Path(value).is_absolute() else src.parent / value
            try:
                if p.is_file():
                    yield p
            except OSError:  # a name the system cannot take is no input
                pass

    for p in walk(resolved["options"]):
        found.append(p)
        if resolved["kind"] == "study" and depth == 0 and p.suffix in (".yaml", ".yml"):
            found += experiment_inputs(p, depth + 1)[1:]
    return found


def _remove_own(trials_dir: Path, streams: list[Path], keep_records: bool) -> None:
    """Remove the stream files this run used (all of them, or only those that hold no record)
    and the trials folder if nothing else is in it; nothing else in it is touched."""
    if trials_dir.is_symlink() or not trials_dir.is_dir():
        return
    for f in streams:
        try:
            if f.is_symlink() or not f.is_file():
                continue
            if not keep_records or f.stat().st_size == 0 or f.name.endswith(".tmp"):
                f.unlink()
        except OSError:
            pass
    try:
        trials_dir.rmdir()
    except OSError:  # something else in it: not ours to remove
        pass


def run_experiment(path: str | Path, out_dir: str | Path, progress: bool = True,
                   headlines: list[str] | None = None, force: bool = False, workers: int = 1,
                   scheduler: Any = None, scheduler_timeout: Any = None) -> Path:
    """Run the experiment in ``path`` and write report.md, results.json, figures and the resolved
    experiment and config into ``out_dir`` (all or nothing). ``headlines``, when given, receives
    what the experiment found in a few lines. Independent trials run on ``workers`` processes or
    the Dask ``scheduler``, and stream beside ``out_dir`` until the output is written; on a
    scheduler, trials wait at most ``scheduler_timeout`` seconds (None: the default of
    :func:`psu_opt.experiments.sweep.scheduler_wait`) while it has no worker, then the run stops.

    Before any work: the experiment is validated, ``out_dir`` is checked as an output (see
    :func:`psu_opt.io.check_output_directory`; it must not hold any input of the run, even with
    ``force``), the trials folder beside it must be a real folder of psu-opt's, the scheduler is
    reached, and ``out_dir`` is locked against a second psu-opt run. A refusal creates nothing."""
    out = Path(out_dir)
    wait_s = scheduler_wait(scheduler_timeout)
    engine = Engine(workers, scheduler, None, progress, wait_s)
    inputs = experiment_inputs(path, resolved=load_experiment(path)[0])
    check_output_directory(out, force, inputs=inputs)
    trials_dir = out.parent / f".{out.name}{TRIALS_SUFFIX}"
    check_private_folder(trials_dir, "*.jsonl*")
    # distributed's own log lines are held back while the run's scheduler is in use (sweep.QUIET_LOGGERS).
    quiet = quiet_distributed() if isinstance(scheduler, str) else contextlib.nullcontext()
    with directory_lock(out), quiet:
        check_output_directory(out, force, inputs=inputs)  # as it is now that it is ours
        check_private_folder(trials_dir, "*.jsonl*")
        client = connect_scheduler(scheduler, wait_s=wait_s) if isinstance(scheduler, str) else None
        streams: list[Path] = []
        done = False
        try:
            if client is not None:
                engine = Engine(1, client, None, progress, wait_s)
            resolved, config, report = _run(path, progress, engine=engine, trials_dir=trials_dir, streams=streams)
            if headlines is not None:
                headlines += report.headlines
            provenance = {"experiment_file": str(path), "config_file": resolved["config"],
                          "version": __version__, "experiment": resolved}
            config_text = dump_yaml(config_to_dict(config))
            written = report.write(out_dir, provenance, config_text, force=force)
            done = True
        finally:
            if client is not None:
                client.close()
            _remove_own(trials_dir, streams, keep_records=not done)
    return written
