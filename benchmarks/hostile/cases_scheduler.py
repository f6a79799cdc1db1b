"""Campaign cases: ``run --scheduler`` and ``run --workers`` (issue 36 item 11 and its neighbours).

Area ``scheduler``: a real Dask scheduler without workers (with and without -q, -v, the default
timeout, a worker that joins), a scheduler that goes away, bad ``--scheduler-timeout`` values,
scheduler addresses of every hostile kind, ports that answer but are not Dask (silent, closing,
HTTP, SSH, garbage, a huge length, a slow drip), and ``--workers`` values of every kind.

Each case runs a two-trial ``linear_vs_nonlinear`` experiment (seconds on one worker). Schedulers
run in processes of their own (``distributed.LocalCluster`` on tcp://), fake servers in threads of
the harness.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Callable

import yaml

from benchmarks.hostile.framework import (REPO, Case, Result, Verdict, env, generic, judge, kill_group, psu,
                                          without_timings)

AREA = "scheduler"
CONFIG = REPO / "configs" / "paper_3psu_s.yaml"

#: A scheduler in a process of its own: ``python -c SCHEDULER WORKERS LIFETIME_S`` prints its address.
SCHEDULER = """
import sys, time, distributed
n, life = int(sys.argv[1]), float(sys.argv[2])
with distributed.LocalCluster(n_workers=n, threads_per_worker=1, processes=False, protocol="tcp",
                              dashboard_address=None) as cluster:
    print(cluster.scheduler_address, flush=True)
    time.sleep(life)
"""


def _experiment(tmp: Path, repetitions: int = 2) -> Path:
    exp = tmp / "lvn.yaml"
    exp.write_text(yaml.safe_dump({
        "kind": "linear_vs_nonlinear", "config": str(CONFIG),
        "options": {"error_scale": [1.0], "home_offset_mm": [0.0], "noise_mm": [0.015], "poses": [30],
                    "repetitions": repetitions, "methods": ["linear", "iterated"], "validation_poses": 10,
                    "headline_poses": 30}}))
    return exp


@contextlib.contextmanager
def _scheduler(workers: int = 0, life_s: float = 300.0):
    """(process, address) of a Dask scheduler with ``workers`` thread workers, in its own group."""
    proc = subprocess.Popen([sys.executable, "-c", SCHEDULER, str(workers), str(life_s)], cwd=REPO, env=env(),
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, start_new_session=True)
    box: dict = {}
    reader = threading.Thread(target=lambda: box.update(address=proc.stdout.readline().strip()), daemon=True)
    reader.start()
    reader.join(60)
    try:
        if not box.get("address", "").startswith("tcp://"):
            raise RuntimeError("the Dask scheduler did not start")
        yield proc, box["address"]
    finally:
        kill_group(proc)
        proc.wait()


class _Watched:
    """psu-opt in its own group, each stderr line with the seconds since its start."""

    def __init__(self, args, cwd: Path):
        self.t0 = time.monotonic()
        self.proc = subprocess.Popen([sys.executable, "-m", "psu_opt", *map(str, args)], cwd=cwd, env=env(),
                                     stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                     text=True, start_new_session=True)
        self.lines: list[tuple[float, str]] = []
        self.out: list[str] = []
        self.readers = [threading.Thread(target=self._read, daemon=True),
                        threading.Thread(target=lambda: self.out.extend(self.proc.stdout), daemon=True)]
        for r in self.readers:
            r.start()

    def _read(self):
        for line in self.proc.stderr:
            self.lines.append((time.monotonic() - self.t0, line.rstrip("\n")))

    def first(self, text: str, within_s: float) -> float | None:
        """When a stderr line with ``text`` came (seconds), waiting up to ``within_s``; None if none."""
        while time.monotonic() - self.t0 < within_s:
            for t, line in list(self.lines):
                if text in line:
                    return t
            if self.proc.poll() is not None and not self.readers[0].is_alive():
                break
            time.sleep(0.05)
        for t, line in list(self.lines):
            if text in line:
                return t
        return None

    def result(self, timeout: float) -> Result:
        try:
            self.proc.wait(timeout=max(timeout - (time.monotonic() - self.t0), 0.1))
            timed_out = False
        except subprocess.TimeoutExpired:
            kill_group(self.proc)
            self.proc.wait()
            timed_out = True
        for r in self.readers:
            r.join(5)
        return Result(self.proc.returncode, "".join(self.out), "\n".join(line for _, line in self.lines) + "\n",
                      time.monotonic() - self.t0, timed_out)

    def stop(self) -> None:
        kill_group(self.proc)
        self.proc.wait()


def _one_line(r: Result) -> str | None:
    """A refusal's problem beyond status 2: not exactly one error line, distributed's own lines."""
    lines = [line for line in r.stderr.splitlines() if line.strip()]
    errors = [line for line in lines if line.startswith("psu-opt")]
    noise = [line for line in lines if line.startswith(("ERROR", "Traceback", "  File", "distributed"))]
    if r.rc == 2 and (len(errors) != 1 or noise or not lines[-1].startswith("psu-opt")):
        return f"wrong_answer: not one line: {lines[-3:]}"
    if r.rc == 2 and len(errors[0]) > 600:
        return f"wrong_answer: a line of {len(errors[0])} characters"
    return None


def _no_output(out: Path) -> Callable[[], str | None]:
    def check():
        if out.exists():
            return f"partial: {out.name} written by a refused run"
        return None
    return check


def _both(*checks):
    def check():
        for c in checks:
            problem = c()
            if problem:
                return problem
        return None
    return check


# ---- a scheduler without workers ---------------------------------------------------------------

def _no_workers(flags: list[str], timeout_s: str | None, expect_end_s: float | None, notice_within_s: float = 10.0):
    """A no-worker scheduler: the notice within ``notice_within_s`` s, then (``expect_end_s``) one
    line and status 2 about that long after it, or (None) still waiting 15 s in (then stopped)."""
    def fn(tmp: Path) -> Verdict:
        exp, out = _experiment(tmp), tmp / "out"
        with _scheduler(0) as (_, address):
            args = ["run", exp, "--out", out, "--scheduler", address, *flags]
            if timeout_s is not None:
                args += ["--scheduler-timeout", timeout_s]
            run = _Watched(args, tmp)
            noticed = run.first("has no workers", notice_within_s)
            if noticed is None:
                r = run.result(5) if run.proc.poll() is not None else (run.stop() or run.result(5))
                g = generic(r)
                return g or Verdict("hang", f"no notice within {notice_within_s:g} s: {r.stderr[-200:]!r}")
            if expect_end_s is None:
                time.sleep(max(15 - (time.monotonic() - run.t0), 0))
                if run.proc.poll() is not None:
                    r = run.result(5)
                    return generic(r) or Verdict("wrong_answer", f"ended at status {r.rc} before its timeout: "
                                                                 f"{r.stderr.strip()[-200:]}")
                run.stop()
                return Verdict("valid", f"notice at {noticed:.1f} s, still waiting at 15 s")
            r = run.result(noticed + expect_end_s + 60)
        waited = r.seconds - noticed

        def check():
            if r.rc == 2 and waited < expect_end_s - 1.5:
                return f"wrong_answer: ended {waited:.1f} s after the notice, before the {expect_end_s:g} s timeout"
            if r.rc == 2 and waited > expect_end_s + 20:
                return f"hang: ended {waited:.1f} s after the notice, for a {expect_end_s:g} s timeout"
            if r.rc == 2 and "--scheduler-timeout" not in r.stderr.strip().splitlines()[-1]:
                return "wrong_answer: the line does not name --scheduler-timeout"
            return _one_line(r) or _no_output(out)()
        return judge(r, "refused", check)
    return fn


def _worker_joins(tmp: Path) -> Verdict:
    exp, out = _experiment(tmp), tmp / "out"
    with _scheduler(0) as (_, address):
        run = _Watched(["run", exp, "--out", out, "--scheduler", address, "--scheduler-timeout", "120", "-q"], tmp)
        if run.first("trials wait for a worker", 30) is None:
            run.stop()
            return Verdict("hang", "no notice within 30 s")
        worker = subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_worker", address, "--nthreads", "1",
                                   "--nworkers", "1", "--no-dashboard"], cwd=REPO, env=env(),
                                  stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
        try:
            r = run.result(180)
        finally:
            kill_group(worker)
            worker.wait()
    return judge(r, "valid", lambda: None if (out / "results.json").is_file() else "partial: no results.json")


def _goes_away(sig: int, after: str = "has no workers"):
    """The scheduler killed with ``sig`` once psu-opt says ``after``: one line, status 2, soon."""
    def fn(tmp: Path) -> Verdict:
        exp, out = _experiment(tmp), tmp / "out"
        with _scheduler(0) as (proc, address):
            run = _Watched(["run", exp, "--out", out, "--scheduler", address, "--scheduler-timeout", "120", "-q"],
                           tmp)
            if run.first(after, 30) is None:
                run.stop()
                return Verdict("hang", f"no {after!r} within 30 s")
            os.killpg(proc.pid, sig)
            t_kill = time.monotonic() - run.t0
            r = run.result(t_kill + 60)

        def check():
            if r.rc == 2 and r.seconds - t_kill > 40:
                return f"hang: {r.seconds - t_kill:.0f} s to see the scheduler gone"
            return _one_line(r) or _no_output(out)()
        return judge(r, "refused", check)
    return fn


def _goes_away_mid_run(tmp: Path) -> Verdict:
    """A scheduler with a worker killed while the trials run: one line, the finished trials kept in
    the stream, and the same run again (in process) resumes to all of them."""
    exp, out = _experiment(tmp, repetitions=20), tmp / "out"
    with _scheduler(1) as (proc, address):
        run = _Watched(["run", exp, "--out", out, "--scheduler", address, "-q"], tmp)
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and run.proc.poll() is None:  # until a trial of the 20 is done
            found = list((tmp / ".out.psu_opt_trials").glob("*.jsonl"))
            if found and found[0].read_text().count("\n"):
                break
            time.sleep(0.05)
        os.killpg(proc.pid, signal.SIGKILL)
        r = run.result(90)
    stream = list((tmp / ".out.psu_opt_trials").glob("*.jsonl"))
    kept = stream[0].read_text().count("\n") if stream else 0
    again = psu(["run", exp, "--out", out, "-q"], tmp, timeout=300) if r.rc == 2 else None

    def check():
        if r.rc == 2 and not kept:
            return "partial: the trials finished before the scheduler went are not in the stream"
        if again is not None and (again.rc != 0 or len(json.loads((out / "results.json").read_text())["trials"]) != 20):
            return f"partial: the run again did not resume to 20 trials (status {again.rc})"
        return _one_line(r)
    return judge(r, "refused", check)


def _with_workers(tmp: Path) -> Verdict:
    """A scheduler with a worker: the same trials as in process (times aside)."""
    exp = _experiment(tmp)
    with _scheduler(1) as (_, address):
        r = psu(["run", exp, "--out", tmp / "dask", "--scheduler", address, "-q"], tmp, timeout=180)
    local = psu(["run", exp, "--out", tmp / "local", "-q"], tmp, timeout=180)


    def check():
        if r.rc != 0 or local.rc != 0:
            return None
        a, b = (json.loads((tmp / d / "results.json").read_text())["trials"] for d in ("dask", "local"))
        key = lambda t: json.dumps(t["key"], sort_keys=True)  # noqa: E731
        if {key(t): without_timings(t) for t in a} != {key(t): without_timings(t) for t in b}:
            return "wrong_answer: the Dask trials differ from the in-process ones"
        return None
    return judge(r, "valid", check)


# ---- --scheduler-timeout values ----------------------------------------------------------------

TIMEOUTS = [("zero", "0"), ("negative", "-1"), ("nan", "nan"), ("inf", "inf"), ("minus_inf", "-inf"),
            ("overflow", "1e400"), ("underflow", "1e-400"), ("past_a_week", "604801"), ("word", "abc"),
            ("empty", ""), ("space", " "), ("underscore", "1_0"), ("arabic", "\u0663"), ("fullwidth", "\uff13"),
            ("digits5000", "9" * 5000), ("hex", "0x10"), ("unit", "3s"), ("comma", "3,5")]


def _bad_timeout(value: str):
    def fn(tmp: Path) -> Verdict:
        exp, out = _experiment(tmp), tmp / "out"
        r = psu(["run", exp, "--out", out, "--scheduler", "tcp://127.0.0.1:1", f"--scheduler-timeout={value}", "-q"],
                tmp, timeout=60)

        def check():
            if r.rc == 2 and "--scheduler-timeout: expected a number of seconds" not in r.stderr:
                return f"wrong_answer: not the timeout's refusal: {r.stderr.strip()[-200:]}"
            return _one_line(r) or _no_output(out)()
        return judge(r, "refused", check)
    return fn



def _refused_saying(r: Result, text: str, out: Path) -> Verdict:
    """``r`` judged a refusal whose line says ``text``, with nothing written at ``out``."""
    return judge(r, "refused", _both(lambda: None if r.rc != 2 or text in r.stderr
                                     else "wrong_answer: " + r.stderr.strip()[-160:], _no_output(out)))


def _timeout_alone(tmp: Path) -> Verdict:
    exp, out = _experiment(tmp), tmp / "out"
    r = psu(["run", exp, "--out", out, "--scheduler-timeout", "3", "-q"], tmp, timeout=60)
    return _refused_saying(r, "only with --scheduler", out)


def _timeout_with_workers(tmp: Path) -> Verdict:
    exp, out = _experiment(tmp), tmp / "out"
    r = psu(["run", exp, "--out", out, "--workers", "2", "--scheduler-timeout", "3", "-q"], tmp, timeout=60)
    return judge(r, "refused", _no_output(out))


# ---- scheduler addresses -----------------------------------------------------------------------

ADDRESSES = [("empty", ""), ("blank", "   "), ("scheme_only", "tcp://"), ("no_host", "tcp://:8786"),
             ("no_port", "tcp://127.0.0.1"), ("port_zero", "tcp://127.0.0.1:0"), ("port_65536", "tcp://127.0.0.1:65536"),
             ("port_99999", "tcp://127.0.0.1:99999"), ("port_digits50", "tcp://127.0.0.1:" + "9" * 50),
             ("ucx", "ucx://127.0.0.1:8786"), ("tls", "tls://127.0.0.1:8786"), ("inproc", "inproc://x/1/2"),
             ("http", "http://127.0.0.1:8786"), ("ws", "ws://127.0.0.1:8786"), ("path", "tcp://127.0.0.1:8786/x/y"),
             ("user", "tcp://user@127.0.0.1:8786"), ("space_inside", "tcp://127.0.0.1:1 2"),
             ("newline", "tcp://127.0.0.1:1\nx"), ("label64", f"tcp://{'a' * 64}.example:8786"),
             ("host300", f"tcp://{'a.' * 150}x:8786"), ("chars5000", "tcp://" + "a" * 5000 + ":1"),
             ("unicode_host", "tcp://\u00fcml\u00e4ut.example:8786"), ("fullwidth_port", "tcp://127.0.0.1:\uff18\uff17"),
             ("bad_ipv6", "tcp://[zz::1]:8786"), ("ipv6_refused", "tcp://[::1]:1"), ("refused", "tcp://127.0.0.1:1"),
             ("localhost_refused", "localhost:1"), ("no_such_name", "tcp://no-such-host.invalid:8786"),
             ("double_dot", "tcp://a..b:8786"), ("unroutable", "tcp://10.255.255.1:8786")]


def _bad_address(address: str):
    def fn(tmp: Path) -> Verdict:
        exp, out = _experiment(tmp), tmp / "out"
        r = psu(["run", exp, "--out", out, f"--scheduler={address}", "-q"], tmp, timeout=60)

        def check():
            if r.rc == 2 and r.seconds > 25:
                return f"hang: {r.seconds:.0f} s to refuse"
            return _one_line(r) or _no_output(out)()
        return judge(r, "refused", check)
    return fn


# ---- ports that answer, but not as Dask --------------------------------------------------------

def _silent(conn, stop):
    stop.wait(60)


def _close_now(conn, stop):
    conn.close()


def _sends(data: bytes, then_hold: bool = True):
    def behave(conn, stop):
        with contextlib.suppress(OSError):
            conn.sendall(data)
        if then_hold:
            stop.wait(60)
        conn.close()
    return behave


def _drip(conn, stop):
    """A byte a second of a plausible length prefix, forever."""
    for b in struct.pack("=Q", 64) + b"\x00" * 1000:
        if stop.wait(1.0):
            break
        with contextlib.suppress(OSError):
            conn.sendall(bytes([b]))


def _frames(payloads: list[bytes]) -> bytes:
    body = struct.pack("=Q", len(payloads)) + struct.pack(f"={len(payloads)}Q", *map(len, payloads)) + b"".join(payloads)
    return struct.pack("=Q", len(body)) + body


FAKES = [("silent", _silent), ("closes", _close_now), ("http", _sends(b"HTTP/1.1 400 Bad Request\r\n\r\n")),
         ("ssh", _sends(b"SSH-2.0-OpenSSH_9.6\r\n")), ("garbage", _sends(bytes(range(256)) * 4)),
         ("huge_length", _sends(struct.pack("=Q", 1 << 62))), ("short_length", _sends(struct.pack("=Q", 3))),
         ("frames_garbage", _sends(_frames([b"\xff" * 40]))), ("frames_not_a_dict", _sends(_frames([b"\x93\x01\x02\x03"]))),
         ("frame_lengths_lie", _sends(struct.pack("=Q", 24) + struct.pack("=QQ", 1, 1 << 40) + b"\x00" * 8)),
         ("frames_too_many", _sends(struct.pack("=Q", 16) + struct.pack("=QQ", 1 << 30, 0))), ("drip", _drip)]


@contextlib.contextmanager
def _fake(behave):
    server = socket.socket()
    server.bind(("127.0.0.1", 0))
    server.listen(8)
    server.settimeout(0.2)
    stop = threading.Event()

    def serve():
        while not stop.is_set():
            try:
                conn, _ = server.accept()
            except socket.timeout:
                continue
            except OSError:
                return
            threading.Thread(target=behave, args=(conn, stop), daemon=True).start()

    thread = threading.Thread(target=serve, daemon=True)
    thread.start()
    try:
        yield f"tcp://127.0.0.1:{server.getsockname()[1]}"
    finally:
        stop.set()
        server.close()
        thread.join(2)


def _not_dask(behave):
    def fn(tmp: Path) -> Verdict:
        exp, out = _experiment(tmp), tmp / "out"
        with _fake(behave) as address:
            r = psu(["run", exp, "--out", out, "--scheduler", address, "-q"], tmp, timeout=60)

        def check():
            if r.rc == 2 and r.seconds > 25:
                return f"hang: {r.seconds:.0f} s to refuse"
            return _one_line(r) or _no_output(out)()
        return judge(r, "refused", check)
    return fn


# ---- --workers ---------------------------------------------------------------------------------

WORKERS = [("digits41", "1" * 41, "refused"), ("digits5000", "9" * 5000, "refused"), ("arabic", "\u0662", "refused"),
           ("fullwidth", "\uff12", "refused"), ("underscore", "1_0", "refused"), ("zero", "0", "refused"),
           ("negative", "-1", "refused"), ("float", "2.0", "refused"), ("empty", "", "refused"),
           ("hex", "0x2", "refused"), ("exp", "1e1", "refused"), ("huge_fits", "99999999", "refused"),
           ("word", "two", "refused"), ("plus", "+2", "valid"), ("spaced", " 2 ", "valid"), ("two", "2", "valid"),
           ("one", "1", "valid")]


def _workers(value: str, expect: str):
    def fn(tmp: Path) -> Verdict:
        exp, out = _experiment(tmp), tmp / "out"
        r = psu(["run", exp, "--out", out, f"--workers={value}", "-q"], tmp, timeout=240)

        def check():
            if r.rc == 2 and (len(r.stderr) > 400 or r.stderr.strip().count("\n")):
                return f"wrong_answer: a refusal of {len(r.stderr)} characters in {r.stderr.count(chr(10))} lines"
            if r.rc == 0 and not (out / "results.json").is_file():
                return "partial: no results.json"
            return None if r.rc == 0 else _no_output(out)()
        return judge(r, expect, check)
    return fn


def _beyond_machine(tmp: Path) -> Verdict:
    exp, out = _experiment(tmp), tmp / "out"
    cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    r = psu(["run", exp, "--out", out, "--workers", str(8 * cpus + 1), "-q"], tmp, timeout=120)
    return _refused_saying(r, "--workers: at most", out)


def _workers_and_scheduler(tmp: Path) -> Verdict:
    exp, out = _experiment(tmp), tmp / "out"
    r = psu(["run", exp, "--out", out, "--workers", "2", "--scheduler", "tcp://127.0.0.1:1", "-q"], tmp, timeout=60)
    return judge(r, "refused", _no_output(out))


def cases() -> list[Case]:
    out = [
        Case(AREA, "no_workers_quiet_timeout_3", _no_workers(["-q"], "3", 3.0), "hang"),
        Case(AREA, "no_workers_with_bars_timeout_3", _no_workers([], "3", 3.0), "hang"),
        Case(AREA, "no_workers_verbose_timeout_3", _no_workers(["-v"], "3", 3.0), "hang"),
        Case(AREA, "no_workers_timeout_half_a_second", _no_workers(["-q"], "0.5", 0.5), "hang"),
        Case(AREA, "no_workers_timeout_spaced", _no_workers(["-q"], " 4 ", 4.0), "hang"),
        Case(AREA, "no_workers_default_timeout_still_waits", _no_workers(["-q"], None, None), "hang"),
        Case(AREA, "no_workers_a_week_still_waits", _no_workers(["-q"], "604800", None), "hang"),
        Case(AREA, "no_workers_then_a_worker_joins", _worker_joins, "hang"),
        Case(AREA, "with_a_worker_same_trials", _with_workers, "wrong_answer"),
        Case(AREA, "scheduler_killed_while_waiting", _goes_away(signal.SIGKILL), "hang"),
        Case(AREA, "scheduler_stopped_while_waiting", _goes_away(signal.SIGTERM), "hang"),
        Case(AREA, "scheduler_killed_mid_run", _goes_away_mid_run, "traceback"),
        Case(AREA, "timeout_without_scheduler", _timeout_alone, "wrong_answer"),
        Case(AREA, "timeout_with_workers", _timeout_with_workers, "wrong_answer"),
        Case(AREA, "workers_and_scheduler", _workers_and_scheduler, "wrong_answer"),
        Case(AREA, "workers_beyond_the_machine", _beyond_machine, "hang"),
    ]
    out += [Case(AREA, f"timeout_{label}", _bad_timeout(value), "traceback") for label, value in TIMEOUTS]
    out += [Case(AREA, f"address_{label}", _bad_address(value), "traceback") for label, value in ADDRESSES]
    out += [Case(AREA, f"not_dask_{label}", _not_dask(behave), "hang") for label, behave in FAKES]
    out += [Case(AREA, f"workers_{label}", _workers(value, expect), "traceback") for label, value, expect in WORKERS]
    return out
