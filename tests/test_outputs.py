"""Safe outputs: nothing a user had is deleted, outputs are whole or absent, and a killed run
leaves the old or the new output and no stray folders after the next run."""

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import yaml

from psu_opt.cli import main
from psu_opt.exceptions import InputError
from psu_opt.io import OUTPUT_MARKER, TEMP_SUFFIX, _exchange, _remove_stale, atomic_directory
from tests.conftest import PAPER_CONFIG, ROOT


def _tiny_experiment(tmp_path, seed=0):
    exp = tmp_path / f"ws{seed}.yaml"
    exp.write_text(yaml.safe_dump({"kind": "workspace", "config": str(PAPER_CONFIG), "seed": seed,
                                   "options": {"grid": {"psi": 6, "theta": 4, "phi": 2}, "random_poses": 50}}))
    return exp


def test_run_refuses_a_users_directory_unless_forced(tmp_path, capsys):
    out = tmp_path / "mine"
    out.mkdir()
    (out / "thesis.tex").write_text("years of work")
    exp = _tiny_experiment(tmp_path)
    assert main(["run", str(exp), "--out", str(out), "-q"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "psu-opt did not write; give --force" in err
    assert (out / "thesis.tex").read_text() == "years of work"
    assert main(["run", str(exp), "--out", str(out), "-q", "--force"]) == 0
    assert (out / "report.md").exists() and (out / OUTPUT_MARKER).exists()


def test_run_replaces_its_own_output_and_leaves_no_temporary_folders(tmp_path):
    out = tmp_path / "res"
    assert main(["run", str(_tiny_experiment(tmp_path, 0)), "--out", str(out), "-q"]) == 0
    assert main(["run", str(_tiny_experiment(tmp_path, 1)), "--out", str(out), "-q"]) == 0
    assert json.loads((out / "results.json").read_text())["provenance"]["experiment"]["seed"] == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["res", "ws0.yaml", "ws1.yaml"]


@pytest.mark.parametrize("out", ["", ".", "DIR"])
def test_a_file_output_that_is_not_a_file_name_is_one_line(tmp_path, capsys, out):
    (tmp_path / "DIR").mkdir()
    target = str(tmp_path / out) if out == "DIR" else out
    assert main(["compensate", str(PAPER_CONFIG), str(ROOT / "experiments" / "targets_12.csv"), "--out", target]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and ("expected a file name" in err or "a directory" in err), err


@pytest.mark.parametrize("out", ["", "."])
def test_an_output_directory_that_is_not_a_name_is_one_line(tmp_path, capsys, out):
    assert main(["run", str(_tiny_experiment(tmp_path)), "--out", out, "-q"]) == 2
    assert "expected a directory name" in capsys.readouterr().err


def test_the_exchange_swaps_two_directories_in_one_step(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    a.mkdir(), b.mkdir()
    (a / "x").write_text("a"), (b / "x").write_text("b")
    if not _exchange(a, b):
        pytest.skip("no renameat2 here; the two-rename fallback is tested below")
    assert (a / "x").read_text() == "b" and (b / "x").read_text() == "a"


def test_after_a_kill_the_next_run_recovers_or_removes_the_temporary_folders(tmp_path):
    target = tmp_path / "out"
    # A complete output that a kill stopped between the fallback's two renames, and a half-written one.
    done = tmp_path / f".out.abc{TEMP_SUFFIX}"
    done.mkdir()
    (done / OUTPUT_MARKER).write_text("")
    (done / ".psu_opt_complete").write_text("")
    (done / "report.md").write_text("new")
    half = tmp_path / f".out.def{TEMP_SUFFIX}"
    half.mkdir()
    (half / OUTPUT_MARKER).write_text("")
    _remove_stale(target)
    assert (target / "report.md").read_text() == "new" and not done.exists() and not half.exists()


def test_a_failed_block_leaves_the_old_output(tmp_path):
    target = tmp_path / "out"
    with atomic_directory(target) as tmp:
        (tmp / "a.txt").write_text("old")
    with pytest.raises(RuntimeError), atomic_directory(target) as tmp:
        (tmp / "a.txt").write_text("new")
        raise RuntimeError("killed")
    assert (target / "a.txt").read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["out"]
    with pytest.raises(InputError, match="exists and is not a directory"):
        (tmp_path / "file").write_text("")
        with atomic_directory(tmp_path / "file"):
            pass


def test_a_killed_run_leaves_the_old_or_the_new_output(tmp_path):
    """SIGKILL at spread moments: DIR is always absent (first run), the old complete output or the
    new one; after the next run, no temporary folder is left."""
    out = tmp_path / "res"
    exp = _tiny_experiment(tmp_path, 5)
    assert main(["run", str(_tiny_experiment(tmp_path, 4)), "--out", str(out), "-q"]) == 0
    rng = np.random.default_rng(0)
    for delay in rng.uniform(0.5, 4.0, size=4):
        proc = subprocess.Popen([sys.executable, "-m", "psu_opt.cli", "run", str(exp), "--out", str(out), "-q"],
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        time.sleep(delay)
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        res = json.loads((out / "results.json").read_text())  # a complete output is there
        assert res["provenance"]["experiment"]["seed"] in (4, 5)
        assert {"report.md", "config.yaml", OUTPUT_MARKER} <= {p.name for p in out.iterdir()}
    assert main(["run", str(exp), "--out", str(out), "-q"]) == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["res", "ws4.yaml", "ws5.yaml"]
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(TEMP_SUFFIX)]


def test_a_killed_calibrate_leaves_the_old_model_or_the_new_and_no_stray_file(tmp_path):
    data, model = tmp_path / "d.csv", tmp_path / "m.yaml"
    assert main(["simulate", str(PAPER_CONFIG), str(ROOT / "experiments" / "poses_54.csv"), "--errors",
                 str(ROOT / "experiments" / "table5_errors.yaml"), "--out", str(data)]) == 0
    assert main(["calibrate", str(PAPER_CONFIG), str(data), "--out", str(model)]) == 0
    first = yaml.safe_load(model.read_text())["identified"]
    for delay in (0.8, 1.6, 2.4):
        proc = subprocess.Popen([sys.executable, "-m", "psu_opt.cli", "calibrate", str(PAPER_CONFIG), str(data),
                                 "--out", str(model)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        time.sleep(delay)
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        assert yaml.safe_load(model.read_text())["identified"]  # whole, old or new
    # A temporary file a kill left (no writer holds it, and it is older than a write's start) is
    # removed by the next write.
    stray = tmp_path / ".m.yaml.abc.psu_opt.tmp"
    stray.write_text("half")
    # Aged past STALE_TEMP_AGE_S, with any a kill above left mid-write (a fresh one may be a live
    # writer's, and is kept).
    for left in tmp_path.glob("*.psu_opt.tmp"):
        os.utime(left, (time.time() - 60, time.time() - 60))
    assert main(["calibrate", str(PAPER_CONFIG), str(data), "--out", str(model)]) == 0
    assert yaml.safe_load(model.read_text())["identified"] == first  # the same fit, timings aside
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d.csv", "m.yaml"]


def test_atomic_directory_checks_and_locks_its_output_for_every_command(tmp_path):
    from psu_opt.io import LOCK_SUFFIX, directory_lock

    (tmp_path / "real").mkdir()
    (tmp_path / "link").symlink_to(tmp_path / "real")
    with pytest.raises(InputError, match="is a symbolic link"), atomic_directory(tmp_path / "link"):
        pass
    (tmp_path / "in").mkdir()
    (tmp_path / "in" / "cfg.yaml").write_text("x")
    with pytest.raises(InputError, match="which this run reads"), \
            atomic_directory(tmp_path / "in", force=True, inputs=[tmp_path / "in" / "cfg.yaml"]):
        pass
    # The process that holds the lock may write the directory; the lock file is gone afterwards.
    with directory_lock(tmp_path / "out"):
        assert (tmp_path / f".out{LOCK_SUFFIX}").read_text().strip() == str(os.getpid())
        with atomic_directory(tmp_path / "out") as tmp:
            (tmp / "a.txt").write_text("a")
    assert (tmp_path / "out" / "a.txt").read_text() == "a"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["in", "link", "out", "real"]


def test_a_write_never_removes_the_temporary_file_of_another_write_in_progress(tmp_path):
    """Two processes writing one output at once: the one that starts second does not take the
    first one's temporary file for a killed write's (it is locked), and each output is whole."""
    import fcntl

    from psu_opt.io import write_text_atomic

    out = tmp_path / "o.txt"
    live = tmp_path / ".o.txt.live1234.psu_opt.tmp"
    live.write_text("a write in progress")
    old = time.time() - 3600  # as old as a long write: only its lock says it is alive
    os.utime(live, (old, old))
    killed = tmp_path / ".o.txt.dead5678.psu_opt.tmp"
    killed.write_text("half")
    os.utime(killed, (old, old))
    fresh = tmp_path / ".o.txt.new09876.psu_opt.tmp"
    fresh.write_text("")  # made an instant ago, its writer not yet locked
    with open(live) as held:
        fcntl.flock(held, fcntl.LOCK_EX)
        write_text_atomic(out, "mine")
        assert live.read_text() == "a write in progress"
    assert out.read_text() == "mine"
    assert not killed.exists() and fresh.exists()


def test_outputs_written_by_two_processes_at_once_are_each_whole(tmp_path):
    """Many writes of one output from two processes at once: no error, no traceback, and the
    output is always one writer's whole text."""
    script = ("import sys\nfrom psu_opt.io import write_text_atomic\n"
              "for k in range(300):\n    write_text_atomic(sys.argv[1], sys.argv[2] * 20000)\n")
    out = tmp_path / "o.txt"
    procs = [subprocess.Popen([sys.executable, "-c", script, str(out), tag], stderr=subprocess.PIPE, text=True)
             for tag in "ab"]
    errors = [p.communicate()[1] for p in procs]
    assert [p.returncode for p in procs] == [0, 0], errors
    assert out.read_text() in ("a" * 20000, "b" * 20000)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["o.txt"]


def test_calibrate_writes_its_model_last_and_the_report_names_its_digest(tmp_path):
    """calibrate --report renames the model file into place after every file of the report, so a
    model on disk means the run finished; results.json names the model file and its SHA-256."""
    import hashlib

    data, model, report = tmp_path / "d.csv", tmp_path / "m.yaml", tmp_path / "rep"
    assert main(["simulate", str(PAPER_CONFIG), str(ROOT / "experiments" / "poses_54.csv"), "--errors",
                 str(ROOT / "experiments" / "table5_errors.yaml"), "--out", str(data), "-q"]) == 0
    assert main(["calibrate", str(PAPER_CONFIG), str(data), "--out", str(model), "--report", str(report), "-q"]) == 0
    written = max(p.stat().st_mtime_ns for p in report.rglob("*") if p.is_file())
    assert model.stat().st_mtime_ns >= written
    provenance = json.loads((report / "results.json").read_text())["provenance"]
    assert provenance["model"] == {"file": str(model), "sha256": hashlib.sha256(model.read_bytes()).hexdigest()}
