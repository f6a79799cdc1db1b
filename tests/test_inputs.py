"""Every input gets a clear answer: one line on stderr, exit 2, nothing written (issue 14's list)."""

import re

import pytest
import yaml

from psu_opt.cli import main
from tests.conftest import PAPER_CONFIG, ROOT

TARGETS = ROOT / "experiments" / "targets_12.csv"
POSES = ROOT / "experiments" / "poses_54.csv"
ERRORS = ROOT / "experiments" / "table5_errors.yaml"


def _one_line(capsys, code, match):
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and re.search(match, err), (code, err)


def _config(tmp_path, mutate=None, text=None):
    p = tmp_path / "cfg.yaml"
    if text is not None:
        p.write_bytes(text if isinstance(text, bytes) else text.encode())
        return p
    doc = yaml.safe_load(PAPER_CONFIG.read_text())
    if mutate:
        mutate(doc)
    p.write_text(yaml.safe_dump(doc))
    return p


def test_item1_encoding_non_utf8_csv_and_yaml(tmp_path, capsys):
    bad = tmp_path / "t.csv"
    bad.write_bytes("psi_deg,theta_deg,phi_deg\n10,10,-30\n".encode("utf-16"))
    _one_line(capsys, main(["compensate", str(PAPER_CONFIG), str(bad), "--out", str(tmp_path / "o.csv")]),
              r"t\.csv: not UTF-8 text")
    cfg = _config(tmp_path, text=b"geometry: {a_mm: 1\xff}\n")
    _one_line(capsys, main(["compensate", str(cfg), str(TARGETS), "--out", str(tmp_path / "o.csv")]),
              r"cfg\.yaml: not UTF-8 text")
    assert not (tmp_path / "o.csv").exists()


def test_item17_a_byte_order_mark_is_accepted(tmp_path, capsys):
    bom = tmp_path / "t.csv"
    bom.write_bytes(b"\xef\xbb\xbf" + TARGETS.read_bytes())
    assert main(["compensate", str(PAPER_CONFIG), str(bom), "--out", str(tmp_path / "o.csv")]) == 0


def test_item17_yaml_exponent_without_a_point_is_a_number(tmp_path):
    cfg = _config(tmp_path, text=PAPER_CONFIG.read_text().replace("a_mm: 160.0", "a_mm: 1.6e2"))
    assert main(["compensate", str(cfg), str(TARGETS), "--out", str(tmp_path / "o.csv")]) == 0


def test_item2_a_huge_csv_cell(tmp_path, capsys):
    bad = tmp_path / "t.csv"
    bad.write_text("psi_deg,theta_deg,phi_deg\n10,10,\"" + "9" * 200_000 + "\"\n")
    _one_line(capsys, main(["compensate", str(PAPER_CONFIG), str(bad), "--out", str(tmp_path / "o.csv")]),
              r"t\.csv:\d+: ")


@pytest.mark.parametrize("where,value,match", [
    (("geometry", "a_mm"), 10 ** 400, r"geometry\.a_mm: expected a finite number, got an integer of 401 digits"),
    (("geometry", "l_mm"), 1e300, r"geometry\.l_mm: expected a value in \[0, 100000\]"),
    (("tracker", "noise_std_mm"), 1e-300, r"tracker\.noise_std_mm: expected a value in"),
])
def test_item3_and_5_huge_and_tiny_numbers(tmp_path, capsys, where, value, match):
    def mutate(doc):
        doc[where[0]][where[1]] = value
    cfg = _config(tmp_path, mutate)
    _one_line(capsys, main(["compensate", str(cfg), str(TARGETS), "--out", str(tmp_path / "o.csv")]), match)


def test_item3_a_huge_error_value(tmp_path, capsys):
    errs = tmp_path / "e.yaml"
    errs.write_text("errors: {dl_1: " + "9" * 400 + "}\n")
    _one_line(capsys, main(["simulate", str(PAPER_CONFIG), str(POSES), "--errors", str(errs), "--out",
                            str(tmp_path / "d.csv")]), r"dl_1: expected a finite number")
    errs.write_text("errors: {dl_1: 1.0e+6}\n")
    _one_line(capsys, main(["simulate", str(PAPER_CONFIG), str(POSES), "--errors", str(errs), "--out",
                            str(tmp_path / "d.csv")]), r"dl_1: 1e\+06 mm is beyond any geometric error")


def test_item4_geometry_that_cannot_assemble_blames_the_geometry(tmp_path, capsys):
    def mutate(doc):
        doc["geometry"]["a_mm"] = 5000.0
    cfg = _config(tmp_path, mutate)
    for argv in (["simulate", str(cfg), str(POSES), "--errors", str(ERRORS), "--out", str(tmp_path / "d.csv")],
                 ["compensate", str(cfg), str(TARGETS), "--out", str(tmp_path / "o.csv")]):
        _one_line(capsys, main(argv), r"geometry \(a_mm 5000.*cannot assemble at any pose")


def test_item6_deeply_nested_yaml(tmp_path, capsys):
    cfg = _config(tmp_path, text="geometry: " + "[" * 20000 + "]" * 20000 + "\n")
    _one_line(capsys, main(["compensate", str(cfg), str(TARGETS), "--out", str(tmp_path / "o.csv")]),
              r"cfg\.yaml: nested more than 100 levels deep")


def test_item8_a_negative_seed(tmp_path, capsys):
    _one_line(capsys, main(["simulate", str(PAPER_CONFIG), str(POSES), "--errors", str(ERRORS), "--out",
                            str(tmp_path / "d.csv"), "--seed", "-1"]), r"--seed: expected a non-negative integer")


def test_item12_rank_rtol_out_of_range(tmp_path, capsys):
    def mutate(doc):
        doc["identification"] = {"rank_rtol": 2}
    cfg = _config(tmp_path, mutate)
    _one_line(capsys, main(["compensate", str(cfg), str(TARGETS), "--out", str(tmp_path / "o.csv")]),
              r"identification\.rank_rtol: expected a value in \[1e-16, 0\.1\]")


def test_item13_duplicate_yaml_keys(tmp_path, capsys):
    cfg = _config(tmp_path, text=PAPER_CONFIG.read_text().replace("  a_mm: 160.0", "  a_mm: 160.0\n  a_mm: 170.0"))
    _one_line(capsys, main(["compensate", str(cfg), str(TARGETS), "--out", str(tmp_path / "o.csv")]),
              r"cfg\.yaml: malformed YAML at line \d+.*duplicate key 'a_mm'")


@pytest.mark.parametrize("cell,match", [("1_0", "not a plain decimal number"), ("١٢", "not a plain decimal number"),
                                        ("1e-400", "too small to be told from 0")])
def test_item14_numbers_float_takes_but_a_user_never_meant(tmp_path, capsys, cell, match):
    bad = tmp_path / "t.csv"
    bad.write_text(f"psi_deg,theta_deg,phi_deg\n10,{cell},-30\n", encoding="utf-8")
    _one_line(capsys, main(["compensate", str(PAPER_CONFIG), str(bad), "--out", str(tmp_path / "o.csv")]),
              rf"t\.csv:2: column 'theta_deg': '{re.escape(cell)}' is {match}")


def test_item11_targets_outside_the_workspace_are_refused_by_row(tmp_path, capsys):
    t = tmp_path / "t.csv"
    t.write_text("psi_deg,theta_deg,phi_deg\n10,10,-30\n30,21,0\n")
    _one_line(capsys, main(["compensate", str(PAPER_CONFIG), str(t), "--out", str(tmp_path / "o.csv")]),
              r"t\.csv:3 \(psi=30\.0000, theta=21\.0000, phi=0\.0000 deg\) is outside the configured workspace")
    assert not (tmp_path / "o.csv").exists()


@pytest.mark.parametrize("row", ["30,15,10", "30,21,0", "30,10,-1000000", "200,25,-30"])
def test_item11_outside_the_workspace_a_command_is_right_or_refused_never_another_branch(tmp_path, capsys, row):
    """With --allow-outside-workspace, what is written goes where it was asked (predict brings the
    command back to the target); a command of the mirror branch is an error instead."""
    import numpy as np

    from psu_opt.io import read_table

    t, cmds, back = tmp_path / "t.csv", tmp_path / "c.csv", tmp_path / "p.csv"
    t.write_text(f"psi_deg,theta_deg,phi_deg\n{row}\n")
    code = main(["compensate", str(PAPER_CONFIG), str(t), "--out", str(cmds), "--allow-outside-workspace"])
    err = capsys.readouterr().err
    if code != 0:
        assert code == 2 and err.count("\n") == 1 and not cmds.exists(), err
        return
    assert main(["predict", str(PAPER_CONFIG), str(cmds), "--out", str(back)]) == 0
    want = np.radians(read_table(t, numeric=["psi_deg", "theta_deg", "phi_deg"]).matrix(["psi_deg", "theta_deg", "phi_deg"]))
    got = np.radians(read_table(back, numeric=["d1_mm", "d2_mm", "d3_mm", "psi_deg", "theta_deg", "phi_deg"]).matrix(
        ["psi_deg", "theta_deg", "phi_deg"]))
    from psu_opt.rotation import geodesic_angle_np, matrix_from_angles_np

    assert np.degrees(geodesic_angle_np(matrix_from_angles_np(want), matrix_from_angles_np(got))).max() < 1e-6


def test_item7_absurd_actuator_values(tmp_path, capsys):
    j = tmp_path / "j.csv"
    j.write_text("d1_mm,d2_mm,d3_mm\n380,380,380\n1e308,380,380\n")
    _one_line(capsys, main(["predict", str(PAPER_CONFIG), str(j), "--out", str(tmp_path / "p.csv")]),
              r"j\.csv:3: column 'd1_mm': 1e308 is beyond any value psu-opt reads")
    j.write_text("d1_mm,d2_mm,d3_mm\n380,380,380\n1e7,380,380\n")
    _one_line(capsys, main(["predict", str(PAPER_CONFIG), str(j), "--out", str(tmp_path / "p.csv")]),
              r"j\.csv:3 \(d = 1e\+07, 380, 380 mm\): slider readings beyond any reachable position")


def test_item10_one_gross_reading_is_named_at_once_not_a_hang(tmp_path, capsys):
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


def test_item15_hand_edited_model_files(tmp_path, capsys):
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


def test_item16_errors_blame_the_right_file(tmp_path, capsys):
    def mutate(doc):
        doc["identification"] = {"parameters": ["dl_1", "no_such_error"]}
    cfg = _config(tmp_path, mutate)
    data = tmp_path / "d.csv"
    assert main(["simulate", str(PAPER_CONFIG), str(POSES), "--errors", str(ERRORS), "--out", str(data)]) == 0
    capsys.readouterr()
    _one_line(capsys, main(["calibrate", str(cfg), str(data), "--out", str(tmp_path / "m.yaml")]),
              r"cfg\.yaml: identification\.parameters: unknown error name 'no_such_error'")
    listed = _config(tmp_path, text="- just\n- a list\n")
    _one_line(capsys, main(["compensate", str(listed), str(TARGETS), "--out", str(tmp_path / "c.csv")]),
              r"cfg\.yaml: neither a calibrated model|cfg\.yaml: expected a mapping")


@pytest.mark.parametrize("spec,match", [
    ({"kind": ["x"]}, r"kind: unknown experiment kind"),
    ({"kind": "verify_error_model", "options": {"poses_deg": [["a", "b", "c"]]}}, r"options\.poses_deg: expected list"),
    ({"kind": "verify_error_model", "options": {"scales": []}}, r"options\.scales: expected a non-empty list"),
    ({"kind": "verify_error_model", "options": {"scales": [-1]}}, r"options\.scales: expected numbers in"),
    ({"kind": "verify_error_model", "options": {"limb": 7}}, r"options\.limb: expected numbers in \[1, 3\]"),
    ({"kind": "verify_error_model", "options": {"poses_deg": [[0, 80, 0]]}}, r"options\.poses_deg \(theta\)"),
    ({"kind": "sensitivity", "options": {"draws": 0}}, r"options\.draws: expected numbers in"),
    ({"kind": "sensitivity", "options": {"threshold": -1}}, r"options\.threshold: expected numbers in \[0, 1\]"),
    ({"kind": "workspace", "options": {"margin_deg": -100}}, r"options\.margin_deg"),
    ({"kind": "workspace", "options": {"grid": {"psi": 100000, "theta": 4, "phi": 2}}}, r"options\.grid\.psi"),
    ({"kind": "workspace", "options": {"random_poses": 0}}, r"options\.random_poses"),
])
def test_item9_and_12_experiment_options_are_checked_for_type_and_range(tmp_path, capsys, spec, match):
    exp = tmp_path / "e.yaml"
    exp.write_text(yaml.safe_dump({"config": str(PAPER_CONFIG), **spec}))
    _one_line(capsys, main(["run", str(exp), "--out", str(tmp_path / "out"), "-q"]), rf"e\.yaml: {match}")
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("phi,ok", [([-60.0, -15.0], True), ([10.0, 50.0], True), ([-30.0, 30.0], False),
                                    ([-60.0, -5.0], False), ([300.0, 345.0], True), ([300.0, 365.0], False)])
def test_item11_a_workspace_at_the_torsion_singularity_is_refused(tmp_path, capsys, phi, ok):
    def mutate(doc):
        doc["workspace_deg"]["phi"] = phi
    cfg = _config(tmp_path, mutate)
    code = main(["compensate", str(cfg), str(TARGETS), "--out", str(tmp_path / "o.csv"), "--allow-outside-workspace"])
    if ok:
        assert code in (0, 2) and "torsion singularity" not in capsys.readouterr().err
    else:
        _one_line(capsys, code, r"workspace_deg\.phi: .* of the torsion singularity at phi = -?\d+ deg")
