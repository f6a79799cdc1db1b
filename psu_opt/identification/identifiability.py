"""What the data can and cannot determine: SVD, rank, base parameters and named null combinations.

On the whitened, tolerance-scaled Jacobian H_s = H diag(tol):

- the singular spectrum gives the rank (values below ``rank_rtol`` times the largest count as zero)
  and the condition number of the identifiable part;
- QR with column pivoting picks a base set of ``rank`` columns; the others are *dependent*;
- each dependent column is written in the base columns, h_dep = sum_i c_i h_base,i. That is the
  named combination: the dependent error acts only together with those, and identifying the base
  set with the dependent one fixed at zero credits its effect to them: a base estimate means
  eps_base + C eps_dep (``absorbed``), which is what a fit can recover and what tests compare to.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.linalg

#: Coefficients below this fraction of a combination's largest are left out of its name.
NAME_CUT = 1e-3


@dataclass
class Identifiability:
    """Result of :func:`analyse`; coefficients in user units (mm per mm, mm per deg, ...)."""

    names: list[str]
    singular_values: np.ndarray
    rank: int
    rank_rtol: float
    base: list[str]
    dependent: list[str]
    #: (n_base, n_dep) user-unit map: a base estimate recovers eps_base + absorption @ eps_dep.
    absorption: np.ndarray
    combinations: dict[str, list[tuple[str, float]]] = field(default_factory=dict)
    #: Dependent parameters fixed by choice to define the base frame (see ``analyse``'s gauge).
    gauge: list[str] = field(default_factory=list)
    #: The mechanism's named families of null directions found in these data: (what they are, how
    #: many of the n - rank null directions are of that family), see :func:`family_counts`.
    families: list[tuple[str, int]] = field(default_factory=list)
    #: The weakest identifiable direction, in tolerances: its largest components (name, coefficient)
    #: of the unit right singular vector of the smallest nonzero singular value (empty at rank 0).
    weakest: list[tuple[str, float]] = field(default_factory=list)

    def weakest_text(self) -> str:
        """The weakest identifiable direction in words, for the report."""
        if not self.weakest:
            return ""
        combo = " ".join(f"{c:+.3g}·{n}" for n, c in self.weakest)
        return (f"the weakest identifiable direction, in tolerances, is [{combo}] (condition number "
                f"{self.condition_number:.3g}: its singular value against the largest)")

    @property
    def condition_number(self) -> float:
        """Condition number of the scaled H restricted to the identifiable directions."""
        s = self.singular_values[: self.rank]
        return float(s[0] / s[-1]) if self.rank else float("inf")

    def describe(self) -> list[str]:
        """Statements on the dependent parameters: the inert ones in one line, then one per combination."""
        inert = [d for d in self.dependent if not self.combinations[d]]
        out = [f"{k} of the {len(self.names) - self.rank} null directions are {text}"
               for text, k in self.families if k]
        if inert:
            out.append(f"no effect on these measurements, fixed at 0: {', '.join(inert)}")
        for dep in self.dependent:
            if self.combinations[dep]:
                out.append(f"{dep} {self.statement(dep)}, its effect is credited to those")
        return out

    def statement(self, name: str) -> str:
        """The statement on one dependent parameter."""
        combo = self.combinations[name]
        if not combo:
            return "no effect on these measurements; fixed at 0"
        role = "the gauge: fixed at 0 to define the base frame" if name in self.gauge else "fixed at 0"
        return "acts only together with [" + " ".join(f"{c:+.4g}·{n}" for n, c in combo) + f"]; {role}"

    def to_dict(self) -> dict:
        return {
            "rank": self.rank, "n_parameters": len(self.names), "rank_rtol": self.rank_rtol,
            "condition_number": self.condition_number,
            "singular_values": [float(s) for s in self.singular_values],
            "base": list(self.base), "dependent": list(self.dependent), "gauge": list(self.gauge),
            "combinations": {d: {n: float(c) for n, c in combo} for d, combo in self.combinations.items()},
            "statements": self.describe(),
            **({"null_families": [{"family": t, "directions": k} for t, k in self.families]} if self.families else {}),
        }

    def absorbed_truth(self, truth: dict[str, float]) -> dict[str, float]:
        """What an identification of the base set should return for true errors ``truth`` (user units)."""
        tb = np.array([truth.get(n, 0.0) for n in self.base])
        td = np.array([truth.get(n, 0.0) for n in self.dependent])
        return dict(zip(self.base, (tb + self.absorption @ td).tolist())) if self.base else {}


#: A null direction lies in a family's span where its distance from the span is below this.
FAMILY_TOL = 1e-6


#: The weakest direction names its components down to this fraction of its largest (twelve at most).
WEAKEST_CUT, WEAKEST_SHOWN = 0.1, 12


def _weakest(Vt: np.ndarray, rank: int, names: list[str]) -> list[tuple[str, float]]:
    """The largest components of the right singular vector of the smallest nonzero singular value."""
    if rank == 0:
        return []
    v = Vt[rank - 1]
    v = v * np.sign(v[np.argmax(np.abs(v))])
    order = [int(k) for k in np.argsort(-np.abs(v), kind="stable") if abs(v[k]) >= WEAKEST_CUT * np.abs(v).max()]
    return [(names[k], float(v[k])) for k in order[:WEAKEST_SHOWN]]


def family_counts(Vt: np.ndarray, rank: int, names: list[str], to_scaled: np.ndarray, families) -> list[tuple[str, int]]:
    """How many of the null directions of the scaled H (its right singular vectors ``Vt``) each family spans.

    A family is (text, vectors (k, n) in user units over ``names``, free names): the null
    directions that are a combination of the vectors and of the free entries (a rigid motion of
    the base joints goes with the registration's change, whose coefficients the data fix), less
    those of the free entries alone. ``to_scaled`` converts user units to the scaled columns."""
    n = len(names)
    if not families or rank >= n:
        return [(t, 0) for t, _, _ in families]
    null = Vt[rank:].T  # (n, n - rank), orthonormal

    def inside(span: np.ndarray) -> int:
        if not span.size:
            return 0
        q = scipy.linalg.orth(span.T)  # the span's orthonormal basis, (n, r)
        cos = np.linalg.svd(q.T @ null, compute_uv=False)
        return int(np.sum(cos > 1 - FAMILY_TOL))

    out = []
    for text, vectors, free in families:
        e_free = np.eye(n)[[names.index(f) for f in free if f in names]]
        v = np.asarray(vectors, dtype=float) * to_scaled[None, :]
        out.append((text, inside(np.vstack([v, e_free])) - inside(e_free)))
    return out


def analyse(H: np.ndarray, names: list[str], tol: np.ndarray, user_scale: np.ndarray,
            rank_rtol: float, gauge: tuple[str, ...] = (), families=()) -> Identifiability:
    """Identifiability of whitened H (m, n) in internal units; ``tol`` and ``user_scale`` per column.

    ``user_scale`` converts user units to internal ones (deg -> rad), as in the catalog. ``gauge``
    names parameters to fix first, in order, each only where the others can stand in for it (the
    rank stays the same without it): that choice, not the pivoting, then defines the frame.
    ``families``: the mechanism's named null families (:func:`family_counts`), counted in the result.
    """
    Hs = H * tol
    if Hs.shape[0] < Hs.shape[1]:
        sv = np.linalg.svd(Hs, compute_uv=False)
        sv = np.concatenate([sv, np.zeros(Hs.shape[1] - len(sv))])
    else:
        sv = np.linalg.svd(Hs, compute_uv=False)
    top = sv[0] if sv.size and sv[0] > 0 else 1.0
    rank = int(np.sum(sv > rank_rtol * top))
    candidates = np.arange(len(names))
    fixed = []
    for g in gauge:
        if g in names:
            rest = candidates[candidates != names.index(g)]
            s = np.linalg.svd(Hs[:, rest], compute_uv=False)
            if int(np.sum(s > rank_rtol * top)) == rank:
                candidates, fixed = rest, fixed + [g]
    if fixed:
        _, _, piv = scipy.linalg.qr(Hs[:, candidates], mode="economic", pivoting=True)
        base_idx = np.sort(candidates[piv[:rank]])
        dep_idx = np.setdiff1d(np.arange(len(names)), base_idx)
    else:
        _, _, piv = scipy.linalg.qr(Hs, mode="economic", pivoting=True)
        base_idx = np.sort(piv[:rank])
        dep_idx = np.sort(piv[rank:])
    # The directions, apart from the values above. Vt is all of them either way; with more rows than
    # columns the full U (readings x readings: 7 GB at 10,000 poses) is not formed, and Vt is the same.
    Vt = np.linalg.svd(Hs, full_matrices=Hs.shape[0] < Hs.shape[1])[2]
    Hb, Hd = Hs[:, base_idx], Hs[:, dep_idx]
    C_scaled = np.linalg.lstsq(Hb, Hd, rcond=None)[0] if rank and dep_idx.size else np.zeros((rank, dep_idx.size))
    # Scaled x = eps / tol; user value = eps / user_scale. Hs_dep = Hb C  ->  eps_b += tol_b C eps_d / tol_d.
    to_user_b = tol[base_idx] / user_scale[base_idx]
    to_user_d = tol[dep_idx] / user_scale[dep_idx]
    absorption = C_scaled * to_user_b[:, None] / to_user_d[None, :]
    col_norm = np.linalg.norm(Hs, axis=0)
    inert = col_norm <= rank_rtol * (col_norm.max() if col_norm.size else 1.0)
    absorption[:, inert[dep_idx]] = 0.0
    C_scaled[:, inert[dep_idx]] = 0.0
    combos = {}
    for j, d in enumerate(dep_idx):
        col = absorption[:, j]
        big = np.abs(C_scaled[:, j])
        keep = big > NAME_CUT * big.max() if big.size and big.max() > 0 else np.zeros(len(col), bool)
        combos[names[d]] = [(names[base_idx[i]], float(col[i])) for i in np.flatnonzero(keep)]
    return Identifiability(names=list(names), singular_values=sv, rank=rank, rank_rtol=rank_rtol,
                           base=[names[i] for i in base_idx], dependent=[names[i] for i in dep_idx],
                           absorption=absorption, combinations=combos, gauge=fixed,
                           families=family_counts(Vt, rank, list(names), user_scale / tol, families),
                           weakest=_weakest(Vt, rank, list(names)))
