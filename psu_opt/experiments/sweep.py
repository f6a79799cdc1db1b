"""One code path for independent trials: in process, on a process pool, or on Dask distributed.

- **Trials** are (key, payload) pairs. A key is a tuple of (name, value) coordinates; the trial's
  seed comes from the study seed and the key alone (:func:`trial_seed`), so results do not depend
  on the worker count, the backend or the order trials finish in.
- **Streaming and resume.** Each finished trial is appended to a JSON-lines file as it arrives
  (flushed and synced), with a SHA-256 checksum of its key and record. A sweep run again with the
  same stream file skips every trial whose key is there with a record that passes its checksum,
  so a study stopped part-way resumes without redoing what it finished. A torn last line (a kill
  mid-write) is dropped; any other line that is not such a record (garbage, another shape, an
  edit, a record from before checksums) is dropped with a warning and its trial is redone.
- **Dask.** A scheduler address is ``tcp://host:port`` (or ``host:port``); it is probed with
  bounded waits and bounded reads before distributed's client connects, so a port that never
  answers, or answers with something else than Dask, is one line within seconds. Trials are
  submitted in the dispatch order below with Dask's default priority, which runs them first in,
  first out. The workers' configuration is theirs; :data:`DASK_WORKER_CONFIG` is the one
  recommended for psu-opt's trials (see there). While trials wait, the scheduler's workers are
  counted every :data:`WORKER_POLL_S` seconds: a scheduler without a worker (or one that stops
  answering) is a notice at once, and the run stops after ``scheduler_timeout`` seconds of it
  (:data:`SCHEDULER_WAIT_S` by default); a worker that joins meanwhile ends the wait. A scheduler
  lost mid-run, or a trial that keeps killing its workers, is one line; the finished trials are
  in the stream, so the same run again resumes after them.
- **Threads.** Every trial runs with BLAS limited to one thread (threadpoolctl), in every backend.
- **Progress.** A tqdm bar with the time to finish, unless progress is off.
- **Dispatch order.** A trial function may carry a ``cost(payload) -> float`` attribute, an
  estimate of a trial's run time: trials are then handed out longest first (ties in the given
  order), so that no long trial starts last while the other workers have nothing left to do.
  Without it, trials go out in the given order. The order changes nothing in the records, nor in
  the order :func:`run_trials` returns them in (the given order).
- **Worker start-up.** Local workers start by spawn (a forkserver with the trial module preloaded
  was tried: no shorter start-up in wall time on two cores, see benchmarks/bench_sweep.py).
- **Timings.** Each finished trial is logged at DEBUG level on this module's logger with an
  ``extra`` attribute ``sweep_trial`` ({key, pid, start, end, cpu, thread_cpu}: wall-clock start
  and end, ``time.time()``, the process CPU seconds of the trial and those of the thread it ran
  on), and each run with ``sweep_run``
  ({backend, workers, trials, start, end}); benchmarks/bench_sweep.py reads them.

The trial function must be a module-level function (picklable) of one payload, returning a
JSON-serialisable dict.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import logging
import math
import os
import re
import socket
import struct
import threading
import time
from collections import Counter
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterable

from psu_opt.exceptions import InputError, OptionError

log = logging.getLogger(__name__)


def trial_seed(seed: int, key: tuple) -> int:
    """A 63-bit seed from the study seed and a trial's coordinates (stable across runs and machines)."""
    digest = hashlib.sha256(json.dumps([seed, _plain_key(key)], sort_keys=True).encode()).digest()
    return int.from_bytes(digest[:8], "little") >> 1


def _plain_key(key: tuple) -> list:
    return [[str(k), v] for k, v in key]


def key_text(key: tuple) -> str:
    """The canonical text of a key, as the stream file stores it."""
    return json.dumps(_plain_key(key), sort_keys=True)


@dataclass(frozen=True)
class Engine:
    """Where trials run: ``workers`` local processes (1: in this process), or a Dask scheduler
    (an address, or a ``distributed.Client``); ``stream`` is the JSON-lines file of finished trials."""

    workers: int = 1
    scheduler: Any = None
    stream: Path | None = None
    progress: bool = True
    #: Seconds the trials wait on a scheduler without a worker (or that does not answer) before the
    #: run stops (checked by :func:`scheduler_wait`).
    scheduler_timeout: float = 300.0

    def __post_init__(self):
        if isinstance(self.workers, bool) or not isinstance(self.workers, int) or self.workers < 1:
            shown = repr(self.workers)
            shown = shown if len(shown) <= 40 else f"a number of {len(shown.lstrip('-'))} digits"
            raise OptionError(f"{{workers}}: expected a positive integer, got {shown}", ("workers",))
        if self.workers > max_workers():
            raise OptionError(f"{{workers}}: at most {max_workers()} local processes on this machine "
                              f"({MAX_WORKERS_PER_CPU} per CPU, {_cpus()} CPUs), got {self.workers}", ("workers",))
        if self.scheduler is not None and self.workers != 1:
            raise OptionError("{workers} and {scheduler}: give one of them", ("workers", "scheduler"))
        if isinstance(self.scheduler, str) or (self.scheduler is not None and not hasattr(self.scheduler, "submit")):
            scheduler_address(self.scheduler)  # a bad address is refused before any work
        scheduler_wait(self.scheduler_timeout)

    def with_stream(self, stream: Path | None) -> "Engine":
        return dataclasses.replace(self, stream=stream)


#: The most local worker processes per CPU of the machine: each is a Python with NumPy and CasADi
#: loaded (about 150 MB), and more than a few per CPU only share the same CPUs.
MAX_WORKERS_PER_CPU = 8


def _cpus() -> int:
    """The CPUs this process may run on."""
    try:
        return len(os.sched_getaffinity(0)) or 1
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def max_workers() -> int:
    """The most ``workers`` an :class:`Engine` takes on this machine."""
    return MAX_WORKERS_PER_CPU * _cpus()


def _call(fn: Callable, payload) -> tuple[dict, dict]:
    """(record, timing) of one trial, with BLAS limited to one thread."""
    from threadpoolctl import threadpool_limits

    start, cpu, thread = time.time(), time.process_time(), time.thread_time()
    with threadpool_limits(1):
        record = fn(payload)
    return record, {"pid": os.getpid(), "start": start, "end": time.time(), "cpu": time.process_time() - cpu,
                    "thread_cpu": time.thread_time() - thread}


def _checksum(plain_key: list, record: dict) -> str:
    """SHA-256 of a trial's key and record, over their canonical JSON."""
    text = json.dumps([plain_key, record], sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


def _canonical(record: dict) -> dict:
    """``record`` as it reads back from JSON (tuples as lists, keys as text), so that a fresh
    record and a resumed one are the same data and checksum the same."""
    return json.loads(json.dumps(record))


#: Why a stream line was not trusted, as the warning says it.
_UNTRUSTED = {
    "garbage": "are not readable JSON records (garbage bytes or a damaged file)",
    "shape": "are not of the shape psu-opt writes ({key, record, sha256})",
    "checksum": "fail their checksum (edited or corrupted)",
    "unverified": "carry no checksum (written by a psu-opt from before checksums), so cannot be verified",
}


def _verified(raw: bytes) -> tuple[str, dict] | str:
    """(key text, record) of a stream line that passes its checksum, or why it does not."""
    try:
        item = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, ValueError, RecursionError):
        return "garbage"
    if not isinstance(item, dict):
        return "shape"
    if set(item) == {"key", "record"}:
        return "unverified"
    if set(item) != {"key", "record", "sha256"} or not isinstance(item["record"], dict) \
            or not isinstance(item["key"], list) or not isinstance(item["sha256"], str):
        return "shape"
    try:
        ok = _checksum(item["key"], item["record"]) == item["sha256"]
    except (TypeError, ValueError, RecursionError):
        return "shape"
    if not ok:
        return "checksum"
    return json.dumps(item["key"], sort_keys=True), item["record"]


def _scan_stream(path: Path) -> tuple[dict[str, dict], list[bytes], Counter, bool]:
    """(verified records by key text, their lines, untrusted lines by reason, whether a torn
    last line was there) of a stream file."""
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        return {}, [], Counter(), False
    except OSError as exc:
        raise InputError(f"{path}: cannot read the trials stream ({exc.strerror})") from None
    lines = data.split(b"\n")
    torn = bool(lines[-1].strip())  # no newline after it: a kill mid-write
    done, kept, bad = {}, [], Counter()
    for raw in lines[:-1]:
        if not raw.strip():
            continue
        found = _verified(raw)
        if isinstance(found, str):
            bad[found] += 1
        else:
            done[found[0]] = found[1]
            kept.append(raw)
    return done, kept, bad, torn


def read_stream(path: Path | None) -> dict[str, dict]:
    """{key text: record} of the trials a stream file holds that pass their checksum (a torn last
    line, garbage and records that fail the checksum are left out)."""
    if path is None:
        return {}
    return _scan_stream(path)[0]


def _warn_untrusted(path: Path, bad: Counter) -> None:
    for reason, n in bad.items():
        log.warning("%s: %d line(s) %s; their trials are redone", path, n, _UNTRUSTED[reason])


class _Stream:
    """The stream file, opened for appending; lines that are not verified records (and a torn
    last line) are dropped first, by an atomic rewrite, so that the next read is clean."""

    def __init__(self, path: Path | None, kept: list[bytes] | None = None):
        self.file = None
        if path is None:
            return
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            if kept is not None:
                tmp = stream_temporary(path)
                tmp.write_bytes(b"".join(line + b"\n" for line in kept))
                os.replace(tmp, path)
            self.file = open(path, "a", encoding="utf-8")
        except OSError as exc:
            raise InputError(f"{path}: cannot write the trials stream ({exc.strerror})") from None
        self.path = path

    def add(self, key: tuple, record: dict) -> None:
        if self.file is None:
            return
        plain = _plain_key(key)
        line = json.dumps({"key": plain, "record": record, "sha256": _checksum(plain, record)})
        try:
            self.file.write(line + "\n")
            self.file.flush()
            os.fsync(self.file.fileno())
        except OSError as exc:
            raise InputError(f"{self.path}: cannot write the trials stream ({exc.strerror})") from None

    def close(self) -> None:
        if self.file is not None:
            self.file.close()


def stream_temporary(path: Path) -> Path:
    """The temporary file a stream is rewritten through (one of the stream's own files)."""
    return path.with_name(path.name + ".tmp")


def _dispatch_order(fn: Callable, todo: list[tuple[tuple, Any]]) -> list[tuple[tuple, Any]]:
    """``todo`` longest first by ``fn.cost(payload)`` (a stable sort), or as given without it."""
    cost = getattr(fn, "cost", None)
    if cost is None:
        return todo
    costs = [float(cost(payload)) for _, payload in todo]
    return [todo[i] for i in sorted(range(len(todo)), key=lambda i: -costs[i])]


def _completed(engine: Engine, fn: Callable, todo: list[tuple[tuple, Any]]) -> Iterable[tuple[tuple, dict, dict]]:
    """(key, record, timing) as trials finish, on the engine's backend."""
    if engine.scheduler is not None:
        yield from _dask(engine.scheduler, fn, todo, engine.scheduler_timeout)
    elif engine.workers == 1:
        for key, payload in todo:
            yield key, *_call(fn, payload)
    else:
        import multiprocessing

        # No more processes than trials: a process started for no trial only costs its start-up.
        with ProcessPoolExecutor(min(engine.workers, max(len(todo), 1)),
                                 mp_context=multiprocessing.get_context("spawn")) as pool:
            futures = {pool.submit(_call, fn, payload): key for key, payload in todo}
            for f in as_completed(futures):
                yield futures[f], *f.result()


#: The Dask configuration recommended for the workers that run psu-opt's trials; neither key changes
#: a result. ``distributed.worker.profile.enabled`` off: Dask's statistical profiler samples the
#: running trial's stack every 10 ms from a thread of its own, CPU beside the trial's.
#: ``MALLOC_TRIM_THRESHOLD_`` unset: a nanny starts its worker with glibc's trim threshold at 64 KiB,
#: which hands freed memory back to the system at once, and the trials' allocations then pay for it
#: again in system CPU (benchmarks/bench_sweep.py measures both). Set it before a LocalCluster starts
#: (``dask.config.set(DASK_WORKER_CONFIG)``), or for ``dask worker`` in a Dask YAML config file
#: (docs/interfaces.md, "Dask workers"); an environment variable cannot unset the trim threshold.
DASK_WORKER_CONFIG = {"distributed.worker.profile.enabled": False,
                      "distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None}

#: Seconds each step of reaching a Dask scheduler may take: the probe's connect and its read of
#: the scheduler's handshake, then distributed's own connect (guarded from outside as well).
SCHEDULER_TIMEOUT_S = 8.0
#: How much longer than its own timeout distributed's connect is given before it is abandoned.
_GUARD_MARGIN_S = 2.0
#: Seconds trials wait on a scheduler that has no worker, or that does not answer, before the run
#: stops (``scheduler_timeout``, :class:`Engine`'s default; ``run --scheduler-timeout``), and the
#: most that may be asked (a week).
SCHEDULER_WAIT_S = Engine.scheduler_timeout
MAX_SCHEDULER_WAIT_S = 7 * 86400.0
#: How often the workers are counted while trials wait, and how long one count may take.
WORKER_POLL_S = 1.0
_COUNT_TIMEOUT_S = 5.0
#: No Dask handshake is larger than this; a length beyond it is not Dask talking.
_MAX_HANDSHAKE_BYTES = 1 << 20
_SECONDS_TEXT = re.compile(r"\s*[+]?([0-9]+\.?[0-9]*|\.[0-9]+)([eE][+-]?[0-9]{1,4})?\s*", re.ASCII)
_HOST_PORT = re.compile(r"^(\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9_.-]+):([0-9]{1,5})/?$")


def _scheduler_error(text: str) -> OptionError:
    """A refused ``scheduler`` (an address): ``text`` says why."""
    return OptionError("{scheduler}: " + text, ("scheduler",))


def scheduler_address(text: str) -> tuple[str, str, int]:
    """(tcp:// address, host, port) of a ``scheduler`` value; anything else is one line."""
    if not isinstance(text, str) or not text.strip():
        raise _scheduler_error(f"expected an address tcp://host:port, got {text!r}")
    scheme, sep, rest = text.strip().partition("://")
    if not sep:
        scheme, rest = "tcp", text.strip()
    if scheme.lower() != "tcp":
        raise _scheduler_error(f"{text[:80]!r}: psu-opt run reaches a Dask scheduler over tcp:// only "
                               f"(tcp://host:port or host:port), not {scheme[:20]}://")
    m = _HOST_PORT.match(rest)
    if not m or not 1 <= int(m.group(2)) <= 65535:
        raise _scheduler_error(f"{text[:80]!r}: expected tcp://host:port with a port from 1 to 65535")
    host = m.group(1).strip("[]")
    if not m.group(1).startswith("[") and (len(host) > 253 or any(not 1 <= len(label) <= 63 for label in host.rstrip(".").split("."))):
        raise _scheduler_error(f"{text[:80]!r}: {host[:40]!r}{'...' if len(host) > 40 else ''} is no host name "
                               "(labels of 1 to 63 characters between dots, 253 in all)")
    return f"tcp://{m.group(1)}:{int(m.group(2))}", host, int(m.group(2))


def _recv(sock: socket.socket, n: int, deadline: float, address: str) -> bytes:
    buf = b""
    while len(buf) < n:
        left = deadline - time.monotonic()
        if left <= 0:
            raise socket.timeout
        sock.settimeout(left)
        chunk = sock.recv(min(n - len(buf), 65536))
        if not chunk:
            raise _scheduler_error(f"{address} closed the connection without a Dask handshake; "
                                   "is it a Dask scheduler?")
        buf += chunk
    return buf


def _resolved(host: str, port: int, timeout: float, address: str) -> list:
    """``getaddrinfo``'s answers for (host, port), waited for at most ``timeout``
    seconds (the resolver's own wait is not bounded); one line if there is none."""
    box: dict[str, Any] = {}

    def resolve():
        try:
            box["found"] = socket.getaddrinfo(host, port, 0, socket.SOCK_STREAM)
        except (OSError, UnicodeError) as exc:  # no such name; a name the IDNA codec refuses
            box["error"] = exc

    worker = threading.Thread(target=resolve, name="psu-opt dask resolve", daemon=True)
    worker.start()
    worker.join(timeout)
    if worker.is_alive():
        raise _scheduler_error(f"cannot reach the Dask scheduler at {address} (its host name was not resolved "
                               f"within {timeout:g} s)")
    if "error" in box or not box.get("found"):
        exc = box.get("error")
        why = getattr(exc, "strerror", None) or (" ".join(str(exc).split())[:80] if exc else "no address")
        raise _scheduler_error(f"cannot reach the Dask scheduler at {address} ({why})")
    return box["found"]


def _connected(found: list, deadline: float, timeout: float, address: str) -> socket.socket:
    """A socket connected to the first of ``found`` (getaddrinfo's answers) that takes the
    connection before ``deadline`` (as socket.create_connection tries them); one line if none does."""
    why = "no address"
    for family, kind, proto, _, where in found:
        sock = None
        try:
            sock = socket.socket(family, kind, proto)
            sock.settimeout(max(deadline - time.monotonic(), 0.01))
            sock.connect(where)
            return sock
        except socket.timeout:
            why = f"no answer to a connection within {timeout:g} s"
        except OSError as exc:
            why = exc.strerror or exc.__class__.__name__
        if sock is not None:
            sock.close()
        if time.monotonic() >= deadline:
            break
    raise _scheduler_error(f"cannot reach the Dask scheduler at {address} ({why})")


def probe_scheduler(address: str, timeout: float | None = None) -> None:
    """Connect to a Dask scheduler and read its handshake, every wait bounded by ``timeout``
    seconds and every length checked before anything is allocated; one line if it is not there,
    does not answer, or answers with anything but Dask's handshake.

    (distributed itself waits for the handshake without a timeout, and allocates whatever length
    the first eight bytes it reads claim.)"""
    timeout = SCHEDULER_TIMEOUT_S if timeout is None else timeout
    address, host, port = scheduler_address(address)
    deadline = time.monotonic() + timeout
    not_dask = f"{address} answers, but not as a Dask scheduler does"
    sock = _connected(_resolved(host, port, timeout, address), deadline, timeout, address)
    try:
        with sock:
            (total,) = struct.unpack("=Q", _recv(sock, 8, deadline, address))
            if not 16 <= total <= _MAX_HANDSHAKE_BYTES:
                raise _scheduler_error(f"{not_dask} (a first message of {total} bytes)")
            body = _recv(sock, total, deadline, address)
    except socket.timeout:
        raise _scheduler_error(f"{address} accepts connections but sent no Dask handshake within "
                               f"{timeout:g} s; is it a Dask scheduler?") from None
    except OSError as exc:
        raise _scheduler_error(f"cannot reach the Dask scheduler at {address} "
                               f"({exc.strerror or exc.__class__.__name__})") from None
    (n_frames,) = struct.unpack_from("=Q", body)
    if not 1 <= n_frames <= 64 or 8 * (1 + n_frames) > total:
        raise _scheduler_error(f"{not_dask} ({n_frames} frames in its first message)")
    lengths = struct.unpack_from(f"={n_frames}Q", body, 8)
    if 8 * (1 + n_frames) + sum(lengths) != total:
        raise _scheduler_error(f"{not_dask} (frame lengths that do not add up)")
    try:
        from distributed.protocol import loads

        frames, at = [], 8 * (1 + n_frames)
        for length in lengths:
            frames.append(body[at:at + length])
            at += length
        with quiet_distributed():  # its decoder logs what it cannot decode, with a traceback
            message = loads(frames, deserialize=False)
    except Exception:  # noqa: BLE001 - whatever the decoder makes of garbage
        raise _scheduler_error(f"{not_dask} (a first message that does not decode)") from None
    if not isinstance(message, dict) or "python" not in message:
        raise _scheduler_error(f"{not_dask} (its first message is not a handshake)")


def connect_scheduler(address: str, timeout: float | None = None, wait_s: float | None = None):
    """A ``distributed.Client`` of the scheduler at ``address``, after :func:`probe_scheduler`;
    distributed's own connect is bounded from outside too. Each failure is one line. A scheduler
    without a worker is a notice (its trials will wait up to ``wait_s`` seconds for one,
    :func:`scheduler_wait`)."""
    try:
        from distributed import Client
    except ImportError:
        raise _scheduler_error("Dask distributed is not installed (pip install 'psu_opt[dask]')") from None
    timeout = SCHEDULER_TIMEOUT_S if timeout is None else timeout
    address = scheduler_address(address)[0]
    wait_s = scheduler_wait(wait_s)
    probe_scheduler(address, timeout)
    box: dict[str, Any] = {}

    def connect():
        try:
            box["client"] = Client(address, timeout=f"{timeout}s")
        except Exception as exc:  # noqa: BLE001 - reported below, in one line
            box["error"] = exc

    worker = threading.Thread(target=connect, name="psu-opt dask connect", daemon=True)
    with quiet_distributed():
        worker.start()
        worker.join(timeout + _GUARD_MARGIN_S)
    if worker.is_alive():
        raise _scheduler_error(f"the Dask scheduler at {address} answered its handshake but did not "
                               f"finish connecting within {timeout + _GUARD_MARGIN_S:g} s")
    if "error" in box:
        exc = box["error"]
        raise _scheduler_error(f"cannot reach the Dask scheduler at {address} "
                               f"({' '.join(str(exc).split())[:160] or exc.__class__.__name__})")
    if _worker_count(box["client"]) == 0:
        log.warning("the Dask scheduler at %s has no workers yet: its trials will wait for one to join (at most "
                    "%g s, then the run stops)", address, wait_s)
    return box["client"]


def scheduler_wait(value: Any) -> float:
    """``scheduler_timeout`` as seconds: a finite number above 0 and at most MAX_SCHEDULER_WAIT_S,
    given as a number or as its text (the command line's); None: SCHEDULER_WAIT_S. Anything else
    is one line."""
    if value is None:
        return SCHEDULER_WAIT_S
    ok = isinstance(value, (int, float, str)) and not isinstance(value, bool)
    if isinstance(value, str):  # a plain decimal number: not float()'s other digits, underscores or words
        ok = _SECONDS_TEXT.fullmatch(value) is not None
    if ok:
        try:
            seconds = float(value)
        except (OverflowError, ValueError):  # an int past the largest double; text that is no number
            ok = False
    if not ok or not math.isfinite(seconds) or not 0 < seconds <= MAX_SCHEDULER_WAIT_S:
        shown = repr(value) if len(repr(value)) <= 40 else f"{repr(value)[:40]}... ({len(repr(value))} characters)"
        raise OptionError(f"{{scheduler_timeout}}: expected a number of seconds above 0 and at most "
                          f"{MAX_SCHEDULER_WAIT_S:g} (a week), got {shown}", ("scheduler_timeout",))
    return seconds


def _worker_count(client) -> int | None:
    """How many workers the scheduler of ``client`` has; None where it does not answer in time."""
    try:
        return len(client.nthreads(callback_timeout=_COUNT_TIMEOUT_S))
    except Exception:  # noqa: BLE001 - a timeout, a lost connection: no answer
        return None


class _Workers:
    """The scheduler's workers, counted while trials wait: a notice when it has none (or does not
    answer), and one line once that has lasted ``wait_s`` seconds; a worker that joins ends the wait."""

    def __init__(self, client, wait_s: float, total: int):
        self.client, self.wait_s, self.total = client, wait_s, total
        self.address = str(getattr(getattr(client, "scheduler", None), "address", None) or "the scheduler")
        self.since: float | None = None  # when the scheduler was first seen without a worker
        self.why = ""

    def check(self, finished: int) -> None:
        n = _worker_count(self.client)
        if n:
            if self.since is not None:
                log.info("the Dask scheduler at %s has %d worker(s) now; the trials run", self.address, n)
            self.since = None
            return
        why = "does not answer" if n is None else "has no workers"
        now = time.monotonic()
        if self.since is None or why != self.why:
            self.since = self.since if self.since is not None else now
            self.why = why
            log.warning("the Dask scheduler at %s %s: %d of %d trials wait for a worker to join (at most %g s, "
                        "then the run stops)", self.address, why, self.total - finished, self.total, self.wait_s)
        elif now - self.since >= self.wait_s:
            raise OptionError(f"{{scheduler}}: the Dask scheduler at {self.address} {why}: no worker ran the "
                              f"trials for {self.wait_s:g} s ({{scheduler_timeout}}); {finished} of {self.total} "
                              "trials finished, and a run again with the same output resumes after them",
                              ("scheduler", "scheduler_timeout"))


def _lost(address: str, finished: int, total: int, why: str) -> OptionError:
    return _scheduler_error(f"{why} (the Dask scheduler at {address}); {finished} of {total} trials finished, "
                            "and a run again with the same output resumes after them")


def _dask(scheduler, fn: Callable, todo, wait_s: float | None = None):
    """(key, record, timing) as the trials finish on a Dask scheduler (an address or a client),
    the workers watched while they wait (:class:`_Workers`)."""
    own = isinstance(scheduler, str)
    client = connect_scheduler(scheduler, wait_s=wait_s) if own else scheduler
    try:
        yield from _watched(client, fn, todo, wait_s)
    finally:
        if own:
            with quiet_distributed():
                client.close()


#: The loggers held back while psu-opt talks to a Dask scheduler: distributed's and those of what it
#: runs on. They log a lost scheduler, a handshake that does not decode or a closed connection on
#: their own (lines and tracebacks of their own, before the run's); the run says each in one line.
QUIET_LOGGERS = ("distributed", "tornado", "asyncio")


@contextlib.contextmanager
def quiet_distributed():
    """The loggers of QUIET_LOGGERS (and every child already made, which may carry a level of its
    own) above CRITICAL for the block, as they were after it. distributed is imported first: its
    import sets its loggers' levels."""
    with contextlib.suppress(ImportError):
        import distributed  # noqa: F401
    names = set(QUIET_LOGGERS) | {name for name in list(logging.root.manager.loggerDict)
                                  if name.split(".")[0] in QUIET_LOGGERS}
    loggers = [logging.getLogger(name) for name in sorted(names)]
    before = [logger.level for logger in loggers]
    for logger in loggers:
        logger.setLevel(logging.CRITICAL + 1)
    try:
        yield
    finally:
        for logger, level in zip(loggers, before):
            logger.setLevel(level)


def _watched(client, fn: Callable, todo, wait_s: float | None):
    from concurrent.futures import CancelledError

    from distributed import KilledWorker, wait

    with quiet_distributed():
        futures = {client.submit(_call, fn, payload, pure=False): key for key, payload in todo}
        workers = _Workers(client, scheduler_wait(wait_s), len(futures))
        pending, finished = set(futures), 0
        if pending:
            workers.check(finished)
        while pending:
            try:
                done, pending = wait(pending, timeout=WORKER_POLL_S, return_when="FIRST_COMPLETED")
            except TimeoutError:
                workers.check(finished)
                continue
            except CancelledError:
                raise _lost(workers.address, finished, len(futures), "the connection to the scheduler was lost") from None
            for f in done:
                if f.cancelled():
                    raise _lost(workers.address, finished, len(futures), "the connection to the scheduler was lost")
                try:
                    record, timing = f.result()
                except KilledWorker as exc:
                    raise _lost(workers.address, finished, len(futures),
                                f"a trial ended every Dask worker that ran it ({exc.__class__.__name__})") from None
                except CancelledError:
                    raise _lost(workers.address, finished, len(futures), "the connection to the scheduler was lost") from None
                finished += 1
                yield futures[f], record, timing


def run_trials(engine: Engine, fn: Callable, trials: list[tuple[tuple, Any]], desc: str = "trials") -> dict[str, dict]:
    """Run every trial not already in the engine's stream; {key text: record} for all of them."""
    keys = [key_text(k) for k, _ in trials]
    if len(set(keys)) != len(keys):
        raise ValueError("run_trials: two trials share a key")
    done, kept, bad, torn = ({}, [], Counter(), False) if engine.stream is None else _scan_stream(engine.stream)
    _warn_untrusted(engine.stream, bad)
    done = {k: v for k, v in done.items() if k in set(keys)}
    todo = _dispatch_order(fn, [(k, p) for (k, p), text in zip(trials, keys) if text not in done])
    bar = None
    if engine.progress and todo:
        from tqdm import tqdm

        bar = tqdm(total=len(trials), initial=len(trials) - len(todo), desc=desc, leave=False)
    stream = _Stream(engine.stream, kept if bad or torn else None)
    backend = "dask" if engine.scheduler is not None else "in process" if engine.workers == 1 else "processes"
    start = time.time()
    try:
        for key, record, timing in _completed(engine, fn, todo):
            record = _canonical(record)
            done[key_text(key)] = record
            stream.add(key, record)
            log.debug("trial %s: %.3f s", key_text(key), timing["end"] - timing["start"],
                      extra={"sweep_trial": {"key": key_text(key), **timing}})
            if bar is not None:
                bar.update(1)
    finally:
        stream.close()
        if bar is not None:
            bar.close()
    log.debug("%d trials on %s: %.3f s", len(todo), backend, time.time() - start,
              extra={"sweep_run": {"backend": backend, "workers": engine.workers, "trials": len(todo),
                                   "start": start, "end": time.time()}})
    return {k: done[k] for k in keys}
