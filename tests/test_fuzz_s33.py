"""Session 33's fuzz campaign against the commands issue 28 added or changed (import, register,
several stations, limits, per-reading uncertainties, orientation_source): each bug it found, as the
smallest input that showed it. The rule for every input: exit 0, or one line on stderr naming the
file, the row or key and what is wrong (status 2), no traceback, nothing written."""

from __future__ import annotations

import csv
import re

import pytest

from psu_opt.cli import main
from tests.conftest import PAPER_CONFIG, ROOT

DATA = ROOT / "psu_opt" / "data"


def _refused(capsys, argv, match, status=2):
    code = main([str(a) for a in argv])
    err = capsys.readouterr().err
    assert code == status and err.count("\n") == 1 and "Traceback" not in err and re.search(match, err), (code, err)
    return err


@pytest.fixture(scope="module")
def readings(tmp_path_factory):
    """Twelve poses of simulated 3-PSU&S readings (no noise) and their rows."""
    d = tmp_path_factory.mktemp("fuzz_s33")
    poses = d / "poses.csv"
    poses.write_text("".join((DATA / "poses_54.csv").read_text().splitlines(keepends=True)[:13]))
    assert main(["-q", "simulate", str(PAPER_CONFIG), str(poses), "--errors", str(DATA / "table5_errors.yaml"),
                 "--out", str(d / "data.csv")]) == 0
    with open(d / "data.csv", newline="") as f:
        return d, list(csv.DictReader(f))


def _with_columns(path, rows, **columns):
    """``rows`` written to ``path`` with ``columns`` (name -> function of the row index) added."""
    head = list(rows[0]) + list(columns)
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(head)
        for i, r in enumerate(rows):
            w.writerow([r[h] for h in rows[0]] + [fn(i) for fn in columns.values()])
    return path


@pytest.mark.parametrize("value", ["1e-200", "5e-324", "1e-100"])
@pytest.mark.parametrize("command", ["calibrate", "validate"])
def test_a_vanishing_per_reading_uncertainty_is_refused_by_row(readings, tmp_path, capsys, command, value):
    """ux_mm = 1e-200 is positive but squares to zero: calibrate and validate ended in numpy's
    LinAlgError ("Matrix is not positive definite") with a traceback; 1e-100 gave a RuntimeWarning
    and a fit on NaN. A per-reading sigma is held to the config's noise range, as noise_std_mm is."""
    d, rows = readings
    data = _with_columns(tmp_path / "u.csv", rows, ux_mm=lambda i: value if i == 0 else "0.003",
                         uy_mm=lambda i: "0.003", uz_mm=lambda i: "0.003")
    argv = (["calibrate", PAPER_CONFIG, data, "--out", tmp_path / "m.yaml"] if command == "calibrate"
            else ["validate", ROOT / "tests" / "data" / "schema1" / "model_v1.yaml", data])
    _refused(capsys, ["-q", *argv], r"u\.csv:2: column 'ux_mm': a reading's standard uncertainty must lie in "
                                    r"\[1e-06, 100\] mm")
    assert not (tmp_path / "m.yaml").exists()


@pytest.fixture(scope="module")
def log(readings):
    """The controller's log of ``readings``: pose,d1_mm,d2_mm,d3_mm."""
    d, rows = readings
    lines = {r["pose"]: f"{r['pose']},{r['d1_mm']},{r['d2_mm']},{r['d3_mm']}\n" for r in rows}
    (d / "log.csv").write_text("pose,d1_mm,d2_mm,d3_mm\n" + "".join(lines.values()))
    return d / "log.csv"


@pytest.mark.parametrize("where", ["row", "header"])
def test_an_export_with_a_field_over_the_csv_modules_limit_is_one_line(log, tmp_path, capsys, where):
    """A 200,000-character field: import ended in _csv.Error ("field larger than field limit
    (131072)") with a traceback."""
    big = "1" * 200_000
    text = ("X [mm],Y [mm],Z [mm]\n" + big + ",2,3\n") if where == "row" else ("X [mm],Y [mm],Z [mm]" + big + "\n1,2,3\n")
    (tmp_path / "r.csv").write_text(text)
    _refused(capsys, ["import", PAPER_CONFIG, tmp_path / "r.csv", "--order", "T1,T2,T3", "--actuators", log,
                      "--out", tmp_path / "o.csv"],
             rf"r\.csv:{2 if where == 'row' else 1}: not a line of fields we can read \(field larger than field limit")
    assert not (tmp_path / "o.csv").exists()


@pytest.mark.parametrize("u95", ["1e-200", "1e8"])
def test_an_export_whose_uncertainty_the_measurements_file_cannot_hold_is_refused_at_import(readings, log, tmp_path,
                                                                                         capsys, u95):
    """U(95) X = 1e-200 mm: import wrote ux_mm = 0.000000000 with exit 0, a file that calibrate then
    refused ("must be positive, got 0"); 1e8 wrote a sigma of 5e7 mm. Import holds each sigma to
    the range the measurements reader holds it to, naming the export's line."""
    d, rows = readings
    lines = ["X [mm],Y [mm],Z [mm],U(95) X [mm],U(95) Y [mm],U(95) Z [mm],Point"]
    lines += [f"{r['x_mm']},{r['y_mm']},{r['z_mm']},{u95 if i == 1 else '0.007'},0.002,0.006,P{r['pose']}_{r['target']}"
              for i, r in enumerate(rows)]
    (tmp_path / "leica.csv").write_text("\n".join(lines) + "\n")
    _refused(capsys, ["import", PAPER_CONFIG, tmp_path / "leica.csv", "--names", r"P(?P<pose>\d+)_(?P<target>T\d)",
                      "--actuators", log, "--out", tmp_path / "o.csv"],
             r"leica\.csv:3: a reading's 1-sigma uncertainty \(from its U\(95\)\) must lie in \[1e-06, 100\] mm")
    assert not (tmp_path / "o.csv").exists()


def test_register_refuses_collinear_base_coordinates_naming_the_config(tmp_path, capsys):
    """tracker.base_points_mm on one line, read at three non-collinear places: only the readings
    were checked for collinearity, so register wrote a registration whose rotation about that line
    is arbitrary (exit 0, 147 degrees from the given one). The refusal of collinear readings did not
    name the file ("register: 4 points ...")."""
    text = PAPER_CONFIG.read_text()
    text = text.replace("  noise_std_mm:", "  base_points_mm:\n    B1: [0.0, 0.0, 0.0]\n    B2: [100.0, 0.0, 0.0]\n"
                                           "    B3: [200.0, 0.0, 0.0]\n  noise_std_mm:", 1)
    (tmp_path / "c.yaml").write_text(text)
    (tmp_path / "r.csv").write_text("point,x_mm,y_mm,z_mm\nB1,2400,-770,245\nB2,2700,-770,245\nB3,2550,-510,245\n")
    _refused(capsys, ["register", tmp_path / "c.yaml", tmp_path / "r.csv", "--out", tmp_path / "o.yaml"],
             r"c\.yaml: tracker\.base_points_mm \(B1, B2, B3\): 3 base coordinates that are collinear")
    (tmp_path / "r.csv").write_text("point,x_mm,y_mm,z_mm\nB1,2400,-770,245\nB2,2500,-770,245\nB3,2600,-770,245\n")
    _refused(capsys, ["register", tmp_path / "c.yaml", tmp_path / "r.csv", "--out", tmp_path / "o.yaml"],
             r"r\.csv: 3 points that are collinear")
    assert not (tmp_path / "o.yaml").exists()


@pytest.mark.parametrize("name", ["", " ", "\t", "a,b", " B", "a\nb"])
def test_register_refuses_a_station_name_the_config_cannot_hold(tmp_path, capsys, name):
    """register --station '' (or ' ', a tab, 'a,b') wrote tracker.stations with that key, exit 0:
    a config that every later command refused ("station names must be non-empty text without
    commas"); 'a\\nb' was refused as "an anchor or alias on it?"."""
    text = PAPER_CONFIG.read_text().replace("  noise_std_mm:", "  base_points_mm:\n    B1: [300.0, 0.0, 0.0]\n"
                                            "    B2: [-150.0, 259.8, 0.0]\n    B3: [-150.0, -259.8, 0.0]\n"
                                            "  noise_std_mm:", 1)
    (tmp_path / "c.yaml").write_text(text)
    (tmp_path / "r.csv").write_text("point,x_mm,y_mm,z_mm\nB1,2700,-770,245\nB2,2250,-510.2,245\nB3,2250,-1029.8,245\n")
    _refused(capsys, ["register", tmp_path / "c.yaml", tmp_path / "r.csv", "--out", tmp_path / "o.yaml",
                      "--station", name], r"--station: expected a station name \(printable text without commas")
    assert not (tmp_path / "o.yaml").exists()
    assert main(["-q", "register", str(tmp_path / "c.yaml"), str(tmp_path / "r.csv"), "--out", str(tmp_path / "o.yaml"),
                 "--station", "B"]) == 0


@pytest.mark.slow
def test_hypothesis_campaign_on_import_exports(readings, log, tmp_path_factory):
    """A longer campaign: a valid Leica export with random cells replaced by hostile text, in a
    random encoding; import either succeeds or refuses in one line (status 2), never a traceback,
    nothing written on a refusal."""
    import contextlib
    import io

    from hypothesis import HealthCheck, given, settings, strategies as st

    d, rows = readings
    lines = ["X [mm],Y [mm],Z [mm],U(95) X [mm],U(95) Y [mm],U(95) Z [mm],Point"]
    lines += [f"{r['x_mm']},{r['y_mm']},{r['z_mm']},0.007,0.002,0.006,P{r['pose']}_{r['target']}" for r in rows]
    cells = st.one_of(st.sampled_from(["", "nan", "inf", "-0", "1e-300", "1e300", "0", "-1", "P0_T1", "P99_T1", '"', ",",
                                       "[m]", "X [ft]", "µ", "\ufeff", "1,5", "\x00"]), st.text(max_size=6))

    @settings(max_examples=300, deadline=None, suppress_health_check=list(HealthCheck))
    @given(edits=st.lists(st.tuples(st.integers(0, len(lines) - 1), st.integers(0, 6), cells), max_size=4),
           encoding=st.sampled_from(["utf-8", "utf-8-sig", "utf-16", "cp1252"]))
    def case(edits, encoding):
        table = [line.split(",") for line in lines]
        for i, j, v in edits:
            table[i][j] = v
        folder = tmp_path_factory.mktemp("hyp")
        (folder / "r.csv").write_bytes("\n".join(",".join(r) for r in table).encode(encoding, errors="replace"))
        err = io.StringIO()
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            code = main(["import", str(PAPER_CONFIG), str(folder / "r.csv"), "--names", r"P(?P<pose>\d+)_(?P<target>T\d)",
                         "--actuators", str(log), "--out", str(folder / "o.csv")])
        assert code == 0 or (code == 2 and err.getvalue().count("\n") == 1 and not (folder / "o.csv").exists()), \
            (code, err.getvalue())

    case()


@pytest.mark.parametrize("name", ["", " ", "a,b", "a\nb"])
def test_simulate_refuses_a_station_name_no_reader_takes(readings, tmp_path, capsys, name):
    """simulate --station '' wrote a station column of empty cells, exit 0: calibrate then refused
    the file ("column 'station' is empty")."""
    d, _ = readings
    _refused(capsys, ["simulate", PAPER_CONFIG, d / "poses.csv", "--errors", DATA / "table5_errors.yaml",
                      "--out", tmp_path / "o.csv", "--station", name],
             r"--station: expected a station name \(printable text without commas")
    assert not (tmp_path / "o.csv").exists()
