"""Compiled batch evaluation of CasADi Functions: C code generation, a C compiler, a disk cache.

A Function is written out with CasADi's ``CodeGenerator``, together with a small C loop that
evaluates it over N instances laid out one after the other, compiled into a shared library with
the system's C compiler and loaded with ``ctypes``. The library is cached on disk, keyed by a hash
of the Function's serialized form, the compiler (its resolved path and the first line of its
``--version``), its flags, and the CasADi version, so that its compilation is paid once per geometry
per machine.

The flags keep every floating-point operation as CasADi's virtual machine performs it: no
``-ffast-math``, ``-ffp-contract=off`` so that no multiply-add is fused into one rounding, and
``-fno-builtin``, so that every libm call stays the libm call the VM makes. The compiled outputs are
then the virtual machine's doubles, bit for bit, in the same memory order (``tests/test_compiled.py``,
``benchmarks/bench_compiled.py``).

Two uses:
- :func:`external`, by default: the Jacobian that every Newton step of a rootfinder evaluates
  (:func:`psu_opt.numerics.newton_rootfinder`), handed to CasADi as a ``casadi.external`` Function.
  That Jacobian on the VM was most of a forward solve's time; compiled at -O1 (about 1 s per
  geometry, once per machine) the forward solve of 54 poses runs about 2.5 times faster, and the
  main job takes about 0.7 times the CPU (benchmarks/bench_compiled.py; README).
- :func:`load` and :func:`cached`: a batched Function through a compiled batch loop
  (:class:`psu_opt.numerics.MapCache`). By default only a large one, once it has taken its share of
  the VM in a process or where its library is cached (the largest take seconds to compile, so a
  command that evaluates them a few times would pay more than it saves); with
  ``PSU_OPT_COMPILE=1`` every one from its first call. A Function that calls a rootfinder cannot
  be generated and stays on the VM.

What is loaded, and from where (POSIX only; :mod:`psu_opt.cache_files`): a library is loaded only
from a cache folder owned by the user and writable by no group or other user, below folders no one
else may change (otherwise the VM is used, with one notice per process); each library file carries
the length and SHA-256 of its bytes, recorded when it was built, and is read whole (a regular file
only, opened without blocking or following a link), checked, and loaded from a private copy of
the checked bytes, so that a truncated, flipped or swapped file is compiled again and never loaded;
each library also returns its own cache key (``psu_key()``), checked before it is used, so that no
library serves another Function, however alike their inputs and outputs. A compilation (and the
compiler's ``--version``) is bounded in time (:data:`COMPILE_TIMEOUT_S`) and its whole process
group killed when it runs over; a compiler that ran over is not used again in the process. Build
folders of compilations that were killed are removed by the next process that
uses the folder, and the cache is bounded (:data:`psu_opt.cache_files.CACHE_MAX_BYTES`, least
recently used first).

Environment:
- ``PSU_OPT_COMPILE``: unset (the default) compiles the rootfinders' Jacobians and the hot large
  Functions; ``1`` every batch evaluation; ``0`` (or ``off``, ``false``, ``no``) nothing;
- ``PSU_OPT_CACHE``: the cache folder (default ``$XDG_CACHE_HOME/psu_opt``, else
  ``~/.cache/psu_opt``); the libraries go in its ``compiled`` subfolder;
- ``PSU_OPT_COMPILE_TIMEOUT``: seconds a compilation may take (default 60);
- ``CC``: the C compiler (default ``cc``, else ``gcc``), split as a shell would (no shell runs it).

No compiler, a failed compilation or an unreadable cache file are never errors: the Function is
evaluated by the virtual machine, and the reason is logged at INFO; what the user should know (an
untrusted cache folder, a ``CC`` that cannot be read, a compiler that ran over its time) is one
warning per process.
"""

from __future__ import annotations

import _ctypes
import contextlib
import ctypes
import hashlib
import logging
import math
import os
import platform
import select
import shlex
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import casadi as cs
import numpy as np

from psu_opt import cache_files

log = logging.getLogger(__name__)

#: Flags of every compilation; part of the cache key. -ffp-contract=off: no fused multiply-add,
#: whatever the target (x86-64's default has no FMA, but a -march=native or an ARM default does).
#: -O0: the largest library (a fit's reading sensitivities, 375 kB of C) compiles in about 1.5 s
#: against 5 s at -O1 and 13 s at -O2, and still evaluates about 45 times faster than the VM
#: (benchmarks/bench_compiled.py); both levels give the VM's doubles.
CFLAGS = ("-O0", "-fPIC", "-shared", "-ffp-contract=off", "-fno-fast-math", "-fno-builtin")
#: Flags of the Jacobians handed to CasADi's Newton rootfinders (:func:`external`): small Functions
#: evaluated at every Newton step, where -O1 runs about 2.5 times faster than -O0 and the 3-PSU&S
#: closure's compiles in about 1 s; the same doubles as the VM's (tests/test_compiled.py).
ROOTFINDER_CFLAGS = ("-O1",) + CFLAGS[1:]
#: The layout of psu_opt's libraries (code generator options, entry points, the cache file's
#: header); part of the cache key, raised whenever they change, so that no older library is loaded.
LIBRARY_FORMAT = "psu_opt-compiled-4"
#: Seconds a compilation (or the compiler's ``--version``) may take before its process group is
#: killed and the virtual machine kept, for the rest of the process; ``PSU_OPT_COMPILE_TIMEOUT``
#: sets another.
COMPILE_TIMEOUT_S = 60.0
_PREFIX = "psu_"
#: Bytes of a compiler's output kept (for the log); the rest is read and dropped.
_OUTPUT_KEPT = 64 * 1024


_OFF = ("0", "false", "no", "off")


def _setting() -> str:
    return os.environ.get("PSU_OPT_COMPILE", "").strip().lower()


def enabled() -> bool:
    """Whether every batch evaluation goes through compiled code (``PSU_OPT_COMPILE=1``)."""
    return _setting() not in ("", *_OFF)


def rootfinders_enabled() -> bool:
    """Whether the Newton rootfinders' Jacobians run compiled (:func:`psu_opt.numerics.newton_rootfinder`):
    unless ``PSU_OPT_COMPILE`` is ``0`` (or ``false``, ``no``, ``off``, in any case)."""
    return _setting() not in _OFF


def compile_timeout_s() -> float:
    """Seconds a compilation may take: ``PSU_OPT_COMPILE_TIMEOUT``, else :data:`COMPILE_TIMEOUT_S`
    (also where the variable is no positive number, with one notice)."""
    raw = os.environ.get("PSU_OPT_COMPILE_TIMEOUT", "").strip()
    if not raw:
        return COMPILE_TIMEOUT_S
    try:
        value = float(raw)
    except ValueError:
        value = math.nan
    if not value > 0 or not math.isfinite(value):
        cache_files.notice_once(log, ("timeout", raw), "PSU_OPT_COMPILE_TIMEOUT=%r is no positive number of "
                                "seconds: %g s is used", raw, COMPILE_TIMEOUT_S)
        return COMPILE_TIMEOUT_S
    return min(value, 86400.0)


def cache_dir() -> Path | None:
    """The folder of compiled libraries: ``$PSU_OPT_CACHE/compiled``, else the per-user cache's;
    None where no cache folder can be named (:func:`psu_opt.disk_cache.cache_root`)."""
    from psu_opt.disk_cache import cache_root

    root = cache_root()
    return None if root is None else root / "compiled"


def find_compiler() -> list[str] | None:
    """The C compiler's command (``$CC``, split as a shell would, else ``cc``, else ``gcc``); None
    when none is found, or ``$CC`` cannot be split (one notice)."""
    cc = os.environ.get("CC")
    if cc and cc.strip():
        try:
            words = shlex.split(cc)
        except ValueError as exc:  # an unbalanced quote
            cache_files.notice_once(log, ("CC", cc), "CC=%r cannot be read as a command (%s): nothing is "
                                    "compiled, CasADi's virtual machine evaluates everything", cc, exc)
            return None
        exe = shutil.which(words[0]) if words else None
        return [os.path.abspath(exe), *words[1:]] if exe else None
    for name in ("cc", "gcc"):
        exe = shutil.which(name)
        if exe:
            return [exe]
    return None


def _kill_group(pgid: int) -> None:
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(pgid, signal.SIGKILL)


def _run_bounded(argv: list[str], timeout_s: float, cwd: str | None = None) -> tuple[int, str]:
    """(exit status, the start of its output, stdout and stderr together) of ``argv`` run in a
    session of its own; past ``timeout_s`` (or on any interruption) its whole process group is
    killed and subprocess.TimeoutExpired raised. Whatever it left running in its group when it
    ended is killed too. Its output is read as it comes, and only the first 64 kB kept, so that a
    compiler that prints without end fills neither a pipe nor the memory."""
    proc = subprocess.Popen(argv, cwd=cwd, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, start_new_session=True)
    deadline = time.monotonic() + timeout_s
    kept = bytearray()
    try:
        fd = proc.stdout.fileno()
        poll = select.poll()
        poll.register(fd, select.POLLIN)
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise subprocess.TimeoutExpired(argv, timeout_s)
            if poll.poll(max(int(left * 1000), 1)):
                chunk = os.read(fd, 65536)
                if not chunk:
                    break
                kept += chunk[:max(_OUTPUT_KEPT - len(kept), 0)]
        if hasattr(os, "waitid"):
            # Its end awaited without reaping it (WNOWAIT), so that its pid, the group's id, is not
            # handed to another process before the group is killed.
            while os.waitid(os.P_PID, proc.pid, os.WEXITED | os.WNOWAIT | os.WNOHANG) is None:
                if time.monotonic() > deadline:
                    raise subprocess.TimeoutExpired(argv, timeout_s)
                time.sleep(0.005)
            _kill_group(proc.pid)
            status = proc.wait()
        else:  # no waitid (macOS): reaped first, its group killed just after
            status = proc.wait(timeout=max(deadline - time.monotonic(), 1e-3))
            _kill_group(proc.pid)
    except BaseException:
        _kill_group(proc.pid)  # the compiler's own children too (cc1, as, ld)
        proc.wait()
        raise
    finally:
        proc.stdout.close()
    return status, kept.decode(errors="replace")


#: Compilers (their commands) that ran over their time in this process: not used again.
_TIMED_OUT: set[tuple[str, ...]] = set()
#: Each compiler's identity (:func:`compiler_identity`), asked once per process.
_IDENTITY: dict[tuple[str, ...], str | None] = {}


def _ran_over(compiler: list[str], what: str) -> None:
    _TIMED_OUT.add(tuple(compiler))
    cache_files.notice_once(log, ("timeout", tuple(compiler)), "the C compiler %s did not finish %s within %g s: "
                            "killed, and nothing more is compiled in this run (CasADi's virtual machine is used)",
                            shlex.join(compiler), what, compile_timeout_s())


def compiler_identity(compiler: list[str]) -> str | None:
    """The compiler's resolved path, exit status and first line of ``--version``: part of the cache
    key, so that another compiler or version builds its own libraries. Asked once per process;
    None where the compiler cannot be run or did not answer in time (it is then not used)."""
    key = tuple(compiler)
    if key in _TIMED_OUT:
        return None
    if key not in _IDENTITY:
        try:
            status, out = _run_bounded([*compiler, "--version"], compile_timeout_s())
            first = out.strip().splitlines()[0][:200] if out.strip() else ""
            _IDENTITY[key] = f"{os.path.realpath(compiler[0])}\n{status}\n{first}"
        except subprocess.TimeoutExpired:
            _ran_over(compiler, "its --version")
            _IDENTITY[key] = None
        except OSError as exc:  # not an executable, a garbage file
            log.info("the C compiler %s cannot be run (%s): CasADi's virtual machine is used", compiler[0], exc)
            _IDENTITY[key] = None
    return _IDENTITY[key]


def _wrapper(name: str, n_in: int, n_out: int) -> str:
    """C source of the batch loop around the generated ``name``: instance i reads argument j at
    ``in[j] + i * in_stride[j]`` and writes output j at ``out[j] + i * out_stride[j]``."""
    return f"""
#include <stdlib.h>
CASADI_SYMBOL_EXPORT casadi_int {_PREFIX}n_in(void) {{ return {n_in}; }}
CASADI_SYMBOL_EXPORT casadi_int {_PREFIX}n_out(void) {{ return {n_out}; }}
CASADI_SYMBOL_EXPORT int {_PREFIX}batch(const casadi_real** in, const casadi_int* in_stride,
                                     casadi_real** out, const casadi_int* out_stride, casadi_int n) {{
  casadi_int sz_arg, sz_res, sz_iw, sz_w, i, j;
  const casadi_real** arg; casadi_real** res; casadi_int* iw; casadi_real* w;
  int mem, flag = 0;
  {name}_work(&sz_arg, &sz_res, &sz_iw, &sz_w);
  arg = (const casadi_real**) malloc((sz_arg + 1) * sizeof(*arg));
  res = (casadi_real**) malloc((sz_res + 1) * sizeof(*res));
  iw = (casadi_int*) malloc((sz_iw + 1) * sizeof(*iw));
  w = (casadi_real*) malloc((sz_w + 1) * sizeof(*w));
  if (!arg || !res || !iw || !w) {{ free(arg); free(res); free(iw); free(w); return -1; }}
  {name}_incref();
  mem = {name}_checkout();
  for (i = 0; i < n && !flag; ++i) {{
    for (j = 0; j < {n_in}; ++j) arg[j] = in[j] + i * in_stride[j];
    for (j = 0; j < {n_out}; ++j) res[j] = out[j] + i * out_stride[j];
    flag = {name}(arg, res, iw, w, mem);
  }}
  {name}_release(mem);
  {name}_decref();
  free(arg); free(res); free(iw); free(w);
  return flag ? -2 : 0;
}}
"""


def cache_key(f: cs.Function, compiler: list[str], cflags: tuple[str, ...] = CFLAGS, identity: str = "") -> str:
    """Hash of what the library depends on: the serialized Function, the compiler and its
    ``identity`` (:func:`compiler_identity`), its flags and the CasADi version."""
    h = hashlib.sha256()
    for part in (f.serialize(), " ".join(compiler), identity, " ".join(cflags), cs.__version__, sys.platform,
                 platform.machine(), _wrapper("f", 0, 0), LIBRARY_FORMAT):
        h.update(part.encode())
        h.update(b"\0")
    return h.hexdigest()[:32]


def library_path(f: cs.Function, cflags: tuple[str, ...] = CFLAGS, batch: bool = True) -> Path | None:
    """Where ``f``'s library compiled with ``cflags`` is cached (``batch``: with the batch loop, for
    :func:`load`; else for :func:`external`); None where there is no compiler or no cache folder."""
    compiler = find_compiler()
    if compiler is None:
        return None
    identity = compiler_identity(compiler)
    folder = cache_dir()
    if identity is None or folder is None:
        return None
    return Path(os.path.realpath(folder)) / _file_name(f, cache_key(f, compiler, cflags, identity), batch)


def _file_name(f: cs.Function, key: str, batch: bool) -> str:
    return f"{f.name()}-{key}{'' if batch else '-api'}.lib"


def _compile(f: cs.Function, compiler: list[str], target: Path, cflags: tuple[str, ...] = CFLAGS,
             batch: bool = True, key: str = "") -> bytes:
    """Generate and compile ``f``'s library, keep it at ``target`` (a checked file,
    :func:`psu_opt.cache_files.write_verified`) and return its bytes (raises on failure, and
    subprocess.TimeoutExpired where the compiler ran over); ``batch``: with the batch loop
    (:func:`_wrapper`) beside CasADi's own entry points; ``key`` (:func:`cache_key`): what its
    ``psu_key()`` returns, checked before every use (:func:`_open_checked`)."""
    with tempfile.TemporaryDirectory(dir=target.parent, prefix=cache_files.temp_prefix("build")) as tmp:
        src = os.path.join(tmp, "f.c")
        cg = cs.CodeGenerator("f.c", {"with_header": False, "verbose": False})
        cg.add(f)
        cg.generate(tmp + os.sep)
        with open(src, "a") as fh:
            if batch:
                fh.write(_wrapper(f.name(), f.n_in(), f.n_out()))
            fh.write(f'\nCASADI_SYMBOL_EXPORT const char* {_PREFIX}key(void) {{ return "{key}"; }}\n')
        lib = os.path.join(tmp, "f.so")
        status, out = _run_bounded([*compiler, *cflags, "-o", lib, src, "-lm"], compile_timeout_s(), cwd=tmp)
        if status != 0:
            raise RuntimeError(f"{compiler[0]} exited {status}: {out.strip()[:500]}")
        try:
            payload = cache_files.read_regular(lib)
        except cache_files.DamagedFile as exc:
            raise RuntimeError(f"{compiler[0]}'s library {exc}") from None
        if not payload:
            raise RuntimeError(f"{compiler[0]} wrote no library")
        cache_files.write_verified(target, payload)
    return payload


class CompiledFunction:
    """A Function's compiled batch evaluation, called like ``f.map(n)``: each argument (k, n) (or
    (k, 1), the same for every instance, or the matrix input's (r, n c)), outputs as NumPy arrays
    of the mapped Function's shapes (r, n c)."""

    def __init__(self, f: cs.Function, lib: ctypes.CDLL, path: Path):
        self.f, self._lib, self.path = f, lib, path
        self._batch = lib[_PREFIX + "batch"]
        self._batch.restype = ctypes.c_int
        self._batch.argtypes = [ctypes.POINTER(ctypes.c_void_p), ctypes.POINTER(ctypes.c_longlong),
                                ctypes.POINTER(ctypes.c_void_p), ctypes.POINTER(ctypes.c_longlong),
                                ctypes.c_longlong]
        self.n_in, self.n_out = f.n_in(), f.n_out()
        self._in = [(f.size1_in(j), f.size2_in(j), f.sparsity_in(j)) for j in range(self.n_in)]
        self._out = []
        for j in range(self.n_out):
            sp = f.sparsity_out(j)
            r, c = sp.size1(), sp.size2()
            dense = sp.is_dense()
            # Column-major position of every structural nonzero in the dense (c, r) block.
            pos = None if dense else np.asarray(sp.get_col(), dtype=np.intp) * r + np.asarray(sp.row(), dtype=np.intp)
            self._out.append((r, c, sp.nnz(), pos))

    def _argument(self, j: int, a, n: int) -> tuple[np.ndarray, int]:
        r, c, sp = self._in[j]
        a = np.asarray(a, dtype=float)
        if a.ndim < 2:
            a = a.reshape(r, -1) if a.size else a.reshape(r, 0)
        if a.shape == (r, c):
            block, stride = a.T.reshape(1, r * c), 0
        elif a.shape == (r, n * c):
            block, stride = a.reshape(r, n, c).transpose(1, 2, 0).reshape(n, r * c), r * c
        else:
            raise ValueError(f"{self.f.name()}: argument {j} has shape {a.shape}, expected ({r}, {n * c})")
        if not sp.is_dense():
            flat = np.asarray(sp.get_col(), dtype=np.intp) * r + np.asarray(sp.row(), dtype=np.intp)
            block = block[:, flat]
            stride = sp.nnz() if stride else 0
        return np.ascontiguousarray(block), stride

    def __call__(self, n: int, *args):
        if len(args) != self.n_in:
            raise ValueError(f"{self.f.name()}: {len(args)} arguments, expected {self.n_in}")
        blocks, strides = zip(*(self._argument(j, a, n) for j, a in enumerate(args))) if args else ((), ())
        outs = [np.zeros((n, nnz)) for (_, _, nnz, _) in self._out]
        in_p = (ctypes.c_void_p * max(self.n_in, 1))(*[b.ctypes.data for b in blocks])
        in_s = (ctypes.c_longlong * max(self.n_in, 1))(*strides)
        out_p = (ctypes.c_void_p * max(self.n_out, 1))(*[o.ctypes.data for o in outs])
        out_s = (ctypes.c_longlong * max(self.n_out, 1))(*[o.shape[1] for o in outs])
        flag = self._batch(in_p, in_s, out_p, out_s, n)
        if flag:
            raise RuntimeError(f"{self.f.name()}: compiled evaluation failed ({flag})")
        res = []
        for o, (r, c, _, pos) in zip(outs, self._out):
            if pos is not None:
                full = np.zeros((n, r * c))
                full[:, pos] = o
                o = full
            # C order, as DenseCall's (for a column output the reshape is a Fortran-ordered view):
            # NumPy sums in an order that follows the layout, and the same doubles must sum the same.
            res.append(np.ascontiguousarray(o.reshape(n, c, r).transpose(2, 0, 1).reshape(r, n * c)))
        return res[0] if self.n_out == 1 else tuple(res)


def load(f: cs.Function, compile_missing: bool = True) -> CompiledFunction | None:
    """``f`` compiled (from the cache, else compiled now and cached, unless not ``compile_missing``);
    None where it cannot be, with the reason logged at INFO."""
    if not f.is_a("SXFunction") or any(f.instruction_id(k) == cs.OP_CALL for k in range(f.n_instructions())):
        # CasADi cannot generate a rootfinder's Newton loop; a Function calling one stays on the VM.
        log.debug("%s calls another Function: evaluated by CasADi's virtual machine", f.name())
        return None

    def open_batch(name: str, path: Path) -> CompiledFunction | None:
        lib = ctypes.CDLL(name)
        try:
            arity = [lib[_PREFIX + name] for name in ("n_in", "n_out")]
            for fn in arity:
                fn.restype = ctypes.c_longlong
            if (arity[0](), arity[1]()) == (f.n_in(), f.n_out()):
                return CompiledFunction(f, lib, path)
        except AttributeError:
            pass
        # Loadable but not this Function's: unloaded.
        _ctypes.dlclose(lib._handle)
        return None

    return _cached(f, CFLAGS, open_batch, batch=True, compile_missing=compile_missing)


def cached(f: cs.Function) -> CompiledFunction | None:
    """``f``'s compiled batch evaluation where its library is already in the cache, else None
    (nothing is compiled)."""
    return load(f, compile_missing=False)


def external(f: cs.Function, cflags: tuple[str, ...] = ROOTFINDER_CFLAGS) -> cs.Function | None:
    """``f`` as a CasADi Function that runs compiled code (``casadi.external`` of the cached library),
    to hand to CasADi itself (a rootfinder's Jacobian); None where it cannot be, the reason logged."""
    if not f.is_a("SXFunction"):
        log.debug("%s is not an SX Function: evaluated by CasADi's virtual machine", f.name())
        return None

    def open_external(name: str, path: Path) -> cs.Function | None:
        ext = cs.external(f.name(), name)
        same = (ext.n_in(), ext.n_out()) == (f.n_in(), f.n_out()) and all(
            ext.sparsity_in(k) == f.sparsity_in(k) for k in range(f.n_in())) and all(
            ext.sparsity_out(k) == f.sparsity_out(k) for k in range(f.n_out()))
        return ext if same else None

    return _cached(f, cflags, open_external, batch=False)


def _open_checked(name: str, path: Path, key: str, open_library):
    """``open_library(name, path)`` where the library at ``name`` was built for ``key`` (its
    ``psu_key()``), else None (another Function's library, whatever its arity, is never used)."""
    probe = ctypes.CDLL(name)
    try:
        try:
            own_key = probe[_PREFIX + "key"]
        except AttributeError:
            return None
        own_key.restype, own_key.argtypes = ctypes.c_char_p, []
        if own_key() != key.encode():
            return None
        return open_library(name, path)
    finally:
        _ctypes.dlclose(probe._handle)  # open_library's own handle keeps what it uses loaded


#: Cache folders where a library compiled in this process could not be loaded (a noexec mount):
#: nothing more is compiled into them.
_UNLOADABLE: set[Path] = set()


def _cached(f: cs.Function, cflags: tuple[str, ...], open_library, batch: bool, compile_missing: bool = True):
    """What ``open_library(name, path)`` makes of ``f``'s library compiled with ``cflags``, opened
    from ``name`` (a private copy of the checked bytes of the cache file ``path``): from the cache,
    else compiled now and cached (unless not ``compile_missing``: None), and compiled again where
    the cached file is damaged, cannot be loaded or is not ``f``'s (``open_library`` returns None);
    None where no library serves."""
    compiler = find_compiler()
    if compiler is None:
        log.info("no C compiler found ($CC, cc, gcc): %s is evaluated by CasADi's virtual machine", f.name())
        return None
    identity = compiler_identity(compiler)
    if identity is None or tuple(compiler) in _TIMED_OUT:
        return None
    try:
        key = cache_key(f, compiler, cflags, identity)
    except Exception as exc:  # a Function CasADi cannot serialize
        log.info("%s cannot be serialized (%s): evaluated by CasADi's virtual machine", f.name(), exc)
        return None
    named = cache_dir()
    if named is None:
        log.info("no cache folder (no home folder, PSU_OPT_CACHE unset): %s is evaluated by CasADi's virtual machine",
                 f.name())
        return None
    folder = cache_files.private_folder(named, create=compile_missing)
    if folder is None or folder in _UNLOADABLE:
        return None
    cache_files.tidy_once(folder, max(cache_files.STALE_S, 2 * compile_timeout_s()))
    path = folder / _file_name(f, key, batch)
    try:
        payload = cache_files.read_verified(path)
    except cache_files.DamagedFile as exc:
        log.info("cached library %s %s: compiling it again", path, exc)
        payload = None
    fresh = False
    for _ in range(2):
        if payload is None:
            if not compile_missing:
                return None
            if os.path.isdir(path) and not os.path.islink(path):
                log.info("%s is a folder, not a library: %s is evaluated by CasADi's virtual machine", path, f.name())
                return None
            try:
                payload, fresh = _compile(f, compiler, path, cflags, batch, key), True
                log.debug("compiled %s into %s", f.name(), path)
                cache_files.bound(folder.parent, keep=path)
            except subprocess.TimeoutExpired:
                _ran_over(compiler, f"compiling {f.name()}")
                return None
            except Exception as exc:
                log.info("compiling %s failed (%s): evaluated by CasADi's virtual machine", f.name(), exc)
                return None
        try:
            with cache_files.private_copy(payload, folder) as name:
                got = _open_checked(name, path, key, open_library)
        except (OSError, RuntimeError) as exc:  # RuntimeError: casadi.external's refusal
            if fresh:  # a library compiled just now: the folder's fault (noexec?), for the whole run
                _UNLOADABLE.add(folder)
                log.info("a library compiled into %s cannot be loaded (%s): the virtual machine is used", folder, exc)
                return None
            log.info("cached library %s cannot be loaded (%s): compiling it again", path, exc)
            payload = None
            continue
        if got is not None:
            return got
        if fresh:
            break
        log.info("cached library %s does not match %s: compiling it again", path, f.name())
        payload = None
    log.info("%s: evaluated by CasADi's virtual machine", f.name())
    return None
