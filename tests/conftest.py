"""Problem factories shared by the tests. All randomness is seeded."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from psu_opt.config import config_to_dict, load_config
from psu_opt.kinematics import nominal_model

ROOT = Path(__file__).resolve().parents[1]
PAPER_CONFIG = ROOT / "configs" / "paper_3psu_s.yaml"


@pytest.fixture(scope="session")
def cfg():
    return load_config(PAPER_CONFIG)


@pytest.fixture(scope="session")
def kin(cfg):
    return nominal_model(cfg.geometry, cfg.workspace)


def random_angles(cfg, n: int, rng: np.random.Generator, margin_deg: float = 0.0) -> np.ndarray:
    """(n, 3) angles in rad drawn uniformly over the workspace widened by ``margin_deg``."""
    lo, hi = cfg.workspace.bounds_rad(margin_deg).T
    return rng.uniform(lo, hi, size=(n, 3))


@pytest.fixture
def config_dict(cfg):
    return config_to_dict(cfg)


@pytest.fixture
def write_config(tmp_path):
    def _write(data, name="cfg.yaml"):
        p = tmp_path / name
        p.write_text(yaml.safe_dump(data))
        return p
    return _write
