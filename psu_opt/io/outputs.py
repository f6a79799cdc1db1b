"""Output files written whole or not at all (a locked temporary file, then a rename), and the check of
all of a command's outputs against its inputs before any work."""

from __future__ import annotations

import contextlib
import os
import stat
import tempfile
import time
from pathlib import Path
from typing import Iterable, Sequence

from psu_opt.io.directories import check_output_directory
from psu_opt.io.locks import _lock_exclusive
from psu_opt.io.paths import _inside_resolved, _output_path, _refusal, _umask, _writable_folder, glob_escape, same_file
from psu_opt.io.tables import format_rows


#: Suffix of write_text_atomic's temporary files (removed by the next write of the same output).
FILE_TEMP_SUFFIX = ".psu_opt.tmp"


#: How old (seconds) an unlocked temporary file of another write must be before it is taken for a
#: killed write's and removed: a live writer locks its temporary file from the moment it makes it,
#: and this covers the instant between the two.
STALE_TEMP_AGE_S = 10.0


def _remove_stale_temps(parent: Path, name: str) -> None:
    """Remove the temporary files that killed writes of ``parent/name`` left: those no live writer
    holds (its flock) that are older than :data:`STALE_TEMP_AGE_S`. Another process's write in
    progress is never touched."""
    for stale in parent.glob(f".{glob_escape(name)}.*{FILE_TEMP_SUFFIX}"):
        try:
            fd = os.open(stale, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_NOFOLLOW", 0))
        except OSError:
            continue
        try:
            st = os.fstat(fd)
            if (stat.S_ISREG(st.st_mode) and time.time() - st.st_mtime > STALE_TEMP_AGE_S
                    and _lock_exclusive(fd, wait=False)
                    and os.path.samestat(st, os.stat(stale, follow_symlinks=False))):
                os.unlink(stale)
        except OSError:
            pass
        finally:
            os.close(fd)


def write_text_atomic(path: str | Path, text: str) -> None:
    """Write ``text`` to ``path`` whole or not at all (temporary file, then rename).

    ``path`` must name a file: an empty name, ``.``, a directory, a device or a FIFO is refused.
    The temporary file is locked (flock) from its creation to its rename, so that another psu-opt
    writing the same output at once never removes it (:func:`_remove_stale_temps`): each writer's
    file is whole, and the output is the last rename's.
    """
    p = _output_path(path)
    parent = p.parent if str(p.parent) else Path(".")
    try:
        parent.mkdir(parents=True, exist_ok=True)
        _remove_stale_temps(parent, p.name)
        fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", suffix=FILE_TEMP_SUFFIX, dir=parent)
    except OSError as exc:
        raise _refusal(f"{p}: cannot write file ({exc.strerror})") from None
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            _lock_exclusive(fd, wait=True)
            os.chmod(tmp, 0o666 & ~_umask())  # as an ordinary file would be, not mkstemp's 0600
            fh.write(text)
            fh.flush()
            os.replace(tmp, p)  # while the lock is held: until then the name is this write's
    except OSError as exc:  # a full disk, a folder made read-only, a directory put in its place
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise _refusal(f"{p}: cannot write file ({exc.strerror or exc})") from None
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def text_digest(text: str) -> str:
    """SHA-256 (hex) of ``text`` as written (UTF-8): what a report names a file it comes with by."""
    import hashlib

    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def write_csv_atomic(path: str | Path, header: Sequence[str], rows: Iterable[Sequence]) -> None:
    write_text_atomic(path, format_rows(header, rows))


def check_outputs(inputs: dict[str, str | Path | None], files: dict[str, str | Path | None] | None = None,
                  directories: dict[str, str | Path | None] | None = None) -> None:
    """Refuse, before any work and writing nothing, outputs that could not be written whole or would
    destroy an input.

    ``inputs``, ``files`` and ``directories`` map what the user gave (the caller's names for them:
    ``CONFIG``, an option's flag) to the path (None: not given). A file output must be a writable
    file name; a directory output is replaced whole (:func:`atomic_directory`). No output may be the same file
    as an input (through a symbolic or hard link as well) or as another output, and no directory
    output may equal or hold an input or a file output.
    """
    given = {k: Path(v) for k, v in inputs.items() if v is not None}
    outs = {k: Path(v) for k, v in (files or {}).items() if v is not None}
    dirs = {k: Path(v) for k, v in (directories or {}).items() if v is not None}
    for what, p in outs.items():
        _output_path(p, what)
        _writable_folder(p, what)
    for what, d in dirs.items():
        check_output_directory(d, force_hint=f"give another {what}", what=what)
    seen: dict[str, Path] = {}
    for what, p in {**outs, **dirs}.items():
        for role, q in given.items():
            if same_file(p, q):
                raise _refusal(f"{p}: {what} is the same file as the {role} input ({q}); writing it would "
                               f"replace the input, so nothing was written; give another {what}")
        for other, q in seen.items():
            if same_file(p, q):
                raise _refusal(f"{p}: {what} and {other} name the same path; give another {what}")
        seen[what] = p
    for what, d in dirs.items():
        for role, q in {**{f"the {r} input": v for r, v in given.items()},
                        **{f"the {w} output": v for w, v in outs.items()}}.items():
            if _inside_resolved(q, d):
                raise _refusal(f"{d}: {what} holds {role} ({q}), which replacing the directory would delete; "
                               f"give another {what}")
