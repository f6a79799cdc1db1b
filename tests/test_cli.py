"""The CLI contract: compensate/predict round trip, one-line errors, no partial outputs."""

import subprocess
import sys

import numpy as np
import pytest

from psu_opt.cli import main
from psu_opt.io import read_table
from tests.conftest import PAPER_CONFIG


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
    ("psi_deg,theta_deg,phi_deg,extra\n1,2,3,4\n", r"targets\.csv:1: unknown column 'extra'"),
    ("psi_deg,theta_deg,phi_deg\n1,2\n", r"targets\.csv:2: expected 3 fields, got 2"),
    ("", r"targets\.csv: empty file"),
])
def test_bad_targets_give_one_line_and_no_output(tmp_path, capsys, body, match):
    targets = _write(tmp_path / "targets.csv", body)
    out = tmp_path / "cmds.csv"
    assert main(["compensate", str(PAPER_CONFIG), str(targets), "--out", str(out)]) == 2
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
