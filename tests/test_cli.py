"""The CLI contract: compensate/predict round trip, one-line errors, no partial outputs."""

import subprocess
import sys

import numpy as np
import pytest

from psu_opt.cli import main
from psu_opt.io import read_table
from tests.conftest import ERRORS, PAPER_CONFIG, POSES, assert_one_line as _one_line


def _write(path, text):
    path.write_text(text)
    return path


def test_compensate_predict_round_trip(tmp_path, capsys):
    rng = np.random.default_rng(3)
    ang = np.column_stack([rng.uniform(0, 360, 40), rng.uniform(0, 30, 40), rng.uniform(-60, -15, 40)])
    rows = "\n".join(",".join(f"{x:.6f}" for x in r) for r in ang)
    targets = _write(tmp_path / "targets.csv", "psi_deg,theta_deg,phi_deg\n" + rows + "\n")
    cmds, poses = tmp_path / "cmds.csv", tmp_path / "poses.csv"
    assert main(["compensate", str(PAPER_CONFIG), str(targets), "--out", str(cmds)]) == 0
    assert main(["predict", str(PAPER_CONFIG), str(cmds), "--out", str(poses)]) == 0
    c = read_table(cmds, numeric=["psi_deg", "theta_deg", "phi_deg", "d1_mm", "d2_mm", "d3_mm"])
    p = read_table(poses, numeric=["d1_mm", "d2_mm", "d3_mm", "psi_deg", "theta_deg", "phi_deg"])
    assert np.allclose(c.matrix(["psi_deg", "theta_deg", "phi_deg"]), ang, atol=1e-9)
    got = p.matrix(["psi_deg", "theta_deg", "phi_deg"])
    dpsi = (got[:, 0] - ang[:, 0] + 180) % 360 - 180
    assert np.abs(dpsi * np.sin(np.radians(ang[:, 1]))).max() < 1e-6
    assert np.abs(got[:, 1:] - ang[:, 1:]).max() < 1e-6
    assert np.allclose(p.matrix(["d1_mm", "d2_mm", "d3_mm"]), c.matrix(["d1_mm", "d2_mm", "d3_mm"]), atol=1e-9)


@pytest.mark.parametrize("body,match", [
    ("psi_deg,theta_deg\n10,10\n", r"targets\.csv:1: missing column 'phi_deg'"),
    ("psi_deg,theta_deg,phi_deg\n10,10,-30\n10,nan,-30\n", r"targets\.csv:3: column 'theta_deg': 'nan' is not a finite number"),
    ("psi_deg,theta_deg,phi_deg\n10,ten,-30\n", r"targets\.csv:2: column 'theta_deg': 'ten' is not a number"),
    ("psi_deg,theta_deg,phi_deg\n10,10,-30\n45,20,120\n", r"targets\.csv:3 \(psi=45\.0000, theta=20\.0000, phi=120\.0000 deg\) is unreachable"),
    ("psi_deg,theta_deg,phi_deg\n0,0,0\n", r"targets\.csv:2 .* is near a singular configuration"),
    ("psi_deg,theta_deg,phi_deg\n1,2\n", r"targets\.csv:2: expected 3 fields, got 2"),
    ("", r"targets\.csv: empty file"),
])
def test_bad_targets_give_one_line_and_no_output(tmp_path, capsys, body, match):
    targets = _write(tmp_path / "targets.csv", body)
    out = tmp_path / "cmds.csv"
    # Past the workspace guard (tests/test_compensation.py), to reach the reachability and singularity checks.
    assert main(["compensate", str(PAPER_CONFIG), str(targets), "--out", str(out), "--allow-outside-workspace"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("psu-opt: error: ")
    import re
    assert re.search(match, err), err
    assert not out.exists()
    assert [p.name for p in tmp_path.iterdir()] == ["targets.csv"]


def test_predict_bad_readings(tmp_path, capsys):
    joints = _write(tmp_path / "j.csv", "d1_mm,d2_mm,d3_mm\n380,380,380\n100,900,400\n")
    out = tmp_path / "p.csv"
    assert main(["predict", str(PAPER_CONFIG), str(joints), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "j.csv:3 (d = 100.0000, 900.0000, 400.0000 mm): forward position did not converge" in err
    assert not out.exists()


def test_console_script_help_and_usage_error():
    r = subprocess.run([sys.executable, "-m", "psu_opt.cli", "--help"], capture_output=True, text=True)
    assert r.returncode == 0 and "compensate" in r.stdout and "predict" in r.stdout
    r = subprocess.run([sys.executable, "-m", "psu_opt.cli", "frobnicate"], capture_output=True, text=True)
    assert r.returncode == 2 and r.stderr.count("\n") == 1


ERRORS_YAML = "errors: {dd_1: 0.8, dl_2: 1.0, da01_3: 0.06, dh: 0.8, lc_T1_x: 0.5}\n"


def _poses_csv(tmp_path, n=30, seed=21):
    rng = np.random.default_rng(seed)
    ang = np.column_stack([rng.uniform(0, 360, n), rng.uniform(0, 30, n), rng.uniform(-60, -15, n)])
    return _write(tmp_path / "poses.csv", "psi_deg,theta_deg,phi_deg\n"
                  + "\n".join(",".join(f"{x:.6f}" for x in r) for r in ang) + "\n")


def test_simulate_calibrate_compensate_predict(tmp_path, capsys):
    import yaml

    poses = _poses_csv(tmp_path)
    errors = _write(tmp_path / "errors.yaml", ERRORS_YAML)
    data, model = tmp_path / "data.csv", tmp_path / "model.yaml"
    # Noise-free data recovered exactly: plain least squares, no tolerance prior.
    doc = yaml.safe_load(PAPER_CONFIG.read_text())
    doc["identification"] = {"prior": "none"}
    config = _write(tmp_path / "cfg.yaml", yaml.safe_dump(doc))
    assert main(["simulate", str(config), str(poses), "--errors", str(errors), "--out", str(data),
                 "--seed", "4", "--noise-mm", "0"]) == 0
    assert main(["-v", "calibrate", str(config), str(data), "--out", str(model), "--method", "iterated"]) == 0
    out = capsys.readouterr().out
    # The full set plus the registration's translation (the default): the data see reg_x and
    # reg_y, and reg_z takes up dh, which the gauge fixes.
    assert "identifiable: 51 of 93 parameters" in out, out
    assert "registration: translation estimated, rotation as given; gauge: dh = 0" in out, out
    import re

    # Which member of the w-shift group is dropped depends on the poses; the group does not.
    assert re.search(r"lc_T\d_z acts only together with \[.*dz76_1.*dh0", out), out
    doc = yaml.safe_load(model.read_text())
    # The gauge credits dh to the registration's z and the sliders' home offsets: a base frame
    # with C4 at its nominal height, in which the sliders sit dh lower and the tracker dh higher.
    # Exactly so for vertical rails; rail 3 is tilted by 0.06 deg here, which moves a home offset
    # sideways by 1e-3 of it, so the recovered values agree to second order (about 1e-6 mm).
    given = yaml.safe_load(ERRORS_YAML)["errors"]
    recoverable = {**given, "dh": 0.0, "reg_z": given["dh"]}
    for k in (1, 2, 3):
        recoverable[f"dd_{k}"] = given.get(f"dd_{k}", 0.0) - given["dh"]
    assert "dh" in doc["fixed"] and "gauge" in doc["fixed"]["dh"]
    for name, value in recoverable.items():
        got = doc["identified"][name]["value"] if name in doc["identified"] else 0.0
        assert abs(got - value) < 2e-6, (name, got, value)
    # The calibrated model's commands put the simulated manipulator where it was asked to go.
    cmds, pred = tmp_path / "cmds.csv", tmp_path / "pred.csv"
    assert main(["compensate", str(model), str(poses), "--out", str(cmds)]) == 0
    assert main(["predict", str(model), str(cmds), "--out", str(pred)]) == 0
    a = read_table(poses, numeric=["psi_deg", "theta_deg", "phi_deg"]).matrix(["psi_deg", "theta_deg", "phi_deg"])
    p = read_table(pred, numeric=["d1_mm", "d2_mm", "d3_mm", "psi_deg", "theta_deg", "phi_deg"])
    got = p.matrix(["psi_deg", "theta_deg", "phi_deg"])
    dpsi = (got[:, 0] - a[:, 0] + 180) % 360 - 180
    assert np.abs(dpsi * np.sin(np.radians(a[:, 1]))).max() < 1e-6 and np.abs(got[:, 1:] - a[:, 1:]).max() < 1e-6


@pytest.mark.parametrize("body,match", [
    ("pose,d1_mm,d2_mm,d3_mm,target,x_mm,y_mm,z_mm\n0,380,380,380,T1,1,2,3\n0,380,380,380,T1,1,2,3\n",
     r"data\.csv:3: pose 0, target T1 was already read at line 2"),
    ("pose,d1_mm,d2_mm,d3_mm,target,x_mm,y_mm,z_mm\n0,380,380,380,T1,1,2,3\n",
     r"data\.csv: too few poses for the chosen parameters"),
    ("pose,d1_mm,d2_mm,d3_mm,target,x_mm\n", r"data\.csv:1: missing column 'y_mm'"),
])
def test_calibrate_bad_data_gives_one_line_and_no_model(tmp_path, capsys, body, match):
    import re

    data = _write(tmp_path / "data.csv", body)
    model = tmp_path / "model.yaml"
    assert main(["calibrate", str(PAPER_CONFIG), str(data), "--out", str(model)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and re.search(match, err), err
    assert not model.exists()


def test_simulate_rejects_unknown_error_names(tmp_path, capsys):
    poses = _poses_csv(tmp_path, n=3)
    errors = _write(tmp_path / "errors.yaml", "errors: {dl_7: 1.0}\n")
    out = tmp_path / "d.csv"
    assert main(["simulate", str(PAPER_CONFIG), str(poses), "--errors", str(errors), "--out", str(out)]) == 2
    assert "errors.yaml: errors: dl_7: unknown error name" in capsys.readouterr().err
    assert not out.exists()


def test_orientation_data_with_a_frame_rotation_through_the_cli(tmp_path, capsys):
    import yaml

    poses = _poses_csv(tmp_path, n=20, seed=23)
    errors = _write(tmp_path / "errors.yaml", "errors: {frame_g: 1.5, dd_1: 0.4, dl_3: -0.3}\n")
    cfg = yaml.safe_load(PAPER_CONFIG.read_text())
    # Noise-free data recovered exactly: plain least squares, no tolerance prior.
    cfg["identification"] = {"parameters": ["frame_g", "dd_1", "dl_3"], "prior": "none"}
    cfg_path = _write(tmp_path / "cfg.yaml", yaml.safe_dump(cfg))
    data, model = tmp_path / "o.csv", tmp_path / "model.yaml"
    assert main(["simulate", str(cfg_path), str(poses), "--errors", str(errors), "--out", str(data),
                 "--kind", "orientation", "--noise-mm", "0"]) == 0
    assert main(["calibrate", str(cfg_path), str(data), "--out", str(model)]) == 0
    assert abs(yaml.safe_load(model.read_text())["identified"]["frame_g"]["value"] - 1.5) < 1e-8
    # The model's commands make the measured frame (not the bare platform frame) reach the target.
    cmds, pred = tmp_path / "c.csv", tmp_path / "p.csv"
    assert main(["compensate", str(model), str(poses), "--out", str(cmds)]) == 0
    assert main(["predict", str(model), str(cmds), "--out", str(pred)]) == 0
    a = read_table(poses, numeric=["psi_deg", "theta_deg", "phi_deg"]).matrix(["psi_deg", "theta_deg", "phi_deg"])
    got = read_table(pred, numeric=["d1_mm", "d2_mm", "d3_mm", "psi_deg", "theta_deg", "phi_deg"]).matrix(
        ["psi_deg", "theta_deg", "phi_deg"])
    assert np.abs(got[:, 1:] - a[:, 1:]).max() < 1e-6
    nominal = tmp_path / "n.csv"
    assert main(["predict", str(PAPER_CONFIG), str(cmds), "--out", str(nominal)]) == 0
    phi_nominal = read_table(nominal, numeric=["d1_mm", "d2_mm", "d3_mm", "psi_deg", "theta_deg", "phi_deg"]).matrix(["phi_deg"])
    # The nominal model believes these commands give a torsion about 1.5 deg short of the target.
    assert np.abs(phi_nominal[:, 0] - a[:, 2] + 1.5).max() < 0.2


def test_extra_columns_are_read_past_with_a_notice(tmp_path, capsys, caplog):
    targets = _write(tmp_path / "targets.csv", "psi_deg,theta_deg,phi_deg,timestamp\n10,10,-30,2026-12-14T10:00\n")
    out = tmp_path / "cmds.csv"
    with caplog.at_level("WARNING", logger="psu_opt.io"):
        assert main(["compensate", str(PAPER_CONFIG), str(targets), "--out", str(out)]) == 0
    assert out.exists()
    notices = [r.getMessage() for r in caplog.records if "ignoring column" in r.getMessage()]
    assert len(notices) == 1 and "'timestamp'" in notices[0] and "targets.csv:1" in notices[0]


def test_version_and_python_dash_m(capsys):
    from importlib.metadata import version

    with pytest.raises(SystemExit) as stop:
        main(["--version"])
    assert stop.value.code == 0 and capsys.readouterr().out.strip() == f"psu-opt {version('psu_opt')}"
    done = subprocess.run([sys.executable, "-m", "psu_opt", "--version"], capture_output=True, text=True)
    assert done.returncode == 0 and done.stdout.strip() == f"psu-opt {version('psu_opt')}"


def test_errors_lists_the_catalog_with_what_acts(capsys):
    assert main(["errors"]) == 0
    out = capsys.readouterr().out.splitlines()
    rows = {line.split()[0]: line for line in out[1:-1]}
    assert "none (zero Jc column)" in rows["da12_1"] and rows["dl_1"].endswith("acts")
    assert "measurement side" in rows["lc_T1_x"] and out[-1].startswith(f"{len(rows)} entries (full)")
    assert main(["errors", "--subset", "paper-26"]) == 0
    assert capsys.readouterr().out.splitlines()[-1].startswith("26 entries (paper-26)")


def test_example_then_the_readme_flow_inside_it(tmp_path, capsys, monkeypatch):
    assert main(["example", str(tmp_path / "ex")]) == 0
    monkeypatch.chdir(tmp_path / "ex")
    assert main(["simulate", "paper_3psu_s.yaml", "poses_54.csv", "--errors", "table5_errors.yaml", "--out",
                 "data.csv", "--seed", "1"]) == 0
    assert main(["calibrate", "paper_3psu_s.yaml", "data.csv", "--out", "model.yaml"]) == 0
    assert main(["compensate", "model.yaml", "targets_12.csv", "--out", "commands.csv"]) == 0
    assert main(["predict", "model.yaml", "commands.csv", "--out", "poses.csv"]) == 0
    assert main(["example", "."]) == 2  # nothing a user has is overwritten
    assert "exists" in capsys.readouterr().err


def test_importing_psu_opt_loads_no_numpy_and_the_cli_sets_one_blas_thread_first():
    """The CLI's one-thread BLAS setting only works if it comes before NumPy loads."""
    import os
    import subprocess
    import sys

    code = ("import os, sys; import psu_opt; assert 'numpy' not in sys.modules; "
            "os.environ.pop('OPENBLAS_NUM_THREADS', None); import psu_opt.cli; "
            "print(os.environ['OPENBLAS_NUM_THREADS'], 'numpy' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    assert out == ["1", "True"]
    kept = subprocess.run([sys.executable, "-c", "import os, psu_opt.cli; print(os.environ['OPENBLAS_NUM_THREADS'])"],
                          capture_output=True, text=True, check=True,
                          env={**os.environ, "OPENBLAS_NUM_THREADS": "2"}).stdout.strip()
    assert kept == "2"


def test_a_negative_seed_is_refused(tmp_path, capsys):
    _one_line(capsys, main(["simulate", str(PAPER_CONFIG), str(POSES), "--errors", str(ERRORS), "--out",
                            str(tmp_path / "d.csv"), "--seed", "-1"]), r"--seed: expected a non-negative integer")


def test_absurd_actuator_values_are_refused_by_row(tmp_path, capsys):
    j = tmp_path / "j.csv"
    j.write_text("d1_mm,d2_mm,d3_mm\n380,380,380\n1e308,380,380\n")
    _one_line(capsys, main(["predict", str(PAPER_CONFIG), str(j), "--out", str(tmp_path / "p.csv")]),
              r"j\.csv:3: column 'd1_mm': 1e308 is beyond any value psu-opt reads")
    j.write_text("d1_mm,d2_mm,d3_mm\n380,380,380\n1e7,380,380\n")
    _one_line(capsys, main(["predict", str(PAPER_CONFIG), str(j), "--out", str(tmp_path / "p.csv")]),
              r"j\.csv:3 \(d = 1e\+07, 380, 380 mm\): slider readings beyond any reachable position")
