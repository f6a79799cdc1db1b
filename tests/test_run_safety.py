"""`psu-opt run` and what lies beside its DIR: every refusal comes before any work and creates
nothing; a rival run, a Dask port that never answers or answers garbage, a damaged or edited
trials stream, and a DIR that holds the run's inputs are each one line or a redo, never a
traceback, a hang or a lost file."""

import json
import os
import socket
import struct
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
import yaml

from psu_opt.cli import main
from psu_opt.experiments import runner, sweep
from psu_opt.experiments.runner import load_experiment, trials_stream
from tests.conftest import PAPER_CONFIG, ROOT

ROOT_USER = hasattr(os, "geteuid") and os.geteuid() == 0


def _workspace(folder, name="ws.yaml", config=PAPER_CONFIG):
    exp = folder / name
    exp.write_text(yaml.safe_dump({"kind": "workspace", "config": str(config),
                                   "options": {"grid": {"psi": 4, "theta": 3, "phi": 2}, "random_poses": 20}}))
    return exp


def _sweep(folder, name="lvn.yaml"):
    """A linear-vs-nonlinear sweep of two small trials (it streams them)."""
    exp = folder / name
    exp.write_text(yaml.safe_dump({
        "kind": "linear_vs_nonlinear", "config": str(PAPER_CONFIG), "seed": 3,
        "options": {"error_scale": [1.0], "home_offset_mm": [0.0], "noise_mm": [0.015], "poses": [30],
                    "repetitions": 2, "methods": ["linear", "iterated"], "validation_poses": 10,
                    "headline_poses": 30}}))
    return exp


def _listing(folder):
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*"))


@pytest.fixture
def no_work(monkeypatch):
    """Any experiment work fails the test: a refusal must come before it."""
    def work(*args, **kwargs):
        raise AssertionError("the experiment ran before the refusal")
    monkeypatch.setattr(runner, "_run", work)


def _refused(capsys, argv, *needles):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("psu-opt: error: "), err
    for needle in needles:
        assert needle in err, err
    return err


# --- the output DIR, checked before any work -------------------------------------------------

def test_a_users_directory_is_refused_before_any_work_and_nothing_is_created(tmp_path, capsys, no_work):
    exp = _workspace(tmp_path)
    out = tmp_path / "mine"
    out.mkdir()
    (out / "thesis.tex").write_text("years of work")
    before = _listing(tmp_path)
    _refused(capsys, ["run", str(exp), "--out", str(out), "-q"], "psu-opt did not write; give --force")
    assert _listing(tmp_path) == before  # no .mine.psu_opt_trials, no lock, no temporary folder


@pytest.mark.parametrize("name,needle", [("x" * 300, "bytes long; the system takes at most"),
                                         ("é" * 130, "bytes long; the system takes at most"),
                                         ("y" * 240, "to keep its temporary folders beside it")])
def test_a_name_too_long_is_refused_before_any_work(tmp_path, capsys, no_work, name, needle):
    exp = _workspace(tmp_path)
    before = _listing(tmp_path)
    _refused(capsys, ["run", str(exp), "--out", str(tmp_path / name), "-q"], needle)
    if len(os.fsencode(name)) > 255:  # too long on the way to DIR too
        _refused(capsys, ["run", str(exp), "--out", str(tmp_path / name / "sub"), "-q"], needle)
    assert _listing(tmp_path) == before


def test_a_file_where_a_directory_is_wanted_and_a_symlinked_dir_are_refused_before_any_work(tmp_path, capsys,
                                                                                            no_work):
    exp = _workspace(tmp_path)
    (tmp_path / "file").write_text("mine")
    (tmp_path / "folder").mkdir()
    (tmp_path / "link").symlink_to(tmp_path / "folder")
    before = _listing(tmp_path)
    _refused(capsys, ["run", str(exp), "--out", str(tmp_path / "file"), "-q"], "exists and is not a directory")
    _refused(capsys, ["run", str(exp), "--out", str(tmp_path / "file" / "sub" / "out"), "-q"],
             f"{tmp_path / 'file'}: is not a folder")
    _refused(capsys, ["run", str(exp), "--out", str(tmp_path / "link"), "-q"], "is a symbolic link")
    assert _listing(tmp_path) == before and (tmp_path / "file").read_text() == "mine"


@pytest.mark.skipif(ROOT_USER, reason="root writes into read-only folders")
def test_a_read_only_folder_is_refused_before_any_work(tmp_path, capsys, no_work):
    exp = _workspace(tmp_path)
    locked = tmp_path / "ro"
    locked.mkdir()
    locked.chmod(0o555)
    try:
        _refused(capsys, ["run", str(exp), "--out", str(locked / "out"), "-q"], "cannot write there")
        _refused(capsys, ["run", str(exp), "--out", str(locked / "a" / "b"), "-q"], "cannot write there")
        assert list(locked.iterdir()) == []
    finally:
        locked.chmod(0o755)


# --- --force never deletes what the run reads -------------------------------------------------

def test_force_is_refused_when_dir_holds_an_input_of_the_run(tmp_path, capsys, no_work):
    work = tmp_path / "experiments"
    work.mkdir()
    config = work / "cfg.yaml"
    config.write_text(PAPER_CONFIG.read_text())
    exp = _workspace(work, config=config)
    other = tmp_path / "elsewhere.yaml"
    other.write_text(exp.read_text())
    (tmp_path / "via").symlink_to(work)
    study = tmp_path / "study.yaml"
    study.write_text(yaml.safe_dump({"kind": "study", "config": str(PAPER_CONFIG),
                                     "options": {"parts": [str(work / "ws.yaml")]}}))
    before = {p: p.read_text() for p in (config, exp)}
    for argv in (["run", str(exp), "--out", str(work)],  # DIR is the experiments folder
                 ["run", str(other), "--out", str(work)],  # DIR holds the config only
                 ["run", str(tmp_path / "via" / "ws.yaml"), "--out", str(work)],  # the experiment via a symlink
                 ["run", str(exp), "--out", str(tmp_path)],  # DIR above the experiment
                 ["run", str(study), "--out", str(work)]):  # DIR holds a study's part
        _refused(capsys, argv + ["--force", "-q"], "which this run reads; psu-opt replaces the directory whole")
    assert {p: p.read_text() for p in (config, exp)} == before


# --- the trials folder beside DIR --------------------------------------------------------------

def _stream_of(exp, out):
    resolved, config = load_experiment(exp)
    return trials_stream(out.parent / f".{out.name}{runner.TRIALS_SUFFIX}", resolved, config)


def test_an_unusable_trials_folder_or_stream_is_one_line_before_any_work(tmp_path, capsys, no_work):
    exp = _sweep(tmp_path)
    out = tmp_path / "res"
    trials = tmp_path / f".res{runner.TRIALS_SUFFIX}"
    stream = _stream_of(exp, out)
    trials.write_text("a file where the folder goes")
    _refused(capsys, ["run", str(exp), "--out", str(out), "-q"], "exists and is not a folder")
    trials.unlink()
    stream.mkdir(parents=True)  # the stream as a folder
    _refused(capsys, ["run", str(exp), "--out", str(out), "-q"], "is not a regular file")
    stream.rmdir()
    stream.symlink_to(tmp_path / "lvn.yaml")  # the stream as a link to a user's file
    _refused(capsys, ["run", str(exp), "--out", str(out), "-q"], "is not a regular file")
    assert (tmp_path / "lvn.yaml").read_text() == exp.read_text()


def test_a_symlinked_trials_folder_is_refused_and_the_users_files_are_kept(tmp_path, capsys, no_work):
    exp = _sweep(tmp_path)
    mine = tmp_path / "logs"
    mine.mkdir()
    (mine / "notes.jsonl").write_text('{"my": "data"}\n')
    (tmp_path / f".res{runner.TRIALS_SUFFIX}").symlink_to(mine)
    _refused(capsys, ["run", str(exp), "--out", str(tmp_path / "res"), "-q"], "is a symbolic link")
    assert (mine / "notes.jsonl").read_text() == '{"my": "data"}\n'


@pytest.mark.skipif(ROOT_USER, reason="root writes into read-only folders")
def test_a_read_only_trials_folder_or_stream_is_one_line(tmp_path, capsys, no_work):
    exp = _sweep(tmp_path)
    out = tmp_path / "res"
    stream = _stream_of(exp, out)
    stream.parent.mkdir()
    stream.write_text("")
    stream.chmod(0o444)
    _refused(capsys, ["run", str(exp), "--out", str(out), "-q"], "permission denied")
    stream.chmod(0o644)
    stream.parent.chmod(0o555)
    try:
        _refused(capsys, ["run", str(exp), "--out", str(out), "-q"], "permission denied")
    finally:
        stream.parent.chmod(0o755)


def test_a_successful_run_removes_only_its_own_stream_files(tmp_path):
    exp = _sweep(tmp_path)
    out = tmp_path / "res"
    trials = tmp_path / f".res{runner.TRIALS_SUFFIX}"
    trials.mkdir()
    (trials / "notes.jsonl").write_text('{"my": "data"}\n')  # not ours: a name no run of this experiment writes
    assert main(["run", str(exp), "--out", str(out), "-q"]) == 0
    assert [p.name for p in trials.iterdir()] == ["notes.jsonl"]
    assert (trials / "notes.jsonl").read_text() == '{"my": "data"}\n'


# --- the trials stream: damaged, edited or old records are redone, never trusted -------------------

def _interrupted_after_the_trials(exp, out, monkeypatch):
    """Run ``exp`` until its report is written, then stop it there (as a Ctrl-C would): the
    stream of its finished trials is left for a resume. Its records by key text."""
    from psu_opt.experiments import report

    def stop(*args, **kwargs):
        raise KeyboardInterrupt
    with monkeypatch.context() as m:
        m.setattr(report.Report, "write", stop)
        assert main(["run", str(exp), "--out", str(out), "-q"]) == 130
    stream = _stream_of(exp, out)
    records = sweep.read_stream(stream)
    assert len(records) == 2
    return stream, records


def test_an_edited_garbled_or_old_stream_record_is_redone_with_a_warning(tmp_path, caplog, monkeypatch):
    exp = _sweep(tmp_path)
    out = tmp_path / "res"
    stream, records = _interrupted_after_the_trials(exp, out, monkeypatch)
    first, second = stream.read_text().splitlines()
    edited = json.loads(first)
    edited["record"]["methods"]["linear"]["held_out_max_deg"] = 1e-9  # a better headline, checksum left
    old = json.loads(second)
    del old["sha256"]  # as a psu-opt from before checksums wrote it
    stream.write_bytes(json.dumps(edited).encode() + b"\n" + b"\xff\xfe garbage \x00\n"
                       + json.dumps(old).encode() + b"\n" + b'{"key": [], "rec": {}}\n' + b'[1, 2]\n')
    caplog.clear()
    assert main(["run", str(exp), "--out", str(out), "-q"]) == 0
    err = caplog.text
    for needle in ("1 line(s) fail their checksum (edited or corrupted); their trials are redone",
                   "1 line(s) are not readable JSON records", "1 line(s) carry no checksum",
                   "2 line(s) are not of the shape psu-opt writes"):
        assert needle in err, err
    got = {json.dumps(t["key"], sort_keys=True): t for t in json.loads((out / "results.json").read_text())["trials"]}
    for key, rec in records.items():  # redone: the values of a clean trial, not the edit
        for method in ("linear", "iterated"):
            assert got[key]["methods"][method]["held_out_max_deg"] == pytest.approx(
                rec["methods"][method]["held_out_max_deg"], rel=1e-9, abs=1e-12)
    assert not stream.parent.exists()


# --- two runs into one DIR ----------------------------------------------------------------------

def test_a_second_run_into_a_dir_being_written_is_refused_and_the_first_finishes(tmp_path, capsys):
    out = tmp_path / "res"
    holder = subprocess.Popen(
        [sys.executable, "-c", "import sys\nfrom psu_opt.io import atomic_directory\n"
         "with atomic_directory(sys.argv[1]) as tmp:\n"
         "    (tmp / 'report.md').write_text('first')\n"
         "    print(tmp, flush=True)\n"
         "    sys.stdin.readline()\n", str(out)],
        cwd=ROOT, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        live = holder.stdout.readline().strip()
        assert live, "the first writer did not start"
        for exp in (_workspace(tmp_path), _sweep(tmp_path)):
            _refused(capsys, ["run", str(exp), "--out", str(out), "-q"],
                     f"{out}: is being written by another psu-opt run (pid {holder.pid})")
            _refused(capsys, ["run", str(exp), "--out", str(out), "-q", "--force"], f"(pid {holder.pid})")
        assert (tmp_path / live.rsplit("/", 1)[-1] / "report.md").read_text() == "first"  # untouched
        holder.communicate("\n", timeout=60)
    finally:
        holder.kill()
    assert holder.returncode == 0 and (out / "report.md").read_text() == "first"
    # Once the first is done, DIR is free again, and no lock file is left.
    assert main(["run", str(_workspace(tmp_path)), "--out", str(out), "-q"]) == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["lvn.yaml", "res", "ws.yaml"]


# --- Dask schedulers that never answer, or answer garbage --------------------------------------

class _Server:
    """A loopback TCP server that accepts and then does ``act(conn)``; held open until closed."""

    def __init__(self, act):
        self.sock = socket.socket()
        self.sock.bind(("127.0.0.1", 0))
        self.sock.listen()
        self.port = self.sock.getsockname()[1]
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._serve, args=(act,), daemon=True)
        self.thread.start()

    def _serve(self, act):
        conns = []
        self.sock.settimeout(0.1)
        while not self.stop.is_set():
            try:
                conn, _ = self.sock.accept()
            except OSError:
                continue
            conns.append(conn)
            act(conn)
        for c in conns:
            c.close()

    def close(self):
        self.stop.set()
        self.thread.join()
        self.sock.close()


def _handshake() -> bytes:
    """A genuine Dask handshake as a scheduler sends it (after which this server says nothing)."""
    from distributed.protocol import dumps
    from distributed.protocol.utils import pack_frames_prelude

    frames = dumps({"compression": None, "python": tuple(sys.version_info[:3]), "pickle-protocol": 5})
    body = pack_frames_prelude(frames) + b"".join(bytes(f) for f in frames)
    return struct.pack("=Q", len(body)) + body


_RNG = np.random.default_rng(24)
ANSWERS = {
    "nothing": lambda conn: None,
    "random bytes": lambda conn: conn.sendall(_RNG.bytes(4096)),
    "a 3 EiB length": lambda conn: conn.sendall(struct.pack("=Q", 3 << 60) + b"\x00" * 64),
    "plausible length, garbage frames": lambda conn: conn.sendall(struct.pack("=Q", 64) + _RNG.bytes(64)),
    "frames that do not decode": lambda conn: conn.sendall(struct.pack("=QQQ", 24, 1, 8) + b"\xc1" * 8),
    "HTTP": lambda conn: conn.sendall(b"HTTP/1.1 400 Bad Request\r\nContent-Length: 0\r\n\r\n"),
    "a close": lambda conn: conn.shutdown(socket.SHUT_RDWR),
    "a handshake, then silence": lambda conn: conn.sendall(_handshake()),
}


@pytest.mark.parametrize("answer", list(ANSWERS))
def test_a_scheduler_that_never_answers_or_answers_garbage_is_one_line_within_the_timeout(
        tmp_path, capsys, monkeypatch, no_work, answer):
    pytest.importorskip("distributed")
    monkeypatch.setattr(sweep, "SCHEDULER_TIMEOUT_S", 1.0)
    exp = _workspace(tmp_path)
    server = _Server(ANSWERS[answer])
    try:
        start = time.monotonic()
        _refused(capsys, ["run", str(exp), "--out", str(tmp_path / "res"), "--scheduler",
                          f"tcp://127.0.0.1:{server.port}", "-q"], f"tcp://127.0.0.1:{server.port}")
        assert time.monotonic() - start < 8
    finally:
        server.close()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ws.yaml"]


def test_the_scheduler_timeout_keeps_a_silent_port_under_twenty_seconds():
    # The probe's wait, then distributed's guarded connect: under twenty seconds in all.
    assert 2 * sweep.SCHEDULER_TIMEOUT_S + sweep._GUARD_MARGIN_S <= 20


def test_a_run_on_a_real_scheduler_address(tmp_path):
    distributed = pytest.importorskip("distributed")
    exp = _sweep(tmp_path)
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        sweep.probe_scheduler(cluster.scheduler_address)
        assert main(["run", str(exp), "--out", str(tmp_path / "dask"), "--scheduler", cluster.scheduler_address,
                     "-q"]) == 0
    assert len(json.loads((tmp_path / "dask" / "results.json").read_text())["trials"]) == 2
