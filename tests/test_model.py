"""The model layer: one object for the nominal and calibrated machine, saved and reloaded exactly,
old files still readable, hand-edited ones checked, caches keyed on what they depend on."""

import dataclasses
import shutil

import numpy as np
import pytest
import yaml

from psu_opt.cli import main
from psu_opt.compensation import commands, predict_rotations
from psu_opt.config import Registration
from psu_opt.mechanisms import build_catalog
from psu_opt.exceptions import InputError
from psu_opt.identification import identify
from psu_opt.identification.records import FlaggedReading, ResidualSummary, SolverStatus
from psu_opt.measurement import measurement_model, simulate
from psu_opt.manipulator import MODEL_SCHEMA, ManipulatorModel, load_model
from tests.conftest import (ROOT, TABLE5_GIVEN, TARGETS, assert_one_line as _one_line, random_angles,
                            with_identification, workspace_poses)

SCHEMA1 = ROOT / "tests" / "data" / "schema1"
SCHEMA2 = ROOT / "tests" / "data" / "schema2"


@pytest.fixture(scope="module")
def fit(cfg):
    d = workspace_poses(cfg, 30, seed=21)
    meas = simulate(cfg, d, build_catalog(cfg).vector(TABLE5_GIVEN), np.random.default_rng(22))
    return identify(cfg, meas, "iterated", "paper-26")


def test_identify_returns_a_model_with_typed_records(fit):
    assert isinstance(fit.model, ManipulatorModel) and not fit.model.is_nominal
    assert dict(fit.model.errors) == {n: fit.values[n] for n in fit.identifiability.base}
    assert isinstance(fit.solver, SolverStatus) and fit.solver.success
    assert isinstance(fit.residuals, ResidualSummary) and len(fit.residuals.per_pose) == 30
    assert all(isinstance(f, FlaggedReading) for f in fit.flagged)


def test_a_saved_model_reloads_bit_identically_with_its_record(fit, cfg, tmp_path):
    path = tmp_path / "model.yaml"
    fit.model.save(path)
    disk = load_model(path)
    d = workspace_poses(cfg, 8, seed=23)
    ang = random_angles(cfg, 8, np.random.default_rng(24))
    assert np.array_equal(predict_rotations(fit.model, d), predict_rotations(disk, d))
    assert np.array_equal(commands(fit.model, ang), commands(disk, ang))
    data = yaml.safe_load(path.read_text())
    assert data["psu_opt_model"] == MODEL_SCHEMA
    assert data["solver"]["status"] == fit.solver.status and data["residuals"]["rms"] == fit.residuals.rms
    assert data["registration"] == {**cfg.tracker.registration.to_dict(), "estimate": "translation"}
    # Saving what was loaded writes the same file: nothing of the record is lost on the way.
    again = tmp_path / "again.yaml"
    disk.save(again)
    assert again.read_text() == path.read_text()


def test_a_schema_1_file_loads_and_reproduces_that_version_s_outputs(tmp_path, capsys):
    model = SCHEMA1 / "model_v1.yaml"
    pred, cmd = tmp_path / "pred.csv", tmp_path / "cmd.csv"
    assert main(["predict", str(model), str(SCHEMA1 / "poses.csv"), "--out", str(pred)]) == 0
    assert main(["compensate", str(model), str(ROOT / "experiments" / "targets_12.csv"), "--out", str(cmd)]) == 0
    assert pred.read_bytes() == (SCHEMA1 / "pred_v1.csv").read_bytes()
    assert cmd.read_bytes() == (SCHEMA1 / "cmd_v1.csv").read_bytes()
    assert load_model(model).registration is None  # the config's, which it was identified with


def test_a_schema_2_file_from_before_the_mechanism_seam_reproduces_that_version_s_outputs(tmp_path, capsys):
    """Written by the commit before issue 25 moved the 3-PSU&S behind the mechanism interface: its
    predict and compensate outputs are reproduced byte for byte."""
    model = SCHEMA2 / "model_v2.yaml"
    pred, cmd = tmp_path / "pred.csv", tmp_path / "cmd.csv"
    assert main(["predict", str(model), str(SCHEMA1 / "poses.csv"), "--out", str(pred)]) == 0
    assert main(["compensate", str(model), str(ROOT / "experiments" / "targets_12.csv"), "--out", str(cmd)]) == 0
    assert pred.read_bytes() == (SCHEMA2 / "pred_v2.csv").read_bytes()
    assert cmd.read_bytes() == (SCHEMA2 / "cmd_v2.csv").read_bytes()
    loaded = load_model(model)
    assert loaded.config.mechanism == "psu_s" and not loaded.is_nominal and len(loaded.errors) == 48


def test_an_unknown_schema_is_refused_with_what_to_do(tmp_path, capsys):
    bad = tmp_path / "future.yaml"
    data = yaml.safe_load((SCHEMA1 / "model_v1.yaml").read_text())
    data["psu_opt_model"] = 99
    bad.write_text(yaml.safe_dump(data))
    assert main(["predict", str(bad), str(SCHEMA1 / "poses.csv"), "--out", str(tmp_path / "p.csv")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "unsupported model schema 99" in err and "recalibrate" in err


def test_a_bad_registration_in_a_model_file_names_its_key(tmp_path, capsys):
    src = tmp_path / "m.yaml"
    shutil.copy(SCHEMA1 / "model_v1.yaml", src)
    data = yaml.safe_load(src.read_text())
    data["registration"] = {"rotation": [[1, 0, 0], [0, 1, 0], [0, 0, 2]], "translation_mm": [0, 0, 0]}
    src.write_text(yaml.safe_dump(data))
    with pytest.raises(InputError, match=r"m.yaml: registration.rotation: not orthonormal"):
        load_model(src)


def test_the_nominal_model_is_the_model_with_no_errors(cfg):
    """Eq. (3) for the nominal model, and the exact compensation solve with explicit zero errors,
    agree: two routes to the same commands."""
    ang = random_angles(cfg, 20, np.random.default_rng(25))
    nominal = ManipulatorModel.nominal(cfg)
    zeros = ManipulatorModel(cfg, (("dl_1", 0.0), ("dh", 0.0)))
    assert nominal.is_nominal and not zeros.is_nominal
    assert np.allclose(commands(nominal, ang), commands(zeros, ang), atol=1e-9)
    d = commands(nominal, ang)
    assert np.allclose(predict_rotations(nominal, d), predict_rotations(zeros, d), atol=1e-11)


def test_a_model_carries_its_own_registration(cfg, tmp_path):
    shifted = Registration(cfg.tracker.registration.rotation, (-2390.0, 770.0, -245.0))
    model = dataclasses.replace(ManipulatorModel(cfg, (("dl_1", 0.3),)), registration=shifted)
    d = workspace_poses(cfg, 5, seed=26)
    base = measurement_model(cfg).predict(d, model.eps)[0]
    moved = model.measurement.predict(d, model.eps)[0]
    # p_tracker = R^T (p_base - t): a translation 10 mm larger in x reads 10 mm less in x.
    assert np.allclose(moved - base, [-10.0, 0.0, 0.0], atol=1e-9)
    path = tmp_path / "m.yaml"
    model.save(path)
    assert load_model(path).tracker_registration == shifted


def test_caches_are_keyed_on_what_they_depend_on(cfg):
    other_options = with_identification(cfg, method="linear", flag_sigma=9.0)
    assert measurement_model(other_options) is measurement_model(cfg)
    assert ManipulatorModel.nominal(other_options).chain is ManipulatorModel.nominal(cfg).chain
    moved = dataclasses.replace(cfg, tracker=dataclasses.replace(cfg.tracker, registration_translation_mm=(0.0, 0.0, 0.0)))
    assert measurement_model(moved) is not measurement_model(cfg)
    # Two measurement models on one chain keep their own batched functions: same batch size,
    # different readings (a cache keyed on the function's name would hand back the first one's).
    d = workspace_poses(cfg, 4, seed=27)
    eps = np.zeros(len(build_catalog(cfg)))
    a = measurement_model(cfg).predict(d, eps)[0]
    b = measurement_model(moved).predict(d, eps)[0]
    assert np.allclose(b - a, np.array(cfg.tracker.registration_translation_mm), atol=1e-9)


def test_a_hand_edited_model_value_beyond_its_bounds_or_an_unknown_key_is_refused(tmp_path, capsys):
    model = tmp_path / "m.yaml"
    doc = yaml.safe_load((ROOT / "tests" / "data" / "schema1" / "model_v1.yaml").read_text())
    doc["identified"]["dl_1"]["value"] = 1000.0
    model.write_text(yaml.safe_dump(doc))
    _one_line(capsys, main(["compensate", str(model), str(TARGETS), "--out", str(tmp_path / "c.csv")]),
              r"m\.yaml: identified\.dl_1\.value: 1000 mm is beyond the model's bounds")
    doc = yaml.safe_load((ROOT / "tests" / "data" / "schema1" / "model_v1.yaml").read_text())
    doc["notes_from_bob"] = "tweaked"
    model.write_text(yaml.safe_dump(doc))
    _one_line(capsys, main(["compensate", str(model), str(TARGETS), "--out", str(tmp_path / "c.csv")]),
              r"m\.yaml: notes_from_bob: unknown key in a model file")
