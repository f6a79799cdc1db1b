"""The controller export: the effective geometry of a generalised Eq. (3), and its reference
implementation."""

import json

import numpy as np
import pytest

from psu_opt.cli import main
from psu_opt.compensation import commands
from psu_opt.mechanisms import build_catalog
from psu_opt.export import MODEL_OPS
from psu_opt.mechanisms.psu_s.export import export_model, max_deviation_deg, reference_commands
from psu_opt.identification import identify
from psu_opt.identification.problem import identification_scales
from psu_opt.measurement import simulate
from psu_opt.manipulator import ManipulatorModel, load_model
from psu_opt.validation import compensation_errors
from tests.conftest import random_angles, workspace_poses


def test_the_nominal_export_is_eq3_exactly(cfg, kin):
    export = export_model(ManipulatorModel.nominal(cfg), MODEL_OPS)
    R = kin.rotations(random_angles(cfg, 1000, np.random.default_rng(1)))
    assert np.abs(reference_commands(export, R) - kin.inverse(R)).max() < 1e-9
    assert export["max_deviation_deg"] < 1e-9 and export["limbs"][0]["platform_point_mm"] == [160.0, 0.0, 75.0]


@pytest.fixture(scope="module")
def calibrated(cfg):
    """A simulated manipulator with physical errors (paper-18 types at up to 2 tolerances), its fit."""
    cat = build_catalog(cfg)
    names = cat.subset("paper-18-types")
    rng = np.random.default_rng(3)
    s = 2 * identification_scales(cat, names) / cat.scales(names)
    truth = ManipulatorModel(cfg, tuple(zip(names, (s * rng.uniform(-1, 1, len(names))).tolist())))
    meas = simulate(cfg, workspace_poses(cfg, 54, seed=4), truth.eps, np.random.default_rng(5))
    fit = identify(cfg, meas, "nonlinear", "paper-18-types")
    return truth, fit.model


@pytest.fixture(scope="module")
def exported(calibrated, tmp_path_factory):
    """The fit saved as a model file, ``psu-opt export``'s JSON of it, and that JSON read back: the
    export of the fit itself, since the file reloads the very model (the same errors, bit for bit)."""
    path = tmp_path_factory.mktemp("export") / "m.yaml"
    calibrated[1].save(path)
    assert np.array_equal(load_model(path).eps, calibrated[1].eps)
    a = path.with_name("a.json")
    assert main(["export", str(path), "--out", str(a)]) == 0
    return path, a, json.loads(a.read_text())


def test_a_calibrated_export_stays_within_its_stated_deviation(cfg, calibrated, exported):
    _, model = calibrated
    export = exported[2]
    # Another seeded sample than the stated one: a sampled maximum may be passed by a hair.
    again = max_deviation_deg(model, export, MODEL_OPS, n=1000, seed=99)
    assert again <= 1.1 * export["max_deviation_deg"]


def test_the_export_is_the_machine(cfg, calibrated, exported):
    """The reference implementation's commands place the true platform as well as compensate's,
    within 10 % or the stated deviation, whichever is larger."""
    truth, model = calibrated
    export = exported[2]
    ang = random_angles(cfg, 300, np.random.default_rng(6))
    by_compensate = compensation_errors(truth, model, ang).geodesic_max_deg
    d = reference_commands(export, model.kinematics.rotations(ang))
    pts, _, _ = truth.measurement.predict(d, truth.eps)
    from psu_opt.rotation import numeric

    reached = truth.measurement.frame_of_readings(pts, truth.eps)
    by_export = float(np.degrees(numeric.geodesic_angle(model.kinematics.rotations(ang), reached)).max())
    print(f"held-out max: compensate {by_compensate:.4g} deg, export {by_export:.4g} deg, "
          f"stated deviation {export['max_deviation_deg']:.3g} deg")
    assert by_export <= max(1.1 * by_compensate, by_compensate + export["max_deviation_deg"])
    assert np.abs(d - commands(model, ang)).max() < 0.05  # mm: the same commands, nearly


def test_reexporting_a_reloaded_model_is_byte_identical(exported, tmp_path, capsys):
    path, a, _ = exported
    b = tmp_path / "b.json"
    assert main(["export", str(load_model(path).source), "--out", str(b)]) == 0
    assert a.read_bytes() == b.read_bytes()
    doc = json.loads(a.read_text())
    assert doc["schema"] == "psu_opt.export/1" and len(doc["limbs"]) == 3
    # (--format yaml of a plain config: tests/test_export_deviation.py's printed line.)
    out = capsys.readouterr().out
    assert "largest deviation from the full model" in out
    assert "(sampled over 4000 workspace poses)" in out  # the count the export's record carries


def test_the_grid_of_corrections_stays_within_its_stated_deviation(cfg, calibrated, exported, tmp_path, capsys):
    from psu_opt.mechanisms.psu_s.export import export_grid, grid_commands

    _, model = calibrated
    path, _, export = exported
    # The grid as `export --format grid` writes it (one grid build serves the command and the checks).
    assert main(["export", str(path), "--out", str(tmp_path / "g.json"), "--format", "grid"]) == 0
    grid = json.loads((tmp_path / "g.json").read_text())
    assert grid["schema"] == "psu_opt.grid/1"
    ang = random_angles(cfg, 500, np.random.default_rng(7))
    R = model.kinematics.rotations(ang)
    d = grid_commands(grid, np.degrees(ang), model.kinematics.inverse(R))
    from psu_opt.compensation import predict_rotations
    from psu_opt.rotation import numeric

    err = float(np.degrees(numeric.geodesic_angle(R, predict_rotations(model, d))).max())
    assert err <= 1.1 * grid["max_deviation_deg"]
    # It carries what the geometric form cannot: the grid deviates less than the effective geometry.
    assert grid["max_deviation_deg"] < export["max_deviation_deg"]
    # The nominal machine's grid is all zeros: Eq. (3) itself.
    nominal = export_grid(ManipulatorModel.nominal(cfg), MODEL_OPS)
    assert np.abs(np.array(nominal["correction_mm"])).max() < 1e-9
