"""Load an experiment YAML, validate it once, dispatch to its kind, write the report."""

from __future__ import annotations

import copy
import hashlib
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

from psu_opt import __version__
from psu_opt.config import Config, config_from_dict, config_to_dict, load_yaml
from psu_opt.exceptions import InputError
from psu_opt.experiments.sweep import Engine, connect_scheduler, run_trials, stream_temporary
from psu_opt.io import (check_output_directory, check_private_folder, directory_lock, dump_yaml, short_key,
                        short_repr)

#: Beside an output DIR, the folder where a run's finished trials stream, so that a run stopped
#: part-way resumes; the run's own stream files are removed once the output is written (and the
#: folder, when nothing else is in it).
TRIALS_SUFFIX = ".psu_opt_trials"


@dataclass(frozen=True)
class Context:
    """What an experiment kind gets: its validated options, the config, a seeded generator."""

    name: str
    source: Path
    config: Config
    options: dict[str, Any]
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


def _kinds() -> dict[str, tuple[dict[str, Any], Callable]]:
    from psu_opt.experiments import (calibration, compensation, linear_nonlinear, planning, sensitivity, study, verify,
                                     workspace)

    return {
        "pose_planning": (planning.DEFAULTS, planning.run),
        "linear_vs_nonlinear": (linear_nonlinear.DEFAULTS, linear_nonlinear.run),
        "study": (study.DEFAULTS, study.run),
        "compensation": (compensation.SIM_DEFAULTS, compensation.run_simulated),
        "paper_data": (compensation.PAPER_DEFAULTS, compensation.run_paper),
        "simulate_calibration": (calibration.DEFAULTS, calibration.run),
        "workspace": (workspace.DEFAULTS, workspace.run),
        "verify_error_model": (verify.DEFAULTS, verify.run),
        "sensitivity": (sensitivity.DEFAULTS, sensitivity.run),
    }


#: Stated ranges of the experiments' numeric options, by kind and dotted option name; a list
#: option's every element is held to its range (and the list must not be empty). Options not
#: named here are checked for type only.
LIMITS: dict[str, dict[str, tuple[float, float]]] = {
    "verify_error_model": {"limb": (1, 3), "scales": (1e-6, 100.0), "poses_deg.theta": (0.0, 60.0)},
    "sensitivity": {"draws": (1, 1e6), "threshold": (0.0, 1.0), "workspace_sample.count": (1, 1e6),
                    "joint.poses": (1, 1e6), "joint.exact_subsample": (1, 1e5), "limbs": (1, 3)},
    "workspace": {"grid.psi": (2, 400), "grid.theta": (2, 400), "grid.phi": (2, 400), "random_poses": (1, 1e6),
                  "margin_deg": (0.0, 30.0)},
    "simulate_calibration": {"poses": (1, 1e4), "noise_mm": (0.0, 10.0), "repetitions": (0, 1e4),
                             "validation_poses": (1, 1e5)},
    "compensation": {"poses": (1, 1e4), "noise_mm": (0.0, 10.0), "error_scale": (0.0, 100.0),
                     "validation_poses": (1, 1e5), "table_poses": (0, 1e4)},
    "linear_vs_nonlinear": {"error_scale": (0.0, 100.0), "home_offset_mm": (0.0, 50.0), "noise_mm": (1e-6, 10.0),
                            "poses": (1, 1e4), "repetitions": (1, 1e4), "validation_poses": (1, 1e5),
                            "linear_factor": (1.0, 1e3), "headline_poses": (1, 1e4)},
    "pose_planning": {"poses": (1, 1e4), "reference_poses": (1, 1e4), "candidates": (1, 1e5), "noise_mm": (1e-6, 10.0),
                      "random_designs": (1, 1e4), "validation_poses": (1, 1e5)},
}


def _check_limits(source: str, kind: str, options: dict[str, Any]) -> None:
    """Hold each limited option (or every element of a list option) to its stated range."""
    for key, (lo, hi) in LIMITS.get(kind, {}).items():
        head, _, field = key.partition(".")
        value = options.get(head)
        if value == "auto":  # a size the experiment works out itself
            continue
        if isinstance(value, dict):
            values, where = [value.get(field)], f"options.{key}"
        elif isinstance(value, list):
            if not value:
                raise InputError(f"{source}: options.{head}: expected a non-empty list")
            # poses_deg.theta: the second element of each [psi, theta, phi]
            values = [row[1] if field and isinstance(row, list) and len(row) == 3 else row for row in value]
            where = f"options.{head}" + (f" ({field})" if field else "")
        else:
            values, where = [value], f"options.{key}"
        for v in values:
            ok = not isinstance(v, bool) and isinstance(v, (int, float)) and math.isfinite(v) and lo <= v <= hi
            if not ok:
                raise InputError(f"{source}: {where}: expected numbers in [{lo:g}, {hi:g}], got {str(v)[:40]}")


def _merge_options(source: str, defaults: dict[str, Any], given: Any, key: str = "options") -> dict[str, Any]:
    if given is None:
        given = {}
    if not isinstance(given, dict):
        raise InputError(f"{source}: {key}: expected a mapping, got {type(given).__name__}")
    out = copy.deepcopy(defaults)
    for k, v in given.items():
        if k not in defaults:
            raise InputError(f"{source}: {key}.{short_key(k)}: unknown option (allowed: {', '.join(sorted(defaults))})")
        d = defaults[k]
        if isinstance(d, dict):
            out[k] = _merge_options(source, d, v, f"{key}.{k}")
            continue
        if isinstance(d, bool):
            ok = isinstance(v, bool)
        elif isinstance(d, (int, float)):
            ok = isinstance(v, (int, float)) and not isinstance(v, bool)
            try:
                ok = ok and math.isfinite(float(v)) and not (isinstance(d, int) and float(v) != int(v))
            except OverflowError:
                ok = False
            if ok:
                v = type(d)(v)
        elif d == "auto":  # worked out by the experiment unless given: any value, the experiment checks it
            ok = True
        elif isinstance(d, str):
            ok = isinstance(v, str)
        elif isinstance(d, list):
            ok = isinstance(v, list) and _list_like(v, d)
        else:
            ok = d is None or isinstance(v, type(d))
        if not ok:
            raise InputError(f"{source}: {key}.{k}: expected {type(d).__name__} like {short_repr(d)}, "
                             f"got {short_repr(v)}")
        out[k] = v
    return out


def _list_like(value: list, default: list) -> bool:
    """Whether ``value``'s elements are of the kind the default's are (numbers, text, or lists of
    either): the checks a list option needs before any step uses it."""
    if not default:
        return True
    proto = default[0]

    def like(v, p) -> bool:
        if isinstance(p, list):
            return isinstance(v, list) and (not p or all(like(x, p[0]) for x in v))
        if isinstance(p, str):
            return isinstance(v, str)
        if isinstance(p, (int, float)) and not isinstance(p, bool):
            return not isinstance(v, bool) and isinstance(v, (int, float)) and math.isfinite(v)
        return True

    return all(like(v, proto) for v in value)


def load_experiment(path: str | Path) -> tuple[dict[str, Any], Config]:
    """Validate an experiment file; returns the resolved spec and the loaded config."""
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
    defaults, _ = kinds[spec["kind"]]
    resolved = {
        "kind": spec["kind"],
        "title": str(spec.get("title", spec["kind"])),
        "config": str(cfg_path),
        "seed": seed,
        "options": _merge_options(str(src), defaults, spec.get("options")),
    }
    _check_limits(str(src), spec["kind"], resolved["options"])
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
    resolved, config = load_experiment(path)
    if nested and resolved["kind"] == "study":
        raise InputError("is itself a study; studies do not nest")
    _, run = _kinds()[resolved["kind"]]
    stream = None if trials_dir is None else trials_stream(trials_dir, resolved, config)
    if stream is not None and streams is not None:
        streams += [stream, stream_temporary(stream)]
    ctx = Context(name=resolved["title"], source=Path(path).resolve(), config=config,
                  options=resolved["options"], seed=resolved["seed"], progress=progress,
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
                   scheduler: Any = None) -> Path:
    """Run the experiment in ``path`` and write report.md, results.json, figures and the resolved
    experiment and config into ``out_dir`` (all or nothing). ``headlines``, when given, receives
    what the experiment found in a few lines. Independent trials run on ``workers`` processes or
    the Dask ``scheduler``, and stream beside ``out_dir`` until the output is written.

    Before any work: the experiment is validated, ``out_dir`` is checked as an output (see
    :func:`psu_opt.io.check_output_directory`; it must not hold any input of the run, even with
    ``force``), the trials folder beside it must be a real folder of psu-opt's, the scheduler is
    reached, and ``out_dir`` is locked against a second psu-opt run. A refusal creates nothing."""
    out = Path(out_dir)
    engine = Engine(workers, scheduler, None, progress)
    inputs = experiment_inputs(path, resolved=load_experiment(path)[0])
    check_output_directory(out, force, inputs=inputs)
    trials_dir = out.parent / f".{out.name}{TRIALS_SUFFIX}"
    check_private_folder(trials_dir, "*.jsonl*")
    with directory_lock(out):
        check_output_directory(out, force, inputs=inputs)  # as it is now that it is ours
        check_private_folder(trials_dir, "*.jsonl*")
        client = connect_scheduler(scheduler) if isinstance(scheduler, str) else None
        streams: list[Path] = []
        done = False
        try:
            if client is not None:
                engine = Engine(1, client, None, progress)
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
