"""Progress on the steps a user waits for (issue 29 item 6): ``export``, ``validate``, ``calibrate
--report`` and ``plan --from-model``. The library reports each named step, in order, to an optional
``progress(step)`` callback, and gives the same results with it as without; the command line shows
a bar on stderr (its description), none with ``-q``, and stdout is the same either way."""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path

import numpy as np
import pytest

from psu_opt.cli import main
from psu_opt.config import load_config
from psu_opt.design import PLAN_STEPS, plan_poses
from psu_opt.design.planner import MODEL_COMMANDS_STEP
from psu_opt.experiments.calibration_report import PREDICTED_POSES, write_calibration_report
from psu_opt.experiments.validation_report import REPORT_WRITTEN, VALIDATION_REPORT_STEPS, write_validation_report
from psu_opt.export import build_export
from psu_opt.identification import identify
from psu_opt.manipulator import ManipulatorModel, load_model
from psu_opt.measurement import read_measurements
from psu_opt.sampled_maximum import sampled_maximum
from psu_opt.validation import VALIDATE_STEPS, validate, validate_by_station
from tests.conftest import PAPER_CONFIG, ROOT

SCHEMA1 = ROOT / "tests" / "data" / "schema1"
MODEL, DATA = SCHEMA1 / "model_v1.yaml", SCHEMA1 / "data.csv"
HEXAPOD = ROOT / "configs" / "hexapod.yaml"


def _same(a, b) -> None:
    """Equal, arrays and dataclasses included, to the bit (NaN where NaN)."""
    if dataclasses.is_dataclass(a) and not isinstance(a, type):
        assert type(a) is type(b)
        for f in dataclasses.fields(a):
            _same(getattr(a, f.name), getattr(b, f.name))
    elif isinstance(a, dict):
        assert a.keys() == b.keys()
        for k in a:
            _same(a[k], b[k])
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b)
        for x, y in zip(a, b):
            _same(x, y)
    elif isinstance(a, np.ndarray):
        np.testing.assert_array_equal(a, b)
    elif isinstance(a, float) and np.isnan(a):
        assert isinstance(b, float) and np.isnan(b)
    else:
        assert a == b


def _files(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


@pytest.fixture(scope="module")
def model():
    return load_model(MODEL)


@pytest.fixture(scope="module")
def meas(model):
    return read_measurements(DATA, model.config)


def test_export_reports_its_steps_in_order_and_the_same_document(model, monkeypatch):
    import psu_opt.mechanisms.psu_s.export as psu_s_export

    monkeypatch.setattr(psu_s_export, "FIT_POSES", 300)  # a smaller fit, the same steps
    seen: list[str] = []
    with_bar, without = build_export(model, progress=seen.append), build_export(model)
    _same(with_bar.document, without.document)
    expected = [r"the full model's commands at \d+ fit poses", "the effective geometry fit",
                r"deviation search: interior sample \(4000 poses\)", r"deviation search: boundary grid \(\d+ poses\)"]
    assert len(seen) >= len(expected) and all(re.fullmatch(e, s) for e, s in zip(expected, seen)), seen
    polishes = seen[len(expected):]  # none where the deviation is round-off
    assert polishes == [f"deviation search: polish {k} of {len(polishes)}" for k in range(1, len(polishes) + 1)]


def test_the_sampled_maximum_reports_each_polish():
    """A deviation largest inside a face: the search polishes from three starts."""
    lo, hi = np.zeros(2), np.ones(2)
    bump = lambda x: np.exp(-np.sum((x - [0.3, 1.0]) ** 2, axis=1) / 0.05)  # noqa: E731
    interior = np.random.default_rng(0).uniform(lo, hi, (200, 2))
    seen: list[str] = []
    found = sampled_maximum(bump, lo, hi, interior, (5, 5), progress=seen.append)
    _same(found, sampled_maximum(bump, lo, hi, interior, (5, 5)))
    assert len(found.polishes) == 3
    assert seen == ["interior sample (200 poses)", "boundary grid (16 poses)", "polish 1 of 3", "polish 2 of 3",
                    "polish 3 of 3"]


def test_the_hexapod_export_reports_both_searches():
    nominal = ManipulatorModel.nominal(load_config(HEXAPOD))
    seen: list[str] = []
    _same(build_export(nominal, progress=seen.append).document, build_export(nominal).document)
    # Exact for the model: round-off, so neither search polishes.
    assert [re.sub(r" \(\d+ poses\)", "", s) for s in seen] == [
        f"{u} deviation search: {w}" for u in ("mm", "deg") for w in ("interior sample", "boundary grid")]


@pytest.mark.parametrize("registration", ["model", "translation"])
def test_validate_reports_its_steps_and_the_same_validation(model, meas, registration):
    seen: list[str] = []
    _same(validate(model, meas, registration, progress=seen.append), validate(model, meas, registration))
    assert seen == list(VALIDATE_STEPS)
    seen.clear()
    _same(validate_by_station(model, meas, progress=seen.append), validate_by_station(model, meas))
    assert seen == list(VALIDATE_STEPS)


def test_the_validation_report_reports_its_steps_and_the_same_files(model, meas, tmp_path):
    val = validate(model, meas)
    seen: list[str] = []
    write_validation_report(tmp_path / "a", val, model, model_file=MODEL, data_file=DATA, progress=seen.append)
    write_validation_report(tmp_path / "b", val, model, model_file=MODEL, data_file=DATA)
    assert seen == list(VALIDATION_REPORT_STEPS)
    assert _files(tmp_path / "a") == _files(tmp_path / "b")


def test_the_calibration_report_reports_its_steps_and_the_same_files(model, meas, tmp_path):
    from psu_opt.accuracy import predicted_accuracy, workspace_sample

    result = identify(model.config, meas)
    sample = workspace_sample(model.config)
    accuracy = (sample, predicted_accuracy(result, sample))
    seen: list[str] = []
    write_calibration_report(tmp_path / "a", result, meas, config_file="c.yaml", data_file=DATA, accuracy=accuracy,
                             progress=seen.append)
    write_calibration_report(tmp_path / "b", result, meas, config_file="c.yaml", data_file=DATA, accuracy=accuracy)
    assert seen == list(VALIDATE_STEPS) + [PREDICTED_POSES, "residuals_qq.png", "poses.png",
                                           "predicted_accuracy.png", REPORT_WRITTEN]
    assert _files(tmp_path / "a") == _files(tmp_path / "b")


def test_plan_from_a_model_reports_the_models_commands_first_and_the_same_plan(model):
    seen: list[str] = []
    plan = lambda **kw: plan_poses(model.config, 12, "D", np.random.default_rng(3), 60, model=model, **kw)  # noqa: E731
    _same(plan(progress=seen.append), plan())
    assert seen == [MODEL_COMMANDS_STEP, *PLAN_STEPS]


# ---- the command line ---------------------------------------------------------------------------

def _commands(tmp: Path) -> dict[str, tuple[str, list[str]]]:
    """Each command on small inputs: (the bar's description, argv less -q), outputs under ``tmp``."""
    return {
        "export": ("exporting", ["export", str(PAPER_CONFIG), "--out", str(tmp / "e.json")]),
        "validate": ("validating", ["validate", str(MODEL), str(DATA), "--report", str(tmp / "v")]),
        "calibrate": ("writing the report", ["calibrate", str(PAPER_CONFIG), str(DATA), "--out", str(tmp / "m.yaml"),
                                             "--report", str(tmp / "c")]),
        "plan": ("planning", ["plan", "--from-model", str(MODEL), "--poses", "12", "--candidates", "60",
                              "--out", str(tmp / "p.csv")]),
    }


@pytest.mark.parametrize("command", ["export", "validate", "calibrate", "plan"])
def test_the_bar_is_on_stderr_and_minus_q_silences_it(command, tmp_path, capsys):
    desc, argv = _commands(tmp_path / "bar")[command]
    (tmp_path / "bar").mkdir()
    assert main(argv) == 0
    shown = capsys.readouterr()
    assert desc in shown.err and "step" in shown.err, shown.err
    _, argv = _commands(tmp_path / "quiet")[command]
    (tmp_path / "quiet").mkdir()
    assert main(["-q"] + argv) == 0
    quiet = capsys.readouterr()
    assert quiet.err == ""
    timings = lambda text: re.sub(r"\d+(\.\d+)? s\b", "<t> s", text)  # noqa: E731  (the fit's solve time)
    assert timings(quiet.out) == timings(shown.out.replace(str(tmp_path / "bar"), str(tmp_path / "quiet")))
    assert desc not in shown.out  # never on stdout


def test_a_refusal_before_any_step_is_one_line_with_no_bar(tmp_path, capsys):
    hexapod = tmp_path / "hexapod.yaml"
    hexapod.write_text(HEXAPOD.read_text())
    assert main(["export", str(hexapod), "--out", str(tmp_path / "g.json"), "--format", "grid"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "\r" not in err and "no grid form" in err, err
