"""Arrays kept on disk between runs, beside the compiled libraries: the forward solve's seed grids.

A grid of the 3-PSU&S takes about 0.1 s to build (inverse kinematics at some 41,000 nodes), every
process that solves a forward position builds it, and it depends only on the geometry and the
workspace box. It is kept in ``$PSU_OPT_CACHE/<kind>`` (else the per-user cache's, as
:func:`psu_opt.compiled.cache_dir`), keyed by a hash of what it is computed from and of psu_opt's
whole source (any changed module computes afresh; reading it costs about 5 ms once per process).
The arrays read back are the ones written, bit for bit. A file that cannot be read is computed
again; one that cannot be written is no error.
"""

from __future__ import annotations

import functools
import hashlib
import logging
import os
import platform
import tempfile
from pathlib import Path
from typing import Callable

import numpy as np

log = logging.getLogger(__name__)


def cache_root() -> Path | None:
    """``$PSU_OPT_CACHE``, else ``$XDG_CACHE_HOME/psu_opt``, else ``~/.cache/psu_opt``; None where
    that is no absolute path (no home folder found: nothing is kept, rather than a ``~`` folder
    made in the working directory)."""
    root = os.environ.get("PSU_OPT_CACHE")
    if not root:
        xdg = os.environ.get("XDG_CACHE_HOME")
        root = os.path.join(xdg, "psu_opt") if xdg else os.path.join(os.path.expanduser("~"), ".cache", "psu_opt")
    path = Path(root)
    return path if path.is_absolute() else None


@functools.lru_cache(maxsize=1)
def source_digest() -> str:
    """A hash of every module of the installed psu_opt, by path and content."""
    root = Path(__file__).resolve().parent
    h = hashlib.sha256()
    for f in sorted(root.rglob("*.py")):
        h.update(str(f.relative_to(root)).encode())
        h.update(b"\0")
        h.update(f.read_bytes())
    return h.hexdigest()


def cached_arrays(kind: str, key: tuple, compute: Callable[[], dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """``compute()``'s named arrays, read from the cache where this ``key`` (hashed with psu_opt's
    source and NumPy's and CasADi's versions) was stored before, else computed and stored."""
    import casadi as cs

    h = hashlib.sha256()
    from psu_opt import __version__

    for part in (kind, repr(key), source_digest(), __version__, np.__version__, cs.__version__, platform.machine(),
                 repr(platform.libc_ver())):
        h.update(part if isinstance(part, bytes) else part.encode())
        h.update(b"\0")
    root = cache_root()
    if root is None:
        return compute()
    path = root / kind / f"{h.hexdigest()[:32]}.npz"
    try:
        with np.load(path, allow_pickle=False) as stored:
            return {name: stored[name] for name in stored.files}
    except FileNotFoundError:
        pass
    except Exception as exc:  # a truncated or foreign file: computed again, and replaced
        log.info("cached arrays %s are unreadable (%s): computing them again", path, exc)
    arrays = compute()
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".write-", suffix=".npz")
        try:
            with os.fdopen(fd, "wb") as fh:
                np.savez(fh, **arrays)
            os.replace(tmp, path)
        except BaseException:
            os.unlink(tmp)
            raise
    except OSError as exc:
        log.info("cannot keep %s in the cache (%s)", kind, exc)
    return arrays
