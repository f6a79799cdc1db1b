"""The hostile-input campaign's framework: a case, how a run is judged, and the table of outcomes.

A case is a function ``fn(tmp: Path) -> Verdict`` that builds its files in a fresh folder ``tmp``,
runs psu-opt (as a user would: a subprocess, :func:`psu`), and judges what came back. Most cases
judge with :func:`judge`, which knows the generic failures; a case adds what only it can see (a
file that should not have changed, a number that should not be there).

Outcomes: ``refused`` (a clean refusal: status 2, one line on stderr, nothing written that should
not be) and ``valid`` (a run that did what it should) are the good ones; every other outcome is a
failure row of the issue's table (:data:`FAILURES`).
"""

from __future__ import annotations

import dataclasses
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterable, Sequence

#: The failure rows, in the issue's order.
FAILURES = ("security", "crash", "hang", "traceback", "data_loss", "wrong_answer", "refused_wrongly", "partial")
GOOD = ("refused", "valid")
OUTCOMES = GOOD + FAILURES


@dataclass(frozen=True)
class Result:
    """One psu-opt process: status (negative: killed by that signal), output, seconds, timed out."""

    rc: int
    stdout: str
    stderr: str
    seconds: float
    timed_out: bool = False


@dataclass(frozen=True)
class Verdict:
    outcome: str
    detail: str = ""

    def __post_init__(self):
        if self.outcome not in OUTCOMES:
            raise ValueError(f"unknown outcome {self.outcome!r}")


@dataclass(frozen=True)
class Case:
    """One hostile run: ``area`` (the surface), a unique ``name``, and the function that runs it."""

    area: str
    name: str
    fn: Callable[[Path], Verdict]
    #: The class of failure this case probes for (one of FAILURES), for the table's reader.
    probes: str = ""


REPO = Path(__file__).resolve().parents[2]


def env(**extra: str | None) -> dict[str, str]:
    """The environment of a psu-opt run: this one's, one BLAS thread, ``extra`` set (None: unset)."""
    e = dict(os.environ)
    e.setdefault("OPENBLAS_NUM_THREADS", "1")
    for k, v in extra.items():
        if v is None:
            e.pop(k, None)
        else:
            e[k] = v
    return e


def psu(args: Sequence[str], cwd: Path, timeout: float = 120.0, environ: dict[str, str] | None = None,
        stdin: str | None = None) -> Result:
    """``psu-opt ARGS`` in ``cwd`` (``python -m psu_opt``), killed with its process group after
    ``timeout`` seconds (then ``timed_out``)."""
    return command([sys.executable, "-m", "psu_opt", *map(str, args)], cwd, timeout, environ, stdin)


def command(argv: Sequence[str], cwd: Path, timeout: float = 120.0, environ: dict[str, str] | None = None,
            stdin: str | None = None) -> Result:
    t0 = time.monotonic()
    proc = subprocess.Popen(list(argv), cwd=cwd, env=environ or env(), stdin=subprocess.PIPE if stdin is not None
                            else subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    try:
        out, err = proc.communicate(stdin, timeout=timeout)
        return Result(proc.returncode, out, err, time.monotonic() - t0)
    except subprocess.TimeoutExpired:
        kill_group(proc)
        out, err = proc.communicate()
        return Result(proc.returncode, out, err, time.monotonic() - t0, timed_out=True)


def kill_group(proc: subprocess.Popen) -> None:
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass


def start(args: Sequence[str], cwd: Path, environ: dict[str, str] | None = None) -> subprocess.Popen:
    """A psu-opt process started in its own group (for concurrent and interrupted runs);
    finish it with :func:`finish`."""
    return subprocess.Popen([sys.executable, "-m", "psu_opt", *map(str, args)], cwd=cwd, env=environ or env(),
                            stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)


def finish(proc: subprocess.Popen, t0: float, timeout: float = 120.0) -> Result:
    try:
        out, err = proc.communicate(timeout=timeout)
        return Result(proc.returncode, out, err, time.monotonic() - t0)
    except subprocess.TimeoutExpired:
        kill_group(proc)
        out, err = proc.communicate()
        return Result(proc.returncode, out, err, time.monotonic() - t0, timed_out=True)


def generic(r: Result) -> Verdict | None:
    """The failures any run can show: a hang, a signal, a traceback; None where none shows."""
    if r.timed_out:
        return Verdict("hang", f"no end within {r.seconds:.0f} s")
    if r.rc < 0 or r.rc in (132, 134, 135, 136, 137, 139):
        return Verdict("crash", f"status {r.rc}")
    if "Traceback (most recent call last)" in r.stderr or "Traceback (most recent call last)" in r.stdout:
        return Verdict("traceback", r.stderr.strip().splitlines()[-1][:200] if r.stderr.strip() else "")
    return None


def clean_refusal(r: Result) -> bool:
    """Status 2 and one line on stderr (notices before it are allowed: the last line is the error)."""
    return r.rc == 2 and bool(r.stderr.strip())


def judge(r: Result, expect: str, check: Callable[[], str | None] | None = None) -> Verdict:
    """The verdict on a run that should end as ``expect`` (``refused``: status 2 in one line;
    ``valid``: status 0; ``either``: a clean refusal or a success). ``check`` (optional) returns
    ``"class: detail"`` for a failure only the case can see (a lost write, a wrong number), or None."""
    g = generic(r)
    if g is not None:
        return g
    if check is not None:
        problem = check()
        if problem:
            cls, _, detail = problem.partition(":")
            return Verdict(cls.strip(), detail.strip())
    last = r.stderr.strip().splitlines()[-1][:200] if r.stderr.strip() else ""
    if expect == "refused":
        if clean_refusal(r):
            return Verdict("refused", last)
        if r.rc == 0:
            return Verdict("wrong_answer", "accepted: " + (r.stdout.strip().splitlines() or [""])[-1][:160])
        return Verdict("wrong_answer", f"status {r.rc}: {last}")
    if expect == "valid":
        if r.rc == 0:
            return Verdict("valid")
        return Verdict("refused_wrongly", f"status {r.rc}: {last}")
    if expect == "either":
        if r.rc == 0:
            return Verdict("valid")
        if clean_refusal(r):
            return Verdict("refused", last)
        return Verdict("wrong_answer", f"status {r.rc}: {last}")
    raise ValueError(expect)


def example(tmp: Path, mechanism: str = "psu_s") -> Path:
    """``psu-opt example`` of ``mechanism`` copied into ``tmp/ex`` (config, poses, errors, targets)."""
    folder = tmp / "ex"
    r = psu(["example", folder, "--mechanism", mechanism], tmp)
    if r.rc != 0:
        raise RuntimeError(f"psu-opt example failed: {r.stderr}")
    return folder


def ensure(cases: Iterable[Case]) -> list[Case]:
    out = list(cases)
    names = [f"{c.area}/{c.name}" for c in out]
    dup = {n for n in names if names.count(n) > 1}
    if dup:
        raise ValueError(f"duplicate case names: {sorted(dup)[:5]}")
    return out


#: Station B of the two-station cases: the tracker across the machine, turned 150 deg about z.
STATION_B = {"rotation": [[-0.8660254037844387, -0.5, 0.0], [0.5, -0.8660254037844387, 0.0], [0.0, 0.0, 1.0]],
             "translation_mm": [2100.0, 1300.0, -180.0]}


def without_timings(x):
    """``x`` (parsed JSON) without its ``seconds`` entries, for comparing two runs' records."""
    if isinstance(x, dict):
        return {k: without_timings(v) for k, v in x.items() if k != "seconds"}
    if isinstance(x, list):
        return [without_timings(v) for v in x]
    return x
