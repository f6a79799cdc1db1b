"""Paths checked before anything is written: names within NAME_MAX and PATH_MAX, writable folders,
whether two paths name one file, glob escaping; and the refusal that names the options (``{out}``).
"""

from __future__ import annotations

import contextlib
import os
import re
from pathlib import Path

from psu_opt.exceptions import InputError, OptionError, option_names


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def glob_escape(name: str) -> str:
    """``name`` with glob's special characters taken literally."""
    return re.sub(r"([*?\[])", r"[\1]", name)


#: The options that io's messages name as ``{name}`` (:class:`~psu_opt.exceptions.OptionError`):
#: the output, the permission to replace a directory, a report folder.
OPTIONS = ("out", "force", "report")


def _refusal(text: str) -> InputError:
    """The refusal ``text``: an :class:`OptionError` where it names any of :data:`OPTIONS` as
    ``{name}`` (the CLI writes them as its flags), else an :class:`InputError`."""
    names = option_names(text, OPTIONS)
    return OptionError(text, names) if names else InputError(text)


def _output_path(path: str | Path, what: str = "{out}") -> Path:
    """``path`` checked as a file to write: a name, not a directory, a device or a FIFO, and
    short enough for the file system together with the temporary name it is written under.
    ``what`` names the output in the messages (``{out}``: the option ``out``, see :func:`_refusal`)."""
    text = str(path)
    if not text.strip() or text.strip() in (".", "..") or text.endswith(("/", "\\")):
        raise _refusal(f"{what}: expected a file name, got {text!r}")
    p = Path(path)
    _check_name_lengths(p, what)  # first: asking about a name too long is an OSError
    if p.exists() and not p.is_file():
        kind = "a directory" if p.is_dir() else "not a regular file (a device or a FIFO?)"
        raise _refusal(f"{p}: {kind}; give a file name to write")
    return p


#: The longest name of one path component (bytes) on common file systems, and of a whole path.
NAME_MAX, PATH_MAX = 255, 4096
#: What a temporary name adds to an output file's name (".NAME.<8 random>.psu_opt.tmp"), with room
#: to spare; and what psu-opt adds to an output directory's name for the folders and files beside
#: it (".NAME.old.<8 random>.psu_opt_tmp", ".NAME.psu_opt_trials", ".NAME.psu_opt_lock").
TEMP_NAME_EXTRA, _NAME_DECORATION = 30, 32


def _check_name_lengths(p: Path, what: str) -> None:
    """Refuse, before any work, a name the file system would refuse after it: the output's own name
    (with its temporary's additions), a folder still to be created, or the whole path."""
    full = Path(os.path.abspath(p))
    if len(os.fsencode(str(full))) + TEMP_NAME_EXTRA > PATH_MAX:
        raise _refusal(f"{what}: the path is {len(os.fsencode(str(full)))} bytes long; at most "
                       f"{PATH_MAX - TEMP_NAME_EXTRA} can be written")
    name = len(os.fsencode(full.name))
    if name + TEMP_NAME_EXTRA > NAME_MAX:
        raise _refusal(f"{what}: the name {_shown(full.name)} is {name} bytes long; at most "
                       f"{NAME_MAX - TEMP_NAME_EXTRA} bytes can be written (the file system takes {NAME_MAX}, and "
                       "psu-opt writes under a temporary name first)")
    for part in full.parents:
        if os.path.lexists(part):
            break
        if len(os.fsencode(part.name)) > NAME_MAX:
            raise _refusal(f"{what}: the folder name {_shown(part.name)} is {len(os.fsencode(part.name))} bytes "
                           f"long; the file system takes at most {NAME_MAX}")


def _shown(name: str) -> str:
    return repr(name if len(name) <= 40 else name[:40] + "...")


def same_file(a: str | Path, b: str | Path) -> bool:
    """Whether two paths name one file: the same inode (a symlink or a hard link), or the same
    path once links and ``..`` are resolved (for a path not yet there, or a dangling link)."""
    with contextlib.suppress(OSError, ValueError):
        if os.path.samefile(a, b):
            return True
    return os.path.realpath(a) == os.path.realpath(b)


def _inside_resolved(path: str | Path, folder: str | Path) -> bool:
    """Whether ``path`` is ``folder`` or lies somewhere below it (through links, ``..`` and an
    absolute or relative spelling too). Not :func:`_path_within`, which compares paths as written."""
    real = Path(os.path.realpath(path))
    return any(same_file(p, folder) for p in (real, *real.parents))


def _writable_folder(p: Path, what: str) -> None:
    """The folder ``p`` goes into, or the nearest existing folder above it, must be one that can
    be written (the missing ones are created when it is written)."""
    folder = Path(os.path.abspath(p)).parent
    while not os.path.lexists(folder):
        folder = folder.parent
    if not folder.is_dir():
        raise _refusal(f"{p}: {folder} is not a directory, so {what} cannot be written there")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise _refusal(f"{p}: cannot write there ({folder} is not writable); give another {what}")


def _name_max(folder: Path) -> int:
    try:
        return os.pathconf(folder, "PC_NAME_MAX")
    except (OSError, ValueError, AttributeError):
        return 255


def _existing_ancestor(p: Path) -> Path:
    p = Path(os.path.abspath(p))
    while not os.path.lexists(p) and p != p.parent:
        p = p.parent
    return p


def _path_within(child: Path, folder: Path) -> bool:
    """Whether ``child`` is ``folder`` or below it, as paths (no link is followed)."""
    return child == folder or folder in child.parents
