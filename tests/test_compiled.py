"""Compiled batch evaluation (psu_opt.compiled): the virtual machine's doubles, a disk cache, fallbacks.

Every compilation goes to a temporary cache folder and uses small Functions (a fraction of a second
each), except one real kinematics Function of the paper's geometry.
"""

from __future__ import annotations

import time

import casadi as cs
import numpy as np
import pytest

from psu_opt import compiled
from psu_opt.numerics import MapCache

needs_cc = pytest.mark.skipif(compiled.find_compiler() is None, reason="no C compiler on this machine")


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("PSU_OPT_CACHE", str(tmp_path / "cache"))
    monkeypatch.setenv("PSU_OPT_COMPILE", "1")
    return tmp_path / "cache" / "compiled"


def small_function(tag: float = 1.0) -> cs.Function:
    """Operations whose rounding a compiler could change: sums of products (FMA), divisions, libm
    calls, fmin, powers; a matrix output, a structurally sparse one and a scalar."""
    x = cs.SX.sym("x", 3)
    y = cs.SX.sym("y", 2)
    a = x[0] * x[1] + x[2] * y[0] - tag * y[1] * x[0]
    b = cs.sin(a) * cs.cos(x[2]) + cs.atan2(y[0], x[1]) / (1.7 + x[0] ** 2)
    c = cs.sqrt(1 + a ** 2) * cs.exp(-cs.fmin(y[1], 0.3)) + cs.power(cs.fabs(x[1]) + 1, 1.3)
    M = cs.vertcat(cs.horzcat(a, b, c), cs.horzcat(b * c, a / c, x[0] * y[0] + x[1] * y[1]))
    S = cs.SX(4, 2)
    S[0, 0], S[3, 1], S[2, 0] = a * b, c - a, cs.tanh(b)
    return cs.Function("probe", [x, y], [M, S, cs.dot(x, x) * c], ["x", "y"], ["M", "S", "s"])


def same_doubles(a, b) -> bool:
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    return a.shape == b.shape and np.array_equal(a.view(np.uint64), b.view(np.uint64))


def vm(f, n, *args):
    out = f.map(n, "serial")(*args)
    return out if isinstance(out, (list, tuple)) else [out]


@needs_cc
def test_compiled_gives_the_virtual_machines_doubles(cache):
    f = small_function()
    c = compiled.load(f)
    assert c is not None
    rng = np.random.default_rng(29)
    n = 2000
    X = rng.normal(scale=3.0, size=(3, n))
    Y = rng.normal(scale=3.0, size=(2, n))
    for ref, got in zip(vm(f, n, X, Y), c(n, X, Y)):
        assert same_doubles(ref, got)
    # An argument of one column is the same for every instance, as for f.map(n).
    for ref, got in zip(vm(f, n, X, Y[:, :1]), c(n, X, Y[:, :1])):
        assert same_doubles(ref, got)


@needs_cc
def test_map_cache_routes_through_compiled_code(cache, monkeypatch):
    f = small_function(2.0)
    X = np.random.default_rng(1).normal(size=(3, 7))
    Y = np.random.default_rng(2).normal(size=(2, 7))
    ref = vm(f, 7, X, Y)
    got = MapCache()(f, 7)(X, Y)
    assert list(cache.glob("probe-*.lib"))
    for a, b in zip(ref, got):
        assert isinstance(b, np.ndarray) and same_doubles(a, b)
    monkeypatch.setenv("PSU_OPT_COMPILE", "0")
    from psu_opt.numerics import DenseCall

    plain = MapCache()(f, 7)  # the VM's map, called through its buffers
    assert isinstance(plain, DenseCall) and isinstance(plain.f, cs.Function)


@needs_cc
def test_kinematics_function_is_bit_identical(cache, kin, cfg):
    from tests.conftest import random_angles

    R = kin.rotations(random_angles(cfg, 500, np.random.default_rng(5), margin_deg=2.0)).reshape(-1, 9)
    c = compiled.load(kin.jacobians)
    assert c is not None
    for ref, got in zip(vm(kin.jacobians, len(R), R.T), c(len(R), R.T)):
        assert same_doubles(ref, got)


def test_a_rootfinder_stays_on_the_virtual_machine(cache):
    z = cs.SX.sym("z")
    p = cs.SX.sym("p")
    solver = cs.rootfinder("root", "newton", cs.Function("g", [z, p], [z ** 3 - p]))
    z0 = cs.SX.sym("z0")
    f = cs.Function("cube_root", [z0, p], [solver(z0, p)])
    assert compiled.load(f) is None
    assert not cache.exists() or not list(cache.iterdir())


def test_no_compiler_falls_back(cache, monkeypatch, caplog):
    monkeypatch.setenv("CC", "/nonexistent/bin/gcc")
    f = small_function(3.0)
    with caplog.at_level("INFO", logger="psu_opt.compiled"):
        assert compiled.load(f) is None
    assert "no C compiler" in caplog.text
    X, Y = np.ones((3, 4)), np.ones((2, 4))
    out = MapCache()(f, 4)(X, Y)
    for a, b in zip(vm(f, 4, X, Y), out):
        assert same_doubles(a, b)


def test_failing_compiler_falls_back(cache, monkeypatch, caplog):
    monkeypatch.setenv("CC", "false")
    with caplog.at_level("INFO", logger="psu_opt.compiled"):
        assert compiled.load(small_function(4.0)) is None
    assert "compiling probe failed" in caplog.text
    assert not list(cache.glob("*.lib")) and not list(cache.glob(".build-*"))


@needs_cc
def test_cache_is_reused_and_a_corrupt_file_is_rebuilt(cache, monkeypatch):
    f = small_function(5.0)
    assert compiled.load(f) is not None
    (path,) = cache.glob("probe-*.lib")

    def no_compile(*args):
        raise AssertionError("compiled again although cached")

    monkeypatch.setattr(compiled, "_compile", no_compile)
    again = compiled.load(small_function(5.0))  # another Function object, the same serialized form
    assert again is not None and again.path == path
    monkeypatch.undo()
    monkeypatch.setenv("PSU_OPT_CACHE", str(cache.parent))
    monkeypatch.setenv("PSU_OPT_COMPILE", "1")
    other = small_function(6.0)
    corrupt = compiled.library_path(other)
    corrupt.write_bytes(b"not a shared library")
    rebuilt = compiled.load(other)
    assert rebuilt is not None and rebuilt.path == corrupt
    X, Y = np.full((3, 2), 0.5), np.full((2, 2), -0.25)
    for a, b in zip(vm(other, 2, X, Y), rebuilt(2, X, Y)):
        assert same_doubles(a, b)


@needs_cc
def test_concurrent_compilations_of_one_function(cache):
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(2) as pool:
        loaded = list(pool.map(lambda _: compiled.load(small_function(7.0)), range(2)))
    assert all(c is not None for c in loaded)
    assert len(list(cache.glob("probe-*.lib"))) == 1 and not list(cache.glob(".build-*"))


@needs_cc
def test_a_library_of_another_function_is_rebuilt(cache):
    f, other = small_function(8.0), cs.Function("probe", [cs.SX.sym("x")], [cs.SX.sym("x") * 0 + 1])
    assert compiled.load(other) is not None
    (path,) = cache.glob("probe-*.lib")
    target = compiled.library_path(f)
    path.rename(target)  # a file under f's key that is another Function's library
    c = compiled.load(f)
    assert c is not None
    X, Y = np.full((3, 3), 0.1), np.full((2, 3), 0.2)
    for a, b in zip(vm(f, 3, X, Y), c(3, X, Y)):
        assert same_doubles(a, b)


def test_cache_folder_follows_the_environment(monkeypatch, tmp_path):
    monkeypatch.delenv("PSU_OPT_CACHE", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert compiled.cache_dir() == tmp_path / "xdg" / "psu_opt" / "compiled"
    monkeypatch.setenv("PSU_OPT_CACHE", str(tmp_path / "mine"))
    assert compiled.cache_dir() == tmp_path / "mine" / "compiled"
    for off in ("0", "", "off"):
        monkeypatch.setenv("PSU_OPT_COMPILE", off)
        assert not compiled.enabled()
    monkeypatch.setenv("PSU_OPT_COMPILE", "1")
    assert compiled.enabled()


@needs_cc
def test_external_gives_the_virtual_machines_doubles(cache):
    f = small_function(3.0)
    ext = compiled.external(f)
    assert ext is not None and ext.is_a("External")
    rng = np.random.default_rng(30)
    for _ in range(200):
        x, y = rng.normal(scale=3.0, size=3), rng.normal(scale=3.0, size=2)
        for ref, got in zip(f(x, y), ext(x, y)):
            assert same_doubles(ref.full(), got.full())
    # A second load is the cached library, not a new compilation.
    assert len(list(cache.glob("probe-*-api.lib"))) == 1
    compiled.external(small_function(3.0))
    assert len(list(cache.glob("probe-*-api.lib"))) == 1


def _fresh_chain(config_path: str):
    """An exact chain built now (not the per-geometry cached one), and actuator values at 40 seeded
    workspace poses."""
    from psu_opt.config import load_config
    from psu_opt.mechanisms import mechanism_of, nominal_kinematics, sample_poses

    config = load_config(config_path)
    cached = mechanism_of(config).chain(config)
    kin = nominal_kinematics(config)
    ang = sample_poses(config, 40, np.random.default_rng(31))
    ang = ang[kin.reachable_poses(ang)]
    return type(cached)(cached.geometry, cached.catalog, cached.workspace), kin.inverse_poses(ang)


@needs_cc
@pytest.mark.parametrize("config_path", ["configs/paper_3psu_s.yaml", "configs/hexapod.yaml"])
def test_the_forward_solve_with_a_compiled_newton_jacobian_is_the_virtual_machines(cache, monkeypatch, config_path):
    """The exact pose at errors of a few tolerances, solved by Newton with CasADi's own Jacobian
    and with the compiled one: the same doubles, pose by pose (the same steps, not only the same root)."""
    monkeypatch.setenv("PSU_OPT_COMPILE", "0")
    plain, d = _fresh_chain(config_path)
    assert plain.solver.get_function("jac_g_x").is_a("SXFunction")
    monkeypatch.setenv("PSU_OPT_COMPILE", "")  # the default: rootfinders compiled
    fast, _ = _fresh_chain(config_path)
    assert fast.solver.get_function("jac_g_x").is_a("External")
    eps = np.random.default_rng(32).normal(size=plain.n) * 1e-3
    for ref, got in zip(plain.pose(d, eps), fast.pose(d, eps)):
        assert same_doubles(ref, got)


@needs_cc
def test_the_compensated_inverse_and_the_derivative_through_the_rootfinder_keep_their_doubles(cache, monkeypatch):
    """The 3-PSU&S's compensation Newton (another rootfinder) and the AD Jacobian of the exact
    pose through the closure's rootfinder (implicit differentiation) with a compiled Newton Jacobian."""
    from psu_opt.mechanisms.psu_s.screw_model import ScrewErrorModel

    monkeypatch.setenv("PSU_OPT_COMPILE", "0")
    plain, d = _fresh_chain("configs/paper_3psu_s.yaml")
    monkeypatch.setenv("PSU_OPT_COMPILE", "")
    fast, _ = _fresh_chain("configs/paper_3psu_s.yaml")
    eps = np.random.default_rng(33).normal(size=plain.n) * 1e-3
    R, _, z = plain.pose(d, eps)
    for ref, got in zip(plain.exact_inverse(R, d, z, eps), fast.exact_inverse(R, d, z, eps)):
        assert same_doubles(ref, got)
    R0, _, _ = plain.pose(d[:5], np.zeros(plain.n))
    assert same_doubles(ScrewErrorModel(plain).exact_jacobian(d[:5], R0), ScrewErrorModel(fast).exact_jacobian(d[:5], R0))


def test_without_a_compiler_the_rootfinder_uses_casadis_own_jacobian(tmp_path, monkeypatch):
    monkeypatch.setenv("PSU_OPT_CACHE", str(tmp_path / "cache"))
    monkeypatch.setenv("PSU_OPT_COMPILE", "")
    monkeypatch.setenv("CC", str(tmp_path / "no-such-compiler"))
    chain, d = _fresh_chain("configs/paper_3psu_s.yaml")
    assert chain.solver.get_function("jac_g_x").is_a("SXFunction")
    R, _, _ = chain.pose(d, np.zeros(chain.n))
    assert np.isfinite(R).all()
    assert not (tmp_path / "cache" / "compiled").exists()  # (the seed grid may be kept there)


@pytest.mark.parametrize("value", ["0", "off", "False"])
def test_psu_opt_compile_0_keeps_every_rootfinder_on_the_virtual_machine(monkeypatch, value):
    monkeypatch.setenv("PSU_OPT_COMPILE", value)
    assert not compiled.rootfinders_enabled() and not compiled.enabled()
    monkeypatch.delenv("PSU_OPT_COMPILE")
    assert compiled.rootfinders_enabled() and not compiled.enabled()


@needs_cc
def test_compiled_outputs_have_the_vms_memory_order(cache):
    """Column outputs too: a Fortran-ordered view of the same doubles made NumPy sum them in another
    order downstream, and the main job's planning part moved in the 12th digit."""
    from psu_opt.numerics import DenseCall

    x = cs.SX.sym("x", 3)
    f = cs.Function("column", [x], [cs.vertcat(x[0] * x[1], cs.sin(x[2]), x[0] / 3.0)])
    X = np.random.default_rng(34).normal(size=(3, 50))
    ref = DenseCall(f.map(50, "serial"))(X)
    got = compiled.load(f)(50, X)
    assert same_doubles(ref, got)
    assert got.flags.c_contiguous == ref.flags.c_contiguous and got.strides == ref.strides


def big_function(tag: float = 1.0) -> cs.Function:
    """A Function of more than HOT_MIN_INSTRUCTIONS instructions."""
    from psu_opt.numerics import HOT_MIN_INSTRUCTIONS

    x = cs.SX.sym("x", 3)
    acc = x[0] * tag
    for k in range(HOT_MIN_INSTRUCTIONS // 4 + 10):
        acc = cs.sin(acc + x[k % 3]) * 0.7 + x[(k + 1) % 3] / (2.0 + k % 5)
    f = cs.Function("big", [x], [cs.vertcat(acc, acc * x[1])])
    assert f.n_instructions() >= HOT_MIN_INSTRUCTIONS
    return f


@needs_cc
def test_a_large_function_is_compiled_once_it_has_taken_its_share_of_the_vm(tmp_path, monkeypatch):
    """By default: on the VM at first (nothing compiled for a few calls), compiled once it has taken
    HOT_SECONDS, the same doubles before and after; in a new process (a new MapCache) the cached
    library is used from the first call."""
    from psu_opt import numerics
    from psu_opt.numerics import DenseCall, MapCache

    monkeypatch.setenv("PSU_OPT_CACHE", str(tmp_path / "cache"))
    monkeypatch.delenv("PSU_OPT_COMPILE", raising=False)
    monkeypatch.setattr(numerics, "HOT_SECONDS", 0.05)
    f = big_function(1.3)
    X = np.random.default_rng(35).normal(size=(3, 40))
    cache = MapCache()
    first = cache(f, 40)
    assert isinstance(first, DenseCall)
    ref = first(X)
    assert not (tmp_path / "cache").exists()
    t0 = time.perf_counter()
    while isinstance(cache(f, 40), DenseCall):
        assert same_doubles(cache(f, 40)(X), ref)
        assert time.perf_counter() - t0 < 60
    assert same_doubles(cache(f, 40)(X), ref)
    assert list((tmp_path / "cache" / "compiled").glob("big-*.lib"))
    assert not isinstance(MapCache()(big_function(1.3), 40), DenseCall)
    # A small Function is never compiled on the way, nor anything with PSU_OPT_COMPILE=0.
    small = MapCache()
    for _ in range(3):
        assert isinstance(small(small_function(8.0), 5), DenseCall)
    monkeypatch.setenv("PSU_OPT_COMPILE", "0")
    assert isinstance(MapCache()(big_function(1.3), 40), DenseCall)


@needs_cc
def test_a_corrupt_cached_external_library_is_compiled_again(cache):
    f = small_function(9.0)
    assert compiled.external(f) is not None
    (lib,) = cache.glob("probe-*-api.lib")
    lib.write_bytes(b"not a library")
    again = compiled.external(small_function(9.0))
    assert again is not None and again.is_a("External")
    x, y = np.array([0.3, -1.2, 2.0]), np.array([0.7, 1.1])
    for ref, got in zip(f(x, y), again(x, y)):
        assert same_doubles(ref.full(), got.full())


def test_an_unusable_cache_folder_leaves_the_forward_solve_on_the_virtual_machine(tmp_path, monkeypatch):
    """A cache path that cannot be a folder (under a file): no error, CasADi's own Jacobian."""
    blocker = tmp_path / "file"
    blocker.write_text("")
    monkeypatch.setenv("PSU_OPT_CACHE", str(blocker / "cache"))
    monkeypatch.setenv("PSU_OPT_COMPILE", "")
    chain, d = _fresh_chain("configs/paper_3psu_s.yaml")
    assert chain.solver.get_function("jac_g_x").is_a("SXFunction")
    assert np.isfinite(chain.pose(d, np.zeros(chain.n))[0]).all()


@needs_cc
def test_exact_pose_stays_differentiable_twice_where_the_batch_solve_is_compiled(cache, monkeypatch):
    """exact_pose is all CasADi (a second derivative through its rootfinder works); the batch
    Function is the compiled one (a review found the second derivative refused)."""
    monkeypatch.setenv("PSU_OPT_COMPILE", "")
    chain, d = _fresh_chain("configs/paper_3psu_s.yaml")
    assert chain.batch_solve.name() == "exact_pose_batch"
    z0, dd, eps = cs.MX.sym("z0", 18), cs.MX.sym("d", 3), cs.MX.sym("eps", chain.n)
    R = chain.solve(z0, dd, eps)[0]
    g = cs.Function("g", [z0, dd, eps], [cs.jacobian(cs.jacobian(R[0], eps), eps)])
    R0 = chain.pose(d[:1], np.zeros(chain.n))[2]
    H = np.asarray(g(R0[0], d[0], np.zeros(chain.n)))
    assert H.shape == (chain.n, chain.n) and np.isfinite(H).all()


def test_a_cache_folder_that_cannot_be_searched_leaves_the_vm(cache, monkeypatch):
    from psu_opt import cache_files

    def refuse(path, *a, **k):
        raise PermissionError(13, "Permission denied", str(path))

    monkeypatch.setattr(cache_files.os, "lstat", refuse)
    assert compiled.external(small_function(10.0)) is None
    assert compiled.load(small_function(10.0)) is None
    assert compiled.cached(small_function(10.0)) is None


@needs_cc
def test_a_folder_whose_fresh_libraries_cannot_be_loaded_is_not_compiled_into_again(cache, monkeypatch):
    """A noexec cache: the first Function compiles once (the bytes just built were checked: the
    folder is at fault), then nothing more is compiled in this process."""
    compiles = []
    real = compiled._compile
    monkeypatch.setattr(compiled, "_compile", lambda *a, **k: (compiles.append(a[0].name()), real(*a, **k))[1])
    monkeypatch.setattr(compiled.cs, "external", lambda *a: (_ for _ in ()).throw(RuntimeError("failed to open")))
    monkeypatch.setattr(compiled, "_UNLOADABLE", set())
    assert compiled.external(small_function(11.0)) is None
    assert compiled.external(small_function(12.0)) is None
    assert compiles == ["probe"]


def test_a_nan_root_is_not_taken_for_a_closed_chain(tmp_path, monkeypatch):
    """The residual's max norm passes over NaN: a NaN start once came back as a closed chain."""
    from psu_opt.exceptions import ChainNotClosed

    chain, d = _fresh_chain("configs/paper_3psu_s.yaml")
    with pytest.raises(ChainNotClosed, match="did not close"):
        chain.pose(d[:1], np.zeros(chain.n), z0=np.full((1, 18), np.nan))
    R, p, z = chain.pose(d[:2], np.zeros(chain.n), z0=np.vstack([np.full(18, np.nan), chain.pose(d[1:2], 0.0)[2]]),
                         check=False)
    assert np.isnan(R[0]).all() and np.isfinite(R[1]).all()
