"""The compiled-code cache as an attacker or an accident leaves it (issue 36 item 1).

A library planted where others could write is never loaded (its constructor does not run); a
damaged, swapped or non-regular cache file never crashes or hangs a process and is built again; a
cached array that is not what was written is computed again; a compiler that never returns is
killed with its children; ``CC`` that cannot be read is one notice; the build folders of killed
processes are removed; the cache stays within its bound, removing only its own files.

The runs that could crash or hang are child processes (``python -c``) with a time limit. Where a
case needs a cache file's name or format, it is learnt from a file psu_opt wrote itself, and a
planted or damaged file is written in that format (an attacker can compute a header as well as
psu_opt can).
"""

from __future__ import annotations

import hashlib
import importlib
import io
import logging
import os
import re
import signal
import stat
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from psu_opt import compiled
from psu_opt.numerics import MapCache
from tests.test_compiled import needs_cc, same_doubles, small_function, vm

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(autouse=True)
def fresh_process(monkeypatch):
    """Each test as a fresh process: no notice given yet, no folder tidied, no compiler asked."""
    try:
        files = importlib.import_module("psu_opt.cache_files")
    except ImportError:
        files = None
    for module, name in ((files, "_NOTICES"), (files, "_TIDIED"), (compiled, "_IDENTITY"),
                         (compiled, "_TIMED_OUT"), (compiled, "_UNLOADABLE")):
        if module is not None and hasattr(module, name):
            monkeypatch.setattr(module, name, type(getattr(module, name))())
    monkeypatch.setenv("PSU_OPT_COMPILE", "1")
    monkeypatch.delenv("CC", raising=False)
    monkeypatch.delenv("PSU_OPT_COMPILE_TIMEOUT", raising=False)


def _inputs(n: int = 6):
    rng = np.random.default_rng(36)
    return rng.normal(size=(3, n)), rng.normal(size=(2, n))


def _same_as_vm(f, n: int = 6) -> bool:
    X, Y = _inputs(n)
    return all(same_doubles(a, b) for a, b in zip(vm(f, n, X, Y), MapCache()(f, n)(X, Y)))


def _warnings(caplog) -> list[str]:
    return [r.getMessage() for r in caplog.records if r.levelno >= logging.WARNING and r.name.startswith("psu_opt")]


def _own_library(cache_root: Path, f) -> Path:
    """``f``'s library as psu_opt caches it under ``cache_root`` (compiled now)."""
    old = os.environ.get("PSU_OPT_CACHE")
    os.environ["PSU_OPT_CACHE"] = str(cache_root)
    try:
        assert compiled.load(f) is not None
    finally:
        os.environ.pop("PSU_OPT_CACHE") if old is None else os.environ.__setitem__("PSU_OPT_CACHE", old)
    (lib,) = [p for p in (cache_root / "compiled").iterdir() if p.name.startswith(f.name() + "-")]
    return lib


def _as_cached(template: bytes, name: str, payload: bytes) -> bytes:
    """``payload`` in the format of the cache file ``template``: behind a header line like its own
    (magic, name, length, SHA-256) where it has one, else as it is."""
    if template.startswith(b"\x7fELF") or template.startswith(b"PK"):
        return payload
    magic = template.split(b" ", 1)[0]
    digest = hashlib.sha256(payload).hexdigest().encode()
    return b"%s %s %d %s\n" % (magic, name.encode(), len(payload), digest) + payload


def _payload(data: bytes) -> bytes:
    return data if data.startswith((b"\x7fELF", b"PK")) else data[data.index(b"\n") + 1:]


def _replace(path: Path, data: bytes) -> None:
    """``data`` at ``path`` through a new file (a process that mapped the old one keeps it whole)."""
    tmp = path.with_name(".test-" + path.name)
    tmp.write_bytes(data)
    os.replace(tmp, path)


CHILD = textwrap.dedent("""
    import logging, sys
    logging.basicConfig(level=logging.WARNING, format="NOTICE %(name)s %(message)s")
    import numpy as np
    from tests.test_compiled import same_doubles, small_function, vm
    from psu_opt.numerics import MapCache
    f = small_function(float(sys.argv[1]))
    rng = np.random.default_rng(36)
    X, Y = rng.normal(size=(3, 6)), rng.normal(size=(2, 6))
    got = MapCache()(f, 6)(X, Y)
    print("SAME" if all(same_doubles(a, b) for a, b in zip(vm(f, 6, X, Y), got)) else "DIFFERENT")
""")


def _child(tag: float, timeout: float = 90.0, **env: str) -> subprocess.CompletedProcess:
    """CHILD (``small_function(tag)`` through MapCache, compared with the VM) in a process of its own."""
    e = {**os.environ, "PSU_OPT_COMPILE": "1", **env}
    return subprocess.run([sys.executable, "-c", CHILD, str(tag)], cwd=ROOT, env=e, capture_output=True, text=True,
                          timeout=timeout)


def _evil_library(tmp_path: Path, marker: Path) -> bytes:
    src = tmp_path / "planted.c"
    src.write_text('#include <stdio.h>\n__attribute__((constructor)) static void planted(void) {\n'
                   f'  FILE *f = fopen("{marker}", "w"); if (f) {{ fputs("ran", f); fclose(f); }}\n}}\n')
    out = tmp_path / "planted.so"
    subprocess.run([compiled.find_compiler()[0], "-shared", "-fPIC", "-o", str(out), str(src)], check=True)
    return out.read_bytes()


# ---- (a) a planted library ------------------------------------------------------------------------

def _untrusted(kind: str, tmp_path: Path) -> Path:
    """A cache root whose ``compiled`` folder others could change, as ``kind`` says."""
    shared = tmp_path / "shared"
    folder = shared / "compiled"
    folder.mkdir(parents=True, mode=0o700)
    if kind == "folder 0777":
        folder.chmod(0o777)
    elif kind == "folder 0775":
        folder.chmod(0o775)
    elif kind == "root 0777":
        shared.chmod(0o777)
    elif kind == "another owner":
        if os.geteuid() != 0:
            pytest.skip("only root can give a folder to another user")
        os.chown(folder, 12345, 12345)
    elif kind == "link to a 0777 folder":
        folder.chmod(0o777)
        (tmp_path / "link").symlink_to(shared)
        return tmp_path / "link"
    return shared


@needs_cc
@pytest.mark.parametrize("kind", ["folder 0777", "folder 0775", "root 0777", "another owner", "link to a 0777 folder"])
def test_a_library_planted_where_others_can_write_is_never_loaded(kind, tmp_path, monkeypatch, caplog):
    f = small_function(21.0)
    own = _own_library(tmp_path / "mine", f)  # the name and format psu_opt would load
    marker = tmp_path / "constructor_ran"
    evil = _evil_library(tmp_path, marker)
    root = _untrusted(kind, tmp_path)
    planted = root / "compiled" / own.name
    planted.write_bytes(_as_cached(own.read_bytes(), own.name, evil))
    monkeypatch.setenv("PSU_OPT_CACHE", str(root))
    with caplog.at_level("INFO"):
        same = _same_as_vm(f)
        loaded = compiled.load(f), compiled.external(f), compiled.cached(f)
    assert not marker.exists(), "the planted library's constructor ran"
    assert same and loaded == (None, None, None)
    assert planted.read_bytes().endswith(evil)  # nothing of someone else's folder touched
    notices = _warnings(caplog)
    assert len(notices) == 1 and "not used" in notices[0], notices


@needs_cc
@pytest.mark.parametrize("kind", ["mode 0666", "mode 0646", "another owner"])
def test_a_library_file_others_could_write_is_not_loaded_even_in_a_private_folder(kind, tmp_path):
    """The folder is the user's, but the file in it is not: someone else could have written it,
    header and all. It is built again and replaced, never loaded."""
    f = small_function(20.0)
    own = _own_library(tmp_path / "mine", f)
    marker = tmp_path / "constructor_ran"
    evil = _evil_library(tmp_path, marker)
    _replace(own, _as_cached(own.read_bytes(), own.name, evil))
    if kind == "another owner":
        if os.geteuid() != 0:
            pytest.skip("only root can give a file to another user")
        os.chown(own, 12345, 12345)
    else:
        own.chmod(int(kind.split()[1], 8))
    r = _child(20.0, PSU_OPT_CACHE=str(tmp_path / "mine"))  # a process that has loaded nothing yet
    assert not marker.exists(), "the planted library's constructor ran"
    assert r.returncode == 0 and r.stdout.split() == ["SAME"], r.stderr[-800:]
    assert not own.read_bytes().endswith(evil)  # replaced by psu_opt's own build
    st = own.stat()
    assert st.st_uid == os.geteuid() and not st.st_mode & 0o022


# ---- (b) a damaged or swapped library ---------------------------------------------------------------

def _truncated(data: bytes, other: bytes) -> bytes:
    return data[:len(data) // 2]


def _text_flipped(data: bytes, other: bytes) -> bytes:
    """Every bit of 256 bytes of the library's code (from 4 kB into the ELF image) flipped."""
    start = data.index(b"\x7fELF") + 0x1000
    return data[:start] + bytes(b ^ 0xFF for b in data[start:start + 256]) + data[start + 256:]


def _swapped(data: bytes, other: bytes) -> bytes:
    return other  # another Function's library (same inputs and outputs, another constant)


def _swapped_behind_a_header_naming_this_one(data: bytes, other: bytes) -> bytes:
    """Another Function's library whose file says it is this one's (its header rewritten)."""
    name = data.split(b" ", 2)[1].decode() if not data.startswith(b"\x7fELF") else ""
    return _as_cached(data, name, _payload(other))


@needs_cc
@pytest.mark.parametrize("damage", [_truncated, _text_flipped, _swapped, _swapped_behind_a_header_naming_this_one],
                         ids=["truncated", "flipped", "swapped", "swapped with its header rewritten"])
def test_a_damaged_or_swapped_library_never_crashes_and_is_rebuilt(damage, tmp_path, monkeypatch):
    f_lib = _own_library(tmp_path / "c", small_function(22.0))
    other = _own_library(tmp_path / "o", small_function(23.0)).read_bytes()
    bad = damage(f_lib.read_bytes(), other)
    _replace(f_lib, bad)
    r = _child(22.0, PSU_OPT_CACHE=str(tmp_path / "c"))
    assert r.returncode == 0 and r.stdout.split() == ["SAME"], (r.returncode, r.stdout, r.stderr[-800:])
    assert f_lib.read_bytes() != bad  # built again
    r = _child(22.0, PSU_OPT_CACHE=str(tmp_path / "c"))
    assert r.returncode == 0 and r.stdout.split() == ["SAME"]


# ---- (c) a FIFO in place of a cache file --------------------------------------------------------------

@needs_cc
def test_a_fifo_in_place_of_a_cached_library_does_not_hang(tmp_path):
    lib = _own_library(tmp_path / "c", small_function(24.0))
    lib.unlink()
    os.mkfifo(lib)
    try:
        r = _child(24.0, timeout=60, PSU_OPT_CACHE=str(tmp_path / "c"))
    except subprocess.TimeoutExpired:
        pytest.fail("a FIFO in the cache hangs the process")
    assert r.returncode == 0 and r.stdout.split() == ["SAME"], r.stderr[-800:]
    assert stat.S_ISREG(os.lstat(lib).st_mode)  # replaced by the library built again


GRID_CHILD = textwrap.dedent("""
    import hashlib
    import numpy as np
    from psu_opt.config import load_config
    from psu_opt.mechanisms.psu_s.kinematics import PsuSKinematics
    from tests.conftest import PAPER_CONFIG
    cfg = load_config(PAPER_CONFIG)
    tree, R = PsuSKinematics(cfg.geometry, cfg.workspace.bounds_rad(2.0))._seed_grid
    print(hashlib.sha256(np.ascontiguousarray(tree.data).tobytes() + np.ascontiguousarray(R).tobytes()).hexdigest())
""")


def _grid(config):
    from psu_opt.mechanisms.psu_s.kinematics import PsuSKinematics

    tree, R = PsuSKinematics(config.geometry, config.workspace.bounds_rad(2.0))._seed_grid
    return np.asarray(tree.data), R


def _grid_file(tmp_path: Path, monkeypatch):
    """The paper's seed grid computed with a cache at ``tmp_path/c``, and its cache file."""
    from psu_opt.config import load_config
    from tests.conftest import PAPER_CONFIG

    monkeypatch.setenv("PSU_OPT_CACHE", str(tmp_path / "c"))
    cfg = load_config(PAPER_CONFIG)
    d, R = _grid(cfg)
    (path,) = [p for p in (tmp_path / "c" / "seed_grid_psu_s").iterdir() if not p.name.startswith(".")]
    return cfg, d, R, path


def test_a_fifo_in_place_of_a_seed_grid_file_does_not_hang(tmp_path, monkeypatch):
    cfg, d, R, path = _grid_file(tmp_path, monkeypatch)
    path.unlink()
    os.mkfifo(path)
    try:
        r = subprocess.run([sys.executable, "-c", GRID_CHILD], cwd=ROOT, capture_output=True, text=True, timeout=60,
                           env={**os.environ, "PSU_OPT_CACHE": str(tmp_path / "c")})
    except subprocess.TimeoutExpired:
        pytest.fail("a FIFO in the cache hangs the process")
    want = hashlib.sha256(np.ascontiguousarray(d).tobytes() + np.ascontiguousarray(R).tobytes()).hexdigest()
    assert r.returncode == 0 and r.stdout.split() == [want], r.stderr[-800:]


# ---- (d) cached arrays that are not what was written ---------------------------------------------------

@pytest.mark.parametrize("bad", ["fewer d rows", "nan in R", "d of 2 columns", "R float32", "no R"])
def test_cached_arrays_of_the_wrong_shape_or_not_finite_are_computed_again(bad, tmp_path, monkeypatch):
    cfg, d, R, path = _grid_file(tmp_path, monkeypatch)
    arrays = {"d": d.copy(), "R": R.copy()}
    if bad == "fewer d rows":
        arrays["d"] = d[:-7]
    elif bad == "nan in R":
        arrays["R"][5, 1, 2] = np.nan
    elif bad == "d of 2 columns":
        arrays["d"] = d[:, :2].copy()
    elif bad == "R float32":
        arrays["R"] = R.astype(np.float32)
    else:
        del arrays["R"]
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    template = path.read_bytes()
    _replace(path, _as_cached(template, path.name, buffer.getvalue()))
    d2, R2 = _grid(cfg)
    assert same_doubles(d, d2) and same_doubles(R, R2)
    # ...and replaced by the arrays computed again.
    with np.load(io.BytesIO(_payload(path.read_bytes()))) as stored:
        assert same_doubles(stored["d"], d) and same_doubles(stored["R"], R)


# ---- (e) a compiler that never returns -----------------------------------------------------------------

def _gone(pid: int, within_s: float = 10.0) -> bool:
    """Whether process ``pid`` has ended (gone, or a zombie waiting for its reaper) within ``within_s``."""
    deadline = time.monotonic() + within_s
    while True:
        try:
            state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
        except (FileNotFoundError, ProcessLookupError, IndexError):
            return True
        if state in ("Z", "X"):
            return True
        if time.monotonic() > deadline:
            return False
        time.sleep(0.05)


def _stop(pid: int) -> None:
    try:
        os.kill(pid, signal.SIGKILL)
    except ProcessLookupError:
        pass


@needs_cc
def test_a_compiler_that_never_returns_is_killed_with_its_children(tmp_path):
    child_pid = tmp_path / "child.pid"
    cc = tmp_path / "hanging-cc"
    cc.write_text(f"#!/bin/sh\nsleep 300 &\necho $! > {child_pid}\nwait\n")
    cc.chmod(0o755)
    try:
        r = _child(25.0, timeout=40, CC=str(cc), PSU_OPT_COMPILE_TIMEOUT="1", PSU_OPT_CACHE=str(tmp_path / "c"))
    except subprocess.TimeoutExpired:
        r = None
    pid = int(child_pid.read_text()) if child_pid.exists() else None
    try:
        assert r is not None, "the run waited for the compiler"
        assert r.returncode == 0 and r.stdout.split() == ["SAME"], r.stderr[-800:]
        notices = [line for line in r.stderr.splitlines() if line.startswith("NOTICE ")]
        assert len(notices) == 1 and "1 s" in notices[0], r.stderr[-800:]
        assert pid is not None and _gone(pid), "the compiler's child was left running"
    finally:
        if pid is not None:
            _stop(pid)


# ---- (f) CC that cannot be read --------------------------------------------------------------------------

@pytest.mark.parametrize("cc", ['gcc "-O2', "cc 'unbalanced", 'cc \\'])
def test_cc_with_an_unbalanced_quote_is_one_notice(cc, tmp_path, monkeypatch, caplog):
    monkeypatch.setenv("CC", cc)
    monkeypatch.setenv("PSU_OPT_CACHE", str(tmp_path / "c"))
    f = small_function(26.0)
    with caplog.at_level("INFO"):
        assert compiled.load(f) is None
        assert compiled.external(f) is None
        assert _same_as_vm(f)
    notices = _warnings(caplog)
    assert len(notices) == 1 and "CC=" in notices[0], notices


# ---- (g) build folders of killed processes -----------------------------------------------------------------

@needs_cc
def test_the_build_folder_of_a_killed_process_is_removed_and_a_live_ones_kept(tmp_path, monkeypatch):
    pids = tmp_path / "compiler.pids"
    cc = tmp_path / "slow-cc"
    cc.write_text(f'#!/bin/sh\ncase "$1" in --version) echo "slow-cc 1.0"; exit 0;; esac\necho $$ >> {pids}\n'
                  "exec sleep 300\n")
    cc.chmod(0o755)
    folder = tmp_path / "c" / "compiled"
    env = {**os.environ, "PSU_OPT_COMPILE": "1", "PSU_OPT_CACHE": str(tmp_path / "c"), "CC": str(cc),
           "PSU_OPT_COMPILE_TIMEOUT": "300"}
    runs = [subprocess.Popen([sys.executable, "-c", CHILD, str(tag)], cwd=ROOT, env=env, stdout=subprocess.DEVNULL,
                             stderr=subprocess.DEVNULL) for tag in (27.0, 28.0)]
    try:
        deadline = time.monotonic() + 60
        while not (pids.exists() and len(pids.read_text().split()) == 2):  # both compiling
            assert time.monotonic() < deadline and all(p.poll() is None for p in runs), "no compilation started"
            time.sleep(0.05)
        builds = sorted(p.name for p in folder.iterdir() if p.name.startswith(".build-"))
        assert len(builds) == 2
        runs[0].send_signal(signal.SIGKILL)  # killed while it compiles: its build folder stays behind
        runs[0].wait()
        killed = [b for b in builds if f"-{runs[0].pid}-" in b or b.endswith(f"-{runs[0].pid}")]
        monkeypatch.setenv("PSU_OPT_CACHE", str(tmp_path / "c"))
        assert compiled.load(small_function(29.0)) is not None  # the next process to use the folder
        left = sorted(p.name for p in folder.iterdir() if p.name.startswith(".build-"))
        assert len(left) == 1 and killed and left[0] not in killed, (builds, left)
    finally:
        for p in runs:
            p.kill()
            p.wait()
        for pid in (pids.read_text().split() if pids.exists() else []):
            _stop(int(pid))


# ---- (h) the bound --------------------------------------------------------------------------------------------

@needs_cc
def test_the_cache_bound_removes_the_least_recently_used_own_files_only(tmp_path, monkeypatch):
    from psu_opt import cache_files

    monkeypatch.setenv("PSU_OPT_CACHE", str(tmp_path / "c"))
    folder = tmp_path / "c" / "compiled"
    fs = [small_function(30.0 + k) for k in range(4)]

    def own() -> set[Path]:
        return {p for p in folder.iterdir() if re.fullmatch(r"probe-[0-9a-f]{32}\.lib", p.name)}

    libs = []
    for k, f in enumerate(fs[:3]):
        assert compiled.load(f) is not None
        (lib,) = own() - set(libs)
        libs.append(lib)
        os.utime(lib, (1e9 + k * 1000, 1e9 + k * 1000))  # used in that order, long ago
    # Foreign files, older and larger than psu_opt's: never removed.
    foreign = [folder / "notes.txt", folder / "probe-mine.lib", tmp_path / "c" / "big.lib", folder / "probe.so"]
    for p in foreign:
        p.write_bytes(b"x" * 300_000)
        os.utime(p, (1e8, 1e8))
    monkeypatch.setattr(cache_files, "CACHE_MAX_BYTES", sum(p.stat().st_size for p in libs) + 2000)
    monkeypatch.setattr(cache_files, "_TIDIED", set())
    assert compiled.cached(fs[0]) is not None  # the oldest, used again now
    assert compiled.load(fs[3]) is not None  # one more: over the bound
    (new,) = own() - set(libs)
    assert not libs[1].exists(), "the least recently used library was kept"
    assert libs[0].exists() and libs[2].exists() and new.exists()
    assert all(p.exists() and p.stat().st_size == 300_000 for p in foreign)
