"""The same readings given twice are refused, naming both (issue 36 item 7): one file under two
names (the same path, a symbolic or hard link), a copy with other line endings or number
spellings, a file with a station column given twice, a file whose readings are all another's, a
station whose readings are all another station's. Different files, files that share some readings,
and a pose measured twice in one file are taken as before."""

from __future__ import annotations

import os

import numpy as np
import pytest
import yaml

from psu_opt.cli import main
from psu_opt.config import load_config
from psu_opt.exceptions import InputError
from psu_opt.measurement import read_station_files
from tests.conftest import PAPER_CONFIG, TABLE5_GIVEN, workspace_poses

#: Station B's registration: the tracker across the machine, turned 150 deg about z.
B = {"rotation": [[-0.8660254037844387, -0.5, 0.0], [0.5, -0.8660254037844387, 0.0], [0.0, 0.0, 1.0]],
     "translation_mm": [2100.0, 1300.0, -180.0]}


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """A config with station B, and readings of 12 poses: a.csv and b.csv (station A, two draws),
    sb.csv (station B, with its station column), two.csv (a.csv's and sb.csv's rows, a station
    column)."""
    tmp = tmp_path_factory.mktemp("twice")
    data = yaml.safe_load(PAPER_CONFIG.read_text())
    data["tracker"]["stations"] = {"B": B}
    cfg = tmp / "cfg.yaml"
    cfg.write_text(yaml.safe_dump(data))
    d = workspace_poses(load_config(cfg), 12, seed=3)
    poses = tmp / "poses.csv"
    poses.write_text("d1_mm,d2_mm,d3_mm\n" + "".join(",".join(f"{v:.9f}" for v in row) + "\n" for row in d))
    errors = tmp / "errors.yaml"
    errors.write_text(yaml.safe_dump({"errors": dict(list(TABLE5_GIVEN.items())[:8])}))
    for name, seed, extra in (("a", 1, []), ("b", 2, []), ("sb", 3, ["--station", "B"])):
        assert main(["simulate", str(cfg), str(poses), "--errors", str(errors), "--out", str(tmp / f"{name}.csv"),
                     "--seed", str(seed), "-q", *extra]) == 0
    a, sb = (tmp / "a.csv").read_text().splitlines(), (tmp / "sb.csv").read_text().splitlines()
    (tmp / "two.csv").write_text("\n".join([a[0] + ",station"] + [r + ",A" for r in a[1:]] + sb[1:]) + "\n")
    return tmp, load_config(cfg)


def _refused(paths, config, pattern):
    with pytest.raises(InputError, match=pattern):
        read_station_files([str(p) for p in paths], config)


def test_one_file_given_twice_is_refused_naming_both(files, tmp_path, capsys):
    tmp, config = files
    a = tmp / "a.csv"
    _refused([a, a], config, rf"^{a}: the same file as {a} \(given twice\): those readings would count twice")
    out = tmp_path / "m.yaml"
    assert main(["calibrate", str(tmp / "cfg.yaml"), str(a), str(a), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"{a}: the same file as {a}" in err and not out.exists()
    # validate too (a plain config is the nominal model)
    assert main(["validate", str(tmp / "cfg.yaml"), str(a), str(tmp / "b.csv"), str(a)]) == 2
    assert f"{a}: the same file as {a} (given twice)" in capsys.readouterr().err


@pytest.mark.parametrize("how", ["symlink", "hardlink", "dot_path"])
def test_another_path_to_the_same_file_is_refused(files, tmp_path, how, monkeypatch):
    tmp, config = files
    a = tmp / "a.csv"
    if how == "symlink":
        other = tmp_path / "other.csv"
        other.symlink_to(a)
    elif how == "hardlink":
        other = tmp_path / "other.csv"
        os.link(a, other)
    else:
        monkeypatch.chdir(tmp)
        a, other = "a.csv", "./a.csv"
    _refused([a, other], config, rf"^{other}: the same file as {a} \(another path to it\)")


def test_a_copy_with_other_line_endings_and_spellings_is_refused(files, tmp_path):
    """The readings are compared as parsed: CRLF, spaces, trailing zeros and another order of the
    rows are the same readings."""
    tmp, config = files
    lines = (tmp / "a.csv").read_text().splitlines()
    rows = [",".join(f" {c}0 " if "." in c else c for c in r.split(",")) for r in lines[1:]]
    copy = tmp_path / "copy.csv"
    copy.write_bytes(("\r\n".join([lines[0]] + rows[::-1]) + "\r\n").encode())
    _refused([tmp / "a.csv", copy], config, rf"^{copy}: the same {len(rows)} readings as {tmp / 'a.csv'}: ")


def test_a_file_with_a_station_column_given_twice_is_refused(files, tmp_path):
    tmp, config = files
    copy = tmp_path / "again.csv"
    copy.write_text((tmp / "two.csv").read_text())
    _refused([tmp / "two.csv", copy], config, rf"^{copy}: the same 72 readings as {tmp / 'two.csv'}: ")
    # Its station A part given again, as a file of its own: all of its readings are the other's.
    _refused([tmp / "two.csv", tmp / "a.csv"], config,
             rf"^{tmp / 'a.csv'}: each of its 36 readings is also one of the 72 of {tmp / 'two.csv'}: ")


def test_a_file_within_another_is_refused_and_one_sharing_some_readings_is_not(files, tmp_path):
    tmp, config = files
    a, b = (tmp / "a.csv").read_text().splitlines(), (tmp / "b.csv").read_text().splitlines()
    part = tmp_path / "part.csv"
    part.write_text("\n".join([a[0]] + a[1:10]) + "\n")
    _refused([tmp / "a.csv", part], config, rf"^{part}: each of its 9 readings is also one of the 36 of ")
    # Three rows of a.csv among b.csv's: another station's file that shares some readings.
    shared = tmp_path / "shared.csv"
    shared.write_text("\n".join([b[0]] + a[1:4] + b[4:]) + "\n")
    meas = read_station_files([str(tmp / "a.csv"), str(shared)], config)
    assert meas.n_readings == 72 and meas.stations == ("a", "shared")


def test_a_station_whose_readings_are_all_another_station_s_is_refused(files, tmp_path):
    tmp, config = files
    lines = (tmp / "two.csv").read_text().splitlines()
    again = [r.rsplit(",", 1)[0] + ",C" for r in lines[1:] if r.endswith(",B")]
    dup = tmp_path / "dup.csv"
    dup.write_text("\n".join(lines + again) + "\n")
    _refused([dup], config, rf"^{dup}: station C's readings are all station B's too: those readings would count twice")
    # The same poses read again from station A (new readings) stay two measurements of each pose.
    a2 = (tmp / "b.csv").read_text().splitlines()[1:]
    again_a = tmp_path / "again_a.csv"
    again_a.write_text("\n".join(lines + [f"r{r},A" for r in a2]) + "\n")
    meas = read_station_files([str(again_a)], config)
    assert meas.n_readings == 108 and np.unique(meas.pose_ids).size == 24
