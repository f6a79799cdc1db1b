"""Numerical building blocks shared by every mechanism: batched CasADi maps and Newton closures."""

from __future__ import annotations

import functools
import logging
import os
import time
from collections import OrderedDict

import casadi as cs
import numpy as np

from psu_opt.exceptions import ChainNotClosed, raise_first_bad_row
from psu_opt.rotation import numeric

log = logging.getLogger(__name__)

#: Mapped Functions kept per owner (one per function and batch size); the least recently used
#: beyond this are dropped and rebuilt on demand.
MAP_CACHE_SIZE = 32
#: Seconds a batched Function may take on CasADi's virtual machine in one process before it is
#: compiled (:class:`MapCache`); the largest, a fit's reading sensitivities, compiles in about 1.5 s
#: and then runs about 15 times faster.
HOT_SECONDS = 1.0
#: Functions smaller than this are never compiled on the way (their VM time stays small, and finding
#: their library costs a hash of the Function).
HOT_MIN_INSTRUCTIONS = 2000


class MapCache:
    """``f.map(n)`` built once per (function, n) and kept in a bounded least-recently-used cache.

    Keyed on the Function object itself (it is held alongside, so its id stays unique), never on
    its name: two measurement models may each have a ``target_readings`` of their own.

    Compiled evaluation (:mod:`psu_opt.compiled`), which gives the same doubles in the same order:
    - by default, a large Function (HOT_MIN_INSTRUCTIONS or more) runs compiled where its library is
      already in the cache, and is compiled once it has taken HOT_SECONDS on the virtual machine in
      this process: compilation where it pays (the main job's reading sensitivities), none for a
      command that evaluates a Function a few times;
    - with ``PSU_OPT_COMPILE=1`` every Function that compiles, from its first call;
    - with ``PSU_OPT_COMPILE=0`` none.
    One that cannot be compiled (a forward solve's rootfinder, no C compiler) keeps ``f.map(n)``.
    """

    def __init__(self, size: int = MAP_CACHE_SIZE):
        self.size = size
        self._maps: OrderedDict[tuple[int, int], tuple[cs.Function, cs.Function]] = OrderedDict()
        #: id(f) -> (f, its compiled batch evaluation or None, whether that is final), once per Function.
        self._compiled: dict[int, tuple[cs.Function, object, bool]] = {}
        #: id(f) -> [seconds f has taken on the virtual machine in this process].
        self._spent: dict[int, list[float]] = {}

    def __call__(self, f: cs.Function, n: int) -> cs.Function:
        batch = self._compiled_batch(f)
        if batch is not None:
            return functools.partial(batch, n)
        key = (id(f), n)
        hit = self._maps.get(key)
        if hit is not None:
            self._maps.move_to_end(key)
            return hit[1]
        mapped = DenseCall(f.map(n, "serial"), self._spent.setdefault(id(f), [0.0]))
        self._maps[key] = (f, mapped)
        if len(self._maps) > self.size:
            self._maps.popitem(last=False)
        return mapped

    def _compiled_batch(self, f: cs.Function):
        from psu_opt import compiled

        hit = self._compiled.get(id(f))
        if hit is not None and hit[2]:
            return hit[1]
        if hit is None:
            if compiled.enabled():
                hit = (f, compiled.load(f), True)
            elif not compiled.rootfinders_enabled() or f.n_instructions() < HOT_MIN_INSTRUCTIONS:
                hit = (f, None, True)
            else:
                cached = compiled.cached(f)
                hit = (f, cached, cached is not None)
            self._compiled[id(f)] = hit
            return hit[1]
        if self._spent.get(id(f), [0.0])[0] >= HOT_SECONDS:
            log.info("%s took %.1f s on CasADi's virtual machine: compiling it", f.name(), self._spent[id(f)][0])
            hit = self._compiled[id(f)] = (f, compiled.load(f), True)
        return hit[1]


#: Closure residual (mm, or rad for the orientation rows) below which a solve counts as converged.
CLOSURE_TOL = 1e-9
#: Options of every Newton rootfinder on a closure (the exact pose here, the compensated inverse in
#: :mod:`psu_opt.compensation`): tight enough to reach CLOSURE_TOL, and a failed solve returns its
#: iterate so that the caller's residual check names the pose.
NEWTON_OPTIONS = {"abstol": 1e-13, "abstolStep": 1e-15, "max_iter": 40, "error_on_fail": False}


def newton_rootfinder(name: str, residual: cs.Function, compile_jacobian: bool = True) -> cs.Function:
    """CasADi ``rootfinder`` (Newton) of ``residual(x, p) = 0`` for x, with :data:`NEWTON_OPTIONS`.

    Where compiled evaluation is on for rootfinders (:func:`psu_opt.compiled.rootfinders_enabled`)
    and ``compile_jacobian``, the Jacobian that every Newton step evaluates, the one CasADi would
    build itself (the residual Function's ``jac:`` factory, with the residual beside it), runs as
    compiled code: most of a forward solve's time is that Jacobian on the virtual machine, and the
    compiled one gives the same doubles. Without a compiler CasADi builds and evaluates its own.
    A rootfinder differentiated twice needs ``compile_jacobian=False``: CasADi cannot differentiate
    the compiled Jacobian (first derivatives use it only numerically)."""
    from psu_opt import compiled

    options = dict(NEWTON_OPTIONS)
    if compile_jacobian and compiled.rootfinders_enabled():
        out, x = residual.name_out(0), residual.name_in(0)
        jac = compiled.external(residual.factory(f"{name}_jacobian", residual.name_in(),
                                                 [f"jac:{out}:{x}", *residual.name_out()]))
        if jac is not None:
            options["jacobian_function"] = jac
    return cs.rootfinder(name, "newton", residual, options)


class DenseCall:
    """A CasADi Function called on numpy arrays through its buffers: the arguments' memory is read
    and the results written into numpy arrays in place, with no DM in between.

    A DM's conversion to numpy goes through a Python list of its elements (about 40 bytes per
    number, and most of a batched evaluation's time at thousands of poses). The doubles are the
    same: the Function evaluates the same operations, only its input and output change hands
    differently; a sparse output's structural zeros are written as 0, as the DM's conversion does.
    Arguments that are not numpy arrays of the exact input shape (a broadcast column, a DM), and
    Functions with sparse inputs, take CasADi's own call.
    """

    def __init__(self, f: cs.Function, spent: list[float] | None = None):
        self.f = f
        #: Where the seconds of every call are added up (:class:`MapCache`), or None.
        self._spent = spent
        self._shapes_in = [f.size_in(k) for k in range(f.n_in())]
        self._shapes_out = [f.size_out(k) for k in range(f.n_out())]
        self._dense_in = all(f.sparsity_in(k).is_dense() for k in range(f.n_in()))
        self._scatter: dict[int, np.ndarray] = {}  # output -> its nonzeros' column-major positions

    def __call__(self, *args):
        if self._spent is None:
            return self._call(*args)
        t = time.perf_counter()
        try:
            return self._call(*args)
        finally:
            self._spent[0] += time.perf_counter() - t

    def _call(self, *args):
        if not (self._dense_in and len(args) == len(self._shapes_in)
                and all(isinstance(a, np.ndarray) and a.shape == s for a, s in zip(args, self._shapes_in))):
            return self.f(*args)
        buf, run = self.f.buffer()
        # Column-major (CasADi's order) is the C order of the transpose: a.T of an (n, k) C array is free.
        ins = [np.ascontiguousarray(a.T, dtype=float) for a in args]
        outs = [np.empty(self.f.nnz_out(k)) for k in range(len(self._shapes_out))]
        for k, a in enumerate(ins):
            buf.set_arg(k, memoryview(a))
        for k, o in enumerate(outs):
            buf.set_res(k, memoryview(o))
        run()
        res = [self._dense_out(k, o) for k, o in enumerate(outs)]
        return res[0] if len(res) == 1 else tuple(res)

    def _dense_out(self, k: int, nz: np.ndarray) -> np.ndarray:
        """Output ``k`` as an (r, c) array from its nonzeros (column-major; structural zeros are 0)."""
        r, c = self._shapes_out[k]
        # C order, as the DM's conversion gives: numpy's reductions and BLAS add up in an order that
        # follows the layout, and the same doubles must give the same sums downstream.
        if nz.size == r * c:
            return np.ascontiguousarray(nz.reshape(c, r).T)
        if k not in self._scatter:
            sp = self.f.sparsity_out(k)
            cols = np.asarray(sp.get_col(), dtype=np.intp)
            self._scatter[k] = np.asarray(sp.row(), dtype=np.intp) + cols * r
        out = np.zeros(r * c)
        out[self._scatter[k]] = nz
        return np.ascontiguousarray(out.reshape(c, r).T)


def batch_evaluate(mapped: MapCache, f: cs.Function, *args: np.ndarray) -> list[np.ndarray]:
    """Evaluate ``f`` over N rows of each (N, k) argument with ``f.map(N)`` (from ``mapped``);
    outputs (N, r) for column outputs, (N, r, c) for matrices."""
    arrays = [np.atleast_2d(np.asarray(a, dtype=float)) for a in args]
    n = arrays[0].shape[0]
    out = mapped(f, n)(*[a.T for a in arrays])
    out = out if isinstance(out, (list, tuple)) else [out]
    res = []
    for k, o in enumerate(out):
        o = np.asarray(o)
        r, c = f.size_out(k)
        res.append(o.T.reshape(n, r) if c == 1 else o.reshape(r, n, c).transpose(1, 0, 2))
    return res


def closure_functions(z, d, eps, residual, r9, origin) -> tuple[cs.Function, ...]:
    """The named Functions of an exact chain from its symbols (joints ``z``, actuator values ``d``,
    errors ``eps``), its closure ``residual`` and its platform frame (row-major ``r9``, ``origin``):
    ``closure_residual(z, d, eps)``, ``platform_from_joints(z, eps)``, the Newton ``closure_solve``,
    ``exact_pose(z0, d, eps) -> (R, origin, z, residual)``, and the same pose for batches
    (:func:`solve_closures`), ``exact_pose_batch``.

    ``exact_pose`` is all CasADi, for whoever differentiates through it (to any order).
    ``exact_pose_batch`` gives the same doubles faster where rootfinders are compiled: the Newton
    Jacobian, and the platform frame and the residual's norm at the root, as compiled code; else it
    is ``exact_pose``."""
    res = cs.Function("closure_residual", [z, d, eps], [residual], ["z", "d_mm", "eps"], ["residual"])
    platform = cs.Function("platform_from_joints", [z, eps], [r9, origin], ["z", "eps"], ["R_rowmajor", "origin_mm"])
    closure = cs.Function("closure", [z, cs.vertcat(d, eps)], [residual])
    names = (["z0", "d_mm", "eps"], ["R_rowmajor", "origin_mm", "z", "residual"])
    z0 = cs.SX.sym("z0", z.size1())

    def pose(solver):
        zs = solver(z0, cs.vertcat(d, eps))
        Rs, ps = platform(zs, eps)
        return cs.Function("exact_pose", [z0, d, eps], [Rs, ps, zs, cs.norm_inf(res(zs, d, eps))], *names)

    plain = newton_rootfinder("closure_solve", closure, compile_jacobian=False)
    solve = pose(plain)
    from psu_opt import compiled

    if not compiled.rootfinders_enabled():
        return res, platform, plain, solve, solve
    solver = newton_rootfinder("closure_solve", closure)
    finish = compiled.external(cs.Function("closure_finish", [z, d, eps], [r9, origin, cs.norm_inf(residual)]))
    if finish is None:
        return res, platform, solver, solve, pose(solver)
    zs = solver(z0, cs.vertcat(d, eps))
    Rf, pf, nf = finish(zs, d, eps)
    return res, platform, solver, solve, cs.Function("exact_pose_batch", [z0, d, eps], [Rf, pf, zs, nf], *names)


def pose_error_twist(R_nom: np.ndarray, p_nom: np.ndarray, R: np.ndarray, p: np.ndarray) -> np.ndarray:
    """(N, 6) finite pose error (dp; rotation vector of R R_nom^T), base axes, mm and rad."""
    rv = numeric.rotation_vector_from_matrix(np.asarray(R) @ np.swapaxes(np.asarray(R_nom), 1, 2))
    return np.concatenate([np.asarray(p) - np.asarray(p_nom), rv], axis=1)


def inactive_errors(Jc: np.ndarray, names: list[str], rel_tol: float = 1e-9) -> list[str]:
    """Names whose Jc column is zero at every sampled pose (relative to the largest column).

    These are the paper's zero entries of E_ae,i / E_ce: errors that cannot move the platform
    (rotations of a spherical or universal joint frame about its own centre, and the like).
    Columns are in internal units (per mm or per rad); at the paper's geometry the largest is
    about 1e2 and the inert ones are round-off, about 1e-12, so the default cut is unambiguous.
    """
    mag = np.abs(Jc).max(axis=(0, 1))
    ref = mag.max()
    return [n for n, m in zip(names, mag) if m <= rel_tol * ref]


def solve_closures(mapped: MapCache, solve: cs.Function, z0: np.ndarray, d: np.ndarray, E: np.ndarray,
                   continuation: tuple[int, ...], labels: list[str] | None, check: bool,
                   residual_unit: str = "") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """An exact chain's ``exact_pose`` Function (:func:`closure_functions`) over N poses: (R (N, 3, 3),
    origin (N, 3), z (N, n_joints)). Poses a direct Newton solve misses are retried by continuation
    in the error size, in ``continuation``'s numbers of steps, one after the other; a pose whose
    residual still exceeds CLOSURE_TOL raises :class:`ChainNotClosed` naming it (``check=False``:
    NaN rows). ``residual_unit`` follows the residual in the message (none for mixed mm and rad)."""
    def run(z, dd, EE):
        k = len(dd)
        R, p, zs, res = (np.asarray(x) for x in mapped(solve, k)(np.asarray(z).T, dd.T, EE.T))
        return R.T.reshape(k, 3, 3), p.T, zs.T, res.ravel()

    def unsolved(res, z):
        # The residual's max norm passes over NaN (fmax), so a NaN root is checked apart.
        return ~(res < CLOSURE_TOL) | ~np.isfinite(z).all(axis=1)

    R, p, z, res = run(z0, d, E)
    bad = unsolved(res, z)
    for steps in continuation:
        if not bad.any():
            break
        idx = np.flatnonzero(bad)
        zk = np.asarray(z0)[idx]
        for s in np.linspace(1.0 / steps, 1.0, steps):
            zk = run(zk, d[idx], s * E[idx])[2]
        R[idx], p[idx], z[idx], res[idx] = run(zk, d[idx], E[idx])
        bad = unsolved(res, z)
    res = np.where(np.isfinite(z).all(axis=1), res, np.nan)
    if bad.any():
        if check:
            unit = f" {residual_unit}" if residual_unit else ""
            raise_first_bad_row(bad, labels, lambda k, name: (
                f"{name} (d = {', '.join(f'{v:.4f}' for v in d[k])} mm): the exact chain did not close "
                f"(residual {res[k]:.3g}{unit}); the errors are too large for this pose or the pose is near a "
                "singularity"), error=lambda text, k, name: ChainNotClosed(text, name, k, d[k], res[k]))
        R[bad], p[bad], z[bad] = np.nan, np.nan, np.nan
    return R, p, z

