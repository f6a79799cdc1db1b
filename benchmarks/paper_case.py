"""The shared benchmark case: the paper's config and seeded random poses over its workspace."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from psu_opt.config import load_config
from psu_opt.mechanisms.psu_s.kinematics import kinematics_for
from psu_opt.mechanisms.psu_s.workspace import uniform_workspace_angles

CONFIG = Path(__file__).resolve().parents[1] / "configs" / "paper_3psu_s.yaml"


def physical_truth(cfg, rng: np.random.Generator, scale: float = 3.0) -> dict[str, float]:
    """Every paper-18-type error and home offset at 50-100 % of ``scale`` tolerances, random signs."""
    from psu_opt.mechanisms import build_catalog
    from psu_opt.identification.problem import identification_scales

    cat = build_catalog(cfg)
    names = cat.subset("paper-18-types") + ["dd_1", "dd_2", "dd_3"]
    s = scale * identification_scales(cat, names) / cat.scales(names)
    return dict(zip(names, (s * rng.choice([-1, 1], len(names)) * rng.uniform(0.5, 1, len(names))).tolist()))


def paper_case(n: int, seed: int = 0):
    """(config, nominal model, (n, 3, 3) random workspace rotations, the generator used)."""
    cfg = load_config(CONFIG)
    kin = kinematics_for(cfg.geometry, cfg.workspace)
    rng = np.random.default_rng(seed)
    return cfg, kin, kin.rotations(uniform_workspace_angles(cfg.workspace, n, rng)), rng
