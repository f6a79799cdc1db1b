"""The Gough-Stewart hexapod on every command (issue 26), as a user runs them on configs/hexapod.yaml:
simulate, calibrate (each method, --report), validate, compensate, predict, export, errors and
register, with the hexapod's columns in and out, and its refusals (orientation data, the grid
export, targets outside the workspace) as one line with status 2."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest
import yaml

from psu_opt.cli import main
from psu_opt.mechanisms import MECHANISMS

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "configs" / "hexapod.yaml"
HEX = MECHANISMS["gough_stewart"]
POSE_HEADER = ",".join(HEX.pose_columns)
ERRORS = {"dB2_x": 0.08, "dB4_z": -0.07, "dP3_y": -0.09, "dP5_z": 0.06, "dl1": 0.4, "dl2": -0.3, "dl6": 0.25,
          "lc_T2_x": 0.05}


def _rows(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def _poses_csv(path, n, seed):
    """n poses uniform over the config's workspace box (pose columns, mm and deg)."""
    lo = np.array([-40.0, -40.0, 460.0, -8.0, -8.0, -12.0])
    hi = np.array([40.0, 40.0, 540.0, 8.0, 8.0, 12.0])
    x = lo + (hi - lo) * np.random.default_rng(seed).random((n, 6))
    np.savetxt(path, x, delimiter=",", header=POSE_HEADER, comments="", fmt="%.6f")
    return x


def _one_line_error(capsys, status, argv, match):
    assert main(argv) == status
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and match in err[0], err


@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    """A simulated lab session: 60 calibration poses, 20 held-out, readings of the erroneous hexapod,
    and the calibrated model."""
    d = tmp_path_factory.mktemp("hexlab")
    (d / "errors.yaml").write_text(yaml.safe_dump({"errors": ERRORS}))
    _poses_csv(d / "poses.csv", 60, 1)
    held = _poses_csv(d / "held.csv", 20, 2)
    for poses, out, seed in (("poses.csv", "data.csv", "1"), ("held.csv", "held_data.csv", "2")):
        assert main(["-q", "simulate", str(CONFIG), str(d / poses), "--errors", str(d / "errors.yaml"),
                     "--out", str(d / out), "--seed", seed]) == 0
    assert main(["-q", "calibrate", str(CONFIG), str(d / "data.csv"), "--out", str(d / "model.yaml"),
                 "--report", str(d / "report")]) == 0
    return d, held


def test_simulate_writes_the_hexapods_actuator_and_reading_columns(lab):
    d, _ = lab
    rows = _rows(d / "data.csv")
    assert list(rows[0]) == ["pose", *HEX.actuator_columns, "target", "x_mm", "y_mm", "z_mm"]
    assert len(rows) == 60 * 3 and {r["target"] for r in rows} == {"T1", "T2", "T3"}
    # Leg lengths of a lab hexapod, 450-600 mm
    legs = np.array([[float(r[c]) for c in HEX.actuator_columns] for r in rows])
    assert 440 < legs.min() and legs.max() < 620


def test_calibrate_report_names_the_identifiability_and_the_gauge(lab):
    d, _ = lab
    results = json.loads((d / "report" / "results.json").read_text())
    idf = results["identifiability"]
    # 42 leg parameters + 9 target offsets + 3 registration translations; 6 + 3 null directions
    assert idf["n_parameters"] == 54 and idf["rank"] == 45
    assert idf["gauge"] == ["dB1_x", "dB1_y", "dB1_z"]
    families = {f["family"].split(" (")[0]: f["directions"] for f in idf["null_families"]}
    assert families == {"rigid motions of the platform frame's definition": 6,
                        "rigid motions of the base joints": 3}
    text = (d / "report" / "report.md").read_text()
    assert "6 of the 9 null directions are rigid motions of the platform frame's definition" in text
    assert "Fig. 8" not in text  # the 3-PSU&S's figure form is not the hexapod's
    assert results["verdict"]["warnings"] == []
    assert results["pose_columns"] == list(HEX.pose_columns) and len(results["poses"]) == 60


@pytest.mark.parametrize("estimate, rank, n, base", [("fixed", 45, 51, 0), ("full", 45, 57, 6)])
def test_the_registration_estimate_adds_the_base_rigid_motions(lab, tmp_path, estimate, rank, n, base):
    d, _ = lab
    raw = yaml.safe_load(CONFIG.read_text())
    raw["tracker"]["registration"]["estimate"] = estimate
    cfg = tmp_path / "cfg.yaml"
    cfg.write_text(yaml.safe_dump(raw, sort_keys=False))
    assert main(["-q", "calibrate", str(cfg), str(d / "data.csv"), "--out", str(tmp_path / "m.yaml"),
                 "--report", str(tmp_path / "r"), "--method", "linear"]) == 0
    idf = json.loads((tmp_path / "r" / "results.json").read_text())["identifiability"]
    assert (idf["rank"], idf["n_parameters"]) == (rank, n)
    fam = [f["directions"] for f in idf["null_families"]]
    assert fam == [6, base]


@pytest.mark.parametrize("method", ["linear", "iterated", "nonlinear"])
def test_every_method_calibrates_and_validates_far_below_the_nominal_error(lab, tmp_path, method, capsys):
    d, _ = lab
    model = tmp_path / "model.yaml"
    assert main(["-q", "calibrate", str(CONFIG), str(d / "data.csv"), "--out", str(model), "--method", method]) == 0
    capsys.readouterr()
    assert main(["-q", "validate", str(model), str(d / "held_data.csv"), "--report", str(tmp_path / "v")]) == 0
    out = capsys.readouterr().out
    assert "position error of O'" in out
    res = json.loads((tmp_path / "v" / "results.json").read_text())
    before, after = res["before"], res["after"]
    # The errors move O' by tenths of a mm; calibrated, the held-out readings are at the noise
    assert before["position_rms_mm"] > 0.1 and after["position_rms_mm"] < 0.03
    assert after["geodesic_rms_deg"] < 0.2 * before["geodesic_rms_deg"]
    assert res["pose_columns"] == list(HEX.pose_columns) and len(res["measured"][0]) == 6
    assert 0.5 < res["chi2_per_dof"] < 1.5


def test_compensate_then_predict_returns_the_targets(lab, tmp_path, capsys):
    d, held = lab
    targets = tmp_path / "targets.csv"
    np.savetxt(targets, held[:6], delimiter=",", header=POSE_HEADER, comments="", fmt="%.6f")
    assert main(["compensate", str(d / "model.yaml"), str(targets), "--out", str(tmp_path / "cmd.csv")]) == 0
    assert "corrections to the nominal commands (the closed-form leg lengths)" in capsys.readouterr().out
    rows = _rows(tmp_path / "cmd.csv")
    assert list(rows[0]) == [*HEX.pose_columns, *HEX.actuator_columns]
    assert main(["predict", str(d / "model.yaml"), str(tmp_path / "cmd.csv"), "--out", str(tmp_path / "p.csv")]) == 0
    assert "the position of O' up to" in capsys.readouterr().out
    pred = _rows(tmp_path / "p.csv")
    assert list(pred[0]) == [*HEX.actuator_columns, *HEX.pose_columns]
    back = np.array([[float(r[c]) for c in HEX.pose_columns] for r in pred])
    np.testing.assert_allclose(back, held[:6], atol=1e-6)


def test_compensate_refuses_a_target_outside_the_workspace(lab, tmp_path, capsys):
    d, _ = lab
    far = tmp_path / "far.csv"
    far.write_text(POSE_HEADER + "\n0,0,700,0,0,0\n")
    _one_line_error(capsys, 2, ["compensate", str(d / "model.yaml"), str(far), "--out", str(tmp_path / "c.csv")],
                    f"{far}:2 (px, py, pz = 0, 0, 700 mm")
    assert not (tmp_path / "c.csv").exists()


def test_export_is_the_calibrated_geometry_and_grid_is_refused(lab, tmp_path, capsys):
    d, _ = lab
    assert main(["export", str(d / "model.yaml"), "--out", str(tmp_path / "e.json")]) == 0
    doc = json.loads((tmp_path / "e.json").read_text())
    assert doc["schema"] == "psu_opt.export.gough_stewart/1"
    assert np.array(doc["base_joints_mm"]).shape == (6, 3) and len(doc["leg_zero_mm"]) == 6
    assert doc["max_deviation_mm"] < 1e-9 and doc["max_deviation_deg"] < 1e-9
    assert "mm (sampled over" in capsys.readouterr().out
    assert main(["-q", "export", str(d / "model.yaml"), "--out", str(tmp_path / "e.yaml"), "--format", "yaml"]) == 0
    assert yaml.safe_load((tmp_path / "e.yaml").read_text()) == doc
    _one_line_error(capsys, 2, ["export", str(d / "model.yaml"), "--out", str(tmp_path / "g.json"), "--format",
                                "grid"], "the hexapod has no grid form")


def test_orientation_data_are_refused_with_the_reason(lab, tmp_path, capsys):
    d, _ = lab
    ori = tmp_path / "ori.csv"
    ori.write_text("pose," + ",".join(HEX.actuator_columns) + ",psi_deg,theta_deg,phi_deg\n0,500,500,500,500,500,500,1,2,3\n")
    _one_line_error(capsys, 2, ["calibrate", str(CONFIG), str(ori), "--out", str(tmp_path / "m.yaml")],
                    "orientation data are not taken for the Gough–Stewart hexapod (it takes points): a hexapod pose "
                    "has a position")
    for kind in ("orientation", "mixed"):
        _one_line_error(capsys, 2, ["simulate", str(CONFIG), str(d / "held.csv"), "--errors", str(d / "errors.yaml"),
                                    "--out", str(tmp_path / "o.csv"), "--kind", kind],
                        f"--kind {kind}: the Gough–Stewart hexapod takes points data only")


def test_errors_lists_the_hexapods_catalog(capsys):
    assert main(["errors", "--config", str(CONFIG)]) == 0
    lines = capsys.readouterr().out.splitlines()
    names = [ln.split()[0] for ln in lines[1:-1]]
    legs = [f"{g}{i}_{a}" for i in range(1, 7) for g in ("dB", "dP") for a in "xyz"] + [f"dl{i}" for i in range(1, 7)]
    assert set(legs) <= set(names) and {f"dk{i}" for i in range(1, 7)} <= set(names)
    row = {ln.split()[0]: ln.split() for ln in lines[1:-1]}
    assert row["dB1_x"][3:5] == ["0.1", "catalog"] and row["dl3"][3] == "0.5" and row["dk2"][2:4] == ["ppm", "100"]
    assert "acts" in lines[1]


def test_register_fits_the_hexapods_registration(tmp_path, capsys):
    raw = yaml.safe_load(CONFIG.read_text())
    points = {"B1": [350.0, 0.0, -20.0], "B2": [-175.0, 303.1, -20.0], "B3": [-175.0, -303.1, -20.0]}
    raw["tracker"]["base_points_mm"] = points
    cfg = tmp_path / "cfg.yaml"
    cfg.write_text(yaml.safe_dump(raw, sort_keys=False))
    t_true = np.array(raw["tracker"]["registration"]["translation_mm"]) + [0.3, -0.2, 0.1]
    with open(tmp_path / "pts.csv", "w") as f:
        f.write("point,x_mm,y_mm,z_mm\n")
        for k, v in points.items():
            x = np.array(v) - t_true
            f.write(f"{k},{x[0]:.9f},{x[1]:.9f},{x[2]:.9f}\n")
    assert main(["register", str(cfg), str(tmp_path / "pts.csv"), "--out", str(tmp_path / "cfg2.yaml")]) == 0
    reg = yaml.safe_load((tmp_path / "cfg2.yaml").read_text())
    assert reg["mechanism"] == "gough_stewart"
    np.testing.assert_allclose(reg["tracker"]["registration"]["translation_mm"], t_true, atol=1e-6)


def test_the_hexapod_example_then_the_readme_flow_inside_it(tmp_path, capsys, monkeypatch):
    from psu_opt.cli.example import EXAMPLES

    assert main(["example", str(tmp_path / "ex"), "--mechanism", "gough_stewart"]) == 0
    files, _ = EXAMPLES["gough_stewart"]
    assert sorted(p.name for p in (tmp_path / "ex").iterdir()) == sorted(files)
    # The shipped config is the repository's
    assert (tmp_path / "ex" / "hexapod.yaml").read_text() == CONFIG.read_text()
    out = capsys.readouterr().out
    assert "psu-opt simulate hexapod.yaml hexapod_poses_60.csv --errors hexapod_errors.yaml" in out
    monkeypatch.chdir(tmp_path / "ex")
    assert main(["-q", "simulate", "hexapod.yaml", "hexapod_poses_60.csv", "--errors", "hexapod_errors.yaml",
                 "--out", "data.csv", "--seed", "1"]) == 0
    assert main(["-q", "calibrate", "hexapod.yaml", "data.csv", "--out", "model.yaml"]) == 0
    assert main(["compensate", "model.yaml", "hexapod_targets_12.csv", "--out", "commands.csv"]) == 0
    assert main(["predict", "model.yaml", "commands.csv", "--out", "poses.csv"]) == 0
    assert len(_rows("poses.csv")) == 12
    assert main(["example", ".", "--mechanism", "gough_stewart"]) == 2  # nothing a user has is overwritten
    assert "hexapod.yaml: exists" in capsys.readouterr().err


@pytest.mark.parametrize("kind", ["compensation", "verify_error_model", "sensitivity", "workspace_study",
                                  "paper_table6"])
def test_the_papers_own_experiments_refuse_a_hexapod_config(tmp_path, capsys, kind):
    raw = yaml.safe_load((ROOT / "experiments" / f"{kind}.yaml").read_text())
    raw["config"] = str(CONFIG)
    exp = tmp_path / f"{kind}.yaml"
    exp.write_text(yaml.safe_dump(raw, sort_keys=False))
    _one_line_error(capsys, 2, ["-q", "run", str(exp), "--out", str(tmp_path / "out")],
                    f"is the 3-PSU&S's (")
    assert not (tmp_path / "out").exists()


def test_validates_before_figures_do_not_depend_on_the_model_checked_where_a_target_is_hidden(lab, tmp_path):
    """A pose missing one of four targets is measured from its three readings alone: the nominal
    model's errors ("before") are the same whichever model is validated (in one base frame: the
    registration held fixed; an estimated one refers the readings to each model's own)."""
    d, _ = lab
    raw = yaml.safe_load(CONFIG.read_text())
    raw["tracker"]["targets_mm"]["T4"] = [0.0, 60.0, 70.0]
    raw["tracker"]["registration"]["estimate"] = "fixed"  # one base frame for both models' readings
    cfg = tmp_path / "cfg4.yaml"
    cfg.write_text(yaml.safe_dump(raw, sort_keys=False))
    errors = tmp_path / "e.yaml"
    errors.write_text(yaml.safe_dump({"errors": ERRORS}))
    assert main(["-q", "simulate", str(cfg), str(d / "held.csv"), "--errors", str(errors), "--out",
                 str(tmp_path / "all.csv"), "--seed", "5"]) == 0
    rows = _rows(tmp_path / "all.csv")
    kept = [r for r in rows if not (r["target"] == "T4" and int(r["pose"]) % 2 == 0)]
    with open(tmp_path / "hidden.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(kept)
    assert main(["-q", "simulate", str(cfg), str(d / "poses.csv"), "--errors", str(errors), "--out",
                 str(tmp_path / "cal.csv"), "--seed", "6"]) == 0
    assert main(["-q", "calibrate", str(cfg), str(tmp_path / "cal.csv"), "--out", str(tmp_path / "m4.yaml")]) == 0
    before = []
    for model in (cfg, tmp_path / "m4.yaml"):
        out = tmp_path / f"v_{len(before)}"
        assert main(["-q", "validate", str(model), str(tmp_path / "hidden.csv"), "--report", str(out)]) == 0
        before.append(json.loads((out / "results.json").read_text())["before"])
    assert before[0]["position_max_mm"] == pytest.approx(before[1]["position_max_mm"], rel=1e-9)
    assert before[0]["geodesic_max_deg"] == pytest.approx(before[1]["geodesic_max_deg"], rel=1e-9)
