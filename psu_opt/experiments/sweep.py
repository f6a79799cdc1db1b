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
  recommended for psu-opt's trials (see there).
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

import hashlib
import json
import logging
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

    def __post_init__(self):
        if isinstance(self.workers, bool) or not isinstance(self.workers, int) or self.workers < 1:
            raise OptionError(f"{{workers}}: expected a positive integer, got {self.workers!r}", ("workers",))
        if self.scheduler is not None and self.workers != 1:
            raise OptionError("{workers} and {scheduler}: give one of them", ("workers", "scheduler"))
        if isinstance(self.scheduler, str) or (self.scheduler is not None and not hasattr(self.scheduler, "submit")):
            scheduler_address(self.scheduler)  # a bad address is refused before any work

    def with_stream(self, stream: Path | None) -> "Engine":
        return Engine(self.workers, self.scheduler, stream, self.progress)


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
        yield from _dask(engine.scheduler, fn, todo)
    elif engine.workers == 1:
        for key, payload in todo:
            yield key, *_call(fn, payload)
    else:
        import multiprocessing

        with ProcessPoolExecutor(engine.workers, mp_context=multiprocessing.get_context("spawn")) as pool:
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
#: No Dask handshake is larger than this; a length beyond it is not Dask talking.
_MAX_HANDSHAKE_BYTES = 1 << 20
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
    try:
        with socket.create_connection((host, port), timeout=timeout) as sock:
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
        message = loads(frames, deserialize=False)
    except Exception:  # noqa: BLE001 - whatever the decoder makes of garbage
        raise _scheduler_error(f"{not_dask} (a first message that does not decode)") from None
    if not isinstance(message, dict) or "python" not in message:
        raise _scheduler_error(f"{not_dask} (its first message is not a handshake)")


def connect_scheduler(address: str, timeout: float | None = None):
    """A ``distributed.Client`` of the scheduler at ``address``, after :func:`probe_scheduler`;
    distributed's own connect is bounded from outside too. Each failure is one line."""
    try:
        from distributed import Client
    except ImportError:
        raise _scheduler_error("Dask distributed is not installed (pip install 'psu_opt[dask]')") from None
    timeout = SCHEDULER_TIMEOUT_S if timeout is None else timeout
    address = scheduler_address(address)[0]
    probe_scheduler(address, timeout)
    box: dict[str, Any] = {}

    def connect():
        try:
            box["client"] = Client(address, timeout=f"{timeout}s")
        except Exception as exc:  # noqa: BLE001 - reported below, in one line
            box["error"] = exc

    worker = threading.Thread(target=connect, name="psu-opt dask connect", daemon=True)
    worker.start()
    worker.join(timeout + _GUARD_MARGIN_S)
    if worker.is_alive():
        raise _scheduler_error(f"the Dask scheduler at {address} answered its handshake but did not "
                               f"finish connecting within {timeout + _GUARD_MARGIN_S:g} s")
    if "error" in box:
        exc = box["error"]
        raise _scheduler_error(f"cannot reach the Dask scheduler at {address} "
                               f"({' '.join(str(exc).split())[:160] or exc.__class__.__name__})")
    return box["client"]


def _dask(scheduler, fn: Callable, todo):
    from distributed import as_completed as dask_completed

    own = isinstance(scheduler, str)
    client = connect_scheduler(scheduler) if own else scheduler
    try:
        futures = {client.submit(_call, fn, payload, pure=False): key for key, payload in todo}
        for f in dask_completed(list(futures)):
            yield futures[f], *f.result()
    finally:
        if own:
            client.close()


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
