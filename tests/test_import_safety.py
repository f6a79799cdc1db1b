"""``psu-opt import`` against hostile input (issue 36, items 2, 3 and 10): a ``--names`` pattern that
backtracks without end, repeats too often or nests too deep is one line naming --names, never a
hang or a traceback; a pose id of thousands of digits is one line naming its file and line; the
SpatialAnalyzer layouts the contract documents (``Target X Y Z``, rows without a header) are read
with their names; a Target column holding one value on every row is the reflector, not names; a
``// Angular Units`` line is not the length unit."""

from __future__ import annotations

import csv

import pytest

import psu_opt.names_pattern as npat
import psu_opt.tracker_import as ti
from psu_opt.cli import main
from psu_opt.exceptions import InputError
from tests.conftest import PAPER_CONFIG

REGEX = r"P(?P<pose>\d+)_(?P<target>T\d)"
LOG = "pose,d1_mm,d2_mm,d3_mm\n1,400.5,401.5,402.5\n2,410,411,412\n"
#: (name, x, y, z) of the readings each export below holds, in mm.
POINTS = [("P1_T1", 1.5, 2.5, 3.5), ("P1_T2", 4.0, 5.0, 6.0), ("P2_T1", 7.0, 8.0, 9.0), ("P2_T3", -1.0, -2.0, -3.0)]
#: What each reading becomes: (pose, d1_mm, target, x_mm, y_mm, z_mm).
EXPECTED = [("1", 400.5, "T1", 1.5, 2.5, 3.5), ("1", 400.5, "T2", 4.0, 5.0, 6.0), ("2", 410.0, "T1", 7.0, 8.0, 9.0),
            ("2", 410.0, "T3", -1.0, -2.0, -3.0)]


def _run(capsys, tmp_path, export: str, *args: str):
    (tmp_path / "export.txt").write_text(export, encoding="utf-8")
    if not (tmp_path / "log.csv").exists():
        (tmp_path / "log.csv").write_text(LOG)
    status = main(["import", str(PAPER_CONFIG), str(tmp_path / "export.txt"), "--actuators", str(tmp_path / "log.csv"),
                   "--out", str(tmp_path / "data.csv"), *args])
    captured = capsys.readouterr()
    return status, captured.out, captured.err


def _refused(status, err, tmp_path, *parts):
    assert status == 2 and err.count("\n") == 1 and err.startswith("psu-opt: error: "), err
    for part in parts:
        assert part in err, err
    assert not (tmp_path / "data.csv").exists()


def _imported(tmp_path, scale=1.0):
    with open(tmp_path / "data.csv", newline="", encoding="utf-8") as f:
        rows = list(csv.DictReader(f))
    got = [(r["pose"], float(r["d1_mm"]), r["target"], float(r["x_mm"]), float(r["y_mm"]), float(r["z_mm"]))
           for r in rows]
    want = [(p, d, t, x * scale, y * scale, z * scale) for p, d, t, x, y, z in EXPECTED]
    assert [g[:3] for g in got] == [w[:3] for w in want]
    for g, w in zip(got, want):
        assert g[3:] == pytest.approx(w[3:], abs=1e-9)


def _sa(points=POINTS, header="Collection Group Target X Y Z", comments=("// Units: Millimeters",), sep=" "):
    lines = list(comments) + ([header] if header else [])
    for name, x, y, z in points:
        cells = [name, repr(x), repr(y), repr(z)]
        if header and header.startswith("Collection"):
            cells = ["A", "B"] + cells
        lines.append(sep.join(cells))
    return "\n".join(lines) + "\n"


# ---- item 2: every user regex bounded --------------------------------------------------------------

def test_a_pattern_that_backtracks_without_end_is_one_line_naming_names(capsys, tmp_path, monkeypatch):
    monkeypatch.setattr(npat, "MATCH_TIMEOUT_S", 0.2)
    export = _sa([("a" * 5000 + "b", 1.0, 2.0, 3.0)] + POINTS)
    status, _, err = _run(capsys, tmp_path, export, "--names", r"(?P<pose>a|aa)+(?P<target>)$")
    _refused(status, err, tmp_path, "--names: matching the point name at ", "export.txt:3 (5001 characters)",
             "took more than 0.2 s", "(a+)+")


def test_the_names_matched_together_have_a_budget_too(capsys, tmp_path, monkeypatch):
    monkeypatch.setattr(npat, "TOTAL_MATCH_S", 0.0)
    status, _, err = _run(capsys, tmp_path, _sa(), "--names", REGEX)
    _refused(status, err, tmp_path, "--names: matching the point names took more than 0 s in all (at ", "export.txt:3)")


@pytest.mark.parametrize("pattern, match", [
    (r"P(?P<pose>\d{99999999})_(?P<target>T\d)", "--names: a repeat count of 99999999, more than 1000"),
    (r"P(?P<pose>\d{99999999999})_(?P<target>T\d)", "--names: a repeat count of 99999999999, more than 1000"),
    (r"P(?P<pose>\d{1," + "9" * 5000 + "})",
     "--names: a repeat count of 999999999999... (5000 digits), more than 1000"),
    (r"P(?P<pose>\d{5000,})_(?P<target>T\d)", "--names: a repeat count of 5000, more than 1000"),
    (r"(?:(?:a{100}){101})?P(?P<pose>\d+)_(?P<target>T\d)",
     "--names: its counted repeats spell out 10,100 copies, more than 10,000"),
    ("(" * 25 + ")" * 25 + REGEX, "--names: its groups nest deeper than 20"),
    ("(" * 3000 + ")" * 3000 + REGEX, "--names: its groups nest deeper than 20"),
    ("(?:" * 400 + ")" * 400 + REGEX, "--names: its groups nest deeper than 20"),
    ("x?" * 600 + REGEX, f"--names: the pattern has {1200 + len(REGEX)} characters, more than 1000"),
    (r"P(?P<pose>\d+)[[:alpha:]](?P<target>T\d)", "--names: [:alpha:] in a set is a POSIX class to the regex package"),
    (r"P(?P<pose>\d+)_(?P<target>T\d){e<=1}", "--names: {e<=1} is a fuzzy match to the regex package"),
])
def test_a_pattern_beyond_the_limits_is_one_line_before_it_is_compiled(capsys, tmp_path, pattern, match):
    status, _, err = _run(capsys, tmp_path, _sa(), "--names", pattern)
    _refused(status, err, tmp_path, match)
    assert len(err) < 400, err  # the pattern is not repeated whole


@pytest.mark.parametrize("pattern", [REGEX, r"(?i)p(?P<pose>\d{1,4})_(?P<target>t\d)",
                                     r"P(?P<pose>\d+)_(?P<target>T[1-3])",
                                     r"(?:(?:x{10}){999})?P(?P<pose>\d+)_(?P<target>T\d)",
                                     r"P(?P<pose>[0-9]+)[_\-](?P<target>T\d)\s*"])
def test_ordinary_patterns_within_the_limits_still_work(capsys, tmp_path, pattern):
    assert npat._pattern_problem(pattern) is None
    status, _, err = _run(capsys, tmp_path, _sa(), "--names", pattern)
    assert status == 0, err
    _imported(tmp_path)


@pytest.mark.parametrize("pattern, group", [(r"(?P<pose>\d+)|P\d+_(?P<target>T\d)", "pose"),
                                            (r"P(?P<pose>\d+)_T\d|(?P<target>T\d)", "target")])
def test_a_group_that_takes_no_part_in_the_match_is_named(capsys, tmp_path, pattern, group):
    status, _, err = _run(capsys, tmp_path, _sa(), "--names", pattern)
    _refused(status, err, tmp_path, f"export.txt:3: point 'P1_T1': --names' group {group} took no part in the match")


def test_a_name_of_100000_characters_is_matched_and_shown_cut(capsys, tmp_path):
    status, _, err = _run(capsys, tmp_path, _sa([("P1_T1" + "x" * 100_000, 1.0, 2.0, 3.0)] + POINTS), "--names", REGEX)
    _refused(status, err, tmp_path, "export.txt:3: point name 'P1_T1xxx", "... (100005 characters) does not match")
    assert len(err) < 400


def test_the_pattern_checks_step_over_escapes_sets_and_comments():
    assert npat._pattern_problem(r"\{99999}[{99999}](?#{99999})\N{DIGIT ONE}{3}") is None
    assert npat._pattern_problem("[" * 999) is None  # a set never closed: the compiler's error, in no time
    with pytest.raises(InputError, match="unterminated character set"):
        npat.names_pattern("[" * 999)
    # Python's syntax only: the regex package's recursion is refused.
    with pytest.raises(InputError, match="--names: not a regular expression"):
        npat.names_pattern(r"P(?P<pose>(?R)?\d)_(?P<target>T\d)")


# ---- item 3: a pose id of any length --------------------------------------------------------------

def test_a_pose_id_of_thousands_of_digits_in_a_name_is_one_line(capsys, tmp_path):
    status, _, err = _run(capsys, tmp_path, _sa(POINTS + [("P" + "9" * 5000 + "_T2", 1.0, 2.0, 3.0)]), "--names", REGEX)
    _refused(status, err, tmp_path, "export.txt:7: point 'P9999", "pose id 9999", "of 5000 digits; a whole-number pose "
             "id has at most 18 digits")


def test_a_pose_id_of_thousands_of_digits_in_the_log_is_one_line(capsys, tmp_path):
    (tmp_path / "log.csv").write_text(LOG + "1" * 4301 + ",1,2,3\n")
    status, _, err = _run(capsys, tmp_path, _sa(), "--names", REGEX)
    _refused(status, err, tmp_path, "log.csv:4: pose id 1111", "of 4301 digits")


def test_eighteen_digits_are_a_pose_id_and_nineteen_are_not():
    assert ti.pose_key("0" * 17 + "7", "f:2") == 7 and ti.pose_key("x" * 5000, "f:2") == "x" * 5000
    assert ti.pose_key("\u0663", "f:2") == "\u0663"  # not an ASCII digit: text
    with pytest.raises(InputError, match="f:2: pose id 1111111111111111111... of 19 digits"):
        ti.pose_key("1" * 19, "f:2")


# ---- item 10: SpatialAnalyzer's layouts as the contract documents them ----------------------------

@pytest.mark.parametrize("layout", ["Target X Y Z", "Target,X,Y,Z", "no header", "no header ;", "comment header"])
def test_the_spatialanalyzer_layouts_are_read_with_their_names(capsys, tmp_path, layout):
    if layout == "Target X Y Z":
        export = _sa(header="Target X Y Z")
    elif layout == "Target,X,Y,Z":
        export = _sa(header="Target,X,Y,Z", sep=",")
    elif layout == "no header":
        export = _sa(header=None)
    elif layout == "no header ;":  # a point file, name;x;y;z with trailing empty fields
        export = "".join(f"{n};{x};{y};{z};;\n" for n, x, y, z in POINTS)
    else:
        export = _sa(header=None, comments=("// Units: Millimeters", "// Target X Y Z"))
    extra = ["--unit", "mm"] if layout == "no header ;" else []
    status, out, err = _run(capsys, tmp_path, export, "--names", REGEX, *extra)
    assert status == 0, err
    assert "SpatialAnalyzer ASCII" in out and "4 readings in mm" in out, out
    _imported(tmp_path)


@pytest.mark.parametrize("export", [
    _sa([("RRR1.5in", x, y, z) for _, x, y, z in POINTS], header="Target X Y Z"),
    "X [mm],Y [mm],Z [mm],Target\n" + "".join(f"{x},{y},{z},{r}\n" for (_, x, y, z), r in
                                               zip(POINTS, ["RRR 1.5in", "RRR 0.5in", "RRR 1.5in", "CCR 7/8in"])),
], ids=["SA one value", "Leica reflectors"])
def test_a_target_column_of_reflectors_is_no_name(capsys, tmp_path, export):
    unit = ["--unit", "mm"] if "[mm]" not in export else []
    status, _, err = _run(capsys, tmp_path, export, "--names", REGEX, *unit)
    _refused(status, err, tmp_path, "has no point-name column (Point or Name; its Target column is the reflector "
             "type): 'RR", "give --order")
    # By order the same rows are readings: the log's first two poses, each reading T1 then T2.
    status, _, err = _run(capsys, tmp_path, export, "--order", "T1,T2", *unit)
    assert status == 0, err


def test_a_target_column_whose_names_differ_is_read_as_names_beside_a_leica_header(capsys, tmp_path):
    export = "X [mm],Y [mm],Z [mm],Target\n" + "".join(f"{x},{y},{z},{n}\n" for n, x, y, z in POINTS)
    status, out, err = _run(capsys, tmp_path, export, "--names", REGEX)
    assert status == 0 and "Leica CSV" in out, err + out
    _imported(tmp_path)


@pytest.mark.parametrize("comments, args, scale", [
    (("// Angular Units: Degrees",), ["--unit", "mm"], 1.0),
    (("// Angular Units: Degrees", "// Linear Units: Meters"), [], 1000.0),
    (("// Angular Units: Radians", "// Units: Inches", "// Temperature Units: Celsius"), [], 25.4),
    (("// Angular Units: Degrees, Linear Units: Millimeters",), [], 1.0),
])
def test_an_angular_units_line_is_not_the_length_unit(capsys, tmp_path, comments, args, scale):
    status, out, err = _run(capsys, tmp_path, _sa(comments=comments), "--names", REGEX, *args)
    assert status == 0, err
    _imported(tmp_path, scale)


def test_two_lines_that_state_different_lengths_are_one_line(capsys, tmp_path):
    status, _, err = _run(capsys, tmp_path, _sa(comments=("// Units: Millimeters", "// Linear Units: Meters")),
                          "--names", REGEX)
    _refused(status, err, tmp_path, "export.txt:2: the units are m here, but mm at line 1")
