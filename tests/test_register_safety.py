"""``psu-opt register`` loses no write and takes no readings that fit no rigid motion (issue 36,
items 4 and 5): ``--in-place`` under a lock beside the resolved target, through links, with the
file's mode kept and a read-only file refused; readings in metres, swapped or mirrored points and a
fit turned more than 90 degrees refused with nothing written."""

from __future__ import annotations

import fcntl
import os
import stat
import subprocess
import sys

import numpy as np
import pytest
import yaml

from psu_opt.cli import main
from psu_opt.rotation import numeric
from psu_opt.rotation.numeric import geodesic_angle
from tests.conftest import ROOT

CONFIG = ROOT / "psu_opt" / "data" / "paper_3psu_s.yaml"
BASE_POINTS = {"B1": [300.0, 0.0, 0.0], "B2": [-150.0, 259.8, 0.0], "B3": [-150.0, -259.8, 0.0],
               "B4": [0.0, 0.0, 120.0], "B5": [200.0, 200.0, 40.0]}
#: Three points in one plane, B2 and B3 mirror images across x: a swap is a half turn.
PLANAR = {k: BASE_POINTS[k] for k in ("B1", "B2", "B3")}
ANGLES_DEG = (0.2, -0.1, 5.0)
TRANSLATION_MM = np.array([-2400.0, 770.0, -245.0])
SIGMA = 0.015


def _config(folder, points=BASE_POINTS, name="cfg.yaml"):
    text = CONFIG.read_text().replace(
        "  noise_std_mm: 0.015", "  base_points_mm:\n" + "".join(f"    {k}: {v}\n" for k, v in points.items())
        + "  noise_std_mm: 0.015", 1)
    path = folder / name
    path.write_text(text)
    return path


def _points(points=BASE_POINTS, angles_deg=ANGLES_DEG, seed=1, sigma=SIGMA):
    """Tracker readings (n, 3) of ``points`` for the registration Rz.. of ``angles_deg``, TRANSLATION_MM."""
    base = np.array(list(points.values()))
    R = numeric.matrix_from_euler_xyz(*np.radians(angles_deg))
    return (base - TRANSLATION_MM) @ R + sigma * np.random.default_rng(seed).standard_normal(base.shape)


def _readings(folder, pts, names=BASE_POINTS, name="base.csv"):
    path = folder / name
    path.write_text("point,x_mm,y_mm,z_mm\n" + "".join(f"{n},{x:.6f},{y:.6f},{z:.6f}\n"
                                                     for n, (x, y, z) in zip(names, pts)))
    return path


def _stations(path) -> set:
    return set((yaml.safe_load(path.read_text())["tracker"].get("stations") or {}))


def _rotation_error_deg(path, angles_deg=ANGLES_DEG, key=None) -> float:
    tracker = yaml.safe_load(path.read_text())["tracker"]
    reg = tracker["registration"] if key is None else tracker["stations"][key]
    return float(np.degrees(geodesic_angle(np.array(reg["rotation"]), numeric.matrix_from_euler_xyz(*np.radians(angles_deg))))[0])


def _one_line_refusal(capsys, *says):
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("psu-opt: error: "), err
    for s in says:
        assert s in err, err
    return err


# ---- --in-place loses no write ---------------------------------------------------------------------

def test_concurrent_in_place_stations_are_all_kept(tmp_path):
    """Four runs at once, each with its own --station, while the test holds the config's lock (as
    a fifth run would): each says it waits; the test then writes a station of its own (that fifth
    run's write) and lets go. Every run reads the config inside the lock, so every station stays."""
    config = _config(tmp_path)
    readings = _readings(tmp_path, _points())
    lock = tmp_path / ".cfg.yaml.psu_opt_lock"
    fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o644)
    fcntl.flock(fd, fcntl.LOCK_EX)
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1"}
    procs = [subprocess.Popen([sys.executable, "-m", "psu_opt", "register", str(config), str(readings), "--in-place",
                               "--station", f"S{k}"], cwd=tmp_path, env=env, stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True) for k in range(1, 5)]
    try:
        for p in procs:  # each has reached the lock (a run that never waits ends without the line: fails here)
            line = p.stderr.readline()
            assert "waiting for another psu-opt run" in line, (line, p.communicate(timeout=60))
        text = config.read_text()
        config.write_text(text.replace("  noise_std_mm: 0.015", "  stations:\n    S0: {rotation: [[1, 0, 0], "
                                       "[0, 1, 0], [0, 0, 1]], translation_mm: [-2400.0, 770.0, -245.0]}\n"
                                       "  noise_std_mm: 0.015", 1))
    finally:
        os.close(fd)  # lets them go
    results = [p.communicate(timeout=120) for p in procs]
    assert [p.returncode for p in procs] == [0] * 4, results
    assert _stations(config) == {"S0", "S1", "S2", "S3", "S4"}
    assert max(_rotation_error_deg(config, key=f"S{k}") for k in range(1, 5)) < 0.01
    assert sorted(x.name for x in tmp_path.iterdir()) == ["base.csv", "cfg.yaml"]  # no lock, no temporary left


def test_a_symbolic_link_stays_a_link_and_its_target_is_written(tmp_path, capsys):
    real = tmp_path / "lab" / "configs"
    real.mkdir(parents=True)
    target = _config(real)
    first = tmp_path / "first.yaml"
    first.symlink_to(os.path.relpath(target, tmp_path))
    link = tmp_path / "work" / "cfg.yaml"  # a chain: link -> link -> file in another folder
    link.parent.mkdir()
    link.symlink_to(first)
    before_link = os.readlink(link)
    assert main(["register", str(link), str(_readings(tmp_path, _points())), "--in-place"]) == 0
    capsys.readouterr()
    assert link.is_symlink() and os.readlink(link) == before_link and first.is_symlink()
    assert _rotation_error_deg(target) < 0.01
    assert sorted(x.name for x in real.iterdir()) == ["cfg.yaml"] and sorted(x.name for x in link.parent.iterdir()) == \
        ["cfg.yaml"]


@pytest.mark.parametrize("mode", [0o600, 0o640, 0o664])
def test_the_file_keeps_its_mode(tmp_path, capsys, mode):
    config = _config(tmp_path)
    os.chmod(config, mode)
    assert main(["register", str(config), str(_readings(tmp_path, _points())), "--in-place"]) == 0
    assert stat.S_IMODE(os.stat(config).st_mode) == mode and _rotation_error_deg(config) < 0.01


@pytest.mark.parametrize("mode", [0o444, 0o400, 0o000])
def test_a_read_only_file_is_refused_by_its_mode_bits(tmp_path, capsys, mode):
    """Refused by the file's write bits as well as by os.access: for root (CI) os.access says any
    file may be written."""
    config = _config(tmp_path)
    text = config.read_bytes()
    os.chmod(config, mode)
    try:
        assert main(["register", str(config), str(_readings(tmp_path, _points())), "--in-place"]) == 2
        _one_line_refusal(capsys, f"read-only (mode 0{mode:o}", "nothing was written")
        assert stat.S_IMODE(os.stat(config).st_mode) == mode
    finally:
        os.chmod(config, 0o644)
    assert config.read_bytes() == text


def test_a_file_in_a_folder_that_cannot_be_written_is_refused(tmp_path, capsys):
    folder = tmp_path / "ro"
    folder.mkdir()
    config = _config(folder)
    text = config.read_bytes()
    readings = _readings(tmp_path, _points())
    os.chmod(folder, 0o555)
    try:
        assert main(["register", str(config), str(readings), "--in-place"]) == 2
        _one_line_refusal(capsys, "is not writable (mode 0555)", "write --out")
    finally:
        os.chmod(folder, 0o755)
    assert config.read_bytes() == text and sorted(x.name for x in folder.iterdir()) == ["cfg.yaml"]


def test_a_file_with_other_hard_links_is_refused(tmp_path, capsys):
    config = _config(tmp_path)
    other = tmp_path / "other.yaml"
    os.link(config, other)
    text = config.read_bytes()
    assert main(["register", str(config), str(_readings(tmp_path, _points())), "--in-place"]) == 2
    _one_line_refusal(capsys, "has 2 hard links")
    assert config.read_bytes() == text and os.stat(config).st_ino == os.stat(other).st_ino


def test_a_config_changed_by_another_program_meanwhile_is_not_overwritten(tmp_path, capsys, monkeypatch):
    import psu_opt.yaml_splice as splice

    config = _config(tmp_path)
    real = splice.set_entries

    def meanwhile(text, *args, **kwargs):  # an editor saves the file while register works on it
        config.write_text(config.read_text() + "# saved by the editor\n")
        return real(text, *args, **kwargs)

    monkeypatch.setattr(splice, "set_entries", meanwhile)
    assert main(["register", str(config), str(_readings(tmp_path, _points())), "--in-place"]) == 2
    _one_line_refusal(capsys, "changed while register was working on it")
    assert config.read_text().endswith("# saved by the editor\n") and _rotation_error_deg(config) > 4
    assert sorted(x.name for x in tmp_path.iterdir()) == ["base.csv", "cfg.yaml"]


def test_a_dangling_link_is_refused(tmp_path, capsys):
    link = tmp_path / "cfg.yaml"
    link.symlink_to(tmp_path / "gone.yaml")
    assert main(["register", str(link), str(_readings(tmp_path, _points())), "--in-place"]) == 2
    _one_line_refusal(capsys, "a symbolic link to a file that is not there")
    assert link.is_symlink() and not (tmp_path / "gone.yaml").exists()


# ---- the readings are checked ---------------------------------------------------------------------

@pytest.mark.parametrize("scale,unit", [(1e-3, "metres"), (1 / 25.4, "inches"), (1e3, "micrometres")])
def test_readings_in_another_unit_are_refused_and_nothing_is_written(tmp_path, capsys, scale, unit):
    config = _config(tmp_path)
    text = config.read_bytes()
    readings = _readings(tmp_path, _points() * scale)
    assert main(["register", str(config), str(readings), "--in-place"]) == 2
    _one_line_refusal(capsys, f"the readings' spread is {scale:.3g} of the base points'", f"readings in {unit}? "
                      "give them in mm", "nothing was written")
    assert config.read_bytes() == text


def test_swapped_names_are_refused(tmp_path, capsys):
    config = _config(tmp_path)
    pts = _points()
    pts[[0, 3]] = pts[[3, 0]]
    out = tmp_path / "out.yaml"
    assert main(["register", str(config), str(_readings(tmp_path, pts)), "--out", str(out)]) == 2
    _one_line_refusal(capsys, "B1 and B4 fit", "times better swapped: are their names swapped?")
    assert not out.exists()


@pytest.mark.parametrize("names", ["B1 B2 B3 B4 B5", "B1 B2 B3 B4"])
def test_mirrored_readings_are_refused(tmp_path, capsys, names):
    """Named as a mirror image, also with four points, where any three left fit their mirror
    image as well (three points always do): not as one point off."""
    points = {k: BASE_POINTS[k] for k in names.split()}
    config = _config(tmp_path, points)
    text = config.read_bytes()
    readings = _readings(tmp_path, _points(points) * [1, -1, 1], points)
    assert main(["register", str(config), str(readings), "--in-place"]) == 2
    err = _one_line_refusal(capsys, "the points fit a mirror image")
    assert "without" not in err.split("mirror image")[0]
    assert config.read_bytes() == text


@pytest.mark.parametrize("how", ["swapped", "mirrored"])
def test_symmetric_base_points_that_fit_half_turned_are_refused(tmp_path, capsys, how):
    """Three points in one plane: B2 and B3 swapped, or the readings mirrored across x, fit exactly
    turned by 180 degrees; the turn from the config's registration is refused, and the message says
    to add an asymmetric point. --allow-large-rotation takes it (a first registration)."""
    config = _config(tmp_path, PLANAR)
    text = config.read_bytes()
    pts = _points(PLANAR)
    if how == "swapped":
        pts[[1, 2]] = pts[[2, 1]]
    else:
        pts = _points(PLANAR, (0.0, 0.0, 0.0)) * [1, -1, 1]
    readings = _readings(tmp_path, pts, PLANAR)
    assert main(["register", str(config), str(readings), "--in-place"]) == 2
    _one_line_refusal(capsys, "the fit turns the registration by 1", "from tracker.registration's (more than 90)",
                      "add a base point that breaks the symmetry", "--allow-large-rotation")
    assert config.read_bytes() == text
    assert main(["register", str(config), str(readings), "--in-place", "--allow-large-rotation"]) == 0
    assert "rotation 1" in capsys.readouterr().out


def test_a_new_station_has_no_rotation_to_be_far_from(tmp_path, capsys):
    config = _config(tmp_path)
    readings = _readings(tmp_path, _points(angles_deg=(0.0, 0.0, 150.0)))
    assert main(["register", str(config), str(readings), "--in-place", "--station", "S2"]) == 0
    assert _rotation_error_deg(config, (0.0, 0.0, 150.0), "S2") < 0.01
    # Again at S2, now registered: a second half turn from it is refused.
    readings = _readings(tmp_path, _points(angles_deg=(0.0, 0.0, -30.0)))
    assert main(["register", str(config), str(readings), "--in-place", "--station", "S2"]) == 2
    _one_line_refusal(capsys, "by 180.0 deg from tracker.stations.S2's")


@pytest.mark.parametrize("seed", range(4))
def test_a_real_set_up_is_registered(tmp_path, capsys, seed):
    """Base points known to 0.1 mm, read with the stated 0.015 mm noise (chi2/dof in the tens):
    taken, and the numbers written are the fit's."""
    config = _config(tmp_path)
    rng = np.random.default_rng(100 + seed)
    surveyed = {k: (np.array(v) + 0.1 * rng.standard_normal(3)).tolist() for k, v in BASE_POINTS.items()}
    readings = _readings(tmp_path, _points(surveyed, seed=seed))
    assert main(["register", str(config), str(readings), "--in-place"]) == 0
    out = capsys.readouterr()
    chi2 = float(out.out.split("chi2/dof ")[1].split(")")[0])
    assert chi2 > 10 and out.err == ""
    assert _rotation_error_deg(config) < 0.1
    t = np.array(yaml.safe_load(config.read_text())["tracker"]["registration"]["translation_mm"])
    assert np.abs(t - TRANSLATION_MM).max() < 1.0


def test_one_point_off_is_named_but_taken(tmp_path, capsys, caplog):
    """One nest surveyed 0.8 mm off, the others exact: not far beyond the noise, so registered,
    with a notice naming the point."""
    config = _config(tmp_path)
    pts = _points()
    pts[2] += [0.8, 0.0, 0.0]
    assert main(["register", str(config), str(_readings(tmp_path, pts)), "--in-place"]) == 0
    said = [r.getMessage() for r in caplog.records]
    assert len(said) == 1 and "the readings fit the base points to an RMS of" in said[0], said
    assert "without B3 the others fit" in said[0] and "nothing was written" not in said[0]
    assert _rotation_error_deg(config) < 0.1 and "wrote" in capsys.readouterr().out


def test_a_run_that_waits_too_long_for_the_lock_gives_up_in_one_line(tmp_path, capsys, monkeypatch):
    import psu_opt.config_rewrite as rewrite

    config = _config(tmp_path)
    text = config.read_bytes()
    fd = os.open(tmp_path / ".cfg.yaml.psu_opt_lock", os.O_RDWR | os.O_CREAT, 0o644)
    os.write(fd, b"4242\n")
    fcntl.flock(fd, fcntl.LOCK_EX)
    monkeypatch.setattr(rewrite, "LOCK_WAIT_S", 0.2)
    try:
        assert main(["register", str(config), str(_readings(tmp_path, _points())), "--in-place"]) == 2
    finally:
        os.close(fd)
    _one_line_refusal(capsys, f"{config}: another psu-opt run (pid 4242) has held its lock", "nothing was written")
    assert config.read_bytes() == text


@pytest.mark.parametrize("planted", ["symlink", "fifo", "folder"])
def test_a_lock_file_that_is_no_regular_file_is_refused_and_left_alone(tmp_path, capsys, planted):
    """A link planted at the lock's name is never followed (its target is not made or truncated), a
    FIFO never blocks the run."""
    config = _config(tmp_path)
    text = config.read_bytes()
    lock = tmp_path / ".cfg.yaml.psu_opt_lock"
    victim = tmp_path / "victim.txt"
    victim.write_text("keep\n")
    {"symlink": lambda: lock.symlink_to(victim), "fifo": lambda: os.mkfifo(lock), "folder": lock.mkdir}[planted]()
    assert main(["register", str(config), str(_readings(tmp_path, _points())), "--in-place"]) == 2
    _one_line_refusal(capsys, f"{config}: its lock file {lock}", "nothing was written")
    assert config.read_bytes() == text and victim.read_text() == "keep\n" and os.path.lexists(lock)


def test_a_file_system_without_locks_is_rewritten_with_a_notice(tmp_path, capsys, caplog, monkeypatch):
    """flock answering ENOLCK (an NFS mount without its lock daemon) is no other run holding the
    lock: the run goes on unlocked (the check before the rename still guards it), and says so once."""
    import errno

    def no_locks(fd, op):
        raise OSError(errno.ENOLCK, os.strerror(errno.ENOLCK))

    monkeypatch.setattr(fcntl, "flock", no_locks)
    config = _config(tmp_path)
    assert main(["register", str(config), str(_readings(tmp_path, _points())), "--in-place"]) == 0
    said = [r.getMessage() for r in caplog.records]
    assert len(said) == 1 and "its file system takes no locks" in said[0], said
    assert _rotation_error_deg(config) < 0.01
    assert sorted(x.name for x in tmp_path.iterdir()) == ["base.csv", "cfg.yaml"]


@pytest.mark.skipif(os.geteuid() != 0, reason="as root: os.access says any file may be written")
def test_as_root_a_file_its_owner_may_not_write_is_refused(tmp_path, capsys):
    config = _config(tmp_path)
    text = config.read_bytes()
    os.chmod(config, 0o464)
    assert main(["register", str(config), str(_readings(tmp_path, _points())), "--in-place"]) == 2
    _one_line_refusal(capsys, "read-only for its owner (mode 0464)")
    assert config.read_bytes() == text
