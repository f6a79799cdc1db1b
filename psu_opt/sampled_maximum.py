"""The sampled maximum of a deviation over a box workspace: what an export states as its largest
deviation from the full model.

A seeded interior sample alone misses the maximum where it lies on the box's boundary, as it does
for the 3-PSU&S's export, whose deviation grows with the tilt. :func:`sampled_maximum` therefore
evaluates, besides the interior sample:

- a boundary grid: the nodes of a tensor grid over the box that lie on one of its faces (at the
  lower or upper bound of at least one bounded axis), which includes the box's edges and corners.
  A periodic axis (a full turn of an angle) has no faces; it is sampled around its turn;
- a local polish: L-BFGS-B on the negated deviation, in coordinates scaled to the unit box, with
  the bounded axes held to their bounds (so a maximum on a face or an edge is found with the
  bound active) and the periodic ones free, from the best few distinct points of the samples. Its
  gradient is central differences, all 2k + 1 poses of a step in one batched evaluation.

The result is the largest value at any pose evaluated, polish included: a sampled maximum, not a
bound. Everything is deterministic (the interior sample is the caller's seeded one; the grid and
L-BFGS-B draw nothing).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from psu_opt.exceptions import InputError

#: Local polishes, from the best distinct sampled points; their iteration limit; the central
#: difference step, in unit-box coordinates; the least unit-box distance between two starts.
POLISH_STARTS, POLISH_MAX_ITER, POLISH_STEP, START_SEPARATION = 3, 30, 1e-5, 0.1
#: At or below this the sampled deviations are round-off (an exact export), and nothing is polished.
ROUND_OFF = 1e-9


@dataclass(frozen=True)
class Polish:
    """One local polish: where it started and ended (internal units), the deviation there, and
    L-BFGS-B's own verdict (``success``, ``message``, ``evaluations`` batched evaluations)."""

    start: np.ndarray
    end: np.ndarray
    start_value: float
    end_value: float
    success: bool
    message: str
    evaluations: int


@dataclass(frozen=True)
class SampledMaximum:
    """The largest deviation ``value`` found, at the pose ``at`` (k,) in internal units, and what it
    is over: ``interior`` and ``boundary`` poses (reachable ones), the ``polishes`` and
    ``evaluated``, every pose evaluated; ``found_by`` is where the maximum came from (``interior``,
    ``boundary`` or ``polish``)."""

    value: float
    at: np.ndarray
    interior: int
    boundary: int
    polishes: tuple[Polish, ...]
    evaluated: int
    found_by: str

    def describe(self, interior: str) -> str:
        """A sentence for the export document, ``interior`` saying what the interior sample is."""
        where = (f"a sampled maximum, not a bound: the largest over {interior} and {self.boundary} poses of a grid "
                 "on the workspace box's boundary faces, edges and corners")
        if not self.polishes:
            return where + f", not polished: the sampled deviations are round-off (at most {ROUND_OFF:g})"
        done = sum(p.success for p in self.polishes)
        stopped = [p.message for p in self.polishes if not p.success]
        polish = (f"{len(self.polishes)} local polishes (L-BFGS-B from the best distinct sampled points; "
                  f"{done} converged" + (f", {len(stopped)} stopped: {'; '.join(sorted(set(stopped)))}" if stopped
                                          else "") + ")")
        return f"{where}, with {polish}; {self.evaluated} poses in all, the largest found by the {self.found_by}"


def boundary_grid(lo: np.ndarray, hi: np.ndarray, levels: tuple[int, ...], periodic: np.ndarray) -> np.ndarray:
    """(M, k) nodes of the tensor grid with ``levels[j]`` nodes on axis j that lie on the box's
    boundary: at a bound of at least one axis that is not ``periodic``. A bounded axis has its
    nodes from ``lo`` to ``hi``, both included; a periodic one ``levels[j]`` nodes around the
    turn from ``lo`` (``hi`` is ``lo`` again). Empty when every axis is periodic."""
    axes, ends = [], []
    for j, n in enumerate(levels):
        if periodic[j]:
            axes.append(lo[j] + (hi[j] - lo[j]) * np.arange(n) / n)
            ends.append(np.zeros(n, dtype=bool))
        elif hi[j] > lo[j]:
            axes.append(np.linspace(lo[j], hi[j], max(2, n)))
            ends.append(np.isin(np.arange(max(2, n)), (0, max(2, n) - 1)))
        else:  # a flat box is all boundary
            axes.append(np.array([lo[j]]))
            ends.append(np.ones(1, dtype=bool))
    grids = np.meshgrid(*axes, indexing="ij")
    on_face = np.logical_or.reduce(np.meshgrid(*ends, indexing="ij"))
    return np.stack([g[on_face] for g in grids], axis=1)


def _starts(points: np.ndarray, values: np.ndarray, span: np.ndarray, periodic: np.ndarray, count: int) -> list[int]:
    """Indices of up to ``count`` best points, each at least START_SEPARATION (unit box, periodic
    axes wrapped) from those chosen before it."""
    chosen: list[int] = []
    for i in np.argsort(-values, kind="stable"):
        if not np.isfinite(values[i]):
            break
        u = points[i] / span
        far = True
        for j in chosen:
            gap = np.abs(u - points[j] / span)
            gap = np.where(periodic, np.minimum(gap % 1.0, 1.0 - gap % 1.0), gap)
            far &= bool(np.linalg.norm(gap) >= START_SEPARATION)
        if far:
            chosen.append(int(i))
        if len(chosen) == count:
            break
    return chosen


def sampled_maximum(deviation: Callable[[np.ndarray], np.ndarray], lo: np.ndarray, hi: np.ndarray,
                    interior: np.ndarray, levels: tuple[int, ...], periodic: np.ndarray | None = None,
                    starts: int = POLISH_STARTS, progress: Callable[[str], None] | None = None) -> SampledMaximum:
    """The largest ``deviation`` over the box [``lo``, ``hi``] (k,) (internal units).

    Parameters
    ----------
    deviation
        (N, k) poses -> (N,) deviations; NaN where a pose is not reachable (it is skipped).
    interior
        (N, k) the caller's seeded interior sample.
    levels
        Nodes per axis of the boundary grid (:func:`boundary_grid`).
    periodic
        (k,) bool: axes that are a full turn (no faces; left free in the polish). Default none.
    progress
        Called with a step's name as each is done: the interior sample, the boundary grid, each polish.
    """
    from scipy.optimize import minimize  # only an export searches; every command imports the exports

    lo, hi = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
    k = len(lo)
    periodic = np.zeros(k, dtype=bool) if periodic is None else np.asarray(periodic, dtype=bool)
    span = np.where(hi > lo, hi - lo, 1.0)
    seen_x: list[np.ndarray] = []
    seen_v: list[np.ndarray] = []

    def evaluate(x: np.ndarray) -> np.ndarray:
        v = np.asarray(deviation(x), dtype=float).reshape(len(x))
        seen_x.append(np.asarray(x, dtype=float))
        seen_v.append(v)
        return v

    done = progress or (lambda step: None)
    inner = evaluate(np.atleast_2d(np.asarray(interior, dtype=float)))
    done(f"interior sample ({len(inner)} poses)")
    edge = evaluate(boundary_grid(lo, hi, levels, periodic))
    done(f"boundary grid ({len(edge)} poses)")
    n_interior, n_boundary = int(np.isfinite(inner).sum()), int(np.isfinite(edge).sum())
    sampled_x, sampled_v = np.concatenate(seen_x), np.concatenate(seen_v)
    h = POLISH_STEP
    steps = np.concatenate([np.zeros((1, k)), np.eye(k), -np.eye(k)])

    def negated(u: np.ndarray) -> tuple[float, np.ndarray]:
        """-deviation and its gradient at unit-box point u, from one batch of 2k + 1 poses."""
        pts = u + h * steps
        pts = np.where(periodic, pts, np.clip(pts, 0.0, 1.0))
        v = evaluate(np.where(pts >= 1.0, np.where(periodic, lo + pts * span, hi), lo + pts * span))
        v = np.where(np.isfinite(v), v, 0.0)  # an unreachable pose counts as no deviation
        width = pts[1:k + 1].diagonal() - pts[k + 1:].diagonal()
        grad = np.where(width > 0, (v[1:k + 1] - v[k + 1:]) / np.where(width > 0, width, 1.0), 0.0)
        return -float(v[0]), -grad

    if not np.isfinite(sampled_v).any():
        raise InputError("the workspace box has no reachable pose to measure the export's deviation at")
    polishes = []
    bounds = [(None, None) if periodic[j] else (0.0, 1.0 if hi[j] > lo[j] else 0.0) for j in range(k)]
    chosen = _starts(sampled_x - lo, sampled_v, span, periodic, starts) if np.nanmax(sampled_v) > ROUND_OFF else []
    for n_done, i in enumerate(chosen, 1):
        u0 = (sampled_x[i] - lo) / span
        res = minimize(negated, u0, jac=True, method="L-BFGS-B", bounds=bounds,
                       options={"maxiter": POLISH_MAX_ITER})
        polishes.append(Polish(sampled_x[i].copy(), lo + np.asarray(res.x) * span, float(sampled_v[i]),
                               float(-res.fun), bool(res.success), str(res.message), int(res.nfev)))
        done(f"polish {n_done} of {len(chosen)}")
    all_x, all_v = np.concatenate(seen_x), np.concatenate(seen_v)
    finite = np.where(np.isfinite(all_v), all_v, -np.inf)
    best = int(np.argmax(finite))
    at = all_x[best].copy()
    at = np.where(periodic, lo + np.mod(at - lo, span), at)
    found_by = "interior sample" if best < len(inner) else (
        "boundary grid" if best < len(sampled_v) else "local polish")
    return SampledMaximum(float(finite[best]), at, n_interior, n_boundary, tuple(polishes), int(np.isfinite(all_v).sum()),
                          found_by)
