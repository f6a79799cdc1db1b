"""``run --scheduler`` on a scheduler without workers: a notice within seconds (under -q too), then
one line and status 2 after ``--scheduler-timeout``; the timeout and ``--workers`` read strictly."""

import subprocess
import sys
import threading
import time

import pytest
import yaml

from psu_opt.cli import main
from psu_opt.exceptions import InputError
from psu_opt.experiments import sweep
from tests.conftest import PAPER_CONFIG, ROOT

distributed = pytest.importorskip("distributed")


@pytest.fixture
def experiment(tmp_path):
    """A linear-vs-nonlinear sweep of two trials: seconds on one worker, never run here on none."""
    exp = tmp_path / "lvn.yaml"
    exp.write_text(yaml.safe_dump({
        "kind": "linear_vs_nonlinear", "config": str(PAPER_CONFIG),
        "options": {"error_scale": [1.0], "home_offset_mm": [0.0], "noise_mm": [0.015], "poses": [30],
                    "repetitions": 2, "methods": ["linear", "iterated"], "validation_poses": 10,
                    "headline_poses": 30}}))
    return exp


@pytest.fixture
def empty_scheduler():
    """A real Dask scheduler on tcp:// with no worker, in this process."""
    with distributed.LocalCluster(n_workers=0, processes=False, protocol="tcp", dashboard_address=None) as cluster:
        yield cluster


class _Run:
    """psu-opt in a process of its own, each stderr line with the seconds since the start."""

    def __init__(self, args):
        self.start = time.monotonic()
        self.proc = subprocess.Popen([sys.executable, "-m", "psu_opt", *args], cwd=ROOT, stdout=subprocess.PIPE,
                                     stderr=subprocess.PIPE, text=True)
        self.lines: list[tuple[float, str]] = []
        self.reader = threading.Thread(target=self._read, daemon=True)
        self.reader.start()

    def _read(self):
        for line in self.proc.stderr:
            self.lines.append((time.monotonic() - self.start, line.rstrip("\n")))

    def wait_for(self, text: str, within_s: float) -> float:
        deadline = self.start + within_s
        while time.monotonic() < deadline:
            for t, line in list(self.lines):
                if text in line:
                    return t
            if self.proc.poll() is not None and not self.reader.is_alive():
                break
            time.sleep(0.05)
        raise AssertionError(f"no {text!r} within {within_s} s: {self.lines}")

    def end(self, within_s: float) -> tuple[int, float]:
        try:
            code = self.proc.wait(timeout=within_s)
        finally:
            if self.proc.poll() is None:
                self.proc.kill()
        self.reader.join(5)
        return code, time.monotonic() - self.start


def test_a_scheduler_without_workers_says_so_at_once_under_q_and_fails_after_the_timeout(tmp_path, experiment,
                                                                                         empty_scheduler):
    run = _Run(["run", str(experiment), "--out", str(tmp_path / "out"), "--scheduler",
                empty_scheduler.scheduler_address, "--scheduler-timeout", "3", "-q"])
    noticed = run.wait_for("has no workers", within_s=10)
    code, took = run.end(within_s=60)
    assert code == 2, run.lines
    errors = [line for _, line in run.lines if not line.startswith("WARNING ")]
    assert len(errors) == 1, run.lines  # the notices, then one line: no traceback, no distributed chatter
    assert errors[0].startswith("psu-opt: error: --scheduler: ") and "no workers" in errors[0], errors
    assert "for 3 s (--scheduler-timeout)" in errors[0] and "0 of 2 trials finished" in errors[0], errors
    assert took - noticed >= 2.5, (noticed, took)  # it waited the timeout, not more than a few seconds past it
    assert took - noticed < 15, (noticed, took)
    assert not (tmp_path / "out").exists()


def test_a_worker_that_joins_during_the_wait_runs_the_trials(tmp_path, experiment, empty_scheduler):
    run = _Run(["run", str(experiment), "--out", str(tmp_path / "out"), "--scheduler",
                empty_scheduler.scheduler_address, "--scheduler-timeout", "60", "-q"])
    run.wait_for("trials wait for a worker", within_s=30)
    empty_scheduler.scale(1)
    code, _ = run.end(within_s=120)
    assert code == 0, run.lines
    assert (tmp_path / "out" / "results.json").is_file()


def test_a_scheduler_that_goes_away_while_trials_wait_is_one_line(tmp_path, experiment):
    cluster = distributed.LocalCluster(n_workers=0, processes=False, protocol="tcp", dashboard_address=None)
    try:
        run = _Run(["run", str(experiment), "--out", str(tmp_path / "out"), "--scheduler", cluster.scheduler_address,
                    "--scheduler-timeout", "60", "-q"])
        run.wait_for("trials wait for a worker", within_s=30)
    finally:
        cluster.close()
    code, took = run.end(within_s=40)
    assert code == 2 and took < 40, run.lines
    errors = [line for _, line in run.lines if not line.startswith("WARNING ")]
    assert len(errors) == 1 and errors[0].startswith("psu-opt: error: --scheduler: "), run.lines
    assert "Traceback" not in "\n".join(line for _, line in run.lines)


@pytest.mark.parametrize("value", ["0", "-1", "nan", "inf", "1e400", "604801", "abc", "", "1_0", "\u0663", "\uff13",
                                   "9" * 5000])
def test_a_bad_scheduler_timeout_is_one_line_before_any_work(tmp_path, capsys, experiment, value):
    code = main(["run", str(experiment), "--out", str(tmp_path / "out"), "--scheduler", "tcp://127.0.0.1:1",
                 f"--scheduler-timeout={value}", "-q"])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and len(err) < 300, err
    assert err.startswith("psu-opt: error: --scheduler-timeout: expected a number of seconds above 0"), err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["lvn.yaml"]


def test_a_scheduler_timeout_without_a_scheduler_is_one_line(tmp_path, capsys, experiment):
    code = main(["run", str(experiment), "--out", str(tmp_path / "out"), "--scheduler-timeout", "3", "-q"])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1, err
    assert err.startswith("psu-opt: error: --scheduler-timeout: only with --scheduler"), err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["lvn.yaml"]


@pytest.mark.parametrize("value", ["1" * 41, "\u0662", "\uff12", "1_0", "2.0", "0x2", "1e1", "9" * 5000])
def test_workers_that_are_no_plain_number_are_one_short_line(tmp_path, capsys, experiment, value):
    with pytest.raises(SystemExit) as stop:  # argparse's own refusal
        main(["run", str(experiment), "--out", str(tmp_path / "out"), f"--workers={value}", "-q"])
    code = stop.value.code
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and len(err) < 200, err
    assert "--workers: expected a number of workers" in err, err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["lvn.yaml"]


def test_more_workers_than_the_machine_takes_are_refused_before_any_work(tmp_path, capsys, experiment):
    code = main(["run", str(experiment), "--out", str(tmp_path / "out"), "--workers", str(sweep.max_workers() + 1), "-q"])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "--workers: at most" in err, err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["lvn.yaml"]
    with pytest.raises(InputError, match="scheduler_timeout: expected a number of seconds"):
        sweep.Engine(scheduler_timeout=float("nan"))
