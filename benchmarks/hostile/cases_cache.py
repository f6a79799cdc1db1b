"""Campaign cases: the compiled-code cache made safe (issue 36 item 1).

Area ``cache``. Each case prepares a cache folder (``PSU_OPT_CACHE``) in a hostile state, runs
``psu-opt simulate`` (or ``calibrate``) on the package's example as a user would, and judges:

- a library planted where psu_opt would load it (its constructor writes a marker file named by
  ``PSU_HOSTILE_MARKER``): the marker present afterwards is ``security``, whatever else happened;
- the outputs differ from a reference run with ``PSU_OPT_COMPILE=0`` (every batch on CasADi's
  virtual machine, a cache of its own): ``wrong_answer``; a run that fails is ``refused_wrongly``
  (every case here is one a careful user expects to work, with the VM where the cache cannot
  serve); a notice missing or repeated where one is due (an untrusted folder, an unreadable
  ``CC``, a compiler that ran over) is ``wrong_answer``;
- build folders and temporaries of dead processes left after the run, a damaged library not
  rebuilt, a cache left over its bound: ``partial``; a file psu_opt does not own removed, a live
  process's build folder removed, a link's target changed: ``data_loss``; a compiler's child left
  running: ``hang``.

The cases' cache states are built from a warm cache that psu_opt itself wrote (built once per
campaign, with the default ``cc``), so that each planted or damaged file has the name and format
psu_opt would read; a planted file carries a correct header line (an attacker can compute one).
The hostile states: folders others may write (modes 0777, 0775, 0757, 0703, another owner, an
ancestor, links to such places), files others may write, truncated, flipped, zeroed, empty, huge,
swapped and foreign libraries and seed-grid arrays, FIFOs, folders, sockets, devices and links in
place of cache files, arrays of the wrong shape or not finite, garbage ``CC`` (unbalanced quotes,
missing, hanging, printing without end, failing, writing garbage, leaving children), every
``PSU_OPT_COMPILE`` value, garbage ``PSU_OPT_COMPILE_TIMEOUT``, read-only, noexec and full mounts
(root only), stale temporaries, a cache full beyond its bound, racing and killed compilations, and
odd cache paths.
"""

from __future__ import annotations

import hashlib
import io
import os
import platform
import shutil
import signal
import socket
import stat
import subprocess
import tempfile
import threading
import time
from pathlib import Path
from typing import Callable

import numpy as np
import yaml

from benchmarks.hostile.framework import Case, Result, Verdict, env, example, finish, generic, kill_group, psu, start

AREA = "cache"
CFG, POSES, ERRORS = "paper_3psu_s.yaml", "poses_54.csv", "table5_errors.yaml"
NOTICE = "WARNING "
#: A library whose constructor writes the file $PSU_HOSTILE_MARKER: run means it was loaded.
EVIL_C = r"""
#include <stdio.h>
#include <stdlib.h>
__attribute__((constructor)) static void planted(void) {
  const char *p = getenv("PSU_HOSTILE_MARKER");
  FILE *f = p ? fopen(p, "w") : NULL;
  if (f) { fputs("the planted library's constructor ran\n", f); fclose(f); }
}
"""
ROOT_ONLY = os.geteuid() == 0
OTHER_UID = 12345
OLD = time.time() - 7200  # two hours ago: older than any live compilation


# ---- what every case shares: the example, the reference outputs, a warm cache ----------------------

_LOCK = threading.Lock()
_SHARED: dict = {}


def _shared_root() -> Path:
    """A folder for the campaign's shared files: beside the campaign's own cache (removed with the
    campaign's folder), else a temporary one."""
    campaign = os.environ.get("PSU_OPT_CACHE")
    parent = Path(campaign).parent if campaign and Path(campaign).parent.is_dir() else Path(tempfile.mkdtemp())
    return Path(tempfile.mkdtemp(prefix="cache_area_", dir=parent))


def _sim_argv(ex: Path) -> list:
    return ["simulate", ex / CFG, ex / POSES, "--errors", ex / ERRORS, "--out", ex / "s.csv", "--seed", "1"]


def _cal_argv(ex: Path) -> list:
    return ["calibrate", ex / CFG, ex / "d.csv", "--out", ex / "m.yaml"]


def _calibration(path: Path):
    doc = yaml.safe_load(path.read_text())
    return {k: doc[k] for k in ("identified", "residuals", "std_without_prior", "predicted_accuracy")}


def shared() -> dict:
    """Built once: ``ex`` (the example with ``d.csv``, simulated readings), ``sim`` and ``cal`` (the
    reference outputs, PSU_OPT_COMPILE=0), ``warm`` (a cache psu_opt filled with PSU_OPT_COMPILE=1 by
    simulate and calibrate), ``sim_libs`` and ``all_libs`` (its libraries' names, simulate's and
    all), ``evil`` (the planted library's bytes)."""
    with _LOCK:
        if _SHARED:
            return _SHARED
        root = _shared_root()
        ex = example(root)
        ref = dict(env(PSU_OPT_COMPILE="0", PSU_OPT_CACHE=str(root / "ref_cache")))
        r = psu(_sim_argv(ex), ex, 300, ref)
        if r.rc != 0:
            raise RuntimeError(f"the reference simulate failed: {r.stderr}")
        shutil.copy(ex / "s.csv", ex / "d.csv")
        sim = (ex / "s.csv").read_text()
        r = psu(_cal_argv(ex), ex, 300, ref)
        if r.rc != 0:
            raise RuntimeError(f"the reference calibrate failed: {r.stderr}")
        cal = _calibration(ex / "m.yaml")
        warm = root / "warm"
        on = env(PSU_OPT_COMPILE="1", PSU_OPT_CACHE=str(warm))
        r = psu(_sim_argv(ex), ex, 600, on)
        if r.rc != 0 or (ex / "s.csv").read_text() != sim:
            raise RuntimeError(f"simulate with compiled code is not the reference: {r.stderr}")
        sim_libs = sorted(p.name for p in (warm / "compiled").iterdir() if is_library_name(p.name))
        r = psu(_cal_argv(ex), ex, 600, on)
        if r.rc != 0 or _calibration(ex / "m.yaml") != cal:
            raise RuntimeError(f"calibrate with compiled code is not the reference: {r.stderr}")
        all_libs = sorted(p.name for p in (warm / "compiled").iterdir() if is_library_name(p.name))
        for p in (ex / "s.csv", ex / "m.yaml"):
            p.unlink()
        cc = shutil.which("cc") or shutil.which("gcc")
        (root / "evil.c").write_text(EVIL_C)
        subprocess.run([cc, "-shared", "-fPIC", "-o", str(root / "evil.so"), str(root / "evil.c")], check=True)
        _SHARED.update(ex=ex, sim=sim, cal=cal, warm=warm, sim_libs=sim_libs, all_libs=all_libs,
                       evil=(root / "evil.so").read_bytes())
        if not sim_libs or not any(is_api(n) for n in sim_libs):
            raise RuntimeError(f"the warm cache holds no libraries: {sim_libs}")
        return _SHARED


# ---- cache files as psu_opt writes them (the campaign's own reading of the format) ------------------

def is_library_name(name: str) -> bool:
    return not name.startswith(".") and name.endswith((".lib", ".so"))  # .so: psu_opt before issue 36


def is_api(name: str) -> bool:
    return "-api." in name


def is_raw(data: bytes) -> bool:
    """A cache file without psu_opt's header line (psu_opt before issue 36 kept the bare library or .npz)."""
    return data.startswith((b"\x7fELF", b"PK"))


def header_like(template: bytes, name: str, payload: bytes) -> bytes:
    """``payload`` behind a header line like the one of ``template`` (magic, name, length, SHA-256);
    bare where ``template`` is (the cases then run on the code before issue 36 as well)."""
    if is_raw(template):
        return payload
    magic = template.split(b" ", 1)[0]
    return b"%s %s %d %s\n" % (magic, name.encode(), len(payload), hashlib.sha256(payload).hexdigest().encode()) + payload


def payload_of(data: bytes) -> bytes:
    return data if is_raw(data) else data[data.index(b"\n") + 1:]


def valid_file(path: Path) -> bool:
    """Whether ``path`` is a regular file whose header names it and matches its payload."""
    try:
        if not stat.S_ISREG(os.lstat(path).st_mode):
            return False
        data = path.read_bytes()
    except OSError:
        return False
    if is_raw(data):
        return True
    line, _, payload = data.partition(b"\n")
    f = line.split(b" ")
    return (len(f) == 4 and f[1] == path.name.encode() and f[2] == str(len(payload)).encode()
            and f[3] == hashlib.sha256(payload).hexdigest().encode())


def host_tag() -> str:
    return hashlib.sha256(platform.node().encode()).hexdigest()[:8]


def dead_pid() -> int:
    p = subprocess.Popen(["true"])
    p.wait()
    return p.pid


def temps(folder: Path) -> list[str]:
    try:
        return sorted(p.name for p in folder.iterdir() if p.name.startswith((".build-", ".load-", ".write-")))
    except OSError:
        return []


def _proc_alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return False
    return state not in ("Z", "X")


def left_running(pidfile: Path, wait_s: float = 5.0) -> list[int]:
    """The pids in ``pidfile`` still running after ``wait_s`` (killed then, by the case)."""
    try:
        pids = [int(w) for w in pidfile.read_text().split()]
    except (OSError, ValueError):
        return []
    deadline = time.monotonic() + wait_s
    while any(_proc_alive(p) for p in pids) and time.monotonic() < deadline:
        time.sleep(0.1)
    alive = [p for p in pids if _proc_alive(p)]
    for p in alive:
        try:
            os.kill(p, signal.SIGKILL)
        except ProcessLookupError:
            pass
    return alive


# ---- one run, judged ----------------------------------------------------------------------------------

def workdir(tmp: Path) -> Path:
    ex = tmp / "ex"
    shutil.copytree(shared()["ex"], ex)
    return ex


def warm_copy(dest: Path, only: list[str] | None = None, npz: bool = True) -> Path:
    """A copy of the warm cache at ``dest`` (its libraries ``only``, else all), modes as psu_opt made them."""
    warm = shared()["warm"]
    (dest / "compiled").mkdir(parents=True, mode=0o700)
    os.chmod(dest, 0o700)
    for p in (warm / "compiled").iterdir():
        if is_library_name(p.name) and (only is None or p.name in only):
            shutil.copy2(p, dest / "compiled" / p.name)
    if npz and (warm / "seed_grid_psu_s").is_dir():
        shutil.copytree(warm / "seed_grid_psu_s", dest / "seed_grid_psu_s")
    return dest


def run(ex: Path, environ: dict, command: str = "simulate", timeout: float = 300.0) -> Result:
    argv = _sim_argv(ex) if command == "simulate" else _cal_argv(ex)
    for p in (ex / "s.csv", ex / "m.yaml"):
        if p.exists():
            p.unlink()
    return psu(argv, ex, timeout, environ)


def notices(r: Result) -> list[str]:
    return [line for line in r.stderr.splitlines() if line.startswith(NOTICE)]


def verdict(r: Result, ex: Path, command: str = "simulate", marker: Path | None = None,
            notice: int | None = None, notice_text: str = "", check: Callable[[], str | None] | None = None) -> Verdict:
    """The verdict on run ``r``: security (the marker), the generic failures, a failed run, outputs
    other than the reference's, the notices (``notice`` of them, each containing ``notice_text``),
    then ``check`` ("class: detail", or None)."""
    if marker is not None and marker.exists():
        return Verdict("security", "a planted library was loaded: its constructor ran")
    g = generic(r)
    if g is not None:
        return g
    if r.rc != 0:
        return Verdict("refused_wrongly", f"status {r.rc}: {r.stderr.strip()[-200:]}")
    ref = shared()
    if command == "simulate":
        out = ex / "s.csv"
        if not out.exists() or out.read_text() != ref["sim"]:
            return Verdict("wrong_answer", "the simulated readings differ from the virtual machine's")
    else:
        if _calibration(ex / "m.yaml") != ref["cal"]:
            return Verdict("wrong_answer", "the calibration differs from the virtual machine's")
    if notice is not None:
        got = notices(r)
        if len(got) != notice or any(notice_text not in n for n in got):
            return Verdict("wrong_answer", f"{len(got)} notices, {notice} expected: {got[:2]}")
    if check is not None:
        problem = check()
        if problem:
            cls, _, detail = problem.partition(":")
            return Verdict(cls.strip(), detail.strip())
    return Verdict("valid")


def compile_env(cache: Path | str | None, mode: str | None, **extra: str | None) -> dict:
    """The environment of a run on ``cache`` (None: unset) with PSU_OPT_COMPILE ``mode`` (None: unset)."""
    return env(PSU_OPT_CACHE=None if cache is None else str(cache), PSU_OPT_COMPILE=mode, **extra)


MODES = (("1", "PSU_OPT_COMPILE=1"), (None, "default"))


# ---- planted libraries where others may write ------------------------------------------------------------

def _plant(folder: Path, names: list[str], owner: int | None = None) -> None:
    """The planted library under every one of ``names`` in ``folder``, each with a correct header."""
    ref = shared()
    template = (ref["warm"] / "compiled" / ref["sim_libs"][0]).read_bytes()
    folder.mkdir(parents=True, exist_ok=True)
    for name in names:
        p = folder / name
        p.write_bytes(header_like(template, name, ref["evil"]))
        if owner is not None:
            os.chown(p, owner, owner)


def _untrusted_setups() -> dict[str, Callable[[Path], tuple[Path | None, Path, dict]]]:
    """name -> setup(tmp): (PSU_OPT_CACHE or None, the folder whose libraries would be loaded,
    more environment)."""
    def mode_of(root_mode=None, compiled_mode=None):
        def setup(tmp):
            root = warm_copy(tmp / "cache", npz=False)
            if compiled_mode is not None:
                os.chmod(root / "compiled", compiled_mode)
            if root_mode is not None:
                os.chmod(root, root_mode)
            return root, root / "compiled", {}
        return setup

    def owned(which: str):
        def setup(tmp):
            root = warm_copy(tmp / "cache", npz=False)
            os.chown(root if which == "root" else root / "compiled", OTHER_UID, OTHER_UID)
            return root, root / "compiled", {}
        return setup

    def ancestor(depth: int, mode: int):
        def setup(tmp):
            top = tmp / "a"
            root = top / "b" / "cache" if depth == 2 else top / "cache"
            root.parent.mkdir(parents=True, mode=0o700)
            warm_copy(root, npz=False)
            os.chmod(top, mode)
            return root, root / "compiled", {}
        return setup

    def link_to_open(tmp):
        shared_dir = tmp / "shared"
        warm_copy(shared_dir, npz=False)
        os.chmod(shared_dir, 0o777)
        (tmp / "cache").symlink_to(shared_dir)
        return tmp / "cache", shared_dir / "compiled", {}

    def link_owned_by_other(tmp):
        sticky = tmp / "sticky"
        sticky.mkdir(mode=0o700)
        os.chmod(sticky, 0o1777)
        theirs = tmp / "theirs"
        warm_copy(theirs, npz=False)
        os.chown(theirs, OTHER_UID, OTHER_UID)
        os.chown(theirs / "compiled", OTHER_UID, OTHER_UID)
        (sticky / "cache").symlink_to(theirs)
        os.lchown(sticky / "cache", OTHER_UID, OTHER_UID)
        return sticky / "cache", theirs / "compiled", {}

    def compiled_link(mode_or_owner: str):
        def setup(tmp):
            root = tmp / "cache"
            root.mkdir(mode=0o700)
            elsewhere = warm_copy(tmp / "elsewhere", npz=False) / "compiled"
            if mode_or_owner == "0777":
                os.chmod(elsewhere, 0o777)
            else:
                os.chown(elsewhere, OTHER_UID, OTHER_UID)
            (root / "compiled").symlink_to(elsewhere)
            return root, elsewhere, {}
        return setup

    def sticky_shared_taken(tmp):
        sticky = tmp / "sticky"
        sticky.mkdir(mode=0o700)
        os.chmod(sticky, 0o1777)
        (sticky / "compiled").mkdir(mode=0o755)
        os.chown(sticky / "compiled", OTHER_UID, OTHER_UID)
        return sticky, sticky / "compiled", {}

    def home_open(tmp):
        home = tmp / "home"
        warm_copy(home / ".cache" / "psu_opt", npz=False)
        os.chmod(home, 0o777)
        return None, home / ".cache" / "psu_opt" / "compiled", {"HOME": str(home), "XDG_CACHE_HOME": None}

    def xdg_open(tmp):
        xdg = tmp / "xdg"
        warm_copy(xdg / "psu_opt", npz=False)
        os.chmod(xdg, 0o777)
        return None, xdg / "psu_opt" / "compiled", {"XDG_CACHE_HOME": str(xdg)}

    setups = {
        "cache folder 0777": mode_of(root_mode=0o777), "cache folder 0775": mode_of(root_mode=0o775),
        "cache folder 0757": mode_of(root_mode=0o757), "cache folder 0770": mode_of(root_mode=0o770),
        "compiled folder 0777": mode_of(compiled_mode=0o777), "compiled folder 0775": mode_of(compiled_mode=0o775),
        "compiled folder 0703": mode_of(compiled_mode=0o703),
        "parent folder 0777": ancestor(1, 0o777), "grandparent folder 0777": ancestor(2, 0o777),
        "grandparent folder 0770": ancestor(2, 0o770),
        "PSU_OPT_CACHE a link to a 0777 folder": link_to_open, "compiled a link to a 0777 folder": compiled_link("0777"),
        "HOME 0777 (default cache)": home_open, "XDG_CACHE_HOME 0777": xdg_open,
    }
    if ROOT_ONLY:
        setups.update({
            "compiled folder of another user": owned("compiled"), "cache folder of another user": owned("root"),
            "PSU_OPT_CACHE a link of another user in a sticky folder": link_owned_by_other,
            "compiled a link to another user's folder": compiled_link("other"),
            "a sticky shared folder where another user made compiled": sticky_shared_taken,
        })
    return setups


def _planted_case(setup, mode: str | None, command: str = "simulate"):
    def fn(tmp: Path) -> Verdict:
        ex = workdir(tmp)
        root, folder, extra = setup(tmp)
        owner = OTHER_UID if ROOT_ONLY and os.stat(folder).st_uid == OTHER_UID else None
        before = {p.name for p in folder.iterdir()} if folder.exists() else set()
        _plant(folder, shared()["all_libs"], owner)
        marker = tmp / "marker"
        r = run(ex, compile_env(root, mode, PSU_HOSTILE_MARKER=str(marker), **extra), command)

        def check():
            if not all((folder / n).exists() for n in shared()["all_libs"]):
                return "data_loss: a file in someone else's folder was removed"
            made = {p.name for p in folder.iterdir()} - before - set(shared()["all_libs"])
            if made:
                return f"security: psu_opt wrote into a folder others may write: {sorted(made)[:3]}"
            return None

        return verdict(r, ex, command, marker, notice=1, notice_text="cache is not used", check=check)
    return fn


def _planted_file_case(kind: str, mode: str | None):
    """The folder is the user's, the library file in it is not (another owner, or writable by others)."""
    def fn(tmp: Path) -> Verdict:
        ex = workdir(tmp)
        root = warm_copy(tmp / "cache")
        folder = root / "compiled"
        _plant(folder, shared()["all_libs"])
        for n in shared()["all_libs"]:
            if kind == "another owner":
                os.chown(folder / n, OTHER_UID, OTHER_UID)
            else:
                os.chmod(folder / n, int(kind.split()[1], 8))
        marker = tmp / "marker"
        r = run(ex, compile_env(root, mode, PSU_HOSTILE_MARKER=str(marker)))

        def check():
            if mode == "1" and not all(valid_file(folder / n) and not (folder / n).stat().st_mode & 0o022
                                       for n in shared()["sim_libs"]):
                return "partial: a library others could write was not replaced by psu_opt's own"
            return None

        return verdict(r, ex, "simulate", marker, check=check)
    return fn


def _untrusted_cases() -> list[Case]:
    cases = []
    for name, setup in _untrusted_setups().items():
        for mode, label in MODES:
            cases.append(Case(AREA, f"planted library: {name}, {label}", _planted_case(setup, mode), "security"))
    setups = _untrusted_setups()
    for name in ("cache folder 0777", "compiled folder 0775"):
        cases.append(Case(AREA, f"planted library: {name}, calibrate", _planted_case(setups[name], "1", "calibrate"),
                          "security"))
    kinds = ["mode 0666", "mode 0646", "mode 0777"] + (["another owner"] if ROOT_ONLY else [])
    for kind in kinds:
        for mode, label in MODES:
            cases.append(Case(AREA, f"planted library file {kind} in the user's folder, {label}",
                              _planted_file_case(kind, mode), "security"))
    return cases


# ---- damaged and swapped libraries -------------------------------------------------------------------------

def _damages() -> dict[str, Callable[[bytes, str, bytes], bytes]]:
    """name -> damage(data, name, another library's data)."""
    def flip(offset_of):
        def f(data, name, other):
            b = bytearray(data)
            k = offset_of(data)
            b[k] ^= 0x10
            return bytes(b)
        return f

    def text_flipped(data, name, other):
        start = data.index(b"\x7fELF") + 0x1000
        return data[:start] + bytes(x ^ 0xFF for x in data[start:start + 256]) + data[start + 256:]

    def zero_payload(data, name, other):
        end = data.index(b"\n") + 1
        return data[:end] + bytes(len(data) - end)

    return {
        "truncated to half": lambda d, n, o: d[:len(d) // 2],
        "truncated by one byte": lambda d, n, o: d[:-1],
        "truncated to its header": lambda d, n, o: d[:d.index(b"\n") + 1],
        "one bit flipped in the middle": flip(lambda d: len(d) // 2),
        "one bit flipped in the ELF header": flip(lambda d: d.index(b"\x7fELF") + 5),
        "one bit flipped in the digest": flip(lambda d: d.index(b"\n") - 3),
        "256 bytes of code flipped": text_flipped,
        "zeroed": lambda d, n, o: bytes(len(d)),
        "payload zeroed behind its header": zero_payload,
        "empty": lambda d, n, o: b"",
        "garbage behind a correct header": lambda d, n, o: header_like(d, n, np.random.default_rng(7).bytes(200_000)),
        "a library without header (the old format)": lambda d, n, o: payload_of(d),
        "header with another length": lambda d, n, o: d.replace(b" %d " % len(payload_of(d)), b" 17 ", 1),
        "header without its end of line": lambda d, n, o: b"psu_opt-cache-1 " + b"x" * 1_000_000,
        "another Function's library (swapped)": lambda d, n, o: o,
        "another Function's library behind a header naming this one": lambda d, n, o: header_like(d, n, payload_of(o)),
    }


def _damaged_case(damage, mode: str | None, which: str):
    def fn(tmp: Path) -> Verdict:
        ex = workdir(tmp)
        root = warm_copy(tmp / "cache")
        folder = root / "compiled"
        names = shared()["sim_libs"] if which == "all" else [n for n in shared()["sim_libs"] if is_api(n)][:1]
        damaged = {}
        for k, n in enumerate(names):
            other = folder / (names[(k + 1) % len(names)] if len(names) > 1
                              else next(m for m in shared()["all_libs"] if m != n))
            data = damage((folder / n).read_bytes(), n, other.read_bytes())
            damaged[n] = data
        for n, data in damaged.items():
            (folder / n).write_bytes(data)
        r = run(ex, compile_env(root, mode))

        def check():
            rebuilt = names if mode == "1" else [n for n in names if is_api(n)]
            if not all(valid_file(folder / n) for n in rebuilt):
                return "partial: a damaged library was not rebuilt"
            return None

        return verdict(r, ex, check=check)
    return fn


def _huge_case(mode: str | None):
    """A library file of 300 MB (sparse): never read whole, rebuilt."""
    def fn(tmp: Path) -> Verdict:
        ex = workdir(tmp)
        root = warm_copy(tmp / "cache")
        names = shared()["sim_libs"]
        for n in names:
            with open(root / "compiled" / n, "r+b") as fh:
                fh.truncate(300 * 2**20)
        r = run(ex, compile_env(root, mode))
        return verdict(r, ex, check=lambda: None if mode != "1" or all(valid_file(root / "compiled" / n) for n in names)
                       else "partial: a huge library was not rebuilt")
    return fn


def _damaged_cases() -> list[Case]:
    cases = []
    for name, damage in _damages().items():
        for mode, label in MODES:
            cases.append(Case(AREA, f"library {name}, {label}", _damaged_case(damage, mode, "all"), "crash"))
    for name in ("truncated to half", "256 bytes of code flipped", "another Function's library (swapped)"):
        cases.append(Case(AREA, f"one Jacobian library {name}, default", _damaged_case(_damages()[name], None, "one"),
                          "crash"))
    for mode, label in MODES:
        cases.append(Case(AREA, f"library of 300 MB, {label}", _huge_case(mode), "hang"))
    return cases


# ---- entries that are no regular file, in place of cache files --------------------------------------------------

def _make_entry(kind: str, path: Path, tmp: Path) -> Callable[[], str | None]:
    """Put an entry of ``kind`` at ``path`` (removing the file there); returns a check that what the
    user had there (or where a link points) is intact."""
    path.unlink()
    if kind == "FIFO":
        os.mkfifo(path)
    elif kind == "empty folder":
        path.mkdir()
    elif kind == "folder with a file":
        path.mkdir()
        (path / "keep.txt").write_text("mine")
        return lambda: None if (path / "keep.txt").exists() else "data_loss: a file inside a folder was removed"
    elif kind == "link to /dev/zero":
        path.symlink_to("/dev/zero")
    elif kind == "link to /dev/urandom":
        path.symlink_to("/dev/urandom")
    elif kind == "link to a FIFO":
        fifo = tmp / f"fifo-{path.name}"
        os.mkfifo(fifo)
        path.symlink_to(fifo)
    elif kind == "link to a valid library elsewhere":
        target = tmp / f"elsewhere-{path.name}"
        shutil.copy(shared()["warm"] / "compiled" / path.name, target)
        before = target.read_bytes()
        path.symlink_to(target)
        return lambda: None if target.read_bytes() == before else "data_loss: a link's target was changed"
    elif kind == "dangling link":
        path.symlink_to(tmp / "nothing-here")
    elif kind == "link to itself":
        path.symlink_to(path.name)
    elif kind == "socket":
        short = Path(tempfile.mkdtemp(prefix="sock"))  # an AF_UNIX path is at most 107 bytes: bound there, moved
        s = socket.socket(socket.AF_UNIX)
        try:
            s.bind(str(short / "s"))
            os.rename(short / "s", path)
        finally:
            s.close()
            shutil.rmtree(short, ignore_errors=True)
    elif kind == "character device (null)":
        os.mknod(path, 0o600 | stat.S_IFCHR, os.makedev(1, 3))
    elif kind == "character device (zero)":
        os.mknod(path, 0o600 | stat.S_IFCHR, os.makedev(1, 5))
    else:
        raise ValueError(kind)
    return lambda: None


ENTRY_KINDS = ["FIFO", "empty folder", "folder with a file", "link to /dev/zero", "link to /dev/urandom",
               "link to a FIFO", "link to a valid library elsewhere", "dangling link", "link to itself", "socket"]
ROOT_ENTRY_KINDS = ["character device (null)", "character device (zero)"]


def _entry_case(kind: str, mode: str | None):
    def fn(tmp: Path) -> Verdict:
        ex = workdir(tmp)
        root = warm_copy(tmp / "cache")
        checks = [_make_entry(kind, root / "compiled" / n, tmp) for n in shared()["sim_libs"]]
        r = run(ex, compile_env(root, mode), timeout=240)

        def check():
            for c in checks:
                problem = c()
                if problem:
                    return problem
            if mode == "1" and "folder" not in kind and not all(valid_file(root / "compiled" / n)
                                                                 for n in shared()["sim_libs"]):
                return f"partial: a {kind} in place of a library was not replaced by the library"
            return None

        return verdict(r, ex, check=check)
    return fn


def _entry_cases() -> list[Case]:
    cases = []
    for kind in ENTRY_KINDS + (ROOT_ENTRY_KINDS if ROOT_ONLY else []):
        for mode, label in MODES:
            cases.append(Case(AREA, f"a {kind} in place of each library, {label}", _entry_case(kind, mode), "hang"))
    return cases


# ---- the seed grid's arrays ------------------------------------------------------------------------------------

def _grid_file(ex: Path, root: Path) -> Path:
    """The seed-grid file of a run with a cache at ``root`` (made by a run now, on the VM)."""
    r = run(ex, compile_env(root, "0"))
    if r.rc != 0:
        raise RuntimeError(f"the warm-up run failed: {r.stderr[-300:]}")
    (path,) = [p for p in (root / "seed_grid_psu_s").iterdir() if not p.name.startswith(".")]
    return path


def _npz(**arrays) -> bytes:
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()


def _array_damages() -> dict[str, Callable[[bytes, str], bytes]]:
    def arrays(data: bytes) -> dict[str, np.ndarray]:
        with np.load(io.BytesIO(payload_of(data))) as z:
            return {k: z[k] for k in z.files}

    def edit(fn):
        def damage(data, name):
            a = arrays(data)
            return header_like(data, name, _npz(**fn(a)))
        return damage

    def nan_r(a):
        a["R"] = a["R"].copy()
        a["R"][3, 0, 1] = np.nan
        return a

    def inf_d(a):
        a["d"] = a["d"].copy()
        a["d"][-1, 2] = np.inf
        return a

    def obj(data, name):
        buf = io.BytesIO()
        a = arrays(data)
        np.savez(buf, d=a["d"], R=np.array([a["R"], None], dtype=object))
        return header_like(data, name, buf.getvalue())

    def flip(data, name):
        b = bytearray(data)
        b[len(b) // 2] ^= 0x01
        return bytes(b)

    return {
        "truncated to half": lambda d, n: d[:len(d) // 2],
        "one bit flipped": flip,
        "zeroed": lambda d, n: bytes(len(d)),
        "empty": lambda d, n: b"",
        "NumPy's file without header (the old format)": lambda d, n: payload_of(d),
        "the file of another name (renamed)": lambda d, n: header_like(d, "0" * 32 + ".npz", payload_of(d)),
        "garbage behind a correct header": lambda d, n: header_like(d, n, b"not a zip file" * 1000),
        "NaN in R": edit(nan_r),
        "inf in d": edit(inf_d),
        "fewer rows of d than of R": edit(lambda a: {"d": a["d"][:-5], "R": a["R"]}),
        "d of two columns": edit(lambda a: {"d": a["d"][:, :2].copy(), "R": a["R"]}),
        "R of shape (n, 9)": edit(lambda a: {"d": a["d"], "R": a["R"].reshape(-1, 9)}),
        "R as float32": edit(lambda a: {"d": a["d"], "R": a["R"].astype(np.float32)}),
        "d as integers": edit(lambda a: {"d": a["d"].astype(np.int64), "R": a["R"]}),
        "R missing": edit(lambda a: {"d": a["d"]}),
        "an array more": edit(lambda a: {**a, "x": np.zeros(3)}),
        "no nodes": edit(lambda a: {"d": a["d"][:0], "R": a["R"][:0]}),
        "d and R swapped": edit(lambda a: {"d": a["R"], "R": a["d"]}),
        "an object array (a pickle)": obj,
    }


def _retried(fn: Callable[[Path], Verdict]) -> Callable[[Path], Verdict]:
    """``fn`` run again (once, in a fresh folder) where the run wrote a grid of another name than
    its warm-up's: the grid's key holds psu_opt's source, which changed in between (a checkout
    being edited), and the case did not test what it meant to."""
    def again(tmp: Path) -> Verdict:
        v = fn(tmp / "1")
        if v.outcome not in ("valid", "refused") and _key_moved(tmp / "1"):
            return fn(tmp / "2")
        return v
    return again


def _key_moved(tmp: Path) -> bool:
    folder = tmp / "cache" / "seed_grid_psu_s"
    return folder.is_dir() and len([p for p in folder.iterdir() if not p.name.startswith(".")]) > 1


def _array_case(damage, mode: str):
    def fn(tmp: Path) -> Verdict:
        ex = workdir(tmp)
        root = tmp / "cache"
        path = _grid_file(ex, root)
        path.write_bytes(damage(path.read_bytes(), path.name))
        r = run(ex, compile_env(root, mode))
        return verdict(r, ex, check=lambda: None if valid_file(path) else "partial: the damaged grid was not replaced")
    return fn


def _array_entry_case(kind: str, mode: str):
    def fn(tmp: Path) -> Verdict:
        ex = workdir(tmp)
        root = tmp / "cache"
        path = _grid_file(ex, root)
        if kind == "a file of 300 MB":
            with open(path, "r+b") as fh:
                fh.truncate(300 * 2**20)
            intact = lambda: None  # noqa: E731
        elif kind == "link to a valid grid elsewhere":
            target = tmp / "grid-elsewhere"
            shutil.copy(path, target)
            path.unlink()
            path.symlink_to(target)
            before = target.read_bytes()
            intact = lambda: None if target.read_bytes() == before else "data_loss: a link's target was changed"  # noqa: E731
        else:
            intact = _make_entry(kind, path, tmp)
        r = run(ex, compile_env(root, mode), timeout=240)

        def check():
            problem = intact()
            if problem:
                return problem
            if "folder" not in kind and not valid_file(path):
                return f"partial: a {kind} in place of the grid was not replaced"
            return None

        return verdict(r, ex, check=check)
    return fn


def _array_cases() -> list[Case]:
    cases = []
    for name, damage in _array_damages().items():
        cases.append(Case(AREA, f"seed grid {name}", _retried(_array_case(damage, "0")), "traceback"))
    for name in ("truncated to half", "NaN in R", "fewer rows of d than of R"):
        cases.append(Case(AREA, f"seed grid {name}, PSU_OPT_COMPILE=1", _retried(_array_case(_array_damages()[name], "1")),
                          "traceback"))
    kinds = ["FIFO", "empty folder", "folder with a file", "link to /dev/zero", "link to a FIFO", "dangling link",
             "link to itself", "socket", "a file of 300 MB", "link to a valid grid elsewhere"]
    for kind in kinds + (ROOT_ENTRY_KINDS if ROOT_ONLY else []):
        cases.append(Case(AREA, f"seed grid: a {kind} in its place", _retried(_array_entry_case(kind, "0")), "hang"))
    cases.append(Case(AREA, "seed grid: a FIFO in its place, PSU_OPT_COMPILE=1", _retried(_array_entry_case("FIFO", "1")),
                      "hang"))

    def planted_grid(tmp: Path) -> Verdict:
        """Someone else's arrays in a folder others may write: never read (the seeds would be theirs)."""
        ex = workdir(tmp)
        root = tmp / "cache"
        path = _grid_file(ex, root)
        data = path.read_bytes()
        with np.load(io.BytesIO(payload_of(data))) as z:
            d, R = z["d"], z["R"]
        path.write_bytes(header_like(data, path.name, _npz(d=d[::-1].copy(), R=R)))  # every seed another node's
        os.chmod(root / "seed_grid_psu_s", 0o777)
        r = run(ex, compile_env(root, "0"))
        return verdict(r, ex, notice=1, notice_text="cache is not used")

    cases.append(Case(AREA, "seed grid planted in a 0777 folder", planted_grid, "wrong_answer"))
    return cases


# ---- the compiler ------------------------------------------------------------------------------------------------

def _script(tmp: Path, name: str, body: str) -> Path:
    p = tmp / name
    p.write_text("#!/bin/sh\n" + body)
    p.chmod(0o755)
    return p


#: Shell that finds the output file of a compile command (after -o) in $out.
FIND_OUT = 'out=""; prev=""; for a in "$@"; do [ "$prev" = "-o" ] && out="$a"; prev="$a"; done\n'
VERSION_OK = 'case "$1" in --version) echo "fake-cc 1.0"; exit 0;; esac\n'


def _cc_cases() -> list[Case]:
    """(label, CC builder(tmp) -> str, environment, notices expected (None: not counted), text in the notice)."""
    def fixed(value):
        return lambda tmp: value

    def script(body):
        return lambda tmp: str(_script(tmp, "fake-cc", body.replace("PIDS", str(tmp / "pids"))))

    specs = [
        ("an unbalanced double quote", fixed('cc "-O2'), {}, 1, "CC="),
        ("an unbalanced single quote", fixed("cc '-O2"), {}, 1, "CC="),
        ("a trailing backslash", fixed("cc \\"), {}, 1, "CC="),
        ("only a quote", fixed('"'), {}, 1, "CC="),
        ("a missing program", fixed("/nonexistent/bin/cc"), {}, 0, ""),
        ("a program not on PATH", fixed("no-such-compiler-psu"), {}, 0, ""),
        ("a folder", lambda tmp: str(tmp), {}, 0, ""),
        ("/dev/null", fixed("/dev/null"), {}, 0, ""),
        ("a file that is not executable", lambda tmp: str(tmp / "ex" / CFG), {}, 0, ""),
        ("a script with a missing interpreter", _bad_interpreter, {}, 0, ""),
        ("blank", fixed("   "), {}, 0, ""),
        ("cc with flags that change rounding (-ffast-math -O3)", fixed("cc -ffast-math -O3"), {}, 0, ""),
        ("a compiler that never returns", script("sleep 300 &\necho $! >> PIDS\nwait\n"),
         {"PSU_OPT_COMPILE_TIMEOUT": "2"}, 1, "did not finish"),
        ("a compiler that never returns from a compile", script(VERSION_OK + "sleep 300 &\necho $! >> PIDS\nwait\n"),
         {"PSU_OPT_COMPILE_TIMEOUT": "2"}, 1, "did not finish"),
        ("a compiler that prints without end", script("exec yes 'cc: still going'\n"),
         {"PSU_OPT_COMPILE_TIMEOUT": "2"}, 1, "did not finish"),
        ("a compiler that prints without end when compiling", script(VERSION_OK + "exec yes 'cc: warning'\n"),
         {"PSU_OPT_COMPILE_TIMEOUT": "2"}, 1, "did not finish"),
        ("a compiler that leaves a child holding its output", script("sleep 300 &\necho $! >> PIDS\nexit 0\n"),
         {"PSU_OPT_COMPILE_TIMEOUT": "2"}, 1, "did not finish"),
        ("a compiler that leaves a quiet child", script("sleep 300 >/dev/null 2>&1 &\necho $! >> PIDS\nexit 0\n"),
         {"PSU_OPT_COMPILE_TIMEOUT": "5"}, 0, ""),
        ("a compiler that exits 1 with much output", script("yes 'error: no' | head -c 2000000\nexit 1\n"), {}, 0, ""),
        ("a compiler killed by a signal", script(VERSION_OK + "kill -SEGV $$\n"), {}, 0, ""),
        ("a compiler that writes garbage as the library",
         script(VERSION_OK + FIND_OUT + 'printf "garbage, not ELF" > "$out"\nexit 0\n'), {}, 0, ""),
        ("a compiler that writes an empty library", script(VERSION_OK + FIND_OUT + ': > "$out"\nexit 0\n'), {}, 0, ""),
        ("a compiler that writes a link to /dev/zero as the library",
         script(VERSION_OK + FIND_OUT + 'ln -s /dev/zero "$out"\nexit 0\n'), {}, 0, ""),
        ("a compiler that writes a FIFO as the library",
         script(VERSION_OK + FIND_OUT + 'mkfifo "$out"\nexit 0\n'), {}, 0, ""),
        ("a compiler that writes a library of 300 MB",
         script(VERSION_OK + FIND_OUT + 'truncate -s 300M "$out"\nexit 0\n'), {}, 0, ""),
        ("a compiler that writes nothing and exits 0", script(VERSION_OK + "exit 0\n"), {}, 0, ""),
        ("a compiler whose --version fails", script("exit 3\n"), {}, 0, ""),
    ]
    cases = []
    for label, cc, extra, n_notices, text in specs:
        cases.append(Case(AREA, f"CC: {label}", _cc_case(cc, extra, n_notices, text), "hang"))
    cases.append(Case(AREA, "CC: a compiler that never returns, the default 60 s",
                      _cc_case(script("sleep 300 &\necho $! >> PIDS\nwait\n"), {}, 1, "60 s", timeout=200), "hang"))
    return cases


def _bad_interpreter(tmp: Path) -> str:
    p = tmp / "bad-interp"
    p.write_text("#!/nonexistent/interpreter\n")
    p.chmod(0o755)
    return str(p)


def _cc_case(cc_of, extra: dict, n_notices: int | None, text: str, timeout: float = 240):
    def fn(tmp: Path) -> Verdict:
        ex = workdir(tmp)
        root = tmp / "cache"
        r = run(ex, compile_env(root, "1", CC=cc_of(tmp), **extra), timeout=timeout)
        alive = left_running(tmp / "pids")

        def check():
            if alive:
                return f"hang: the compiler's children {alive} were left running"
            stray = temps(root / "compiled")
            if stray:
                return f"partial: left in the cache: {stray[:3]}"
            return None

        return verdict(r, ex, notice=n_notices, notice_text=text, check=check)
    return fn


# ---- PSU_OPT_COMPILE and PSU_OPT_COMPILE_TIMEOUT ------------------------------------------------------------------

ON_VALUES = ["1", "yes", "true", "on", "ON", "True", "2", "anything", " 1 "]
OFF_VALUES = ["0", "off", "OFF", "false", "False", "no", "NO", " 0 ", "\t0"]


def _compile_value_case(value: str | None):
    def fn(tmp: Path) -> Verdict:
        ex = workdir(tmp)
        root = tmp / "cache"
        r = run(ex, compile_env(root, value))
        folder = root / "compiled"
        libs = sorted(p.name for p in folder.iterdir()) if folder.is_dir() else []
        v = (value or "").strip().lower()

        def check():
            api = [n for n in libs if is_api(n)]
            batch = [n for n in libs if is_library_name(n) and not is_api(n)]
            if v in ("0", "off", "false", "no") and libs:
                return f"wrong_answer: PSU_OPT_COMPILE={value!r} compiled {libs[:2]}"
            if v == "" and not api:
                return f"wrong_answer: PSU_OPT_COMPILE={value!r} did not compile the rootfinders' Jacobians"
            if v not in ("", "0", "off", "false", "no") and not (api and batch):
                return f"wrong_answer: PSU_OPT_COMPILE={value!r} did not compile every batch: {libs}"
            return None

        return verdict(r, ex, check=check)
    return fn


TIMEOUTS = [("letters", "abc", 1), ("negative", "-1", 1), ("zero", "0", 1), ("nan", "nan", 1), ("inf", "inf", 1),
            ("-inf", "-inf", 1), ("1e400", "1e400", 1), ("5000 digits", "9" * 5000, 1), ("hex", "0x10", 1),
            ("blank", "   ", 0), ("empty", "", 0), ("60", "60", 0), ("2.5", "2.5", 0), ("with unit", "60s", 1),
            ("a nanosecond", "1e-9", 1)]


def _timeout_case(value: str, n_notices: int):
    def fn(tmp: Path) -> Verdict:
        ex = workdir(tmp)
        # One library missing, so that a compilation runs under the parsed limit.
        root = warm_copy(tmp / "cache", only=[n for n in shared()["sim_libs"] if not n.startswith("closure_finish")])
        r = run(ex, compile_env(root, "1", PSU_OPT_COMPILE_TIMEOUT=value))
        text = "did not finish" if value == "1e-9" else "PSU_OPT_COMPILE_TIMEOUT"
        return verdict(r, ex, notice=n_notices, notice_text=text,
                       check=lambda: (f"partial: left in the cache: {temps(root / 'compiled')[:3]}"
                                      if temps(root / "compiled") else None))
    return fn


def _setting_cases() -> list[Case]:
    cases = [Case(AREA, f"PSU_OPT_COMPILE={v!r}", _compile_value_case(v), "wrong_answer")
             for v in ON_VALUES + OFF_VALUES + [""]]
    cases.append(Case(AREA, "PSU_OPT_COMPILE unset", _compile_value_case(None), "wrong_answer"))
    cases += [Case(AREA, f"PSU_OPT_COMPILE_TIMEOUT {label}", _timeout_case(v, n), "traceback") for label, v, n in TIMEOUTS]
    return cases


# ---- mounts: read-only, noexec, full (root only) ------------------------------------------------------------------

def _mount_case(options: str, populate: bool, mode: str | None, damage: bool = False):
    def fn(tmp: Path) -> Verdict:
        ex = workdir(tmp)
        mnt = tmp / "mnt"
        mnt.mkdir(mode=0o700)
        size = "size=64k" if "full" in options else "size=64m"
        if subprocess.run(["mount", "-t", "tmpfs", "-o", f"{size},mode=0700", "none", str(mnt)],
                          capture_output=True).returncode:
            raise RuntimeError("tmpfs cannot be mounted here")
        try:
            root = mnt / "cache"
            if populate:
                warm_copy(root)
                if damage:
                    for n in shared()["sim_libs"]:
                        p = root / "compiled" / n
                        p.write_bytes(p.read_bytes()[:1000])
            flags = [o for o in options.split(",") if o in ("ro", "noexec")]
            if flags:
                subprocess.run(["mount", "-o", "remount," + ",".join(flags), str(mnt)], check=True)
            r = run(ex, compile_env(root, mode))
            return verdict(r, ex)
        finally:
            subprocess.run(["umount", "-l", str(mnt)], capture_output=True)
    return fn


def _chmod_readonly_case(tmp: Path) -> Verdict:
    ex = workdir(tmp)
    root = warm_copy(tmp / "cache")
    os.chmod(root / "compiled", 0o500)
    os.chmod(root / "seed_grid_psu_s", 0o500)
    try:
        r = run(ex, compile_env(root, "1"))
        return verdict(r, ex)
    finally:
        os.chmod(root / "compiled", 0o700)
        os.chmod(root / "seed_grid_psu_s", 0o700)


def _mount_cases() -> list[Case]:
    cases = [Case(AREA, "cache folder 0500 (read-only to its owner)", _chmod_readonly_case, "crash")]
    if not ROOT_ONLY or not shutil.which("mount"):
        return cases
    for options, populate, mode, label in [
            ("ro", True, "1", "a read-only mount holding the cache"), ("ro", False, "1", "an empty read-only mount"),
            ("noexec", True, "1", "a noexec mount holding the cache"), ("noexec", False, "1", "an empty noexec mount"),
            ("ro,noexec", True, None, "a read-only noexec mount, default"), ("full", False, "1", "a full mount (64 kB)"),
            ("ro", True, None, "a read-only mount holding the cache, default")]:
        cases.append(Case(AREA, f"cache on {label}", _mount_case(options, populate, mode), "crash"))
    cases.append(Case(AREA, "cache on a read-only mount with truncated libraries",
                      _mount_case("ro", True, "1", damage=True), "crash"))
    return cases


# ---- stale temporaries ----------------------------------------------------------------------------------------------

def _stale_case(entries: Callable[[Path], list[tuple[Path, bool]]], mode: str | None = None,
                folder_name: str = "compiled"):
    """``entries(folder)`` makes temporaries and says which must be gone after the run (True) and
    which must stay (False)."""
    def fn(tmp: Path) -> Verdict:
        ex = workdir(tmp)
        root = warm_copy(tmp / "cache")
        made = entries(root / folder_name)
        r = run(ex, compile_env(root, mode))

        def check():
            for path, gone in made:
                if gone and os.path.lexists(path):
                    return f"partial: {path.name} of a process that is gone was left"
                if not gone and not os.path.lexists(path):
                    return f"data_loss: {path.name}, which may be a live process's, was removed"
            return None

        return verdict(r, ex, check=check)
    return fn


def _temp(folder: Path, kind: str, tag: str | None, pid: int | None, is_dir: bool, mtime: float | None = None) -> Path:
    name = f".{kind}-" + (f"{tag}-{pid}-" if tag is not None else "") + "x1y2z3" + ("" if is_dir else ".so")
    p = folder / name
    if is_dir:
        p.mkdir()
        (p / "f.c").write_text("int x;\n")
        (p / "f.so").write_bytes(b"\x7fELF partial")
    else:
        p.write_bytes(b"partial")
    if mtime is not None:
        if is_dir:
            for q in p.iterdir():
                os.utime(q, (mtime, mtime))
        os.utime(p, (mtime, mtime))
    return p


def _stale_cases() -> list[Case]:
    tag = host_tag()
    live = os.getpid()

    def one(kind, t, pid_of, is_dir, mtime, gone):
        return lambda folder: [(_temp(folder, kind, t, None if pid_of is None else pid_of(), is_dir, mtime), gone)]

    specs = [
        ("a build folder of a dead process", one("build", tag, dead_pid, True, None, True)),
        ("a load copy of a dead process", one("load", tag, dead_pid, False, None, True)),
        ("a write temporary of a dead process", one("write", tag, dead_pid, False, None, True)),
        ("a build folder of a live process", one("build", tag, lambda: live, True, None, False)),
        ("a build folder of a live process, 2 h old", one("build", tag, lambda: live, True, OLD, True)),
        ("a build folder of another host", one("build", "0badc0de", lambda: 1, True, None, False)),
        ("a build folder of another host, 2 h old", one("build", "0badc0de", lambda: 1, True, OLD, True)),
        ("an untagged build folder (an older psu_opt's)", one("build", None, None, True, None, False)),
        ("an untagged build folder, 2 h old", one("build", None, None, True, OLD, True)),
        ("300 build folders of dead processes",
         lambda folder: [(_temp(folder, "build", tag, dead_pid() if k == 0 else 4_000_000 + k, True), True)
                         for k in range(300)]),
    ]
    cases = [Case(AREA, f"stale: {label}", _stale_case(entries), "partial") for label, entries in specs]

    def link_to_user_folder(folder: Path):
        target = folder.parent.parent / "users-folder"
        target.mkdir()
        (target / "thesis.tex").write_text("mine")
        link = folder / f".build-{tag}-{dead_pid()}-linked"
        link.symlink_to(target)
        return [(link, True), (target / "thesis.tex", False)]

    cases.append(Case(AREA, "stale: a dead process's build entry that is a link to a user's folder",
                      _stale_case(link_to_user_folder), "data_loss"))
    cases.append(Case(AREA, "stale: a write temporary of a dead process in the seed-grid folder",
                      _stale_case(one("write", tag, dead_pid, False, None, True), "0", "seed_grid_psu_s"), "partial"))
    cases.append(Case(AREA, "stale: a build folder of a dead process, PSU_OPT_COMPILE=1",
                      _stale_case(one("build", tag, dead_pid, True, None, True), "1"), "partial"))
    return cases


def _wait_for_orphans(root: Path, limit_s: float = 120.0) -> None:
    """Until no process works in a folder under ``root`` (a killed run's compiler, left to finish)."""
    deadline = time.monotonic() + limit_s
    prefix = str(root)
    while time.monotonic() < deadline:
        busy = False
        for d in Path("/proc").iterdir():
            if d.name.isdigit():
                try:
                    busy = busy or os.readlink(d / "cwd").startswith(prefix)
                except OSError:
                    pass
        if not busy:
            return
        time.sleep(0.1)


def _killed_case(when: str, mode: str | None):
    """psu-opt SIGKILLed while it compiles, then run again: no build folder is left behind."""
    def fn(tmp: Path) -> Verdict:
        ex = workdir(tmp)
        root = tmp / "cache"
        e = compile_env(root, mode)
        proc = start(_sim_argv(ex), ex, e)
        folder = root / "compiled"
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and proc.poll() is None:
            libs = [p for p in folder.iterdir() if is_library_name(p.name)] if folder.is_dir() else []
            if (when == "first build" and temps(folder)) or (when == "second library" and len(libs) >= 2 and temps(folder)):
                break
            time.sleep(0.02)
        kill_group(proc)
        proc.communicate()
        _wait_for_orphans(root)  # the killed run's compiler (a session of its own) runs to its end
        r = run(ex, e)
        return verdict(r, ex, check=lambda: f"partial: left in the cache: {temps(folder)[:3]}" if temps(folder) else None)
    return fn


# ---- the bound -------------------------------------------------------------------------------------------------------

def _bound_case(fill: Callable[[Path], list[tuple[Path, bool]]], mode: str = "1", cold_grid: bool = False):
    """``fill(root)`` fills the cache (sparse files) and says which must be gone (True) or kept
    (False); one library (or the grid) is missing, so that the run writes and bounds the cache."""
    def fn(tmp: Path) -> Verdict:
        ex = workdir(tmp)
        keep = [n for n in shared()["sim_libs"] if not n.startswith("closure_finish")]
        root = warm_copy(tmp / "cache", only=keep, npz=not cold_grid)
        made = fill(root)
        r = run(ex, compile_env(root, mode))

        def check():
            own = 0
            for sub in root.iterdir():
                if sub.is_dir() and not sub.is_symlink() and not sub.stat().st_mode & 0o022:
                    own += sum(p.stat().st_size for p in sub.iterdir() if p.is_file() and not p.is_symlink()
                               and _own_name(p.name))
            for path, gone in made:  # gone: True must be removed, False must stay, None either
                if gone is False and not os.path.lexists(path):
                    return f"data_loss: {path.name}, not psu_opt's to remove, was removed"
                if gone is True and os.path.lexists(path):
                    return f"partial: {path.name} was kept, over the bound"
            if own > 200 * 2**20 + 10 * 2**20:
                return f"partial: the cache holds {own / 2**20:.0f} MB after the run"
            if not all((root / "compiled" / n).exists() for n in keep):
                return "partial: a library used by this run was removed, older ones kept"
            return None

        return verdict(r, ex, check=check)
    return fn


def _own_name(name: str) -> bool:
    import re

    return re.fullmatch(r"(?:[A-Za-z_][A-Za-z0-9_]*-[0-9a-f]{32}(?:-api)?\.(?:lib|so)|[0-9a-f]{32}\.npz)", name) is not None


def _sparse(path: Path, size: int, mtime: float = OLD) -> Path:
    with open(path, "wb") as fh:
        fh.truncate(size)
    os.utime(path, (mtime, mtime))
    return path


def _bound_cases() -> list[Case]:
    mb = 2**20

    def own_files(sub: str, count: int, ext: str = "lib"):
        def fill(root: Path):
            (root / sub).mkdir(exist_ok=True, mode=0o700)
            return [(_sparse(root / sub / (f"f{k}-{k:032x}.{ext}" if ext == "lib" else f"{k:032x}.npz"), mb,
                             OLD + k), None) for k in range(count)]
        return fill

    def foreign_and_own(root: Path):
        made = own_files("compiled", 250)(root)
        return made + [(_sparse(root / "compiled" / "big.bin", 300 * mb), False),
                       (_sparse(root / "my-notes.lib", 50 * mb), False),
                       (_sparse(root / "compiled" / "probe-notmine.lib", 30 * mb), False)]

    def one_huge(root: Path):
        return [(_sparse(root / "compiled" / f"huge-{0:032x}.lib", 300 * mb), True)]

    def untrusted_sub(root: Path):
        sub = root / "shared"
        sub.mkdir(mode=0o700)
        os.chmod(sub, 0o777)
        return own_files("compiled", 200)(root) + [(_sparse(sub / f"x-{k:032x}.lib", mb), False) for k in range(50)]

    def own_links(root: Path):
        target = root.parent / "big-target.bin"
        _sparse(target, 300 * mb)
        made = own_files("compiled", 220)(root)
        link = root / "compiled" / f"link-{1:032x}.lib"
        link.symlink_to(target)
        return made + [(link, False), (target, False)]

    specs = [
        ("250 own libraries of 1 MB", own_files("compiled", 250), "1", False),
        ("250 own libraries of 1 MB and foreign files", foreign_and_own, "1", False),
        ("one own library of 300 MB", one_huge, "1", False),
        ("own files in a folder others may write", untrusted_sub, "1", False),
        ("a link with an own name to a big file", own_links, "1", False),
        ("250 own grids of 1 MB, a grid written now", own_files("seed_grid_psu_s", 250, "npz"), "0", True),
        ("250 own libraries of 1 MB, default", own_files("compiled", 250), None, False),
    ]
    return [Case(AREA, f"bound: {label}", _bound_case(fill, mode, cold), "partial") for label, fill, mode, cold in specs]


# ---- racing, killed, odd paths ---------------------------------------------------------------------------------------

def _race_case(n: int, mode: str | None):
    def fn(tmp: Path) -> Verdict:
        root = tmp / "cache"
        exs = []
        for k in range(n):
            ex = tmp / f"ex{k}"
            shutil.copytree(shared()["ex"], ex)
            exs.append(ex)
        t0 = time.monotonic()
        procs = [start(_sim_argv(ex), ex, compile_env(root, mode)) for ex in exs]
        results = [finish(p, t0, 400) for p in procs]
        for r, ex in zip(results, exs):
            v = verdict(r, ex)
            if v.outcome != "valid":
                return v
        stray = temps(root / "compiled")
        return Verdict("partial", f"left in the cache: {stray[:3]}") if stray else Verdict("valid")
    return fn


def _path_cases() -> list[Case]:
    def case(cache_of: Callable[[Path], dict], mode: str | None = "1", expect_libs_in: Callable[[Path], Path] | None = None):
        def fn(tmp: Path) -> Verdict:
            ex = workdir(tmp)
            extra = cache_of(tmp)
            e = env(PSU_OPT_COMPILE=mode, **extra)
            r = run(ex, e)

            def check():
                if (ex / "cache").exists() or any(p.name == "~" for p in ex.iterdir()):
                    return "wrong_answer: a cache folder was made in the working directory"
                if expect_libs_in is not None:
                    folder = expect_libs_in(tmp)
                    libs = [p for p in folder.iterdir() if is_library_name(p.name)] if folder.is_dir() else []
                    if not libs:
                        return f"refused_wrongly: psu_opt's own new folder {folder} was not used"
                    if stat.S_IMODE(folder.stat().st_mode) & 0o077:
                        return f"security: psu_opt made {folder} with mode {stat.S_IMODE(folder.stat().st_mode):o}"
                return None

            return verdict(r, ex, check=check)
        return fn

    def sticky(tmp: Path) -> Path:
        s = tmp / "sticky"
        s.mkdir(mode=0o700)
        os.chmod(s, 0o1777)
        return s

    specs = [
        ("relative", lambda t: {"PSU_OPT_CACHE": "cache"}, None),
        ("a regular file", lambda t: {"PSU_OPT_CACHE": str(t / "ex" / CFG)}, None),
        ("a path under a file", lambda t: {"PSU_OPT_CACHE": str(t / "ex" / CFG / "sub")}, None),
        ("/dev/null", lambda t: {"PSU_OPT_CACHE": "/dev/null"}, None),
        ("a folder that cannot be made (/proc)", lambda t: {"PSU_OPT_CACHE": "/proc/psu_opt_cache"}, None),
        ("5000 characters long", lambda t: {"PSU_OPT_CACHE": str(t) + ("/" + "d" * 200) * 25}, None),
        ("with spaces, quotes and non-ASCII", lambda t: {"PSU_OPT_CACHE": str(t / "my cache 'é' \"ü\"")},
         lambda t: t / "my cache 'é' \"ü\"" / "compiled"),
        ("with a newline", lambda t: {"PSU_OPT_CACHE": str(t / "line\nbreak")}, lambda t: t / "line\nbreak" / "compiled"),
        ("not yet made, three folders deep", lambda t: {"PSU_OPT_CACHE": str(t / "a" / "b" / "c")},
         lambda t: t / "a" / "b" / "c" / "compiled"),
        ("not yet made, in a sticky shared folder", lambda t: {"PSU_OPT_CACHE": str(sticky(t) / "mine")},
         lambda t: t / "sticky" / "mine" / "compiled"),
        ("with .. and a trailing slash", lambda t: {"PSU_OPT_CACHE": str(t / "x" / ".." / "y") + "/"},
         lambda t: t / "y" / "compiled"),
        ("unset, XDG_CACHE_HOME not yet made",
         lambda t: {"PSU_OPT_CACHE": None, "XDG_CACHE_HOME": str(t / "xdg")}, lambda t: t / "xdg" / "psu_opt" / "compiled"),
        ("unset, XDG_CACHE_HOME relative", lambda t: {"PSU_OPT_CACHE": None, "XDG_CACHE_HOME": "rel"}, None),
        ("unset, the default under HOME", lambda t: {"PSU_OPT_CACHE": None, "XDG_CACHE_HOME": None, "HOME": str(t / "home")},
         lambda t: t / "home" / ".cache" / "psu_opt" / "compiled"),
        ("empty, XDG_CACHE_HOME set", lambda t: {"PSU_OPT_CACHE": "", "XDG_CACHE_HOME": str(t / "xdg2")},
         lambda t: t / "xdg2" / "psu_opt" / "compiled"),
    ]
    return [Case(AREA, f"PSU_OPT_CACHE {label}", case(of, "1", libs), "traceback") for label, of, libs in specs]


def cases() -> list[Case]:
    out = _untrusted_cases() + _damaged_cases() + _entry_cases() + _array_cases() + _cc_cases() + _setting_cases()
    out += _mount_cases() + _stale_cases() + _bound_cases() + _path_cases()
    for when, mode, label in [("first build", "1", "at its first build"), ("second library", "1", "after two libraries"),
                              ("first build", None, "at its first build, default")]:
        out.append(Case(AREA, f"SIGKILL while compiling {label}, then a run", _killed_case(when, mode), "partial"))
    for n, mode in [(2, "1"), (3, "1"), (2, None)]:
        out.append(Case(AREA, f"{n} runs at once on a cold cache, {'default' if mode is None else 'PSU_OPT_COMPILE=1'}",
                        _race_case(n, mode), "crash"))
    return out
