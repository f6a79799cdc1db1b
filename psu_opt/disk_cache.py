"""Arrays kept on disk between runs, beside the compiled libraries: the forward solve's seed grids.

A grid of the 3-PSU&S takes about 0.1 s to build (inverse kinematics at some 41,000 nodes), every
process that solves a forward position builds it, and it depends only on the geometry and the
workspace box. It is kept in ``$PSU_OPT_CACHE/<kind>`` (else the per-user cache's, as
:func:`psu_opt.compiled.cache_dir`), keyed by a hash of what it is computed from and of psu_opt's
whole source (any changed module computes afresh; reading it costs about 5 ms once per process).
The arrays read back are the ones written, bit for bit.

The file ``KEY.npz`` is NumPy's ``.npz`` behind psu_opt's header line (its name, length and SHA-256,
:mod:`psu_opt.cache_files`), read only from a folder no one else may write, only where it is a
regular file (opened without blocking), and only where it matches its digest; its arrays are then
read without pickles and checked against what the caller expects (names, float64, shapes with
their shared dimensions, every value finite) before use. A file that fails any of this is computed
again and replaced; one that cannot be written is no error. POSIX only.
"""

from __future__ import annotations

import functools
import hashlib
import io
import logging
import os
import platform
from pathlib import Path
from typing import Callable, Mapping

import numpy as np

from psu_opt import cache_files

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


#: The shape a caller expects of each cached array: a number per fixed dimension, a name per
#: dimension that must be the same wherever that name appears (and at least 1).
Shapes = Mapping[str, tuple]


def arrays_problem(arrays: Mapping[str, np.ndarray], expect: Shapes) -> str | None:
    """Why ``arrays`` are not what ``expect`` describes (other names, not float64, another shape,
    a named dimension that differs between arrays or is 0, a value not finite); None where they are."""
    if set(arrays) != set(expect):
        return f"arrays {sorted(arrays)}, expected {sorted(expect)}"
    sizes: dict[str, int] = {}
    for name, shape in expect.items():
        a = arrays[name]
        if a.dtype != np.float64:
            return f"{name} is {a.dtype}, expected float64"
        if a.ndim != len(shape):
            return f"{name} has shape {a.shape}, expected {tuple(shape)}"
        for got, want in zip(a.shape, shape):
            if isinstance(want, str):
                if got < 1:
                    return f"{name} has shape {a.shape}, with no {want}"
                if sizes.setdefault(want, got) != got:
                    return f"{name} has shape {a.shape}, its {want} dimension {got} against {sizes[want]}"
            elif got != want:
                return f"{name} has shape {a.shape}, expected {tuple(shape)}"
        if not np.isfinite(a).all():
            return f"{name} holds values that are not finite"
    return None


def _read(path: Path, expect: Shapes) -> dict[str, np.ndarray] | None:
    """The arrays kept at ``path`` where they are whole and as expected, else None (the reason
    logged at INFO)."""
    try:
        payload = cache_files.read_verified(path)
        if payload is None:
            return None
        with np.load(io.BytesIO(payload), allow_pickle=False) as stored:
            arrays = {name: stored[name] for name in stored.files}
        problem = arrays_problem(arrays, expect)
        if problem is None:
            return arrays
    except cache_files.DamagedFile as exc:
        problem = str(exc)
    except Exception as exc:  # not an npz, object arrays, a header NumPy refuses
        problem = f"cannot be read ({type(exc).__name__}: {exc})"[:300]
    log.info("cached arrays %s: %s; computing them again", path, problem)
    return None


def cached_arrays(kind: str, key: tuple, compute: Callable[[], dict[str, np.ndarray]],
                  expect: Shapes) -> dict[str, np.ndarray]:
    """``compute()``'s named arrays, read from the cache where this ``key`` (hashed with psu_opt's
    source and NumPy's and CasADi's versions) was stored before and the arrays are as ``expect``
    says (:func:`arrays_problem`), else computed and stored."""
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
    folder = cache_files.private_folder(root / kind, create=True)
    if folder is None:
        return compute()
    cache_files.tidy_once(folder)
    path = folder / f"{h.hexdigest()[:32]}.npz"
    arrays = _read(path, expect)
    if arrays is not None:
        return arrays
    arrays = compute()
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    try:
        cache_files.write_verified(path, buffer.getvalue())
        cache_files.bound(folder.parent, keep=path)
    except OSError as exc:
        log.info("cannot keep %s in the cache (%s)", kind, exc)
    return arrays
