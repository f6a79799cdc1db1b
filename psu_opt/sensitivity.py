"""Monte-Carlo sensitivity of the platform pose to geometric errors (Eq. 24-28, Table 4, Fig. 6),
and a joint analysis of all errors drawn together.

Per error type m acting alone, errors are drawn as eps ~ N(0, (tol/6)^2) (the 3-sigma criterion of
Sec. 4). With kappa_r,m and kappa_alpha,m the norms of the position rows (1-3) and orientation
rows (4-6) of Jc (Eq. 25), the volume errors of Eq. (26) are dr = |Jc_r,m eps| and
dalpha = |Jc_alpha,m eps| at each workspace pose; mu_r,m and mu_alpha,m are their maxima over the
workspace sample and the N draws (Eq. 27-28). A type that acts in several limbs (the paper treats
one limb only) draws one independent error per limb and takes the norm of the summed twist.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from psu_opt.catalog import Catalog

SIGMA_PER_TOLERANCE = 1.0 / 6.0


@dataclass(frozen=True)
class Indices:
    """Global sensitivity indices by type key: mu_r (mm) and mu_alpha (rad)."""

    types: tuple[str, ...]
    members: dict
    mu_r: np.ndarray
    mu_alpha: np.ndarray


def type_members(cat: Catalog, types, limbs) -> dict[str, list[str]]:
    """{type key: catalog names of that type in the chosen PSU limbs (S-limb types as they are)}."""
    out = {}
    for t in types:
        names = [e.name for e in cat.entries if e.type_key == t and (e.limb == 4 or e.limb in limbs)]
        if not names:
            raise ValueError(f"no catalog entry of type {t!r} in limbs {limbs}")
        out[t] = names
    return out


def paper_indices(cat: Catalog, Jc: np.ndarray, types, limbs, n_draws: int,
                  rng: np.random.Generator, progress=None) -> Indices:
    """Eq. (27)-(28) from Jc (P, 6, n) over a workspace sample.

    Memory stays at O(P x N) per type: the draws enter through the per-pose 3 x k blocks of Jc.
    """
    members = type_members(cat, types, limbs)
    mu_r, mu_a = np.zeros(len(types)), np.zeros(len(types))
    for k, t in enumerate(types):
        idx = [cat.index[n] for n in members[t]]
        sigma = cat.tolerances_internal(members[t]) * SIGMA_PER_TOLERANCE
        eps = rng.normal(size=(n_draws, len(idx))) * sigma  # (N, k)
        block = Jc[:, :, idx]  # (P, 6, k)
        twist = np.einsum("pik,nk->pni", block, eps)  # (P, N, 6)
        mu_r[k] = np.linalg.norm(twist[:, :, :3], axis=2).max()
        mu_a[k] = np.linalg.norm(twist[:, :, 3:], axis=2).max()
        if progress is not None:
            progress()
    return Indices(tuple(types), members, mu_r, mu_a)


def select(indices: Indices, threshold: float) -> tuple[list[str], list[str]]:
    """Split types into retained and negligible: negligible when both indices are below
    ``threshold`` times the largest index of their kind."""
    r = indices.mu_r / indices.mu_r.max()
    a = indices.mu_alpha / indices.mu_alpha.max()
    keep = (r >= threshold) | (a >= threshold)
    types = list(indices.types)
    return [t for t, k in zip(types, keep) if k], [t for t, k in zip(types, keep) if not k]


def reproducing_thresholds(indices: Indices, negligible: list[str]) -> tuple[float, float] | None:
    """The interval [low, high) of thresholds on the orientation index alone (relative to the largest)
    under which exactly the types ``negligible`` fall, or None when no single threshold does."""
    a = indices.mu_alpha / indices.mu_alpha.max()
    low_side = [a[k] for k, t in enumerate(indices.types) if t in negligible]
    high_side = [a[k] for k, t in enumerate(indices.types) if t not in negligible]
    low = max(low_side) if low_side else 0.0
    high = min(high_side) if high_side else np.inf
    return (float(low), float(high)) if low < high else None


def variance_shares(cat: Catalog, Jc: np.ndarray, names: list[str]) -> dict[str, float]:
    """First-order share of the orientation-error variance due to each error type.

    Var(omega) = sum_m |Jc_alpha,m|^2 sigma_m^2 for independent errors; shares are averaged over
    the workspace sample and summed over the limbs of a type.
    """
    idx = [cat.index[n] for n in names]
    sigma = cat.tolerances_internal(names) * SIGMA_PER_TOLERANCE
    contrib = (np.linalg.norm(Jc[:, 3:, idx], axis=1) ** 2 * sigma ** 2).mean(axis=0)
    total = contrib.sum()
    out: dict[str, float] = {}
    for n, c in zip(names, contrib):
        key = cat.entry(n).type_key
        out[key] = out.get(key, 0.0) + float(c / total)
    return out
