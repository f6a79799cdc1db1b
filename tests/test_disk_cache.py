"""The forward solve's seed grid kept on disk (psu_opt.disk_cache): the same arrays, bit for bit,
computed again where the file is unreadable, and no error where the cache cannot be written."""

from __future__ import annotations

import numpy as np

from psu_opt.config import load_config
from psu_opt.mechanisms.psu_s.kinematics import PsuSKinematics
from tests.conftest import PAPER_CONFIG


def _grid(config):
    kin = PsuSKinematics(config.geometry, config.workspace.bounds_rad(2.0))
    tree, R = kin._seed_grid
    return np.asarray(tree.data), R, kin


def _same(a, b) -> bool:
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    return a.shape == b.shape and np.array_equal(a.view(np.uint64), b.view(np.uint64))


def test_the_cached_seed_grid_is_the_computed_one_and_seeds_the_same_solve(tmp_path, monkeypatch):
    cfg = load_config(PAPER_CONFIG)
    monkeypatch.setenv("PSU_OPT_CACHE", str(tmp_path / "cache"))
    d1, R1, kin1 = _grid(cfg)
    files = list((tmp_path / "cache" / "seed_grid_psu_s").glob("*.npz"))
    assert len(files) == 1 and len(R1) > 10000
    d2, R2, kin2 = _grid(cfg)  # read back
    assert _same(d1, d2) and _same(R1, R2)
    d = kin1.inverse(R1[::997])
    assert _same(kin1.forward(d), kin2.forward(d))
    # Another box is another grid.
    other = PsuSKinematics(cfg.geometry, cfg.workspace.bounds_rad(4.0))
    assert len(other._seed_grid[1]) != len(R1)
    assert len(list((tmp_path / "cache" / "seed_grid_psu_s").glob("*.npz"))) == 2
    # Without a cache (a folder that cannot be made), the same grid.
    monkeypatch.setenv("PSU_OPT_CACHE", str(files[0] / "under_a_file"))
    d3, R3, _ = _grid(cfg)
    assert _same(d1, d3) and _same(R1, R3)
    # A damaged file is computed again and replaced.
    monkeypatch.setenv("PSU_OPT_CACHE", str(tmp_path / "cache"))
    files[0].write_bytes(b"not an npz")
    d4, R4, _ = _grid(cfg)
    assert _same(d1, d4) and _same(R1, R4)
    d5, R5, _ = _grid(cfg)
    assert _same(d1, d5) and _same(R1, R5)


def test_changed_code_computes_the_grid_afresh(tmp_path, monkeypatch):
    """The key holds psu_opt's whole source: another source, another file (a stale grid is never read)."""
    from psu_opt import disk_cache

    cfg = load_config(PAPER_CONFIG)
    monkeypatch.setenv("PSU_OPT_CACHE", str(tmp_path / "cache"))
    _grid(cfg)
    monkeypatch.setattr(disk_cache, "source_digest", lambda: "another source")
    _grid(cfg)
    assert len(list((tmp_path / "cache" / "seed_grid_psu_s").glob("*.npz"))) == 2


def test_without_a_home_folder_nothing_is_kept_and_no_tilde_folder_is_made(tmp_path, monkeypatch):
    from psu_opt import compiled, disk_cache

    monkeypatch.delenv("PSU_OPT_CACHE", raising=False)
    monkeypatch.delenv("XDG_CACHE_HOME", raising=False)
    monkeypatch.setattr(disk_cache.os.path, "expanduser", lambda p: p)  # as with HOME unset and no passwd entry
    monkeypatch.chdir(tmp_path)
    assert disk_cache.cache_root() is None and compiled.cache_dir() is None
    cfg = load_config(PAPER_CONFIG)
    d, R, kin = _grid(cfg)
    assert len(R) > 10000 and list(tmp_path.iterdir()) == []
