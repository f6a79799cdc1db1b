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


#: One argv per command and input role, built from ``f`` (role -> path) with the real inputs as defaults.
def _argv(command: str, role: str, path: str) -> list:
    cfg, data, model = PAPER_CONFIG, SCHEMA1 / "data.csv", SCHEMA1 / "model_v1.yaml"
    poses, targets = ROOT / "experiments" / "poses_54.csv", ROOT / "experiments" / "targets_12.csv"
    errors, experiment = ROOT / "experiments" / "table5_errors.yaml", ROOT / "experiments" / "compensation.yaml"
    f = {"CONFIG": cfg, "DATA": data, "MODEL": model, "POSES": poses, "TARGETS": targets, "--errors": errors,
         "EXPERIMENT": experiment, role: path}
    return {"simulate": ["simulate", f["CONFIG"], f["POSES"], "--errors", f["--errors"], "--out", "o.csv"],
            "calibrate": ["calibrate", f["CONFIG"], f["DATA"], "--out", "o.yaml"],
            "validate": ["validate", f["MODEL"], f["DATA"]],
            "compensate": ["compensate", f["MODEL"], f["TARGETS"], "--out", "o.csv"],
            "predict": ["predict", f["MODEL"], f["POSES"], "--out", "o.csv"],
            "export": ["export", f["MODEL"], "--out", "o.json"],
            "register": ["register", f["CONFIG"], f["DATA"], "--out", "o.yaml"],
            "plan": ["plan", f["CONFIG"], "--fixed", f["POSES"], "--poses", "8", "--candidates", "40", "--out", "o.csv"],
            "errors": ["errors", "--config", f["CONFIG"]],
            "run": ["run", f["EXPERIMENT"], "--out", "outdir"]}[command]


ROLES = [("simulate", "CONFIG"), ("simulate", "POSES"), ("simulate", "--errors"), ("calibrate", "DATA"),
         ("validate", "MODEL"), ("validate", "DATA"), ("compensate", "TARGETS"), ("predict", "POSES"),
         ("export", "MODEL"), ("register", "CONFIG"), ("plan", "CONFIG"), ("plan", "POSES"), ("errors", "CONFIG"),
         ("run", "EXPERIMENT")]


@pytest.mark.parametrize("special", ["fifo", "/dev/zero", "directory"])
@pytest.mark.parametrize("command,role", ROLES)
def test_an_input_that_is_no_regular_file_is_one_line_not_a_hang(tmp_path, capsys, monkeypatch, command, role, special):
    """A FIFO waited for a writer for ever, and /dev/zero (or /dev/urandom) was read until memory ran
    out (MemoryError): every input is opened without waiting, and only a regular file is read."""
    monkeypatch.chdir(tmp_path)
    if special == "fifo":
        os.mkfifo("fifo")
    elif special == "directory":
        os.mkdir("directory")
    listing = sorted(os.listdir(tmp_path))
    what = "is a directory; give a file" if special == "directory" else "not a regular file"
    _refused(capsys, _argv(command, role, special), rf"{re.escape(special)}: {what}")
    assert sorted(os.listdir(tmp_path)) == listing


@pytest.mark.parametrize("command,role", [("calibrate", "DATA"), ("compensate", "TARGETS"), ("validate", "MODEL"),
                                          ("run", "EXPERIMENT"), ("simulate", "--errors")])
def test_an_input_larger_than_any_psu_opt_file_is_refused_after_reading_only_the_limit(tmp_path, capsys, monkeypatch,
                                                                                     command, role):
    """A 2 GB file (sparse, so the test writes nothing) was read whole into memory."""
    monkeypatch.chdir(tmp_path)
    with open("big", "wb") as fh:
        fh.truncate(2 << 30)
    _refused(capsys, _argv(command, role, "big"), r"big: larger than (256|2) MiB, more than any input psu-opt reads")
    assert sorted(os.listdir(tmp_path)) == ["big"]


@pytest.mark.parametrize("command,role,line", [("calibrate", "DATA", 1), ("compensate", "TARGETS", 3),
                                               ("predict", "POSES", 2), ("plan", "POSES", 1)])
def test_a_csv_line_longer_than_any_psu_opt_line_is_refused_by_number(tmp_path, capsys, monkeypatch, command, role,
                                                                       line):
    """A header of millions of columns, or a line of millions of commas, was split into a list of
    that many fields before any check (gigabytes of memory)."""
    import psu_opt.io.tables

    monkeypatch.setattr(psu_opt.io.tables, "MAX_LINE_CHARS", 5000)
    monkeypatch.chdir(tmp_path)
    rows = ["psi_deg,theta_deg,phi_deg", "1,2,3", "4,5,6"]
    rows[line - 1] += "," * 6000
    Path("wide.csv").write_text("\n".join(rows) + "\n")
    _refused(capsys, _argv(command, role, "wide.csv"), rf"wide.csv:{line}: a line of 6,0\d\d characters; psu-opt "
                                                       "reads lines of at most 5,000")
    assert sorted(os.listdir(tmp_path)) == ["wide.csv"]


@pytest.mark.parametrize("value", ["-0.5", "-.inf", "-1e308"])
@pytest.mark.parametrize("command", ["compensate", "export", "validate"])
def test_a_model_whose_standard_deviation_is_negative_is_refused(tmp_path, capsys, monkeypatch, command, value):
    """identified.NAME.std took any number, -inf too, where a standard deviation is a finite number,
    0 or more (calibrate never writes an infinite one)."""
    import yaml

    monkeypatch.chdir(tmp_path)
    data = yaml.safe_load((SCHEMA1 / "model_v1.yaml").read_text())
    name = next(n for n, e in data["identified"].items() if "std" in e)
    data["identified"][name]["std"] = "SENTINEL"
    Path("m.yaml").write_text(yaml.safe_dump(data, sort_keys=False).replace("SENTINEL", value))
    _refused(capsys, _argv(command, "MODEL", "m.yaml"), rf"m.yaml: identified.{name}.std: expected a (standard "
                                                         r"deviation \(finite, 0 or more\)|finite number), got "
                                                         r"-(0.5|inf|1e\+308)$")
    assert sorted(os.listdir(tmp_path)) == ["m.yaml"]


@pytest.mark.parametrize("char,code", [("\x00", 0), ("\x07", 7), ("\ufffe", 65534)])
@pytest.mark.parametrize("command,role", [("simulate", "CONFIG"), ("simulate", "--errors"), ("export", "MODEL"),
                                          ("run", "EXPERIMENT")])
def test_a_yaml_file_with_a_control_character_names_its_line(tmp_path, capsys, monkeypatch, command, role, char, code):
    """A NUL byte in a YAML file said only 'malformed YAML: malformed YAML'."""
    monkeypatch.chdir(tmp_path)
    src = {"CONFIG": PAPER_CONFIG, "--errors": ROOT / "experiments" / "table5_errors.yaml",
           "MODEL": SCHEMA1 / "model_v1.yaml", "EXPERIMENT": ROOT / "experiments" / "compensation.yaml"}[role]
    lines = src.read_text().splitlines(keepends=True)
    lines[2] = lines[2][:1] + char + lines[2][1:]
    Path("in.yaml").write_text("".join(lines))
    _refused(capsys, _argv(command, role, "in.yaml"), rf"in.yaml:3: a character YAML does not allow \(.*, code {code}\); "
                                                      "remove it$")
