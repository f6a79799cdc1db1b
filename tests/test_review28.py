"""Review of issue 28 as a new user: problems found, each fixed and checked here."""

from __future__ import annotations

import zipfile

import pytest

from psu_opt.cli import main
from tests.conftest import PAPER_CONFIG


def _log(folder):
    log = folder / "actuators.csv"
    log.write_text("pose,d1_mm,d2_mm,d3_mm\n0,380.0,390.0,400.0\n")
    return log


@pytest.mark.parametrize("magic", ["xlsx", "xls"])
def test_a_workbook_renamed_csv_is_named_as_a_workbook(tmp_path, capsys, magic):
    book = tmp_path / "points.csv"
    if magic == "xlsx":
        with zipfile.ZipFile(book, "w") as z:
            z.writestr("[Content_Types].xml", "<Types/>")
            z.writestr("xl/workbook.xml", "<workbook/>")
    else:
        book.write_bytes(b"\xd0\xcf\x11\xe0\xa1\xb1\x1a\xe1" + b"\x00" * 504)
    out = tmp_path / "data.csv"
    status = main(["import", str(PAPER_CONFIG), str(book), "--names", r"P(?P<pose>\d+)_(?P<target>T\d)",
                   "--actuators", str(_log(tmp_path)), "--out", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert status == 2 and not out.exists() and len(err) == 1
    assert "workbook" in err[0] and "CSV" in err[0] and "UTF-16" not in err[0]


def test_the_names_pattern_is_quoted_as_typed(tmp_path, capsys):
    export = tmp_path / "points.csv"
    export.write_text("Point,X [mm],Y [mm],Z [mm]\nP0_T1,1.0,2.0,3.0\n")
    pattern = r"Pt(?P<pose>\d+)-(?P<target>T\d)"
    status = main(["import", str(PAPER_CONFIG), str(export), "--names", pattern,
                   "--actuators", str(_log(tmp_path)), "--out", str(tmp_path / "data.csv")])
    err = capsys.readouterr().err
    assert status == 2 and f"'{pattern}'" in err and "\\\\d" not in err
