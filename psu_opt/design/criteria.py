"""Design criteria, whitening, and certificates: bounds on how far a design is from the best.

Candidate k contributes M_k = A_k^T A_k, its rows A_k (m, r) stacked as ``rows`` (K, m, r). A
design with weights w (w >= 0, sum w = 1) has information M(w) = sum_k w_k M_k. Each criterion is
a number to maximise (:func:`criterion_value`): D log det M, A -tr M^-1, E lambda_min M, and K
-cond M (homogeneous: the scale of w does not matter).

**Certificates.** Every bound is computed here from a design and a matrix Z >= 0, never taken
from a solver's stopping gap, and each rests on one inequality, valid for *any* weights w*:
tr(Z M(w*)) = sum_k w*_k tr(Z M_k) <= max_k tr(Z M_k) -- an equivalence check over all candidates.

- D: det M* <= det(Z)^-1 (max_k tr(Z M_k) / r)^r (AM-GM on Z M*); with Z = M(w)^-1 it gives the
  equivalence bound, D-efficiency (det M / det M*)^(1/r) >= r / max_k tr(M^-1 M_k).
- A: tr M*^-1 >= (tr Z^1/2)^2 / max_k tr(Z M_k) (Cauchy-Schwarz); Z = M(w)^-2 is natural.
- E: lambda_min M* <= max_k tr(Z M_k) for tr Z = 1; Z from the solver's dual, or the smallest
  eigenvector.
- K: cond M* >= (tr Y / tr Z) min_k tr(Z M_k) / tr(Y M_k) for any Y, Z >= 0 (lambda_max M >=
  tr(Z M)/tr Z and lambda_min M <= tr(Y M)/tr Y).

An efficiency is the design's criterion relative to the optimum, in (0, 1], in the criterion's
own sense: (det ratio)^(1/r) for D, the ratio of tr M^-1 for A, of lambda_min for E and of cond
for K. A bound on the approximate optimum bounds every N-pose design too, since N poses with
weight 1/N each are one of the approximate designs.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import solve_triangular

#: What each criterion is, in one line, for reports and the sidecar.
MEANING = {
    "D": "maximise log det M (whitened by the uniform design; the D-optimum does not depend on it)",
    "A": "minimise tr M^-1, the mean variance in the uniform design's principal directions (whitened)",
    "E": "maximise lambda_min M, the worst direction relative to the uniform design (whitened)",
    "K": "minimise cond M in the tolerance-scaled base parameters (not whitened: whitened, the "
         "uniform design would be trivially optimal)",
}


def percent_at_least(x: float, digits: int = 3) -> str:
    """A lower bound as a percentage, rounded *down*, so that a bound is never shown above itself.

    A positive bound that would round down to zero at ``digits`` decimals is given to two
    significant digits instead (still rounded down), so that it never reads as "at least 0.00%"."""
    scale = 10.0 ** (digits + 2)
    shown = np.floor(x * scale) / scale
    if not (np.isfinite(x) and x > 0 and shown == 0):
        return f"{shown:.{digits}%}"
    pct = 100.0 * x
    step = 10.0 ** (int(np.floor(np.log10(pct))) - 1)  # the second significant digit
    low = np.floor(pct / step * (1 + 1e-12)) * step
    decimals = -int(np.floor(np.log10(step)))
    return f"{low:.{decimals}f}%" if decimals <= 8 else f"{low:.2g}%"


def information(rows: np.ndarray, w: np.ndarray) -> np.ndarray:
    """M(w) = sum_k w_k A_k^T A_k for rows (K, m, r), as one matrix product."""
    K, m, r = rows.shape
    F = rows.reshape(K * m, r)
    return (F * np.repeat(w, m)[:, None]).T @ F


def whitening(rows: np.ndarray) -> np.ndarray:
    """T with T M_u T^T = I for the uniform design's information M_u (lower-triangular L^-1)."""
    Mu = information(rows, np.full(len(rows), 1.0 / len(rows)))
    L = np.linalg.cholesky(0.5 * (Mu + Mu.T))
    return solve_triangular(L, np.eye(len(L)), lower=True)


def whiten_rows(rows: np.ndarray) -> np.ndarray:
    """Rows in the coordinates where the uniform design has M = I: A_k -> A_k T^T (one product)."""
    K, m, r = rows.shape
    return (rows.reshape(K * m, r) @ whitening(rows).T).reshape(K, m, r)


def whiten(blocks: np.ndarray) -> np.ndarray:
    """Blocks (K, r, r) in the coordinates where the uniform design has M = I: T M_k T^T."""
    Mu = blocks.mean(axis=0)
    T = np.linalg.inv(np.linalg.cholesky(0.5 * (Mu + Mu.T)))
    return T @ blocks @ T.T


def blocks_of(rows: np.ndarray) -> np.ndarray:
    """Per-candidate information matrices (K, r, r) from rows (K, m, r)."""
    return np.transpose(rows, (0, 2, 1)) @ rows


def criterion_value(M: np.ndarray, criterion: str) -> float:
    """The criterion as a number to *maximise*: log det, -tr inv, lambda_min, or -cond of M."""
    w = np.linalg.eigvalsh(0.5 * (M + M.T))
    if w[0] <= 0:
        return -np.inf
    if criterion == "D":
        return float(np.sum(np.log(w)))
    if criterion == "A":
        return float(-np.sum(1.0 / w))
    if criterion == "E":
        return float(w[0])
    return float(-w[-1] / w[0])


def scores(rows: np.ndarray, Z: np.ndarray) -> np.ndarray:
    """tr(Z M_k) for every candidate: the equivalence check, K m r^2 flops."""
    K, m, r = rows.shape
    F = rows.reshape(K * m, r)
    return np.einsum("ij,ij->i", F @ Z, F).reshape(K, m).sum(axis=1)


def _psd(Z: np.ndarray) -> np.ndarray:
    """The nearest PSD matrix (eigenvalues clipped at 0), so that a dual point is feasible."""
    lam, V = np.linalg.eigh(0.5 * (Z + Z.T))
    return (V * np.clip(lam, 0.0, None)) @ V.T


@dataclass(frozen=True)
class Certificate:
    """A proven bound on the best achievable criterion over all designs on the candidates.

    ``bound`` is, per criterion: D an upper bound on log det M*, A a lower bound on tr M*^-1, E an
    upper bound on lambda_min M*, K a lower bound on cond M*."""

    criterion: str
    bound: float

    def efficiency(self, M: np.ndarray) -> float:
        """A lower bound on the efficiency of the design with information M (weights summing to 1)."""
        lam = np.linalg.eigvalsh(0.5 * (M + M.T))
        if lam[0] <= 0:
            return 0.0
        if self.criterion == "D":
            r = len(lam)
            return float(min(1.0, np.exp((np.sum(np.log(lam)) - self.bound) / r)))
        if self.criterion == "A":
            return float(min(1.0, self.bound / np.sum(1.0 / lam)))
        if self.criterion == "E":
            return float(min(1.0, lam[0] / self.bound)) if self.bound > 0 else 0.0
        return float(min(1.0, self.bound / (lam[-1] / lam[0])))


def certify(rows: np.ndarray, w: np.ndarray, criterion: str, duals: tuple | None = None) -> Certificate:
    """The certificate of design ``w`` over all candidates ``rows``; ``duals`` (Z, or (Y, Z) for
    K) from a conic solve are tried beside the design's own matrices, and the tighter bound kept."""
    M = information(rows, w)
    r = M.shape[0]
    lam, V = np.linalg.eigh(0.5 * (M + M.T))
    if lam[0] <= 0:
        raise ValueError("certify: the design's information matrix is singular")
    if criterion == "D":
        Minv = (V / lam) @ V.T
        return Certificate("D", float(np.sum(np.log(lam)) + r * np.log(np.max(scores(rows, Minv)) / r)))
    if criterion == "A":
        Z = (V / lam ** 2) @ V.T
        return Certificate("A", float(np.sum(1.0 / lam) ** 2 / np.max(scores(rows, Z))))
    if criterion == "E":
        candidates = [np.outer(V[:, 0], V[:, 0])]
        if duals is not None:
            candidates.append(_psd(duals))
        bounds = [np.max(scores(rows, Z)) / np.trace(Z) for Z in candidates if np.trace(Z) > 0]
        return Certificate("E", float(min(bounds)))
    pairs = [(np.outer(V[:, 0], V[:, 0]), np.outer(V[:, -1], V[:, -1]))]
    if duals is not None:
        pairs.append((_psd(duals[0]), _psd(duals[1])))
    best = 1.0
    for Y, Z in pairs:
        sy, sz = scores(rows, Y), scores(rows, Z)
        seen = sy > 0  # a candidate with tr(Y M_k) = 0 only adds to the numerator
        if np.trace(Y) <= 0 or np.trace(Z) <= 0 or not seen.any():
            continue
        best = max(best, float(np.trace(Y) / np.trace(Z) * np.min(sz[seen] / sy[seen])))
    return Certificate("K", best)


def augmentation_efficiency(rows: np.ndarray, fixed: np.ndarray, chosen: np.ndarray, free: np.ndarray,
                            criterion: str) -> float | None:
    """A lower bound on the efficiency of adding ``chosen`` to the ``fixed`` poses, against any
    N = len(chosen) poses added from ``free`` (D and A; None for E and K).

    With B the fixed information and V the added one, concavity of log det (convexity of tr inv)
    bounds every other addition V* = sum v_k M_k, sum v = N, by Z = (B + V)^-1 (resp. ^-2):
    log det(B + V*) <= log det(B + V) + N max_k tr(Z M_k) - tr(Z V), and likewise for tr inv."""
    if criterion not in ("D", "A"):
        return None
    K = len(rows)
    M = information(rows, np.isin(np.arange(K), np.concatenate([fixed, chosen])).astype(float))
    lam, V = np.linalg.eigh(0.5 * (M + M.T))
    if lam[0] <= 0:
        return 0.0
    Z = (V / lam) @ V.T if criterion == "D" else (V / lam ** 2) @ V.T
    s = scores(rows, Z)
    gap = max(0.0, len(chosen) * float(np.max(s[free])) - float(np.sum(s[chosen])))
    if criterion == "D":
        return float(np.exp(-gap / len(lam)))
    f = float(np.sum(1.0 / lam))
    return max(0.0, f - gap) / f
