"""The uniform workspace sample: one way to draw poses over a prescribed workspace."""

from __future__ import annotations

import numpy as np

from psu_opt.mechanisms.psu_s.setup import Workspace


def uniform_workspace_angles(workspace: Workspace, n: int, rng: np.random.Generator,
                             margin_deg: float = 0.0) -> np.ndarray:
    """(n, 3) tilt-and-torsion angles (psi, theta, phi) in rad, uniform over the workspace box.

    The box is ``workspace.bounds_rad(margin_deg)`` (theta never below 0). Every draw comes from
    ``rng``, one ``uniform`` call of shape (n, 3), so a seed gives the same poses everywhere.
    """
    lo, hi = workspace.bounds_rad(margin_deg).T
    return rng.uniform(lo, hi, size=(n, 3))
