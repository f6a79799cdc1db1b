"""``psu-opt register`` rewrites only the registration block of the user's config (issue 28, item 3)."""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path

import numpy as np
import pytest
import yaml

from psu_opt.cli import main
from psu_opt.config import config_to_dict, load_config
from psu_opt.exceptions import InputError
from psu_opt.io import dump_yaml
from psu_opt.registration import fit_registration, read_base_point_readings, registered_config, registration_move
from psu_opt.rotation import numeric
from psu_opt.rotation.numeric import geodesic_angle
from psu_opt.yaml_splice import set_entries

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = {"psu_s": ROOT / "psu_opt" / "data" / "paper_3psu_s.yaml", "gough_stewart": ROOT / "configs" / "hexapod.yaml"}
BASE_POINTS = {"B1": [300.0, 0.0, 0.0], "B2": [-150.0, 259.8, 0.0], "B3": [-150.0, -259.8, 0.0],
               "B4": [0.0, 0.0, 120.0], "B5": [200.0, 200.0, 40.0]}
ANGLES_DEG = (0.2, -0.1, 5.0)
SIGMA = 0.015

#: Comments everywhere: before, inside the tracker block and the registration block, after it.
EXTRA = """\
  # base reference points, from the lab's CMM survey
  base_points_mm:
    B1: [300.0, 0.0, 0.0]      # nest 1
    B2: [-150.0, 259.8, 0.0]
    B3: [-150.0, -259.8, 0.0]
    B4: [0.0, 0.0, 120.0]
    B5: [200.0, 200.0, 40.0]
# identification as the lab runs it
identification:
  prior: tolerance   # the paper's
# end of file
"""


def _commented(mechanism: str, style: str = "flow", newline: str = "\n") -> str:
    text = "# header comment, kept\n" + CONFIGS[mechanism].read_text(encoding="utf-8")
    reg = re.search(r"    rotation: \[\[1, 0, 0\], \[0, 1, 0\], \[0, 0, 1\]\]\n    translation_mm: (\[.*\])\n", text)
    if style == "flow":
        new = (f"    rotation: [[1, 0, 0], [0, 1, 0], [0, 0, 1]]  # as set up\n"
               f"    # between the two entries\n    translation_mm: {reg.group(1)}  # rough\n"
               f"    estimate: translation  # kept\n")
    else:
        t = yaml.safe_load(reg.group(1))
        new = ("    rotation:   # block style\n      - [1, 0, 0]\n      # inside the value: goes\n      - [0, 1, 0]\n"
               "      - [0, 0, 1]\n    translation_mm:\n" + "".join(f"    - {v}\n" for v in t) + "    estimate: full\n")
    text = text[:reg.start()] + new + text[reg.end():] + EXTRA
    return text.replace("\n", newline)


def _readings(config: Path, tmp_path: Path, move=(1.5, -2.0, 0.7)) -> Path:
    cfg = load_config(config)
    R = numeric.matrix_from_euler_xyz(*np.radians(ANGLES_DEG))
    t = np.array(cfg.tracker.registration_translation_mm) + move
    base = np.array(list(BASE_POINTS.values()))
    pts = (base - t) @ R + SIGMA * np.random.default_rng(1).standard_normal(base.shape)
    path = tmp_path / "base.csv"
    path.write_text("point,x_mm,y_mm,z_mm\n" + "".join(f"{n},{x:.4f},{y:.4f},{z:.4f}\n"
                                                     for n, (x, y, z) in zip(BASE_POINTS, pts)))
    return path


def _write(tmp_path, text: str, name: str = "cfg.yaml") -> Path:
    path = tmp_path / name
    path.write_bytes(text.encode("utf-8"))
    return path


def _register(tmp_path, text: str) -> tuple[Path, Path, Path]:
    """(config, readings, output) of ``psu-opt register`` run on a config of ``text`` and readings
    of its base points moved by _readings' default."""
    config = _write(tmp_path, text)
    readings = _readings(config, tmp_path)
    out = tmp_path / "registered.yaml"
    assert main(["register", str(config), str(readings), "--out", str(out)]) == 0
    return config, readings, out


def _fit_lines(lines: list[str], key: str) -> range:
    """The line numbers (0-based) of entry ``key`` of the registration block, its value included."""
    start = next(k for k, line in enumerate(lines) if line.lstrip().startswith(f"{key}:") and line.startswith("    "))
    end = k = start + 1
    while k < len(lines) and lines[k].startswith("    ") and lines[k].lstrip()[:1] in ("-", "#"):
        k += 1
        end = k if lines[k - 1].lstrip().startswith("-") else end  # not a comment after the last item
    return range(start, end)


def _outside(lines: list[str]) -> list[str]:
    drop = set(_fit_lines(lines, "rotation")) | set(_fit_lines(lines, "translation_mm"))
    return [line for k, line in enumerate(lines) if k not in drop]


@pytest.mark.parametrize("mechanism", sorted(CONFIGS))
@pytest.mark.parametrize("style", ["flow", "block"])
def test_every_line_outside_the_registration_block_is_kept(tmp_path, capsys, mechanism, style):
    text = _commented(mechanism, style)
    config, readings, out = _register(tmp_path, text)
    new = out.read_bytes().decode("utf-8")
    old_lines, new_lines = text.splitlines(keepends=True), new.splitlines(keepends=True)
    assert _outside(new_lines) == _outside(old_lines)
    if style == "flow":  # the values are replaced where they stand: their lines' comments stay too
        assert len(new_lines) == len(old_lines)
        assert new_lines[_fit_lines(new_lines, "rotation")[0]].endswith("]]  # as set up\n")
        assert new_lines[_fit_lines(new_lines, "translation_mm")[0]].endswith("]  # rough\n")
    else:  # the rotation's block list stays a block list of flow rows; the comment inside it goes
        assert "      # inside the value: goes\n" not in new_lines
        assert [new_lines[k][:8] for k in _fit_lines(new_lines, "rotation")[1:]] == ["      - "] * 3
        assert len(_fit_lines(new_lines, "translation_mm")) == 4
    assert "    rotation:   # block style\n" in new_lines or style == "flow"


@pytest.mark.parametrize("mechanism", sorted(CONFIGS))
def test_the_result_loads_as_the_old_full_rewrite_did(tmp_path, capsys, mechanism):
    config, readings, out = _register(tmp_path, _commented(mechanism))
    cfg = load_config(config)
    names, base, trk = read_base_point_readings(readings, cfg)
    fit = fit_registration(base, trk, cfg.tracker.noise_std_mm, names)
    full = _write(tmp_path, dump_yaml(config_to_dict(registered_config(cfg, fit))), "full.yaml")
    spliced, rewritten = load_config(out), load_config(full)
    assert dataclasses.replace(spliced, source="") == dataclasses.replace(rewritten, source="")
    assert spliced.mechanism == mechanism
    assert spliced.tracker.registration == fit.registration  # every digit: floats written to round-trip


def test_crlf_a_byte_order_mark_and_a_missing_final_newline_are_kept(tmp_path, capsys):
    text = "\ufeff" + _commented("psu_s", "flow", "\r\n").rstrip("\r\n")
    config = _write(tmp_path, text)
    out = tmp_path / "registered.yaml"
    assert main(["register", str(config), str(_readings(config, tmp_path)), "--out", str(out)]) == 0
    new = out.read_bytes().decode("utf-8")
    assert new.startswith("\ufeff") and not new.endswith("\n")
    assert new.count("\r\n") == text.count("\r\n") and new.count("\n") == text.count("\n")
    assert _outside(new.splitlines(keepends=True)) == _outside(text.splitlines(keepends=True))
    load_config(out)


def test_in_place_rewrites_the_config_and_an_out_naming_an_input_is_refused(tmp_path, capsys):
    text = _commented("gough_stewart")
    config = _write(tmp_path, text)
    readings = _readings(config, tmp_path)
    assert main(["register", str(config), str(readings), "--out", str(config)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--out is the same file as the CONFIG input" in err
    assert config.read_bytes().decode("utf-8") == text
    for flags, says in ((["--in-place", "--out", str(tmp_path / "o.yaml")], "not allowed with argument"),
                        ([], "one of the arguments --out --in-place is required")):
        with pytest.raises(SystemExit) as exit_:
            main(["register", str(config), str(readings), *flags])
        assert exit_.value.code == 2 and says in capsys.readouterr().err
    assert main(["register", str(config), str(config), "--in-place"]) == 2  # READINGS is still an input
    assert "--in-place is the same file as the READINGS input" in capsys.readouterr().err
    assert main(["register", str(config), str(readings), "--in-place"]) == 0
    assert f"wrote {config} (tracker.registration from 5 base points" in capsys.readouterr().out
    new = config.read_bytes().decode("utf-8")
    assert new != text and _outside(new.splitlines(True)) == _outside(text.splitlines(True))
    R = np.array(load_config(config).tracker.registration_rotation)
    assert np.degrees(geodesic_angle(R, numeric.matrix_from_euler_xyz(*np.radians(ANGLES_DEG))))[0] < 0.01
    assert list(tmp_path.glob(".*")) == []  # no temporary file left behind


def test_station_writes_its_own_block_and_leaves_the_registration_alone(tmp_path, capsys):
    text = _commented("psu_s")
    config = _write(tmp_path, text)
    out = tmp_path / "registered.yaml"
    assert main(["register", str(config), str(_readings(config, tmp_path)), "--out", str(out), "--station", "S2"]) == 0
    printed = capsys.readouterr().out
    assert "moved from tracker.registration (S2 had no registration)" in printed
    assert "wrote " + str(out) + " (tracker.stations.S2 from 5 base points" in printed
    new = out.read_bytes().decode("utf-8")
    old_lines, new_lines = text.splitlines(True), new.splitlines(True)
    # The block is added after the tracker's last entry, indented as its siblings; nothing else changes.
    at = old_lines.index("    B5: [200.0, 200.0, 40.0]\n") + 1
    assert new_lines[:at] == old_lines[:at] and new_lines[at + 7:] == old_lines[at:]
    assert new_lines[at:at + 2] == ["  stations:\n", "    S2:\n"]
    doc = yaml.safe_load(new)  # config.py of this branch may not read tracker.stations yet
    station = doc["tracker"]["stations"]["S2"]
    assert set(station) == {"rotation", "translation_mm"}
    assert np.degrees(geodesic_angle(np.array(station["rotation"]), numeric.matrix_from_euler_xyz(*np.radians(ANGLES_DEG))))[0] < 0.01
    assert doc["tracker"]["registration"] == yaml.safe_load(text)["tracker"]["registration"]
    # Again, as S3: S2's block stays as it is.
    try:
        load_config(out)
    except InputError as exc:
        if "stations" not in str(exc):
            raise
        pytest.skip("config.py of this branch does not read tracker.stations yet")
    again = tmp_path / "again.yaml"
    assert main(["register", str(out), str(_readings(config, tmp_path, (9.0, 0, 0))), "--out", str(again),
                 "--station", "S2"]) == 0
    assert "moved from tracker.stations.S2: translation 7.79" in capsys.readouterr().out


def test_the_base_station_is_refused(tmp_path, capsys):
    text = _commented("psu_s").replace("  noise_std_mm:", "  base_station: A\n  noise_std_mm:")
    config = _write(tmp_path, text)
    out = tmp_path / "registered.yaml"
    assert main(["register", str(config), str(_readings(CONFIGS["psu_s"], tmp_path)), "--out", str(out),
                 "--station", "A"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "tracker.base_station: A is the base station" in err and not out.exists()


def _numeric_std(f, trk: np.ndarray, h: float = 1e-4) -> float:
    """sigma of f(readings) by central differences over every reading coordinate, noise SIGMA each."""
    grad = np.zeros(trk.size)
    for k in range(trk.size):
        step = np.zeros(trk.size)
        step[k] = h
        grad[k] = (f(trk + step.reshape(trk.shape)) - f(trk - step.reshape(trk.shape))) / (2 * h)
    return SIGMA * float(np.linalg.norm(grad))


@pytest.mark.parametrize("mechanism", sorted(CONFIGS))
def test_the_move_and_its_sigma_against_an_independent_computation(tmp_path, capsys, mechanism):
    config, readings, out = _register(tmp_path, _commented(mechanism))
    line = next(x for x in capsys.readouterr().out.splitlines() if x.startswith("moved from"))
    m = re.fullmatch(r"moved from tracker\.registration: translation (\S+) mm \(sigma (\S+) mm; (\S+), (\S+), (\S+) "
                     r"mm in x, y, z\), rotation (\S+) deg \(sigma (\S+) deg\)", line)
    assert m, line
    dist, dist_std, dx, dy, dz, ang, ang_std = map(float, m.groups())
    old, new = load_config(config).tracker, load_config(out).tracker
    dt = np.array(new.registration_translation_mm) - old.registration_translation_mm
    angle = np.degrees(np.arccos((np.trace(np.array(new.registration_rotation) @ np.array(old.registration_rotation).T)
                                  - 1) / 2))
    names, base, trk = read_base_point_readings(readings, load_config(config))

    def distance(x):
        return float(np.linalg.norm(np.array(fit_registration(base, x, SIGMA).registration.translation_mm)
                                    - old.registration_translation_mm))

    def rotation(x):
        return float(np.degrees(geodesic_angle(np.array(old.registration_rotation),
                                               np.array(fit_registration(base, x, SIGMA).registration.rotation))[0]))

    exact = registration_move(fit_registration(base, trk, SIGMA, names), old.registration)
    assert np.allclose([dx, dy, dz], dt, atol=6e-5) and abs(dist - np.linalg.norm(dt)) <= 5e-4 * dist
    assert abs(ang - angle) <= 5e-4 * angle and abs(angle - 5.0) < 0.1
    for printed, value, f in ((dist_std, exact.distance_std_mm, distance), (ang_std, exact.angle_std_deg, rotation)):
        independent = _numeric_std(f, trk)
        assert abs(value - independent) <= 1e-3 * independent, (value, independent)
        assert abs(printed - independent) <= 0.05 * independent  # two significant digits printed


# ---- the splice itself, on cases register's configs do not reach -----------------------------------

ENTRIES = {"rotation": [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]], "translation_mm": [1.25, -2e-07, 3.0]}


@pytest.mark.parametrize("text", [
    "geometry: {a_mm: 1}  # no tracker\n# end\n",
    "# only a comment\n",
    "",
    "geometry:\n    a_mm: 1\ntracker:\n    noise_std_mm: 0.015  # a block without registration\n# end\n",
    "tracker: {noise_std_mm: 0.015}\n",
    "tracker:\n  registration: {rotation: [[1, 0, 0],\n                 [0, 1, 0],\n                 [0, 0, 1]], translation_mm: [0, 0, 0]}\n",
    "tracker:\n  registration:\n    rotation:\n    - - 1\n      - 0\n      - 0\n    - - 0\n      - 1\n      - 0\n    - - 0\n"
    "      - 0\n      - 1  # last\n    translation_mm: [0, 0, 0]\n  noise_std_mm: 0.015",
    "tracker:\n  registration:\n    translation_mm: [0, 0, 0]\n    estimate: full\n",
])
def test_the_splice_sets_exactly_those_entries(text):
    new = set_entries(text, ("tracker", "registration"), ENTRIES, "cfg.yaml")
    expected = yaml.safe_load(text) or {}
    expected.setdefault("tracker", {}).setdefault("registration", {}).update(ENTRIES)
    assert yaml.safe_load(new) == expected
    kept = [line for line in text.splitlines(True) if "#" in line and "inside" not in line and "last" not in line]
    assert all(line in new.splitlines(True) or line.rstrip("\n") in new for line in kept)
    assert new.endswith("\n") == (text.endswith("\n") or not text)
    if "tracker:\n    noise" in text:  # a new block is indented as its siblings are
        assert "    registration:\n        rotation:\n            - [0.0, -1.0, 0.0]\n" in new


def test_the_splice_replaces_only_the_named_station():
    text = ("tracker:\n  stations:\n    S2:   # moved Tuesday\n      rotation: [[1, 0, 0], [0, 1, 0], [0, 0, 1]]\n"
            "      translation_mm: [0, 0, 0]\n    S3: {rotation: [[1, 0, 0], [0, 1, 0], [0, 0, 1]], translation_mm: [0, 0, 0]}\n"
            "  noise_std_mm: 0.015\n")
    new = set_entries(text, ("tracker", "stations", "S3"), ENTRIES)
    assert new.splitlines()[:5] == text.splitlines()[:5] and new.splitlines()[6:] == text.splitlines()[6:]
    assert yaml.safe_load(new)["tracker"]["stations"]["S3"] == ENTRIES
    new = set_entries(text, ("tracker", "stations", "S4"), ENTRIES)
    assert new.startswith(text[:-len("  noise_std_mm: 0.015\n")]) and yaml.safe_load(new)["tracker"]["stations"]["S4"] == ENTRIES


def test_an_alias_is_not_written_through():
    text = "r: &r [[1, 0, 0], [0, 1, 0], [0, 0, 1]]\ntracker:\n  registration:\n    rotation: *r\n    translation_mm: [0, 0, 0]\n"
    with pytest.raises(InputError, match=r"cfg.yaml:4: rotation: an alias"):
        set_entries(text, ("tracker", "registration"), ENTRIES, "cfg.yaml")
    text = "tracker:\n  registration:\n    rotation: &r [[1, 0, 0], [0, 1, 0], [0, 0, 1]]\n    translation_mm: [0, 0, 0]\nx: *r\n"
    with pytest.raises(InputError, match=r"cannot write tracker.registration in place"):
        set_entries(text, ("tracker", "registration"), ENTRIES, "cfg.yaml")
