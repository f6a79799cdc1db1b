"""Property-based checks: mutated configs, CSVs, model files, experiment files and trials
streams, fed to the commands in-process. Every outcome is a correct result (exit 0 and a whole output) or one line on
stderr with a non-zero exit and no output; never another exception, never a partial output.

A bounded number of examples runs in the normal suite; the deep run is behind the ``slow``
marker: ``python -m pytest -m slow tests/test_properties.py`` (see the README).
"""

from __future__ import annotations

import contextlib
import functools
import io
import json
import re
import tempfile
from pathlib import Path

import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from psu_opt.cli import main
from tests.conftest import PAPER_CONFIG, ROOT
from tests.test_cli_safety import LINKS, ROLES, output_over_input

TARGETS = (ROOT / "experiments" / "targets_12.csv").read_text()
CONFIG = yaml.safe_load(PAPER_CONFIG.read_text())
MODEL = (ROOT / "tests" / "data" / "schema1" / "model_v1.yaml").read_text()

#: Cell contents a fuzzer finds: numbers of every shape, text, non-ASCII, huge and empty.
CELLS = st.one_of(
    st.sampled_from(["", " ", "nan", "inf", "-inf", "1e308", "1e-400", "1_0", "١٢", "0x10", "1,5", "ten", "—",
                     "9" * 400, "\ufeff1", "-0", "+5", ".5", "5.", "1e5", "-1e6", "360", "720", "-90", "30.0000001"]),
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.integers(min_value=-10 ** 30, max_value=10 ** 30).map(str),
    st.text(max_size=12),
)
#: YAML values a fuzzer puts where a config value was.
VALUES = st.one_of(
    st.none(), st.booleans(), st.integers(min_value=-10 ** 400, max_value=10 ** 400),
    st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=8),
    st.lists(st.floats(allow_nan=False, allow_infinity=False, width=32), max_size=4),
    st.dictionaries(st.text(max_size=4), st.integers(), max_size=2),
)


def _run(argv: list[str], out: Path, folder: Path | None = None) -> str:
    """The property: a correct result, or one line and no output; nothing else. ``folder`` is
    where the output lives (``out``'s folder by default), which must hold no temporary leftovers.
    Returns the line on stderr (empty on success)."""
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        code = main(argv)
    if code == 0:
        assert out.exists() and out.stat().st_size > 0, argv
    else:
        lines = err.getvalue().strip().splitlines()
        assert code in (2, 3, 4) and len(lines) == 1 and lines[0].startswith("psu-opt"), (code, err.getvalue())
        assert not out.exists() or code == 4, argv
    folder = out.parent if folder is None else folder
    leftovers = [p.name for p in folder.iterdir() if p.name.startswith(".")]
    assert leftovers == [], leftovers
    return "" if code == 0 else err.getvalue().strip()


def _mutated_csv(text: str, row: int, col: int, cell: str, drop: bool) -> str:
    lines = text.splitlines()
    row = row % len(lines)
    if drop:
        del lines[row]
        return "\n".join(lines) + "\n"
    cells = lines[row].split(",")
    cells[col % len(cells)] = cell.replace("\n", " ").replace("\r", " ")
    lines[row] = ",".join(cells)
    return "\n".join(lines) + "\n"


def _mutated_yaml(doc, path: list[int], value):
    """``doc`` with the value found by following ``path`` (indices into keys) replaced."""
    node = doc
    for step in path[:-1]:
        if isinstance(node, dict) and node:
            node = node[sorted(node)[step % len(node)]]
        elif isinstance(node, list) and node:
            node = node[step % len(node)]
        else:
            break
    if isinstance(node, dict) and node:
        node[sorted(node)[path[-1] % len(node)]] = value
    elif isinstance(node, list) and node:
        node[path[-1] % len(node)] = value
    return doc


def _compensate_targets(row, col, cell, drop):
    with tempfile.TemporaryDirectory() as tmp:
        t, out = Path(tmp) / "t.csv", Path(tmp) / "out" / "c.csv"
        out.parent.mkdir()
        t.write_text(_mutated_csv(TARGETS, row, col, cell, drop), encoding="utf-8")
        _run(["compensate", str(PAPER_CONFIG), str(t), "--out", str(out)], out)


def _with_mutated_yaml(doc, path, value, argv, out_name: str, report: bool = False):
    """Write ``doc`` mutated at ``path`` to in.yaml, run ``argv(in.yaml, out)``, check the property."""
    import copy

    with tempfile.TemporaryDirectory() as tmp:
        src, out = Path(tmp) / "in.yaml", Path(tmp) / "out" / out_name
        out.parent.mkdir()
        src.write_text(yaml.safe_dump(_mutated_yaml(copy.deepcopy(doc), path, value)))
        if report:
            _run(argv(src, out), out / "report.md", out.parent)
        else:
            _run(argv(src, out), out)


def _compensate_config(path, value):
    _with_mutated_yaml(CONFIG, path, value, lambda src, out: [
        "compensate", str(src), str(ROOT / "experiments" / "targets_12.csv"), "--out", str(out)], "c.csv")


def _predict_model(path, value):
    _with_mutated_yaml(yaml.safe_load(MODEL), path, value, lambda src, out: [
        "predict", str(src), str(ROOT / "tests" / "data" / "schema1" / "poses.csv"), "--out", str(out)], "p.csv")


PATHS = st.lists(st.integers(min_value=0, max_value=50), min_size=1, max_size=5)
DATA = (ROOT / "tests" / "data" / "schema1" / "data.csv")
SMALL = {**CONFIG, "identification": {"parameters": ["dd_1", "dl_1", "dh"], "method": "iterated"}}
EXPERIMENT = {"kind": "workspace", "config": str(PAPER_CONFIG),
              "options": {"grid": {"psi": 4, "theta": 3, "phi": 2}, "random_poses": 20, "margin_deg": 5.0}}


def _calibrate_data(row, col, cell, drop):
    with tempfile.TemporaryDirectory() as tmp:
        cfg, data, out = Path(tmp) / "cfg.yaml", Path(tmp) / "d.csv", Path(tmp) / "out" / "m.yaml"
        out.parent.mkdir()
        cfg.write_text(yaml.safe_dump(SMALL))
        data.write_text(_mutated_csv(DATA.read_text(), row, col, cell, drop), encoding="utf-8")
        _run(["calibrate", str(cfg), str(data), "--out", str(out)], out)


#: A config with every set-up limit, for ``plan``.
LIMITED = {**CONFIG, "identification": {"parameters": "paper-26"},
           "limits": {"stroke_mm": [250.0, 600.0], "spherical_cone_deg": 28.0,
                      "u_joint_deg": {"radial": [-60.0, 60.0], "tangential": [-80.0, 40.0]},
                      "line_of_sight": {"acceptance_deg": 85.0, "normals": {"T1": [-0.9, 0.3, -0.3],
                                                                              "T2": [-0.9, 0.3, -0.3],
                                                                              "T3": [-0.9, 0.3, -0.3]}},
                      "min_spacing_deg": 1.0}}


def _plan_limits(path, value):
    _with_mutated_yaml(LIMITED, path, value, lambda src, out: [
        "plan", str(src), "--poses", "12", "--candidates", "40", "--out", str(out), "-q"], "p.csv")


_MIXED: list[str] = []


def _mixed_text() -> str:
    """Mixed data (Eq. 35) of the small config, simulated once."""
    if not _MIXED:
        with tempfile.TemporaryDirectory() as tmp:
            errors, out = Path(tmp) / "e.yaml", Path(tmp) / "m.csv"
            errors.write_text("errors: {dd_1: 0.3, dl_1: -0.2, frame_g: 0.05}\n")
            with contextlib.redirect_stdout(io.StringIO()):
                assert main(["simulate", str(PAPER_CONFIG), str(ROOT / "tests" / "data" / "schema1" / "poses.csv"),
                             "--errors", str(errors), "--out", str(out), "--kind", "mixed"]) == 0
            _MIXED.append(out.read_text())
    return _MIXED[0]


def _calibrate_mixed(row, col, cell, drop):
    with tempfile.TemporaryDirectory() as tmp:
        cfg, data, out = Path(tmp) / "cfg.yaml", Path(tmp) / "d.csv", Path(tmp) / "out" / "m.yaml"
        out.parent.mkdir()
        cfg.write_text(yaml.safe_dump({**SMALL, "identification": {"parameters": ["dd_1", "dl_1", "frame_g"],
                                                                     "method": "iterated"}}))
        data.write_text(_mutated_csv(_mixed_text(), row, col, cell, drop), encoding="utf-8")
        _run(["calibrate", str(cfg), str(data), "--out", str(out)], out)


def _run_experiment(path, value):
    _with_mutated_yaml(EXPERIMENT, path, value, lambda src, out: ["run", str(src), "--out", str(out), "-q"], "res",
                       report=True)


def _stream_trial(payload: int) -> dict:
    """A cheap deterministic trial, for the stream attacks."""
    return {"value": payload * 2.5, "text": f"t{payload}", "nested": {"list": [payload, 1e-300, -0.0]}}


STREAM_ITEMS = [((("k", i), ("name", "x")), i) for i in range(5)]
#: What an attacker does to a stream: flip a byte, insert bytes, delete a span, cut the file, or
#: put a YAML-ish value somewhere in one record (with its checksum kept or dropped).
STREAM_ATTACKS = st.lists(st.one_of(
    st.tuples(st.just("flip"), st.integers(0, 10 ** 6), st.integers(0, 255)),
    st.tuples(st.just("insert"), st.integers(0, 10 ** 6), st.binary(min_size=1, max_size=40)),
    st.tuples(st.just("delete"), st.integers(0, 10 ** 6), st.integers(1, 200)),
    st.tuples(st.just("cut"), st.integers(0, 10 ** 6), st.just(0)),
    st.tuples(st.just("edit"), PATHS, VALUES, st.booleans()),
), min_size=1, max_size=4)


def _attacked(data: bytes, attack) -> bytes:
    kind = attack[0]
    if kind == "edit":
        _, path, value, keep_sum = attack
        lines = data.split(b"\n")
        i = path[0] % max(len(lines) - 1, 1)
        try:
            item = json.loads(lines[i])
        except ValueError:
            return data
        if not isinstance(item, dict):
            return data
        _mutated_yaml(item, path[1:] or [0], value)
        if not keep_sum:
            item.pop("sha256", None)
        try:
            lines[i] = json.dumps(item).encode()
        except (TypeError, ValueError, OverflowError):
            return data
        return b"\n".join(lines)
    at = attack[1] % (len(data) + 1)
    if kind == "flip":
        return data[:at] + bytes([attack[2]]) + data[at + 1:]
    if kind == "insert":
        return data[:at] + attack[2] + data[at:]
    if kind == "delete":
        return data[:at] + data[at + attack[2]:]
    return data[:at]


def _attack_stream(attacks):
    """Resume from an attacked stream: every trial is as a clean run makes it (an edited record is
    redone, never trusted), and nothing but warnings is said; the stream is clean afterwards."""
    from psu_opt.experiments.sweep import Engine, read_stream, run_trials

    with tempfile.TemporaryDirectory() as tmp:
        stream = Path(tmp) / "trials.jsonl"
        clean = run_trials(Engine(stream=stream, progress=False), _stream_trial, STREAM_ITEMS)
        data = stream.read_bytes()
        for attack in attacks:
            data = _attacked(data, attack)
        stream.write_bytes(data)
        assert run_trials(Engine(stream=stream, progress=False), _stream_trial, STREAM_ITEMS) == clean
        assert read_stream(stream) == clean


_SWEEP = {"kind": "linear_vs_nonlinear", "config": str(PAPER_CONFIG), "seed": 5,
          "options": {"error_scale": [1.0], "home_offset_mm": [0.0], "noise_mm": [0.015], "poses": [30],
                      "repetitions": 2, "methods": ["linear", "iterated"], "validation_poses": 10,
                      "headline_poses": 30}}
_SWEEP_STREAM: list = []


def _sweep_stream() -> tuple[str, bytes, dict]:
    """(stream file name, its bytes, the clean results' trials) of the small sweep, made once: a
    run stopped just before its report is written leaves its stream."""
    from unittest import mock

    from psu_opt.experiments import report

    if not _SWEEP_STREAM:
        with tempfile.TemporaryDirectory() as tmp:
            exp, out = Path(tmp) / "lvn.yaml", Path(tmp) / "res"
            exp.write_text(yaml.safe_dump(_SWEEP))
            with mock.patch.object(report.Report, "write", side_effect=KeyboardInterrupt), \
                    contextlib.redirect_stderr(io.StringIO()):
                assert main(["run", str(exp), "--out", str(out), "-q"]) == 130
            (stream,) = (Path(tmp) / ".res.psu_opt_trials").iterdir()
            data = stream.read_bytes()
            assert main(["run", str(exp), "--out", str(out), "-q"]) == 0
            trials = json.loads((out / "results.json").read_text())["trials"]
            _SWEEP_STREAM.append((stream.name, data, trials))
    return _SWEEP_STREAM[0]


def _without_seconds(x):
    if isinstance(x, dict):
        return {k: _without_seconds(v) for k, v in x.items() if k != "seconds"}
    if isinstance(x, list):
        return [_without_seconds(v) for v in x]
    return x


def _run_attacked_stream(attacks):
    """``run`` resuming from an attacked stream: exit 0 with the clean run's trials, or one line."""
    name, data, trials = _sweep_stream()
    with tempfile.TemporaryDirectory() as tmp:
        exp, out = Path(tmp) / "lvn.yaml", Path(tmp) / "res"
        exp.write_text(yaml.safe_dump(_SWEEP))
        (Path(tmp) / ".res.psu_opt_trials").mkdir()
        for attack in attacks:
            data = _attacked(data, attack)
        (Path(tmp) / ".res.psu_opt_trials" / name).write_bytes(data)
        _run(["run", str(exp), "--out", str(out), "-q"], out / "report.md", Path(tmp))
        if out.exists():
            got = json.loads((out / "results.json").read_text())["trials"]
            assert _without_seconds(got) == _without_seconds(trials)
#: Every kind of YAML file a command reads, as a document and the command that reads it from ``src``.
ALIAS_TARGETS = {
    "config": (CONFIG, lambda src, out: ["compensate", str(src), str(ROOT / "experiments" / "targets_12.csv"),
                                         "--out", str(out)]),
    "errors": ({"errors": {"dd_1": 0.3, "dl_1": -0.2}}, lambda src, out: [
        "simulate", str(PAPER_CONFIG), str(ROOT / "tests" / "data" / "schema1" / "poses.csv"), "--errors", str(src),
        "--out", str(out)]),
    "experiment": (EXPERIMENT, lambda src, out: ["run", str(src), "--out", str(out), "-q"]),
    "model": (yaml.safe_load(MODEL), lambda src, out: [
        "predict", str(src), str(ROOT / "tests" / "data" / "schema1" / "poses.csv"), "--out", str(out)]),
}


def _placed(doc, path: list[int], value):
    """``doc`` with ``value`` put at the place ``path`` leads to (indices into keys), always somewhere:
    it goes down while there are steps left and the node there holds more."""
    node = doc
    for k, step in enumerate(path):
        keys = sorted(node) if isinstance(node, dict) else list(range(len(node)))
        key = keys[step % len(keys)]
        if k + 1 < len(path) and isinstance(node[key], (dict, list)) and node[key]:
            node = node[key]
            continue
        node[key] = value
        return doc
    return doc


def _alias_bomb(kind, path, width, depth, recursive):
    """A "billion laughs" value (``width`` shared lists of the level below, ``depth`` levels; or a
    list that holds itself) put anywhere in any YAML file a command reads: one prompt line that
    names the alias when the aliases would add more than the loader's bound, and the usual property
    (a whole result or one line) when they add less."""
    import copy

    from psu_opt.io import MAX_YAML_ALIAS_NODES

    value: list = ["lol"] * width
    size, added = 1 + width, 0  # nodes of one level once expanded; nodes the aliases add
    for _ in range(depth):
        value, size, added = [value] * width, 1 + width * size, added + (width - 1) * size
    if recursive:
        value = [value, 1]
        value.append(value)
    doc, argv = ALIAS_TARGETS[kind]
    with tempfile.TemporaryDirectory() as tmp:
        src, out = Path(tmp) / "in.yaml", Path(tmp) / "out" / ("res" if kind == "experiment" else "o.csv")
        out.parent.mkdir()
        src.write_text(yaml.safe_dump(_placed(copy.deepcopy(doc), path, value)))
        line = _run(argv(src, out), out / "report.md" if kind == "experiment" else out, out.parent)
    if added > MAX_YAML_ALIAS_NODES:  # the bomb comes before the list's alias to itself
        assert re.search(rf"in\.yaml:\d+: alias \*id\d+ expands the document past {MAX_YAML_ALIAS_NODES:,} nodes",
                         line), line
    elif recursive:
        assert re.search(r"in\.yaml:\d+: alias \*id\d+ refers to the node that contains it", line), line
    else:
        assert "alias" not in line, line


def _output_over_input(command_role, kind):
    """Any writing command with its output naming any of its inputs (as given, or through a
    symbolic or hard link): refused in one line, every input unchanged, nothing written."""
    with tempfile.TemporaryDirectory() as tmp:
        code, err = output_over_input(Path(tmp), *command_role, kind)
    lines = err.strip().splitlines()
    assert code == 2 and len(lines) == 1 and "is the same file as the" in lines[0], (command_role, kind, err)


def _csv(rows: int, cols: int) -> tuple:
    """Strategies of a CSV mutation: the row, the column, the new cell, or dropping the row."""
    return st.integers(0, rows), st.integers(0, cols), CELLS, st.booleans()


def _quick_and_deep(check, strategies: tuple, quick: int, deep: int = 2000):
    """Two tests of one property: ``quick`` examples in the normal suite, ``deep`` behind ``slow``."""
    def make(n):
        @functools.wraps(check)
        def test(*args, **kwargs):
            check(*args, **kwargs)
        return settings(max_examples=n, deadline=None, suppress_health_check=list(HealthCheck))(given(*strategies)(test))
    return make(quick), pytest.mark.slow(make(deep))


test_mutated_targets_csv, test_deep_mutated_targets_csv = _quick_and_deep(_compensate_targets, _csv(20, 5), 25)
test_mutated_config, test_deep_mutated_config = _quick_and_deep(_compensate_config, (PATHS, VALUES), 25)
test_mutated_model_file, test_deep_mutated_model_file = _quick_and_deep(_predict_model, (PATHS, VALUES), 25)
test_mutated_measurement_csv, test_deep_mutated_measurement_csv = _quick_and_deep(_calibrate_data, _csv(40, 8), 10,
                                                                                  300)
test_mutated_experiment_file, test_deep_mutated_experiment_file = _quick_and_deep(_run_experiment, (PATHS, VALUES),
                                                                                  10, 300)
test_mutated_limits_for_plan, test_deep_mutated_limits_for_plan = _quick_and_deep(_plan_limits, (PATHS, VALUES), 8, 300)
test_mutated_mixed_csv, test_deep_mutated_mixed_csv = _quick_and_deep(_calibrate_mixed, _csv(40, 11), 8, 300)
test_stream_attacks, test_deep_stream_attacks = _quick_and_deep(_attack_stream, (STREAM_ATTACKS,), 40)
test_run_stream_attacks, test_deep_run_stream_attacks = _quick_and_deep(_run_attacked_stream, (STREAM_ATTACKS,), 2,
                                                                        100)
test_alias_bomb, test_deep_alias_bomb = _quick_and_deep(
    _alias_bomb, (st.sampled_from(sorted(ALIAS_TARGETS)), PATHS, st.integers(1, 12), st.integers(0, 12), st.booleans()),
    12, 300)
test_output_over_input, test_deep_output_over_input = _quick_and_deep(
    _output_over_input, (st.sampled_from(ROLES), st.sampled_from(LINKS)), 10, 300)
