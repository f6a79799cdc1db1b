"""The uniform workspace sample of the hexapod: poses drawn over the prescribed 6-D box."""

from __future__ import annotations

import numpy as np

from psu_opt.mechanisms.gough_stewart.setup import Workspace


def uniform_workspace_poses(workspace: Workspace, n: int, rng: np.random.Generator, margin_deg: float = 0.0,
                            margin_mm: float = 0.0) -> np.ndarray:
    """(n, 6) poses (px, py, pz mm, rx, ry, rz rad), uniform over the workspace box.

    The box is ``workspace.bounds(margin_deg, margin_mm)``. Every draw comes from ``rng``, one
    ``uniform`` call of shape (n, 6), so a seed gives the same poses everywhere.
    """
    lo, hi = workspace.bounds(margin_deg, margin_mm).T
    return rng.uniform(lo, hi, size=(n, 6))
