"""Rewrite a user's file in place without losing a write: ``psu-opt register --in-place``.

A read-modify-write of a config by two processes at once loses one of them unless the whole of it
is serialised, so :func:`locked_rewrite` holds an exclusive ``flock`` on a sidecar file beside the
file's resolved target (``.NAME.psu_opt_lock``) from before the file is read until after the new
text is renamed into place. The lock is on a sidecar, not the file: the rename gives the file a new
inode, and a lock on the old one would no longer exclude anybody. A second run waits for the lock
(at most :data:`LOCK_WAIT_S` seconds, saying once that it waits), then reads the file as the first
left it, so both results are kept.

What stays as it was:

- A symbolic link (or a chain of them) stays a link: the target is rewritten, in its own folder
  (the temporary file and the rename are there, so the rename never crosses file systems).
- The file's permission bits, and its owner and group where the process may set them.
- A file the user does not mean to be written is refused, not replaced: one that is not writable
  by this process (``os.access``) or that has no write bit at all (mode 0444, 0000: checked by the
  bits too, since for root ``os.access`` says yes to any file; for root, the owner's write bit:
  0464 is read-only to its owner), one in a folder the process cannot write or whose write bits
  are all off, and one with other hard links (a rename would leave them holding the old text).
- A file that another program (one that does not take the lock) changes between the read and the
  rename is not overwritten: its bytes are compared just before the rename, and a change is an
  :class:`~psu_opt.exceptions.InputError` with nothing written.

POSIX only: where there is no ``fcntl.flock`` the rewrite runs unlocked. So does one on a file
system that takes no locks (some network and FUSE mounts answer ``ENOLCK`` or ``EOPNOTSUPP``),
with a notice: a second run at once is then caught by the check before the rename (it is refused,
not made to wait); only a write in the instant between that check and the rename can be lost.
"""

from __future__ import annotations

import contextlib
import errno
import hashlib
import logging
import os
import stat
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

from psu_opt.exceptions import InputError
from psu_opt.io import LOCK_SUFFIX, MAX_YAML_BYTES, STALE_TEMP_AGE_S, glob_escape, read_bytes
from psu_opt.io.locks import lock_holder

log = logging.getLogger(__name__)

#: How long a second run waits for the lock before it gives up (seconds); a ``register`` holds it
#: for about a second.
LOCK_WAIT_S = 60.0
#: How often a waiting run tries the lock again (seconds).
LOCK_POLL_S = 0.05
#: Suffix of the temporary file the new text is written to before the rename; one left by a
#: killed run is removed by the next run that holds the lock.
REWRITE_SUFFIX = ".psu_opt_rewrite"
#: The longest part of the file's name that goes into the lock's and the temporary's names (bytes):
#: with what they add, a name of 255 bytes would be too long for the file system.
_NAME_PART_BYTES = 200


def _name_part(name: str) -> str:
    raw = os.fsencode(name)
    if len(raw) <= _NAME_PART_BYTES:
        return name
    digest = hashlib.sha256(raw).hexdigest()[:12]
    return os.fsdecode(raw[:_NAME_PART_BYTES - 13]).rstrip("\udc80\udcff") + "." + digest


def lock_path(target: Path) -> Path:
    """The sidecar lock file of ``target`` (a resolved path)."""
    return target.parent / f".{_name_part(target.name)}{LOCK_SUFFIX}"


def _octal(mode: int) -> str:
    return f"{stat.S_IMODE(mode):04o}"


def resolved_target(path: str | Path) -> Path:
    """The regular file that ``path`` names, through any symbolic links; an InputError where there
    is none (a missing file, a dangling link or a loop of links, a folder, a FIFO)."""
    p = Path(path)
    try:
        real = Path(os.path.realpath(p, strict=True))
    except OSError as exc:
        if os.path.islink(p):
            what = "a loop of symbolic links" if exc.errno == errno.ELOOP else "a symbolic link to a file that is not there"
            raise InputError(f"{p}: {what} ({os.path.realpath(p)}); --in-place rewrites the file a link names") from None
        raise InputError(f"{p}: cannot read file ({exc.strerror})") from None
    if not real.is_file():
        raise InputError(f"{p}: not a regular file; --in-place rewrites a file")
    return real


def _as_root() -> bool:
    return getattr(os, "geteuid", lambda: -1)() == 0


def check_rewritable(shown: str | Path, target: Path) -> os.stat_result:
    """Refuse (InputError) a ``target`` that --in-place must not replace (module docstring);
    ``shown`` is the path as the user gave it. Returns the target's status."""
    try:
        st = os.stat(target)
        folder_st = os.stat(target.parent)
    except OSError as exc:
        raise InputError(f"{shown}: cannot read file ({exc.strerror})") from None
    where = f"{shown}" + (f" (a link to {target})" if os.path.islink(shown) else "")
    if not os.access(target, os.W_OK) or not st.st_mode & 0o222:
        raise InputError(f"{where}: read-only (mode {_octal(st.st_mode)}); --in-place does not replace a file "
                         "that is not writable: make it writable (chmod u+w) or write --out; nothing was written")
    if _as_root() and not st.st_mode & stat.S_IWUSR:  # root may write anything: the owner's bit says
        raise InputError(f"{where}: read-only for its owner (mode {_octal(st.st_mode)}); --in-place does not "
                         "replace a file its owner may not write: chmod u+w, or write --out; nothing was written")
    if not os.access(target.parent, os.W_OK | os.X_OK) or not folder_st.st_mode & 0o222:
        raise InputError(f"{where}: its folder {target.parent} is not writable (mode {_octal(folder_st.st_mode)}), and "
                         "--in-place replaces the file there; write --out instead; nothing was written")
    if st.st_nlink > 1:
        raise InputError(f"{where}: has {st.st_nlink} hard links; replacing it would leave the other names with the "
                         "old text: write --out, or remove the other links; nothing was written")
    return st


def utf8_text(shown: str, data: bytes) -> str:
    """``data`` decoded as UTF-8, as the file has it (a byte-order mark and line endings kept)."""
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise InputError(f"{shown}: not UTF-8 text (byte {exc.start}); save it as UTF-8") from None


@dataclass
class Rewrite:
    """The file being rewritten, read inside the lock: ``text`` (UTF-8, as the file has it)."""

    shown: str
    target: Path
    data: bytes
    status: os.stat_result
    #: Whether the sidecar lock is held: without it a temporary file may be another run's.
    locked: bool = True

    @property
    def text(self) -> str:
        return utf8_text(self.shown, self.data)

    def write(self, text: str) -> None:
        """Replace the target with ``text`` (temporary file in its folder, then rename), its mode and
        owner kept; refused where the file changed since it was read."""
        folder, part = self.target.parent, _name_part(self.target.name)
        for stale in folder.glob(f".{glob_escape(part)}.*{REWRITE_SUFFIX}"):
            with contextlib.suppress(OSError):  # a killed run's: nobody else writes it while we hold the lock
                st = os.stat(stale, follow_symlinks=False)
                if stat.S_ISREG(st.st_mode) and (self.locked or time.time() - st.st_mtime > STALE_TEMP_AGE_S):
                    stale.unlink()
        try:
            fd, tmp = tempfile.mkstemp(prefix=f".{part}.", suffix=REWRITE_SUFFIX, dir=folder)
        except OSError as exc:
            raise InputError(f"{self.shown}: cannot write in {folder} ({exc.strerror}); nothing was written") from None
        try:
            try:
                with contextlib.suppress(OSError):  # as root, or a group the user is in; else the user's own
                    os.fchown(fd, self.status.st_uid, self.status.st_gid)
                os.fchmod(fd, stat.S_IMODE(self.status.st_mode))
                with os.fdopen(fd, "wb") as fh:
                    fh.write(text.encode("utf-8"))
                    fh.flush()
                    os.fsync(fh.fileno())
            except OSError as exc:
                raise InputError(f"{self.shown}: cannot write in {folder} ({exc.strerror}); nothing was "
                                 "written") from None
            self._unchanged()
            try:
                os.replace(tmp, self.target)
            except OSError as exc:  # an immutable file (chattr +i), a mount gone read-only
                raise InputError(f"{self.shown}: cannot replace {self.target} ({exc.strerror}); nothing was "
                                 "written") from None
        except BaseException:
            with contextlib.suppress(OSError):
                os.unlink(tmp)
            raise
        with contextlib.suppress(OSError):  # the rename itself made durable
            dir_fd = os.open(folder, os.O_RDONLY)
            try:
                os.fsync(dir_fd)
            finally:
                os.close(dir_fd)

    def _unchanged(self) -> None:
        try:
            st = os.stat(self.target, follow_symlinks=False)
            same = (st.st_ino, st.st_dev) == (self.status.st_ino, self.status.st_dev) and \
                read_bytes(self.target, MAX_YAML_BYTES) == self.data
        except (OSError, InputError):
            same = False
        if not same:
            raise InputError(f"{self.shown}: changed while register was working on it (another program wrote it); "
                             "nothing was written: run register again")


#: What ``flock`` answers on a file system that takes no locks (rather than "held by another").
_NO_LOCKS = frozenset({errno.ENOLCK, errno.EOPNOTSUPP, errno.ENOTSUP, errno.ENOSYS, errno.EINVAL, errno.EBADF})


def _open_lock(shown: str, lock: Path) -> int:
    """The lock file, opened (made where absent) without following a link or blocking on a FIFO;
    an InputError where it cannot be, or is no regular file."""
    fd: int | None
    flags = getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_NONBLOCK", 0)
    try:
        try:
            fd = os.open(lock, os.O_RDWR | os.O_CREAT | flags, 0o666)
        except PermissionError:  # another user's lock file: a lock taken through a read-only one is as good
            fd = os.open(lock, os.O_RDONLY | flags)
    except OSError as exc:
        if exc.errno == errno.ELOOP:
            raise InputError(f"{shown}: its lock file {lock} is a symbolic link; remove it (psu-opt makes its own); "
                             "nothing was written") from None
        if exc.errno != errno.EISDIR:
            raise InputError(f"{shown}: cannot make its lock file {lock} ({exc.strerror}); nothing was "
                             "written") from None
        fd = None
    if fd is None or not stat.S_ISREG(os.fstat(fd).st_mode):
        if fd is not None:
            os.close(fd)
        raise InputError(f"{shown}: its lock file {lock} is not a regular file; remove it (psu-opt makes its own); "
                         "nothing was written")
    return fd


@contextlib.contextmanager
def _lock(shown: str, target: Path, wait_s: float) -> Iterator[bool]:
    """Hold the sidecar lock of ``target`` for the block, waiting at most ``wait_s`` for it; yields
    whether it is held (False: the file system takes no locks, or there is no flock)."""
    try:
        import fcntl
    except ImportError:  # pragma: no cover - not POSIX
        yield False
        return
    lock = lock_path(target)
    deadline, told = time.monotonic() + wait_s, False
    while True:
        fd = _open_lock(shown, lock)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            if exc.errno in _NO_LOCKS:
                os.close(fd)
                with contextlib.suppress(OSError):
                    os.unlink(lock)
                log.warning("%s: its file system takes no locks (%s): a second register --in-place at once is "
                            "refused before it writes, not made to wait", shown, exc.strerror)
                yield False
                return
            holder = lock_holder(fd)
            os.close(fd)
            who = f"pid {holder}" if holder is not None else "another process"
            if time.monotonic() >= deadline:
                raise InputError(f"{shown}: another psu-opt run ({who}) has held its lock ({lock}) for more than "
                                 f"{wait_s:g} s; nothing was written: run register again when it has finished") from None
            if not told:
                log.warning("%s: waiting for another psu-opt run (%s) to finish writing it (at most %g s)",
                            shown, who, wait_s)
                told = True
            time.sleep(LOCK_POLL_S)
            continue
        # A holder that finished removed the lock file between our open and our lock: take a fresh one.
        try:
            same = os.path.samestat(os.fstat(fd), os.stat(lock, follow_symlinks=False))
        except OSError:
            same = False
        if same:
            break
        os.close(fd)
    try:
        with contextlib.suppress(OSError):  # who holds it, for the message of a run that waits
            os.ftruncate(fd, 0)
            os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        yield True
    finally:
        with contextlib.suppress(OSError):  # while still held: a run that opened it meanwhile sees it gone
            os.unlink(lock)
        os.close(fd)


@contextlib.contextmanager
def locked_rewrite(path: str | Path, wait_s: float | None = None) -> Iterator[Rewrite]:
    """Yield the file ``path`` names (its resolved target) read under its sidecar lock; the block
    computes the new text and calls :meth:`Rewrite.write`. The lock is held until the block ends
    (module docstring). Refusals are :class:`~psu_opt.exceptions.InputError` with nothing written."""
    shown = str(path)
    target = resolved_target(path)
    check_rewritable(shown, target)
    with _lock(shown, target, LOCK_WAIT_S if wait_s is None else wait_s) as locked:
        if resolved_target(path) != target:  # the link was pointed elsewhere while we waited
            raise InputError(f"{shown}: the symbolic link now names another file than when register started; "
                             "nothing was written: run register again")
        st = check_rewritable(shown, target)  # as it is now that the lock is ours
        yield Rewrite(shown, target, read_bytes(target, MAX_YAML_BYTES), st, locked)
