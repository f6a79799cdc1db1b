"""The CSV tables psu-opt reads (and the encoding of every text file): a file not in UTF-8, a
byte-order mark, a cell too large for the csv module and numbers float() takes but a user never
meant each get one line naming the file and the row, status 2."""

import re

import pytest

from psu_opt.cli import main
from tests.conftest import PAPER_CONFIG, TARGETS, assert_one_line as _one_line, paper_config_file as _config


def test_a_csv_or_yaml_file_not_in_utf8_is_one_line_saying_so(tmp_path, capsys):
    bad = tmp_path / "t.csv"
    bad.write_bytes("psi_deg,theta_deg,phi_deg\n10,10,-30\n".encode("utf-16"))
    _one_line(capsys, main(["compensate", str(PAPER_CONFIG), str(bad), "--out", str(tmp_path / "o.csv")]),
              r"t\.csv: not UTF-8 text")
    cfg = _config(tmp_path, text=b"geometry: {a_mm: 1\xff}\n")
    _one_line(capsys, main(["compensate", str(cfg), str(TARGETS), "--out", str(tmp_path / "o.csv")]),
              r"cfg\.yaml: not UTF-8 text")
    assert not (tmp_path / "o.csv").exists()


def test_a_csv_with_a_utf8_byte_order_mark_is_read(tmp_path, capsys):
    bom = tmp_path / "t.csv"
    bom.write_bytes(b"\xef\xbb\xbf" + TARGETS.read_bytes())
    assert main(["compensate", str(PAPER_CONFIG), str(bom), "--out", str(tmp_path / "o.csv")]) == 0


def test_a_huge_csv_cell_is_one_line_naming_its_row(tmp_path, capsys):
    bad = tmp_path / "t.csv"
    bad.write_text("psi_deg,theta_deg,phi_deg\n10,10,\"" + "9" * 200_000 + "\"\n")
    _one_line(capsys, main(["compensate", str(PAPER_CONFIG), str(bad), "--out", str(tmp_path / "o.csv")]),
              r"t\.csv:\d+: ")


@pytest.mark.parametrize("cell,match", [("1_0", "not a plain decimal number"), ("١٢", "not a plain decimal number"),
                                        ("1e-400", "too small to be told from 0")])
def test_numbers_float_takes_but_a_user_never_meant_are_refused_by_row(tmp_path, capsys, cell, match):
    bad = tmp_path / "t.csv"
    bad.write_text(f"psi_deg,theta_deg,phi_deg\n10,{cell},-30\n", encoding="utf-8")
    _one_line(capsys, main(["compensate", str(PAPER_CONFIG), str(bad), "--out", str(tmp_path / "o.csv")]),
              rf"t\.csv:2: column 'theta_deg': '{re.escape(cell)}' is {match}")
