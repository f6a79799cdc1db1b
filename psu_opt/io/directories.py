"""Output directories replaced whole: checked before any work, written in a temporary folder and
swapped into place in one step (Linux ``renameat2``), with what a killed run left cleaned up; and
the private folders psu-opt keeps beside an output."""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from pathlib import Path
from typing import Iterable, Iterator

from psu_opt.io.locks import directory_lock
from psu_opt.io.paths import _NAME_DECORATION, _existing_ancestor, _name_max, _path_within, _refusal, _umask, glob_escape


#: The file psu-opt writes into every output directory it creates; a directory without it is
#: the user's, and ``atomic_directory`` does not replace it unless forced.
OUTPUT_MARKER = ".psu_opt_output"
#: Suffix of the temporary directories of ``atomic_directory``, removed at the next run.
TEMP_SUFFIX = ".psu_opt_tmp"


def _exchange(a: Path, b: Path) -> bool:
    """Swap two paths in one step (Linux renameat2 with RENAME_EXCHANGE); False where unsupported."""
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        renameat2 = libc.renameat2
    except (OSError, AttributeError):
        return False
    at_fdcwd, rename_exchange = -100, 2
    ok = renameat2(at_fdcwd, os.fsencode(str(a)), at_fdcwd, os.fsencode(str(b)), rename_exchange) == 0
    return ok


#: Written into a temporary output directory once it is complete, just before it is moved into place.
COMPLETE_MARKER = ".psu_opt_complete"


def _remove_stale(target: Path) -> None:
    """Clean up after a killed run: a complete new output that did not reach ``target`` (only
    possible with the two-rename fallback) is moved there; other temporary folders are removed."""
    stale = [p for p in target.parent.glob(f".{glob_escape(target.name)}.*{TEMP_SUFFIX}")
             if p.is_dir() and ((p / OUTPUT_MARKER).exists() or not any(p.iterdir()))]
    if not target.exists():
        for p in stale:
            if (p / COMPLETE_MARKER).exists():
                os.replace(p, target)
                stale.remove(p)
                break
    for p in stale:
        shutil.rmtree(p, ignore_errors=True)


@contextlib.contextmanager
def atomic_directory(path: str | Path, force: bool = False, force_hint: str = "give {force} to replace it, "
                     "or another {out}", inputs: Iterable[str | Path] = ()) -> Iterator[Path]:
    """Yield a temporary directory that replaces ``path`` only if the block succeeds.

    - ``path`` is checked first (:func:`check_output_directory`): a non-empty directory that
      psu-opt did not write (no OUTPUT_MARKER in it) is refused unless ``force``, and so is one
      that holds any of ``inputs``, a file, a symbolic link, a name too long or a read-only place.
    - ``path`` is locked for the block (:func:`directory_lock`): a second psu-opt writing it is
      refused, and never touches this one's temporary folder.
    - The replacement is one atomic exchange where the system offers it (Linux), so ``path`` is
      always either the old complete output or the new one. Elsewhere it is two renames: a kill
      between them leaves the complete new output in a temporary folder beside ``path``
      (``.NAME.*.psu_opt_tmp``) and nothing at ``path``; the next run moves it into place.
    - Other temporary folders left by a killed run are removed at the next one.
    """
    target = check_output_directory(path, force, force_hint, inputs)
    with directory_lock(target):
        check_output_directory(target, force, force_hint, inputs)  # as it is now that it is ours
        try:
            target.parent.mkdir(parents=True, exist_ok=True)
            _remove_stale(target)
            tmp = Path(tempfile.mkdtemp(prefix=f".{target.name}.", suffix=TEMP_SUFFIX, dir=target.parent))
            os.chmod(tmp, 0o777 & ~_umask())  # as an ordinary directory would be, not mkdtemp's 0700
            (tmp / OUTPUT_MARKER).write_text("written by psu-opt; psu-opt may replace this directory\n")
        except OSError as exc:
            raise _refusal(f"{target}: cannot write there ({exc.strerror})") from None
        try:
            yield tmp
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        (tmp / COMPLETE_MARKER).write_text("")
        if target.exists():
            if _exchange(tmp, target):
                shutil.rmtree(tmp, ignore_errors=True)  # now the old output
                return
            old = Path(tempfile.mkdtemp(prefix=f".{target.name}.old.", suffix=TEMP_SUFFIX, dir=target.parent))
            (old / OUTPUT_MARKER).write_text("")
            os.replace(target, old / "previous")
            os.replace(tmp, target)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, target)


def check_output_directory(path: str | Path, force: bool = False, force_hint: str = "give {force} to replace it, "
                           "or another {out}", inputs: Iterable[str | Path] = (), what: str = "{out}") -> Path:
    """``path`` checked as an output directory to replace whole, before any work; the Path.

    Refused, each in one line: an empty name, ``.`` or ``..``; a name (or a folder on the way)
    longer than the system takes with psu-opt's temporary names beside it; a file where a
    directory is wanted, at ``path`` or on the way to it; a symbolic link; a folder where nothing
    can be written; a non-empty directory psu-opt did not write, unless ``force``; and, forced
    or not, a directory that is, or holds, any of ``inputs`` (literally or through symbolic links),
    since replacing it would delete what the run reads. Nothing is created. ``what`` names the
    option in the messages.
    """
    text = str(path)
    if not text.strip() or text.strip() in (".", ".."):
        raise _refusal(f"{what}: expected a directory name other than {text!r}")
    target = Path(path)
    if target.name in ("", ".", ".."):
        raise _refusal(f"{what}: expected a directory name, got {text!r} (it ends in {target.name or '/'!r})")
    anchor = _existing_ancestor(target)
    limit = _name_max(anchor if anchor.is_dir() else anchor.parent)
    for part in Path(os.path.abspath(target)).parts:
        size = len(os.fsencode(part))
        if size > limit:
            raise _refusal(f"{target}: the name {part[:40]!r}... is {size} bytes long; the system takes at most {limit}")
    if len(os.fsencode(target.name)) > limit - _NAME_DECORATION:
        raise _refusal(f"{target}: the name is {len(os.fsencode(target.name))} bytes long; psu-opt needs it at "
                       f"most {limit - _NAME_DECORATION} bytes, to keep its temporary folders beside it")
    if target.is_symlink():
        raise _refusal(f"{target}: is a symbolic link; give the directory it points to, or another {what}")
    if os.path.lexists(target) and not target.is_dir():
        raise _refusal(f"{target}: exists and is not a directory; give another {what}")
    absolute = Path(os.path.abspath(target))
    # The folder psu-opt writes in: DIR's own, or the nearest one that exists on the way to it.
    where = absolute.parent if anchor == absolute else anchor
    if not where.is_dir():
        raise _refusal(f"{where}: is not a folder, where {target} needs one; give another {what}")
    if not os.access(where, os.W_OK | os.X_OK):
        raise _refusal(f"{where}: cannot write there (permission denied); give another {what}")
    if target.is_dir():
        real = Path(os.path.realpath(target))
        for given in inputs:
            for form in (Path(os.path.abspath(given)), Path(os.path.realpath(given))):
                if _path_within(form, absolute) or _path_within(form, real):
                    raise _refusal(f"{target}: holds {given}, which this run reads; psu-opt replaces the "
                                   f"directory whole, so give another {what}")
        try:
            empty = not any(target.iterdir())
        except OSError as exc:
            raise _refusal(f"{target}: cannot read the directory ({exc.strerror}); give another {what}") from None
        if not empty and not (target / OUTPUT_MARKER).exists() and not force:
            raise _refusal(f"{target}: a non-empty directory that psu-opt did not write; {force_hint}")
    return target


def check_private_folder(folder: Path, pattern: str = "*") -> None:
    """``folder``, a folder psu-opt keeps for itself beside an output, checked before any work:
    it may be absent; if present it must be a real folder (not a symbolic link, not a file) that
    psu-opt can read and write, and every entry matching ``pattern`` a regular file it can read
    and write. Each problem is one line."""
    if folder.is_symlink():
        raise _refusal(f"{folder}: is a symbolic link; psu-opt keeps its own files there, so it must be a "
                       "folder of psu-opt's (remove the link, or give another {out})")
    if not os.path.lexists(folder):
        return
    if not folder.is_dir():
        raise _refusal(f"{folder}: exists and is not a folder; psu-opt keeps its own files there (remove it, "
                       "or give another {out})")
    if not os.access(folder, os.R_OK | os.W_OK | os.X_OK):
        raise _refusal(f"{folder}: cannot read and write there (permission denied); psu-opt keeps its own "
                       "files there")
    for entry in folder.glob(pattern):
        if entry.is_symlink() or not entry.is_file():
            raise _refusal(f"{entry}: is not a regular file; psu-opt keeps its own files there (remove it, "
                           "or give another {out})")
        if not os.access(entry, os.R_OK | os.W_OK):
            raise _refusal(f"{entry}: cannot read and write it (permission denied)")
