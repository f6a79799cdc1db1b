"""The files of psu_opt's disk cache, handled as untrusted until checked (POSIX only).

The cache (:func:`psu_opt.disk_cache.cache_root`) holds compiled libraries, which are loaded into
the process and run as the user, and arrays that seed the forward solves. What this module does:

- **Whose folder.** Files are read only from a folder owned by the user (the effective uid) and
  writable by no group and no other user, as ssh treats its keys, with every folder above it owned
  by the user or by root and writable by no one else unless sticky (``/tmp``): otherwise someone
  else could put a file there, or swap the folder. The path is resolved first (symbolic links
  followed) and everything afterwards uses the resolved path, whose every component was checked.
  Folders psu_opt creates are made with mode 0700. A folder that fails is not used at all: one
  notice per process (:func:`private_folder`).
- **What was written.** Each file is written atomically (a temporary file renamed into place) and
  begins with one header line, ``psu_opt-cache-1 NAME BYTES SHA256\\n``: the file's own name, the
  length and the SHA-256 of the payload after it (:func:`write_verified`). A read
  (:func:`read_verified`) opens only a regular file, without blocking and without following a
  symbolic link (``O_NONBLOCK | O_NOFOLLOW``, then ``fstat``), only the user's own and writable by
  no one else, reads it whole into memory, and returns the payload only where the header, length
  and digest match: the bytes checked are the bytes used. A truncated, flipped, renamed or foreign
  file is :class:`DamagedFile`, and the caller builds it again.
- **What is loaded.** A library's checked bytes are written to a file of the process's own
  (:func:`private_copy`: mode 0600, a name no other process has, in the checked folder) and the
  dynamic loader opens that copy, never the cache file.
- **Leftovers.** Temporary entries are named ``.build-``, ``.load-`` or ``.write-`` followed by a
  tag of the host and the pid; :func:`remove_stale` removes those of processes that are gone (this
  host, a pid no longer running) or older than a live one can be (a compile is bounded in time).
- **How much.** The cache is bounded (:data:`CACHE_MAX_BYTES`): after each write the least recently
  used files are removed first (a read marks use by setting the file's modification time). Only
  files of psu_opt's own names are ever removed (:data:`OWN_NAME`).
"""

from __future__ import annotations

import contextlib
import hashlib
import logging
import os
import platform
import re
import shutil
import stat
import tempfile
import time
from pathlib import Path
from typing import Iterator

log = logging.getLogger(__name__)

#: Bytes the whole cache may hold; beyond, the least recently used files are removed.
CACHE_MAX_BYTES = 200 * 2**20
#: The largest file read back (a library is well under a megabyte, a seed grid a few).
MAX_FILE_BYTES = 256 * 2**20
#: Seconds after which a temporary entry is taken for a dead process's, whatever its tag says.
STALE_S = 600.0
#: The first word of every cache file's header line.
MAGIC = b"psu_opt-cache-1"
#: psu_opt's own cache files, by name (the only files :func:`bound` removes): libraries
#: ``NAME-KEY[-api].lib`` (``.so`` before the header line) and arrays ``KEY.npz``.
OWN_NAME = re.compile(r"(?:[A-Za-z_][A-Za-z0-9_]*-[0-9a-f]{32}(?:-api)?\.(?:lib|so)|[0-9a-f]{32}\.npz)")
_TEMP = re.compile(r"\.(?:build|load|write)-(?:([0-9a-f]{8})-(\d+)-)?")
_HEADER_MAX = 512


class DamagedFile(Exception):
    """A cache file that is not what psu_opt wrote (the message says how); built again."""


def _host_tag() -> str:
    return hashlib.sha256(platform.node().encode()).hexdigest()[:8]


def temp_prefix(kind: str) -> str:
    """The prefix of a temporary entry of this process (``kind``: build, load or write)."""
    return f".{kind}-{_host_tag()}-{os.getpid()}-"


def _writable_by(st: os.stat_result) -> str:
    """Who besides the owner may write the entry of ``st``, and its mode: "group and others (mode 0777)"."""
    who = " and ".join(w for bit, w in ((0o020, "group"), (0o002, "others")) if st.st_mode & bit)
    return f"{who} (mode {stat.S_IMODE(st.st_mode):04o})"


def _ancestor_problem(folder: str) -> str | None:
    """Why someone other than the user or root could replace an entry of ``folder`` or of a folder
    above it: each must be owned by the user or root, and writable by no one else unless sticky (a
    symbolic link on the way, whose mode means nothing, only owned by the user or root)."""
    uid = os.geteuid()
    path = folder
    while True:
        st = os.lstat(path)
        if st.st_uid not in (uid, 0):
            return f"{path} is owned by uid {st.st_uid}"
        if not stat.S_ISLNK(st.st_mode) and st.st_mode & 0o022 and not st.st_mode & stat.S_ISVTX:
            return f"{path} is writable by {_writable_by(st)}"
        parent = os.path.dirname(path)
        if parent == path:
            return None
        path = parent


def _deepest_existing(path: str) -> str:
    """The deepest of ``path`` and the folders above it that exists (OSError where none does: a
    root that cannot be examined)."""
    while not os.path.lexists(path):
        parent = os.path.dirname(path)
        if parent == path:
            raise FileNotFoundError(2, "no folder above it can be examined", path)
        path = parent
    return path


def folder_problem(folder: Path | str) -> str | None:
    """Why the files of the existing ``folder`` may not be trusted (another owner, writable by group
    or others, a folder above that someone else may write), None where they may."""
    real = os.path.realpath(folder)
    st = os.lstat(real)
    if not stat.S_ISDIR(st.st_mode):
        raise NotADirectoryError(20, "not a folder", real)
    if st.st_uid != os.geteuid():
        return f"{real} is owned by uid {st.st_uid}, not by this user (uid {os.geteuid()})"
    if st.st_mode & 0o022:
        return f"{real} is writable by {_writable_by(st)}"
    return _ancestor_problem(os.path.dirname(real))


_NOTICES: set = set()


def notice_once(logger: logging.Logger, key, message: str, *args) -> None:
    """``logger.warning(message, *args)`` the first time ``key`` is seen in this process (later
    times at INFO)."""
    if key not in _NOTICES:
        _NOTICES.add(key)
        logger.warning(message, *args)
    else:
        logger.info(message, *args)


def private_folder(folder: Path, create: bool) -> Path | None:
    """``folder`` resolved (its missing folders created with mode 0700 where ``create``) where its
    files may be trusted (:func:`folder_problem`); None where it is missing (and not ``create``),
    cannot be made (logged at INFO) or may not be trusted (one notice per process). The path
    returned is the one checked, every component of it a real folder (no link left to follow)."""
    if os.name != "posix":
        log.info("psu_opt's cache is POSIX only: nothing is kept or loaded from %s", folder)
        return None
    try:
        lexical = os.path.abspath(folder)
        # The path as named (its links' owners) and as resolved; nothing is made in a folder that fails.
        problem = _ancestor_problem(_deepest_existing(lexical))
        real = os.path.realpath(lexical)
        if problem is None and not os.path.exists(real):
            if not create:
                return None
            base = _deepest_existing(real)
            problem = _ancestor_problem(base)
            missing = []
            path = real
            while path != base:
                missing.append(path)
                path = os.path.dirname(path)
            if problem is None:
                for path in reversed(missing):
                    with contextlib.suppress(FileExistsError):  # another process made it meanwhile
                        os.mkdir(path, 0o700)
            # Resolved again: what another process made meanwhile (a link) is what gets checked.
            real = os.path.realpath(lexical)
        problem = problem or folder_problem(real)
    except OSError as exc:
        log.info("cache folder %s cannot be used (%s): nothing is kept", folder, exc)
        return None
    if problem is not None:
        notice_once(log, "untrusted folder", "psu_opt's cache is not used: %s, so others could put files in "
                    "it; CasADi's virtual machine evaluates everything (make the folder yours and not writable by "
                    "group or others, e.g. chmod go-w, or set PSU_OPT_CACHE to another)", problem)
        return None
    return Path(real)


def _header(name: str, payload: bytes) -> bytes:
    return b"%s %s %d %s\n" % (MAGIC, name.encode(), len(payload), hashlib.sha256(payload).hexdigest().encode())


def write_verified(path: Path, payload: bytes) -> None:
    """``payload`` kept at ``path`` behind its header line (name, length, SHA-256), atomically."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=temp_prefix("write"))
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(_header(path.name, payload))
            fh.write(payload)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def read_regular(path: Path | str, limit: int = MAX_FILE_BYTES, touch: bool = False, own: bool = False) -> bytes | None:
    """The whole content of the regular file at ``path``; None where nothing is there. Raises
    :class:`DamagedFile` where the entry is no regular file (a link, a folder, a FIFO, a device:
    none is opened for reading, and the file is opened without blocking and without following a
    link, then checked again on its descriptor), holds more than ``limit`` bytes or cannot be read,
    or (``own``) is another user's or writable by group or others (someone else could have written
    it, header and all). ``touch``: mark the use (the file's modification time, for :func:`bound`)."""
    try:
        if not stat.S_ISREG(os.lstat(path).st_mode):
            raise DamagedFile("is not a regular file")
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_NOFOLLOW | getattr(os, "O_CLOEXEC", 0))
    except FileNotFoundError:
        return None
    except OSError as exc:  # ELOOP: a link put there since
        raise DamagedFile(f"cannot be opened ({exc.strerror})") from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise DamagedFile("is not a regular file")
        if own and st.st_uid != os.geteuid():
            raise DamagedFile(f"is owned by uid {st.st_uid}")
        if own and st.st_mode & 0o022:
            raise DamagedFile(f"is writable by {_writable_by(st)}")
        if st.st_size > limit:
            raise DamagedFile(f"is too large ({st.st_size} bytes)")
        chunks, size = [], 0
        while size <= limit:  # a file that grows while it is read stops at the limit
            chunk = os.read(fd, 1 << 20)
            if not chunk:
                break
            chunks.append(chunk)
            size += len(chunk)
        if size > limit:
            raise DamagedFile(f"is too large (more than {limit} bytes)")
        if touch:
            with contextlib.suppress(OSError):  # a read-only cache
                os.utime(fd)
    except OSError as exc:
        raise DamagedFile(f"cannot be read ({exc.strerror})") from None
    finally:
        os.close(fd)
    return b"".join(chunks)


def read_verified(path: Path, touch: bool = True) -> bytes | None:
    """The payload :func:`write_verified` kept at ``path``; None where nothing is there. Raises
    :class:`DamagedFile` where the entry is no regular file (a link, a folder, a FIFO, a device),
    is another user's or writable by others, is too large, cannot be read, or its header, length or
    digest does not match (:func:`read_regular`). ``touch``: mark the use (for :func:`bound`)."""
    data = read_regular(path, MAX_FILE_BYTES + _HEADER_MAX, touch=touch, own=True)
    if data is None:
        return None
    end = data.find(b"\n", 0, _HEADER_MAX)
    fields = data[:end].split(b" ") if end > 0 else []
    if len(fields) != 4 or fields[0] != MAGIC:
        raise DamagedFile("has no psu_opt header")
    payload = data[end + 1:]
    if fields[1] != path.name.encode():
        raise DamagedFile(f"is the file of {fields[1].decode(errors='replace')!r}")
    if fields[2] != str(len(payload)).encode():
        raise DamagedFile(f"holds {len(payload)} bytes, {fields[2].decode(errors='replace')} written")
    if fields[3] != hashlib.sha256(payload).hexdigest().encode():
        raise DamagedFile("does not match its digest")
    return payload


@contextlib.contextmanager
def private_copy(payload: bytes, folder: Path, suffix: str = ".so") -> Iterator[str]:
    """The path of a new file of this process (mode 0600) holding ``payload``, in ``folder`` (a
    checked one), else in the system's temporary folder where no one else can replace it; removed
    on exit (what the dynamic loader opened stays mapped)."""
    try:
        fd, path = tempfile.mkstemp(dir=folder, prefix=temp_prefix("load"), suffix=suffix)
    except OSError:  # a read-only cache
        tmp = tempfile.gettempdir()
        problem = _ancestor_problem(os.path.realpath(tmp))
        if problem is not None:
            raise OSError(f"no private place for a copy ({problem})") from None
        fd, path = tempfile.mkstemp(dir=os.path.realpath(tmp), prefix=temp_prefix("load"), suffix=suffix)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(payload)
        yield path
    finally:
        with contextlib.suppress(OSError):
            os.unlink(path)


def _pid_running(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def remove_stale(folder: Path, min_age_s: float = STALE_S) -> None:
    """Remove the temporary entries in ``folder`` of processes that are gone: tagged with this host
    and a pid that no longer runs, or older than ``min_age_s`` seconds."""
    host, now = _host_tag(), time.time()
    try:
        entries = list(os.scandir(folder))
    except OSError:
        return
    for entry in entries:
        m = _TEMP.match(entry.name)
        if not m:
            continue
        try:
            st = entry.stat(follow_symlinks=False)
            gone = now - st.st_mtime > min_age_s or (m.group(1) == host and not _pid_running(int(m.group(2))))
            if not gone:
                continue
            if stat.S_ISDIR(st.st_mode):
                shutil.rmtree(entry.path)
            else:
                os.unlink(entry.path)
            log.debug("removed %s, left by a process that is gone", entry.path)
        except (OSError, ValueError):
            continue


_TIDIED: set = set()


def tidy_once(folder: Path, min_age_s: float = STALE_S) -> None:
    """:func:`remove_stale` of ``folder``, once per process."""
    if folder not in _TIDIED:
        _TIDIED.add(folder)
        remove_stale(folder, min_age_s)


def bound(root: Path, keep: Path | None = None, max_bytes: int | None = None) -> None:
    """Remove psu_opt's least recently used files (:data:`OWN_NAME`) in the trusted folders of
    ``root`` until they total at most ``max_bytes`` (default :data:`CACHE_MAX_BYTES`); never ``keep``."""
    limit = CACHE_MAX_BYTES if max_bytes is None else max_bytes
    files = []
    try:
        subs = [sub for sub in os.scandir(root) if sub.is_dir(follow_symlinks=False)]
    except OSError as exc:
        log.info("cache folder %s cannot be listed (%s): not bounded", root, exc)
        return
    for sub in subs:
        try:
            if folder_problem(sub.path) is not None:
                continue
            for entry in os.scandir(sub.path):
                if OWN_NAME.fullmatch(entry.name) and entry.is_file(follow_symlinks=False):
                    st = entry.stat(follow_symlinks=False)
                    files.append((st.st_mtime_ns, st.st_size, entry.path))
        except OSError as exc:  # a folder removed or changed meanwhile: left out
            log.info("cache folder %s cannot be listed (%s): left out of the bound", sub.path, exc)
    total = sum(size for _, size, _ in files)
    keep_s = None if keep is None else os.fspath(keep)
    for _, size, path in sorted(files):
        if total <= limit:
            break
        if path == keep_s:
            continue
        with contextlib.suppress(OSError):
            os.unlink(path)
            total -= size
            log.debug("removed %s from the cache (least recently used)", path)
