"""Fits a lab can trust: gross readings rejected, a verdict on every fit, and exit statuses."""

import dataclasses

import numpy as np
import pytest
import yaml

from psu_opt.cli import main
from psu_opt.config import config_to_dict
from psu_opt.mechanisms import build_catalog
from psu_opt.identification import identify
from psu_opt.identification.problem import identification_scales
from psu_opt.measurement import simulate, write_measurements
from psu_opt.manipulator import ManipulatorModel
from psu_opt.validation import compensation_errors
from tests.conftest import (ERRORS, PAPER_CONFIG, POSES, TABLE5_GIVEN, assert_one_line as _one_line, random_angles,
                            workspace_poses)


@pytest.fixture(scope="module")
def case(cfg):
    """Every paper-18-type error and home offset at up to 3 tolerances, 54 poses x 3 targets."""
    cat = build_catalog(cfg)
    rng = np.random.default_rng(41)
    names = cat.subset("paper-18-types") + ["dd_1", "dd_2", "dd_3"]
    s = 3 * identification_scales(cat, names) / cat.scales(names)
    truth = dict(zip(names, (s * rng.choice([-1, 1], len(names)) * rng.uniform(0.5, 1, len(names))).tolist()))
    cfg = dataclasses.replace(cfg, identification=dataclasses.replace(cfg.identification, parameters=tuple(names)))
    meas = simulate(cfg, workspace_poses(cfg, 54, seed=42), cat.vector(truth), np.random.default_rng(43))
    return cfg, ManipulatorModel(cfg, tuple(truth.items())), meas


def _gross(meas, rows, size_mm=1.5, seed=44):
    """``meas`` with readings ``rows`` moved by ``size_mm`` in a random direction each."""
    rng = np.random.default_rng(seed)
    xyz = meas.xyz_mm.copy()
    for k in rows:
        v = rng.standard_normal(3)
        xyz[k] += size_mm * v / np.linalg.norm(v)
    return dataclasses.replace(meas, xyz_mm=xyz)


def test_gross_readings_are_exactly_the_ones_rejected_and_cost_little(case):
    cfg, truth, meas = case
    rows = [5, 40, 77, 150]
    bad = _gross(meas, rows)
    clean, fit = identify(cfg, meas), identify(cfg, bad)
    assert clean.rejected == [] and fit.flagged == []
    assert sorted(f.line for f in fit.rejected) == sorted(int(meas.reading_lines[k]) for k in rows)
    # The refit agrees with the clean fit within sigma, parameter by parameter.
    z = max(abs(fit.values[n] - clean.values[n]) / clean.std[n] for n in clean.identifiability.base)
    assert z < 1.0, z
    ang = random_angles(cfg, 100, np.random.default_rng(45))
    e_clean = compensation_errors(truth, clean.model, ang).geodesic_max_deg
    e_fit = compensation_errors(truth, fit.model, ang).geodesic_max_deg
    e_kept = compensation_errors(truth, identify(cfg, bad, reject=False).model, ang).geodesic_max_deg
    print(f"held-out max: clean {e_clean:.4f}, rejected {e_fit:.4f}, kept {e_kept:.4f} deg")
    assert e_fit <= 1.5 * e_clean and e_kept > e_fit


def test_a_clean_fit_has_a_clean_verdict(cfg):
    meas = simulate(cfg, workspace_poses(cfg, 54, seed=50), build_catalog(cfg).vector(TABLE5_GIVEN),
                    np.random.default_rng(51))
    fit = identify(cfg, meas, "nonlinear", "paper-26")
    assert fit.verdict.converged and fit.verdict.warnings == [] and fit.trusted()


def test_a_parameter_the_data_cannot_pin_is_left_to_its_bound_and_said_so(case):
    cfg, _, meas = case
    # Without the tolerance prior, which would keep it near its tolerance instead.
    fit = identify(dataclasses.replace(cfg, identification=dataclasses.replace(cfg.identification, prior="none")), meas)
    assert fit.verdict.converged and not fit.trusted()
    assert [w for w in fit.verdict.warnings if "at their bounds" in w] == [
        f"1 parameter(s) at their bounds (+/-50 tolerances): {', '.join(fit.solver.at_bound)}; the bounds, not the "
        "data, set them"]
    assert all(fit.poorly_determined[n] > 10 for n in fit.solver.at_bound)


def test_a_stated_noise_far_from_the_residuals_is_named(case):
    cfg, truth, meas = case
    noisy = simulate(cfg, meas.d_mm, truth.eps, np.random.default_rng(46), noise_std_mm=0.06)
    fit = identify(cfg, noisy)
    assert any("chi2/dof" in w and "stated noise is too small" in w for w in fit.verdict.warnings), fit.verdict
    assert fit.rejected == []  # four times the noise everywhere is not a gross reading anywhere


def _files(tmp_path, cfg, meas, **identification):
    doc = config_to_dict(cfg)
    doc.setdefault("identification", {}).update(identification)
    config = tmp_path / "cfg.yaml"
    config.write_text(yaml.safe_dump(doc))
    data = tmp_path / "data.csv"
    write_measurements(data, meas, cfg.tracker.target_names)
    return str(config), str(data)


def test_an_unconverged_fit_exits_3_and_writes_nothing_unless_accepted(case, tmp_path, capsys):
    cfg, _, meas = case
    config, data = _files(tmp_path, cfg, meas, max_iterations=1)
    model = tmp_path / "model.yaml"
    for method in ("iterated", "nonlinear"):
        assert main(["calibrate", config, data, "--out", str(model), "--method", method]) == 3
        captured = capsys.readouterr()
        assert "WARNING: the " + method + " solve did not converge" in captured.out
        assert captured.err.count("\n") == 1 and "no model written" in captured.err
        assert not model.exists()
    assert main(["calibrate", config, data, "--out", str(model), "--method", "iterated", "--accept-unconverged"]) == 0
    doc = yaml.safe_load(model.read_text())
    assert doc["verdict"]["converged"] is False and doc["solver"]["success"] is False
    assert "NOT CONVERGED" in capsys.readouterr().out


def test_strict_turns_warnings_into_exit_4(case, tmp_path, capsys):
    cfg, truth, meas = case
    noisy = simulate(cfg, meas.d_mm, truth.eps, np.random.default_rng(47), noise_std_mm=0.06)
    config, data = _files(tmp_path, cfg, noisy)
    model = tmp_path / "model.yaml"
    assert main(["calibrate", config, data, "--out", str(model), "--strict"]) == 4
    assert "warning(s) under --strict (listed above); the model was written" in capsys.readouterr().err
    assert model.exists()
    assert main(["calibrate", config, data, "--out", str(model)]) == 0


def test_keep_all_readings_keeps_and_flags_them(case, tmp_path, capsys):
    cfg, _, meas = case
    config, data = _files(tmp_path, cfg, _gross(meas, [12]))
    model = tmp_path / "model.yaml"
    assert main(["calibrate", config, data, "--out", str(model), "--keep-all-readings"]) == 0
    doc = yaml.safe_load(model.read_text())
    line = int(meas.reading_lines[12])
    assert doc["rejected"] == [] and [f["line"] for f in doc["residuals"]["flagged"]] == [line]
    assert main(["calibrate", config, data, "--out", str(model)]) == 0
    doc = yaml.safe_load(model.read_text())
    assert [f["line"] for f in doc["rejected"]] == [line] and doc["residuals"]["flagged"] == []
    assert f"rejected as gross: 1 reading(s)\n  {data}:{line} (pose" in capsys.readouterr().out


def test_readings_in_metres_are_named(cfg, tmp_path, capsys):
    meas = simulate(cfg, workspace_poses(cfg, 20, seed=48), build_catalog(cfg).vector(TABLE5_GIVEN), np.random.default_rng(0))
    config, data = _files(tmp_path, cfg, dataclasses.replace(meas, xyz_mm=meas.xyz_mm / 1000.0))
    assert main(["calibrate", config, data, "--out", str(tmp_path / "m.yaml")]) == 2
    assert "the readings look like metres, not millimetres" in capsys.readouterr().err


def test_swapped_target_labels_are_named(cfg, tmp_path, capsys):
    meas = simulate(cfg, workspace_poses(cfg, 20, seed=49), build_catalog(cfg).vector(TABLE5_GIVEN), np.random.default_rng(0))
    target = meas.reading_target.copy()
    k = np.flatnonzero(meas.reading_pose == 6)[:2]
    target[k] = target[k[::-1]]
    config, data = _files(tmp_path, cfg, dataclasses.replace(meas, reading_target=target))
    assert main(["calibrate", config, data, "--out", str(tmp_path / "m.yaml")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "(pose 6): the readings of T1 and T2 look swapped" in err, err


def test_a_planning_fallback_is_a_warning_and_recorded(monkeypatch, caplog):
    from psu_opt.design import solve_design
    from tests.conftest import clarabel_fails

    x = np.linspace(-1, 1, 21)
    blocks = np.array([np.outer(v, v) for v in np.stack([np.ones_like(x), x, x ** 2], axis=1)])
    assert solve_design(blocks, "D").fallback is None
    clarabel_fails(monkeypatch)
    with caplog.at_level("WARNING", logger="psu_opt.design"):
        sol = solve_design(blocks, "D")
    assert sol.solver == "SCS" and "Clarabel failed" in sol.fallback
    assert any("solved with SCS instead" in r.getMessage() for r in caplog.records)
    assert np.allclose(sol.weights[[0, 10, 20]], 1 / 3, atol=2e-2)


def test_experiment_tables_mark_and_name_fits_that_did_not_converge():
    from types import SimpleNamespace

    from psu_opt.experiments.report import NOT_CONVERGED_MARK, fit_status, marked, unconverged_text
    from psu_opt.identification.records import Verdict

    def fit(ok):
        return SimpleNamespace(verdict=Verdict(ok, [] if ok else ["did not converge"]), rejected=[],
                               solver=SimpleNamespace(status="ok" if ok else "maximum iterations reached"))

    fits = {"a": fit(True), "b": fit(False)}
    assert marked("a", fits["a"]) == "a" and marked("b", fits["b"]) == f"b {NOT_CONVERGED_MARK}"
    assert unconverged_text({"a": fits["a"]}) is None
    assert "b (1 of 2 fits)" in unconverged_text(fits)
    assert fit_status(fits["b"]) == {"status": "maximum iterations reached", "converged": False,
                                     "warnings": ["did not converge"], "rejected_readings": 0}


def test_one_gross_reading_is_named_at_once_not_a_hang(tmp_path, capsys):
    import time

    data = tmp_path / "d.csv"
    assert main(["simulate", str(PAPER_CONFIG), str(POSES), "--errors", str(ERRORS), "--out", str(data)]) == 0
    lines = data.read_text().splitlines()
    cells = lines[5].split(",")
    cells[5] = "1.0"
    lines[5] = ",".join(cells)
    data.write_text("\n".join(lines) + "\n")
    capsys.readouterr()
    t = time.perf_counter()
    code = main(["calibrate", str(PAPER_CONFIG), str(data), "--out", str(tmp_path / "m.yaml"), "--method", "linear"])
    assert time.perf_counter() - t < 30
    _one_line(capsys, code, r"d\.csv:6 \(pose 1, target T2\): this reading is \d+ mm from where the set-up puts it")
