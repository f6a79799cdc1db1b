"""flock locks: a temporary file held by its writer, and the lock beside an output directory that
refuses a second psu-opt run writing it."""

from __future__ import annotations

import contextlib
import os
from pathlib import Path
from typing import Iterator

from psu_opt.io.paths import _refusal, _umask


def _lock_exclusive(fd: int, wait: bool) -> bool:
    """flock ``fd`` exclusively (``wait``: blocking); True where it is held, and where the system
    has no flock (not POSIX: nothing is locked)."""
    try:
        import fcntl
    except ImportError:  # pragma: no cover - Windows
        return True
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | (0 if wait else fcntl.LOCK_NB))
    except OSError:
        return False
    return True


#: Beside an output directory NAME, the lock file of the psu-opt process writing it (its pid inside).
LOCK_SUFFIX = ".psu_opt_lock"


def lock_holder(fd: int) -> int | None:
    """The pid written into the open lock file ``fd``, None where it holds none."""
    try:
        text = os.pread(fd, 32, 0).decode("ascii", "replace").strip()
    except OSError:
        return None
    return int(text) if text.isdigit() else None


@contextlib.contextmanager
def directory_lock(target: Path) -> Iterator[None]:
    """Hold ``.NAME.psu_opt_lock`` beside ``target`` (flock) for the block: a second psu-opt
    process that writes ``target`` meanwhile is refused in one line naming this one's pid. The
    same process may take it again inside the block. The lock file is removed at the end.
    Where the system has no flock (not POSIX) the block runs unlocked."""
    try:
        import fcntl
    except ImportError:  # pragma: no cover - Windows
        yield
        return
    lock = target.parent / f".{target.name}{LOCK_SUFFIX}"
    fd = None
    while fd is None:
        try:
            target.parent.mkdir(parents=True, exist_ok=True)
            fd = os.open(lock, os.O_RDWR | os.O_CREAT | getattr(os, "O_NOFOLLOW", 0), 0o666 & ~_umask())
        except OSError as exc:
            raise _refusal(f"{target}: cannot write beside it ({exc.strerror})") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            holder = lock_holder(fd)
            os.close(fd)
            if holder != os.getpid():
                who = f"pid {holder}" if holder is not None else "its pid not yet written"
                raise _refusal(f"{target}: is being written by another psu-opt run ({who}); wait for it to "
                               "finish, or give another {out}") from None
            fd = -1  # this process holds it further up
            break
        # A holder that finished removed the file between our open and our lock: take a fresh one.
        try:
            same = os.path.samestat(os.fstat(fd), os.stat(lock, follow_symlinks=False))
        except OSError:
            same = False
        if not same:
            os.close(fd)
            fd = None
    if fd == -1:
        yield
        return
    try:
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        yield
    finally:
        with contextlib.suppress(OSError):
            os.unlink(lock)
        os.close(fd)
