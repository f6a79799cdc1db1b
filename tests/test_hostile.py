"""The second hostile-input campaign of issue 24: other members of each class of failure than the
issue's examples (other spellings of a path, other inputs, other commands)."""

from __future__ import annotations

import os
import re
import shutil
from pathlib import Path

import pytest

from psu_opt.cli import main
from tests.conftest import PAPER_CONFIG, ROOT

SCHEMA1 = ROOT / "tests" / "data" / "schema1"


def _refused(capsys, argv, match, status=2):
    code = main([str(a) for a in argv])
    err = capsys.readouterr().err
    assert code == status and err.count("\n") == 1 and re.search(match, err), (code, err)
    return err


def _previous_report(tmp: Path) -> Path:
    """A report folder psu-opt wrote earlier, into which the user has since put inputs."""
    rep = tmp / "rep"
    rep.mkdir()
    (rep / ".psu_opt_output").write_text("written by psu-opt\n")
    for src in (PAPER_CONFIG, SCHEMA1 / "data.csv", SCHEMA1 / "model_v1.yaml"):
        shutil.copy(src, rep / src.name)
    os.symlink("rep", tmp / "link")
    (tmp / "sub").mkdir()
    return rep


@pytest.mark.parametrize("spelling", ["absolute", "symlink", "dotdot"])
@pytest.mark.parametrize("command", ["calibrate DATA", "calibrate --out", "validate MODEL", "validate --registration"])
def test_a_report_folder_holding_an_input_is_refused_however_the_input_is_spelled(tmp_path, capsys, monkeypatch,
                                                                                  command, spelling):
    """--report replaces its folder whole: an input (or --out) inside it, named through an absolute
    path, a symbolic link to the folder or ``sub/..``, would be deleted with exit 0."""
    rep = _previous_report(tmp_path)
    monkeypatch.chdir(tmp_path)
    before = {p.name: p.read_bytes() for p in rep.iterdir()}

    def inside(name):
        return {"absolute": rep / name, "symlink": Path("link") / name, "dotdot": Path("sub/../rep") / name}[spelling]

    cfg, data, model = PAPER_CONFIG, SCHEMA1 / "data.csv", SCHEMA1 / "model_v1.yaml"
    argv = {"calibrate DATA": ["calibrate", cfg, inside("data.csv"), "--out", "m.yaml", "--report", "rep"],
            "calibrate --out": ["calibrate", cfg, data, "--out", inside("m.yaml"), "--report", "rep"],
            "validate MODEL": ["validate", inside("model_v1.yaml"), data, "--report", "rep"],
            "validate --registration": ["validate", model, data, "--registration", inside(PAPER_CONFIG.name),
                                        "--report", "rep"]}[command]
    _refused(capsys, argv, r"rep: --report holds the .* \(.*\), which replacing the directory would delete")
    assert {p.name: p.read_bytes() for p in rep.iterdir()} == before
    assert sorted(os.listdir(tmp_path)) == ["link", "rep", "sub"]
