"""One code path for independent trials: in process, on a process pool, or on Dask distributed.

- **Trials** are (key, payload) pairs. A key is a tuple of (name, value) coordinates; the trial's
  seed comes from the study seed and the key alone (:func:`trial_seed`), so results do not depend
  on the worker count, the backend or the order trials finish in.
- **Streaming and resume.** Each finished trial is appended to a JSON-lines file as it arrives
  (flushed and synced). A sweep run again with the same stream file skips every trial whose key is
  already there, so a study stopped part-way resumes without redoing what it finished; a torn last
  line (a kill mid-write) is ignored.
- **Threads.** Every trial runs with BLAS limited to one thread (threadpoolctl), in every backend.
- **Progress.** A tqdm bar with the time to finish, unless progress is off.

The trial function must be a module-level function (picklable) of one payload, returning a
JSON-serialisable dict.
"""

from __future__ import annotations

import hashlib
import json
import os
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterable

from psu_opt.exceptions import InputError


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
            raise InputError(f"--workers: expected a positive integer, got {self.workers!r}")
        if self.scheduler is not None and self.workers != 1:
            raise InputError("--workers and --scheduler: give one of them")

    def with_stream(self, stream: Path | None) -> "Engine":
        return Engine(self.workers, self.scheduler, stream, self.progress)


def _call(fn: Callable, payload) -> dict:
    from threadpoolctl import threadpool_limits

    with threadpool_limits(1):
        return fn(payload)


def read_stream(path: Path | None) -> dict[str, dict]:
    """{key text: record} of the trials a stream file holds (a torn last line is skipped)."""
    if path is None or not path.exists():
        return {}
    done = {}
    for line in path.read_text().splitlines():
        try:
            item = json.loads(line)
        except json.JSONDecodeError:
            continue
        if isinstance(item, dict) and "key" in item and "record" in item:
            done[json.dumps(item["key"], sort_keys=True)] = item["record"]
    return done


def _drop_torn_tail(path: Path) -> None:
    """Cut a last line that a kill left without its newline, so that the next record starts a line."""
    if not path.exists():
        return
    data = path.read_bytes()
    if data and not data.endswith(b"\n"):
        with open(path, "r+b") as f:
            f.truncate(data.rfind(b"\n") + 1)


class _Stream:
    def __init__(self, path: Path | None):
        self.file = None
        if path is not None:
            path.parent.mkdir(parents=True, exist_ok=True)
            _drop_torn_tail(path)
            self.file = open(path, "a")

    def add(self, key: tuple, record: dict) -> None:
        if self.file is None:
            return
        self.file.write(json.dumps({"key": _plain_key(key), "record": record}) + "\n")
        self.file.flush()
        os.fsync(self.file.fileno())

    def close(self) -> None:
        if self.file is not None:
            self.file.close()


def _completed(engine: Engine, fn: Callable, todo: list[tuple[tuple, Any]]) -> Iterable[tuple[tuple, dict]]:
    """(key, record) as trials finish, on the engine's backend."""
    if engine.scheduler is not None:
        yield from _dask(engine.scheduler, fn, todo)
    elif engine.workers == 1:
        for key, payload in todo:
            yield key, _call(fn, payload)
    else:
        import multiprocessing

        with ProcessPoolExecutor(engine.workers, mp_context=multiprocessing.get_context("spawn")) as pool:
            futures = {pool.submit(_call, fn, payload): key for key, payload in todo}
            for f in as_completed(futures):
                yield futures[f], f.result()


def _dask(scheduler, fn: Callable, todo):
    try:
        from distributed import Client, as_completed as dask_completed
    except ImportError:
        raise InputError("--scheduler: Dask distributed is not installed (pip install 'psu_opt[dask]')") from None
    client = scheduler if isinstance(scheduler, Client) else None
    own = client is None
    if own:
        try:
            client = Client(scheduler, timeout="20s")
        except (OSError, TimeoutError, ValueError) as exc:
            raise InputError(f"--scheduler: cannot reach the Dask scheduler at {scheduler} "
                             f"({' '.join(str(exc).split())[:160]})") from None
    try:
        futures = {client.submit(_call, fn, payload, pure=False): key for key, payload in todo}
        for f in dask_completed(list(futures)):
            yield futures[f], f.result()
    finally:
        if own:
            client.close()


def run_trials(engine: Engine, fn: Callable, trials: list[tuple[tuple, Any]], desc: str = "trials") -> dict[str, dict]:
    """Run every trial not already in the engine's stream; {key text: record} for all of them."""
    keys = [key_text(k) for k, _ in trials]
    if len(set(keys)) != len(keys):
        raise ValueError("run_trials: two trials share a key")
    done = {k: v for k, v in read_stream(engine.stream).items() if k in set(keys)}
    todo = [(k, p) for (k, p), text in zip(trials, keys) if text not in done]
    bar = None
    if engine.progress and todo:
        from tqdm import tqdm

        bar = tqdm(total=len(trials), initial=len(trials) - len(todo), desc=desc, leave=False)
    stream = _Stream(engine.stream)
    try:
        for key, record in _completed(engine, fn, todo):
            done[key_text(key)] = record
            stream.add(key, record)
            if bar is not None:
                bar.update(1)
    finally:
        stream.close()
        if bar is not None:
            bar.close()
    return {k: done[k] for k in keys}
