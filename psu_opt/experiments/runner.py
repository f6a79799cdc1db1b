"""Load an experiment YAML, validate it once, dispatch to its kind, write the report."""

from __future__ import annotations

import copy
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np
import yaml

from psu_opt import __version__
from psu_opt.config import Config, config_from_dict, config_to_dict, load_yaml
from psu_opt.exceptions import InputError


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
    from psu_opt.experiments import calibration, compensation, planning, sensitivity, study, verify, workspace

    return {
        "pose_planning": (planning.DEFAULTS, planning.run),
        "study": (study.DEFAULTS, study.run),
        "compensation": (compensation.SIM_DEFAULTS, compensation.run_simulated),
        "paper_data": (compensation.PAPER_DEFAULTS, compensation.run_paper),
        "simulate_calibration": (calibration.DEFAULTS, calibration.run),
        "workspace": (workspace.DEFAULTS, workspace.run),
        "verify_error_model": (verify.DEFAULTS, verify.run),
        "sensitivity": (sensitivity.DEFAULTS, sensitivity.run),
    }


def _merge_options(source: str, defaults: dict[str, Any], given: Any, key: str = "options") -> dict[str, Any]:
    if given is None:
        given = {}
    if not isinstance(given, dict):
        raise InputError(f"{source}: {key}: expected a mapping, got {type(given).__name__}")
    out = copy.deepcopy(defaults)
    for k, v in given.items():
        if k not in defaults:
            raise InputError(f"{source}: {key}.{k}: unknown option (allowed: {', '.join(sorted(defaults))})")
        d = defaults[k]
        if isinstance(d, dict):
            out[k] = _merge_options(source, d, v, f"{key}.{k}")
            continue
        if isinstance(d, bool):
            ok = isinstance(v, bool)
        elif isinstance(d, (int, float)):
            ok = isinstance(v, (int, float)) and not isinstance(v, bool)
            if ok and isinstance(d, int) and not isinstance(d, bool) and float(v) != int(v):
                ok = False
            if ok:
                v = type(d)(v)
        elif isinstance(d, str):
            ok = isinstance(v, str)
        elif isinstance(d, list):
            ok = isinstance(v, list)
        else:
            ok = d is None or isinstance(v, type(d))
        if not ok:
            raise InputError(f"{source}: {key}.{k}: expected {type(d).__name__} like {d!r}, got {v!r}")
        out[k] = v
    return out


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
    if spec["kind"] not in kinds:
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
    return resolved, config


def _run(path: str | Path, progress: bool, nested: bool = False):
    """(resolved spec, config, report) of the experiment in ``path``."""
    resolved, config = load_experiment(path)
    if nested and resolved["kind"] == "study":
        raise InputError("is itself a study; studies do not nest")
    _, run = _kinds()[resolved["kind"]]
    ctx = Context(name=resolved["title"], source=Path(path).resolve(), config=config,
                  options=resolved["options"], seed=resolved["seed"], progress=progress,
                  run_part=lambda part: _run_part(part, progress))
    return resolved, config, run(ctx)


def _run_part(path: Path, progress: bool):
    resolved, _, report = _run(path, progress, nested=True)
    return resolved, report


def run_experiment(path: str | Path, out_dir: str | Path, progress: bool = True,
                   headlines: list[str] | None = None, force: bool = False) -> Path:
    """Run the experiment in ``path`` and write report.md, results.json, figures and the resolved
    experiment and config into ``out_dir`` (all or nothing). ``headlines``, when given, receives
    what the experiment found in a few lines."""
    resolved, config, report = _run(path, progress)
    if headlines is not None:
        headlines += report.headlines
    provenance = {"experiment_file": str(path), "config_file": resolved["config"],
                  "version": __version__, "experiment": resolved}
    config_text = yaml.safe_dump(config_to_dict(config), sort_keys=False)
    return report.write(out_dir, provenance, config_text, force=force)
