"""``psu-opt import``: a tracker's own export (Leica CSV, SpatialAnalyzer ASCII), written here in each
encoding and unit, becomes the same measurements file as the readings written directly; U(95)/2
lands in ux_mm,uy_mm,uz_mm; a calibration from the imported file is the calibration from the
direct one; every bad input is one line, status 2, and nothing written."""

from __future__ import annotations

import csv
import dataclasses
import io
import os
import zipfile

import numpy as np
import pytest
import yaml

from psu_opt.cli import main
from psu_opt.config import load_config
from psu_opt.measurement import read_measurements, write_measurements
from psu_opt.tracker_import import TOTAL_U95_PER_SIGMA, decode
from tests.conftest import PAPER_CONFIG, ROOT, assert_refused as _refused

HEX_CONFIG = ROOT / "configs" / "hexapod.yaml"
DATA = ROOT / "psu_opt" / "data"
REGEX = r"P(?P<pose>\d+)_(?P<target>T\d)"
#: The unit a fixture writes, its factor from mm and SpatialAnalyzer's word for it.
UNITS = {"mm": (1.0, "Millimeters"), "m": (1e-3, "Meters"), "in": (1 / 25.4, "Inches"), "µm": (1e3, "Micrometers")}
#: Python's codec of each encoding a fixture is written in, and what import says it read.
ENCODINGS = {"utf-8": "encoding UTF-8,", "utf-8-sig": "encoding UTF-8 with byte-order mark",
             "utf-16": "encoding UTF-16", "cp1252": "encoding Windows-1252", "latin-1": "encoding Latin-1"}


# ---- the readings, written directly and as a tracker's export --------------------------------------

def _session(folder, config, poses, errors, seed):
    """Simulated readings with anisotropic per-reading sigma (the Leica medians' proportions): the
    directly written measurements file, with and without its uncertainty columns, and the log."""
    clean = folder / "clean.csv"
    assert main(["-q", "simulate", str(config), str(poses), "--errors", str(errors), "--out", str(clean),
                 "--noise-mm", "0"]) == 0
    cfg = load_config(config)
    meas = read_measurements(clean, cfg)
    rng = np.random.default_rng(seed)
    u = np.array([0.0035, 0.001, 0.003]) * rng.uniform(0.8, 1.25, meas.xyz_mm.shape)
    meas = dataclasses.replace(meas, xyz_mm=meas.xyz_mm + u * rng.standard_normal(u.shape), u_mm=u)
    write_measurements(folder / "direct.csv", meas, cfg.tracker.target_names)
    write_measurements(folder / "direct_plain.csv", dataclasses.replace(meas, u_mm=None), cfg.tracker.target_names)
    rows = _rows(folder / "direct.csv")
    cols = [c for c in rows[0] if c.startswith("d") and c.endswith("_mm")]
    log = {r["pose"]: [r[c] for c in cols] for r in rows}
    (folder / "log.csv").write_text("pose," + ",".join(cols) + "\n"
                                    + "".join(f"{p},{','.join(v)}\n" for p, v in log.items()))
    return rows


def _rows(path):
    with open(path, newline="", encoding="utf-8") as f:
        return list(csv.DictReader(f))


def _leica(rows, unit="mm", names=True, total_only=False, extra=()):
    """A Leica tracker CSV of ``rows``: per-axis and total U(95), the reflector in Target."""
    k = UNITS[unit][0]
    u_cols = [f"U(95) [{unit}]"] + ([] if total_only else [f"U(95) {a} [{unit}]" for a in "XYZ"])
    head = [f"{a} [{unit}]" for a in "XYZ"] + u_cols + ["Tilt [°]"] + (["Point"] if names else []) + \
        ["Target", "Temperature [°C]", "Pressure [hPa]", "Humidity [%]", "Time Stamp"]
    lines = [",".join(head)]
    for r in rows:
        x = [float(r[c]) * k for c in ("x_mm", "y_mm", "z_mm")]
        u = [2 * float(r[c]) * k for c in ("ux_mm", "uy_mm", "uz_mm")]
        total = [TOTAL_U95_PER_SIGMA * float(r["ux_mm"]) * k]
        lines.append(",".join([*map(repr, x), *map(repr, total), *([] if total_only else map(repr, u)), "0.01",
                               *([f"P{r['pose']}_{r['target']}"] if names else []), "RRR 1.5in", "20.1",
                               "1013.2", "45", "12.03.2024 10:15:02"]))
    return "\n".join(lines + list(extra)) + "\n"


def _sa(rows, unit="mm", sep=" ", units_comment=True, note="// Temperatur 20 °C"):
    """A SpatialAnalyzer ASCII point export of ``rows``: // comments, Collection Group Target X Y Z."""
    k, word = UNITS[unit]
    lines = ["// SpatialAnalyzer point export", note] + ([f"// Units: {word}"] if units_comment else []) + \
        [sep.join(["Collection", "Group", "Target", "X", "Y", "Z"])]
    lines += [sep.join(["A", "Kalibrierung", f"P{r['pose']}_{r['target']}",
                        *(repr(float(r[c]) * k) for c in ("x_mm", "y_mm", "z_mm"))]) for r in rows]
    return "\n".join(lines) + "\n"


def _write(path, text, encoding):
    if encoding == "cp1252":
        text = text.replace("Kalibrierung", '"Kalibrierung – Station A"').replace("RRR 1.5in", "RRR 1.5in – CCR")
    path.write_bytes(text.encode(encoding))
    return path


def _numbers_equal(a, b, tol=1e-9):
    """Two measurements files hold the same columns, the same text and numbers within ``tol``."""
    ra, rb = _rows(a), _rows(b)
    assert list(ra[0]) == list(rb[0]) and len(ra) == len(rb)
    for x, y in zip(ra, rb):
        for c in x:
            if c in ("pose", "target", "station"):
                assert x[c] == y[c], (c, x[c], y[c])
            else:
                assert abs(float(x[c]) - float(y[c])) <= tol, (c, x[c], y[c])


@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    d = tmp_path_factory.mktemp("import_lab")
    return d, _session(d, PAPER_CONFIG, DATA / "poses_54.csv", DATA / "table5_errors.yaml", 7)


def _import(capsys, config, readings, out, *args):
    status = main(["import", str(config), str(readings), "--out", str(out), *map(str, args)])
    captured = capsys.readouterr()
    return status, captured.out, captured.err


# ---- every layout, encoding and unit: the same measurements file -----------------------------------

@pytest.mark.parametrize("unit", list(UNITS))
@pytest.mark.parametrize("encoding", list(ENCODINGS))
def test_a_leica_export_in_each_encoding_and_unit_is_the_direct_file(lab, tmp_path, capsys, encoding, unit):
    d, rows = lab
    src = _write(tmp_path / "leica.csv", _leica(rows, unit), encoding)
    status, out, err = _import(capsys, PAPER_CONFIG, src, tmp_path / "data.csv", "--names", REGEX,
                               "--actuators", d / "log.csv")
    assert status == 0, err
    assert ENCODINGS[encoding] in out and "Leica CSV" in out and "U(95)/2" in out, out
    _numbers_equal(tmp_path / "data.csv", d / "direct.csv")


@pytest.mark.parametrize("unit", list(UNITS))
@pytest.mark.parametrize("encoding", list(ENCODINGS))
def test_a_spatialanalyzer_export_in_each_encoding_and_unit_is_the_direct_file(lab, tmp_path, capsys, encoding, unit):
    d, rows = lab
    src = _write(tmp_path / "sa.txt", _sa(rows, unit, sep=" " if encoding != "utf-16" else ","), encoding)
    status, out, err = _import(capsys, PAPER_CONFIG, src, tmp_path / "data.csv", "--names", REGEX,
                               "--actuators", d / "log.csv")
    assert status == 0, err
    assert ENCODINGS[encoding] in out and "SpatialAnalyzer ASCII" in out and "no uncertainty columns" in out, out
    _numbers_equal(tmp_path / "data.csv", d / "direct_plain.csv")


def test_u95_per_axis_lands_halved_in_the_uncertainty_columns(lab, tmp_path, capsys):
    d, rows = lab
    src = _write(tmp_path / "leica.csv", _leica(rows, "mm"), "latin-1")
    assert _import(capsys, PAPER_CONFIG, src, tmp_path / "data.csv", "--names", REGEX, "--actuators", d / "log.csv")[0] == 0
    got = _rows(tmp_path / "data.csv")
    assert list(got[0])[-3:] == ["ux_mm", "uy_mm", "uz_mm"]
    for g, r in zip(got, rows):
        for c in ("ux_mm", "uy_mm", "uz_mm"):
            assert abs(float(g[c]) - float(r[c])) <= 1e-9  # written as U(95) = 2 u
    # The same readings as psu-opt's reader takes them: each reading's own sigma.
    meas = read_measurements(tmp_path / "data.csv", load_config(PAPER_CONFIG))
    assert np.allclose(meas.u_mm, [[float(r[c]) for c in ("ux_mm", "uy_mm", "uz_mm")] for r in rows], atol=1e-9)


def test_a_total_u95_alone_is_an_isotropic_sigma(lab, tmp_path, capsys):
    d, rows = lab
    src = _write(tmp_path / "leica.csv", _leica(rows, "m", total_only=True), "utf-8")
    status, out, _ = _import(capsys, PAPER_CONFIG, src, tmp_path / "data.csv", "--names", REGEX,
                             "--actuators", d / "log.csv")
    assert status == 0 and "U(95)/2.80" in out
    for g, r in zip(_rows(tmp_path / "data.csv"), rows):
        assert all(abs(float(g[c]) - float(r["ux_mm"])) <= 1e-9 for c in ("ux_mm", "uy_mm", "uz_mm"))


def test_an_export_without_names_is_taken_in_order(lab, tmp_path, capsys):
    d, rows = lab
    src = _write(tmp_path / "leica.csv", _leica(rows, "in", names=False), "cp1252")
    status, out, err = _import(capsys, PAPER_CONFIG, src, tmp_path / "data.csv", "--order", "T1,T2,T3",
                               "--actuators", d / "log.csv")
    assert status == 0, err
    _numbers_equal(tmp_path / "data.csv", d / "direct.csv")


def test_numeric_pose_ids_compare_as_numbers_and_the_station_is_written(lab, tmp_path, capsys):
    d, rows = lab
    log = _rows(d / "log.csv")
    cols = list(log[0])
    (tmp_path / "log.csv").write_text(",".join(cols) + "\n" + "".join(
        ",".join([f"{int(r['pose']):03d}"] + [r[c] for c in cols[1:]]) + "\n" for r in log))
    src = _write(tmp_path / "sa.txt", _sa(rows, "mm", units_comment=False), "utf-8")
    status, out, err = _import(capsys, PAPER_CONFIG, src, tmp_path / "data.csv", "--names", REGEX, "--unit", "mm",
                               "--actuators", tmp_path / "log.csv", "--station", "north")
    assert status == 0, err
    assert "(station north)" in out
    text = (tmp_path / "data.csv").read_text(encoding="utf-8").splitlines()
    assert text[0].split(",")[-1] == "station"
    got = list(csv.reader(io.StringIO("\n".join(text[1:]))))
    assert all(r[-1] == "north" for r in got) and len(got) == len(rows)
    assert [r[0] for r in got] == [f"{int(r['pose']):03d}" for r in rows]  # the log's spelling


def test_skip_unmatched_reads_past_other_points_and_says_how_many(lab, tmp_path, capsys):
    d, rows = lab
    extra = [f"1.0,2.0,3.0,0.02,0.01,0.01,0.01,0.01,Base{k},RRR 1.5in,20,1013,45,x" for k in range(3)]
    src = _write(tmp_path / "leica.csv", _leica(rows, "mm", extra=extra), "utf-8")
    status, out, err = _import(capsys, PAPER_CONFIG, src, tmp_path / "data.csv", "--names", REGEX,
                               "--actuators", d / "log.csv", "--skip-unmatched")
    assert status == 0, err
    assert "skipped 3 points whose name does not match --names" in out
    _numbers_equal(tmp_path / "data.csv", d / "direct.csv")


def test_the_encodings_are_told_apart():
    assert decode("X [µm] °".encode("latin-1"), "f")[1].startswith("Latin-1")
    assert decode("X [µm] ° – ‰".encode("cp1252"), "f")[1] == "Windows-1252"
    assert decode(b"X \x81 \xb5", "f")[1] == "Latin-1 (ISO-8859-1)"  # 0x81: undefined in Windows-1252
    assert decode("\ufeffµ".encode("utf-16-be"), "f") == ("µ", "UTF-16 (big-endian, byte-order mark)")
    assert decode("a\r\nb\rc".encode("utf-8-sig"), "f") == ("a\nb\nc", "UTF-8 with byte-order mark")


# ---- bad input: one line, status 2, nothing written ------------------------------------------------

def _bad_cases(rows):
    leica = _leica(rows, "mm")
    first = leica.splitlines()[1]
    return {
        "name": (leica.replace("P0_T1", "Q0_T1"), [], "leica.csv:2: point name 'Q0_T1' does not match --names"),
        "pose": (leica.replace("P53_", "P99_"), [], "pose 99 has no actuator values in"),
        "duplicate": (leica + first + "\n", [], "pose 0, target T1 was already read at line 2"),
        "unit": (leica.replace("Y [mm]", "Y [ft]"), [], "leica.csv:1: column 'Y [ft]': unit 'ft' is not a length"),
        "sa unit": (_sa(rows).replace("Millimeters", "Furlongs"), [], "leica.csv:3: unit 'Furlongs' is not a length"),
        "neither": ("Job: cell 4\nOperator: A. N. Other\n", [], "leica.csv:1: neither a Leica CSV"),
        "number": (leica.replace(first.split(",")[1], "12.5x", 1), [], "leica.csv:2: column 'Y [mm]': '12.5x' is not a number"),
        "no unit": (_sa(rows, units_comment=False), [], "column 'X' states no unit, and neither does the file; give --unit"),
        "unit conflict": (leica, ["--unit", "m"], "column 'X [mm]' is in mm, --unit says m"),
        "target": (leica.replace("P0_T1", "P0_T9"), [], "leica.csv:2: point 'P0_T9': unknown target 'T9' (the config has: T1, T2, T3)"),
        "no names": (_leica(rows, names=False), [], "has no point-name column (Point or Name; its Target column is the reflector type)"),
        "utf-16 without mark": ("X,Y,Z\n".encode("utf-16-le").decode("latin-1"), [], "holds NUL characters"),
    }


@pytest.mark.parametrize("case", ["name", "pose", "duplicate", "unit", "sa unit", "neither", "number", "no unit",
                                  "unit conflict", "target", "no names", "utf-16 without mark"])
def test_bad_input_is_one_line_status_2_and_nothing_written(lab, tmp_path, capsys, case):
    d, rows = lab
    text, extra, match = _bad_cases(rows)[case]
    src = _write(tmp_path / "leica.csv", text, "latin-1")
    status, _, err = _import(capsys, PAPER_CONFIG, src, tmp_path / "data.csv", "--names", REGEX,
                             "--actuators", d / "log.csv", *extra)
    assert status == 2 and err.count("\n") == 1 and err.startswith("psu-opt: error: "), err
    assert match in err, err
    assert not (tmp_path / "data.csv").exists()
    assert [p.name for p in tmp_path.iterdir()] == ["leica.csv"]


@pytest.mark.parametrize("args, match", [
    (["--order", "T1,T2"], "162 readings, but the 54 poses of"),
    (["--order", "T1,T2,T3,T1"], "--order: target T1 is listed twice"),
    (["--order", "T1,T4"], "--order: unknown target 'T4'"),
    (["--names", "P(?P<pose>\\d+)_T\\d"], "--names: needs the named groups pose and target"),
    (["--names", "P(?P<pose>"], "--names: not a regular expression"),
    (["--order", "T1,T2,T3", "--skip-unmatched"], "--skip-unmatched goes with --names"),
])
def test_bad_options_are_one_line_status_2(lab, tmp_path, capsys, args, match):
    d, rows = lab
    src = _write(tmp_path / "leica.csv", _leica(rows, "mm"), "utf-8")
    status, _, err = _import(capsys, PAPER_CONFIG, src, tmp_path / "data.csv", "--actuators", d / "log.csv", *args)
    assert status == 2 and err.count("\n") == 1 and match in err, err
    assert not (tmp_path / "data.csv").exists()


def test_a_row_count_that_does_not_fit_says_by_how_much(lab, tmp_path, capsys):
    d, rows = lab
    src = _write(tmp_path / "leica.csv", _leica(rows[:-2], "mm", names=False), "utf-8")
    status, _, err = _import(capsys, PAPER_CONFIG, src, tmp_path / "data.csv", "--order", "T1,T2,T3",
                             "--actuators", d / "log.csv")
    assert status == 2 and "160 readings, but the 54 poses of" in err and "make 162: 2 readings missing" in err, err


def test_a_pose_given_twice_in_the_log_is_an_error(lab, tmp_path, capsys):
    d, rows = lab
    log = (d / "log.csv").read_text().splitlines()
    (tmp_path / "log.csv").write_text("\n".join(log + ["00" + log[1]]) + "\n")
    src = _write(tmp_path / "leica.csv", _leica(rows, "mm"), "utf-8")
    status, _, err = _import(capsys, PAPER_CONFIG, src, tmp_path / "data.csv", "--names", REGEX,
                             "--actuators", tmp_path / "log.csv")
    assert status == 2 and f"log.csv:{len(log) + 1}: pose 000 is already at line 2" in err, err


# ---- round trip: the calibration from an imported file is the calibration from the direct one -----

def _identified(model):
    data = yaml.safe_load(model.read_text())
    return {k: (v["value"], v["std"]) for k, v in data["identified"].items()}


def _same_calibration(tmp_path, config, direct, imported, *args):
    for name, data in (("direct", direct), ("imported", imported)):
        assert main(["-q", "calibrate", str(config), str(data), "--out", str(tmp_path / f"{name}.yaml"), *args]) in (0, 4)
    a, b = _identified(tmp_path / "direct.yaml"), _identified(tmp_path / "imported.yaml")
    assert a.keys() == b.keys() and a
    for k in a:
        assert a[k] == pytest.approx(b[k], rel=1e-6, abs=1e-9), k


def test_a_calibration_from_an_imported_file_is_the_direct_ones(lab, tmp_path, capsys):
    d, rows = lab
    # Inches in Windows-1252: the numbers pass through another unit and come back within 1e-9 mm.
    src = _write(tmp_path / "leica.csv", _leica(rows, "in"), "cp1252")
    assert _import(capsys, PAPER_CONFIG, src, tmp_path / "data.csv", "--names", REGEX,
                   "--actuators", d / "log.csv")[0] == 0
    _same_calibration(tmp_path, PAPER_CONFIG, d / "direct.csv", tmp_path / "data.csv", "--method", "iterated")


def test_the_hexapod_imports_and_calibrates_the_same(tmp_path, capsys):
    rows = _session(tmp_path, HEX_CONFIG, DATA / "hexapod_poses_60.csv", DATA / "hexapod_errors.yaml", 8)
    assert list(_rows(tmp_path / "log.csv")[0]) == ["pose"] + [f"d{i}_mm" for i in range(1, 7)]
    src = _write(tmp_path / "leica.csv", _leica(rows, "m", names=False), "utf-16")
    status, out, err = _import(capsys, HEX_CONFIG, src, tmp_path / "data.csv", "--order", "T1,T2,T3",
                               "--actuators", tmp_path / "log.csv")
    assert status == 0, err
    _numbers_equal(tmp_path / "data.csv", tmp_path / "direct.csv")
    sa = _write(tmp_path / "sa.txt", _sa(rows, "µm", sep=","), "latin-1")
    assert _import(capsys, HEX_CONFIG, sa, tmp_path / "sa.csv", "--names", REGEX,
                   "--actuators", tmp_path / "log.csv")[0] == 0
    _numbers_equal(tmp_path / "sa.csv", tmp_path / "direct_plain.csv")
    # A log with the 3-PSU&S's three actuator columns is not this mechanism's.
    three = "pose,d1_mm,d2_mm,d3_mm\n" + "".join(f"{k},400,400,400\n" for k in range(60))
    (tmp_path / "log3.csv").write_text(three)
    status, _, err = _import(capsys, HEX_CONFIG, src, tmp_path / "bad.csv", "--order", "T1,T2,T3",
                             "--actuators", tmp_path / "log3.csv")
    assert status == 2 and "log3.csv:1: missing column 'd4_mm'" in err and not (tmp_path / "bad.csv").exists()
    _same_calibration(tmp_path, HEX_CONFIG, tmp_path / "direct.csv", tmp_path / "data.csv", "--method", "iterated")


def test_each_column_has_its_own_unit_and_an_unstated_one_is_its_coordinates(lab, tmp_path, capsys):
    d, rows = lab
    mixed = _leica(rows, "m").replace("U(95) X [m]", "U(95) X [µm]").replace("U(95) Y [m]", "U(95) Y [µm]") \
        .replace("U(95) Z [m]", "U(95) Z [µm]")
    lines = mixed.splitlines()
    for k in range(1, len(lines)):  # the per-axis U(95) (cells 4-6) in µm, the rest in m
        cells = lines[k].split(",")
        cells[4:7] = [repr(float(c) * 1e6) for c in cells[4:7]]
        lines[k] = ",".join(cells)
    src = _write(tmp_path / "leica.csv", "\n".join(lines) + "\n", "utf-16")
    status, out, err = _import(capsys, PAPER_CONFIG, src, tmp_path / "data.csv", "--names", REGEX,
                               "--actuators", d / "log.csv")
    assert status == 0 and "readings in m (U(95) in µm)" in out, err + out
    _numbers_equal(tmp_path / "data.csv", d / "direct.csv")
    plain = _leica(rows, "in").replace("U(95) X [in]", "U(95) X").replace("U(95) Y [in]", "U(95) Y") \
        .replace("U(95) Z [in]", "U(95) Z")
    src = _write(tmp_path / "leica.csv", plain, "utf-8")
    assert _import(capsys, PAPER_CONFIG, src, tmp_path / "data.csv", "--names", REGEX,
                   "--actuators", d / "log.csv")[0] == 0
    _numbers_equal(tmp_path / "data.csv", d / "direct.csv")


def test_a_decimal_comma_is_named(lab, tmp_path, capsys):
    d, rows = lab
    text = "Point;X [mm];Y [mm];Z [mm]\n" + "".join(
        f"P{r['pose']}_{r['target']};{r['x_mm'].replace('.', ',')};{r['y_mm']};{r['z_mm']}\n" for r in rows)
    src = _write(tmp_path / "leica.csv", text, "latin-1")
    status, _, err = _import(capsys, PAPER_CONFIG, src, tmp_path / "data.csv", "--names", REGEX,
                             "--actuators", d / "log.csv")
    assert status == 2 and "leica.csv:2: column 'X [mm]'" in err and "a decimal comma" in err, err
    assert not (tmp_path / "data.csv").exists()


@pytest.mark.parametrize("role", ["CONFIG", "READINGS", "--actuators"])
def test_an_output_over_an_input_is_refused(lab, tmp_path, capsys, role):
    d, rows = lab
    files = {"CONFIG": tmp_path / "cfg.yaml", "READINGS": _write(tmp_path / "leica.csv", _leica(rows), "utf-8"),
             "--actuators": tmp_path / "log.csv"}
    files["CONFIG"].write_bytes(PAPER_CONFIG.read_bytes())
    files["--actuators"].write_bytes((d / "log.csv").read_bytes())
    before = {k: p.read_bytes() for k, p in files.items()}
    status, _, err = _import(capsys, files["CONFIG"], files["READINGS"], files[role], "--names", REGEX,
                             "--actuators", files["--actuators"])
    assert status == 2 and f"--out is the same file as the {role} input" in err, err
    assert {k: p.read_bytes() for k, p in files.items()} == before


@pytest.mark.parametrize("special", ["fifo", "/dev/zero", "directory"])
def test_an_export_that_is_no_regular_file_is_one_line_not_a_hang(lab, tmp_path, capsys, monkeypatch, special):
    d, _ = lab
    monkeypatch.chdir(tmp_path)
    if special == "fifo":
        os.mkfifo("fifo")
    elif special == "directory":
        os.mkdir("directory")
    status, _, err = _import(capsys, PAPER_CONFIG, special, "data.csv", "--names", REGEX, "--actuators", d / "log.csv")
    what = "is a directory; give a file" if special == "directory" else "not a regular file"
    assert status == 2 and err.count("\n") == 1 and f"{special}: {what}" in err, err
    assert not os.path.exists("data.csv")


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
