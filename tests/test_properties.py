"""Property-based checks: mutated configs, CSVs, model files and experiment files, fed to the
commands in-process. Every outcome is a correct result (exit 0 and a whole output) or one line on
stderr with a non-zero exit and no output; never another exception, never a partial output.

A bounded number of examples runs in the normal suite; the deep run is behind the ``slow``
marker: ``python -m pytest -m slow tests/test_properties.py`` (see the README).
"""

from __future__ import annotations

import contextlib
import functools
import io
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


def _run(argv: list[str], out: Path, folder: Path | None = None) -> None:
    """The property: a correct result, or one line and no output; nothing else. ``folder`` is
    where the output lives (``out``'s folder by default), which must hold no temporary leftovers."""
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
test_output_over_input, test_deep_output_over_input = _quick_and_deep(
    _output_over_input, (st.sampled_from(ROLES), st.sampled_from(LINKS)), 10, 300)
