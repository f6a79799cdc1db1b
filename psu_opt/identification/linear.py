"""Regularised linear least squares (Eq. 37) with alpha chosen by GCV or the L-curve corner.

Everything works on the SVD of the whitened, tolerance-scaled Jacobian A (m, n): the problem is
min |A x - b|^2 + alpha |x|^2, x = (A^T A + alpha I)^-1 A^T b, with filter factors
f_i = s_i^2 / (s_i^2 + alpha).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: alpha is searched over this many decades below the largest s^2, on this many points.
ALPHA_DECADES = 16
ALPHA_POINTS = 321


@dataclass
class TikhonovSolution:
    x: np.ndarray
    alpha: float
    rule: str
    #: Covariance of x for unit-variance (whitened) data: V F S^-2 F V^T (the regularised
    #: estimate's spread; it leaves out the shrinkage bias -alpha (A^T A + alpha I)^-1 x).
    covariance: np.ndarray
    effective_parameters: float
    residual_norm: float
    #: The data alone's covariance (A^T A)^-1 = V S^-2 V^T, alpha = 0 (pseudo-inverse on A's range).
    covariance_data: np.ndarray | None = None


class SVDSystem:
    """The SVD of A and the projections of b, for fast solves over many alpha."""

    def __init__(self, A: np.ndarray, b: np.ndarray, rows: int | None = None):
        """``rows``: the data's dimension where A and b lie in a subspace of fewer than A's rows (a
        flat-prior block projected out); A's row count otherwise."""
        self.m, self.n = A.shape
        if rows is not None:
            self.m = rows
        U, s, Vt = np.linalg.svd(A, full_matrices=False)
        self.s, self.Vt = s, Vt
        self.beta = U.T @ b
        # The part of b outside the range of A cannot be fitted by any alpha.
        self.outside = max(float(b @ b - self.beta @ self.beta), 0.0)

    def filters(self, alpha: float) -> np.ndarray:
        return self.s ** 2 / (self.s ** 2 + alpha)

    def solve(self, alpha: float) -> np.ndarray:
        f = self.filters(alpha)
        return self.Vt.T @ (f * self.beta / np.where(self.s > 0, self.s, np.inf))

    def residual_sq(self, alpha: float) -> float:
        f = self.filters(alpha)
        return float(np.sum(((1 - f) * self.beta) ** 2) + self.outside)

    def gcv(self, alpha: float) -> float:
        """G(alpha) = m |r|^2 / (m - sum f_i)^2 (Golub, Heath and Wahba)."""
        dof = self.m - float(np.sum(self.filters(alpha)))
        return self.m * self.residual_sq(alpha) / max(dof, 1e-300) ** 2

    def alpha_grid(self) -> np.ndarray:
        top = float(self.s[0] ** 2) if self.s.size and self.s[0] > 0 else 1.0
        return top * np.logspace(-ALPHA_DECADES, 0, ALPHA_POINTS)

    def gcv_grid(self, alphas: np.ndarray) -> np.ndarray:
        """:meth:`gcv` at every alpha of ``alphas`` in one array operation."""
        f = self.s ** 2 / (self.s ** 2 + alphas[:, None])
        res = np.sum(((1 - f) * self.beta) ** 2, axis=1) + self.outside
        dof = np.maximum(self.m - np.sum(f, axis=1), 1e-300)
        return self.m * res / dof ** 2

    def alpha_gcv(self) -> float:
        return _grid_min(lambda a: self.gcv(a), self.alpha_grid(), self.gcv_grid)

    def alpha_lcurve(self) -> float:
        """Corner of the L-curve (log |r|, log |x|): the point of largest curvature."""
        grid = self.alpha_grid()
        t = np.log(grid)
        rho = 0.5 * np.log(np.maximum([self.residual_sq(a) for a in grid], 1e-300))
        eta = np.log(np.maximum([np.linalg.norm(self.solve(a)) for a in grid], 1e-300))
        d1r, d1e = np.gradient(rho, t), np.gradient(eta, t)
        d2r, d2e = np.gradient(d1r, t), np.gradient(d1e, t)
        kappa = (d1r * d2e - d2r * d1e) / np.maximum((d1r ** 2 + d1e ** 2) ** 1.5, 1e-300)
        # Ignore the flat ends, where both derivatives vanish and curvature is noise.
        moving = np.hypot(d1r, d1e) > 1e-3 * np.hypot(d1r, d1e).max()
        kappa = np.where(moving, kappa, -np.inf)
        return float(grid[int(np.argmax(kappa))])

    def log_evidence(self, alpha: float) -> float:
        """log p(b | alpha) up to a constant, for b = A x + n, x ~ N(0, I / alpha), n ~ N(0, I).

        With b's covariance C = I + A A^T / alpha: -(b^T C^-1 b + log det C) / 2, from the SVD.
        """
        s2 = self.s ** 2
        fit = float(np.sum(self.beta ** 2 * alpha / (alpha + s2))) + self.outside
        return -0.5 * (fit + float(np.sum(np.log1p(s2 / alpha))))

    def alpha_evidence(self) -> float:
        """The alpha of largest evidence (empirical Bayes) with the noise known (unit variance),
        searched in log alpha and refined.

        The search reaches six decades above the largest s^2: data that barely see the parameters
        rightly give a prior stronger than all of them.
        """
        return _grid_min(lambda a: -self.log_evidence(a), self.evidence_grid(), lambda g: -self.log_evidence_grid(g))

    def evidence_grid(self) -> np.ndarray:
        """The alphas the evidence is searched over: :meth:`alpha_grid` and six decades above it."""
        grid = self.alpha_grid()
        return np.concatenate([grid, grid[-1] * np.logspace(0, 6, 121)[1:]])

    def fit_sq(self, alpha: float) -> float:
        """b^T (I + A A^T / alpha)^-1 b = |A x - b|^2 + alpha |x|^2 at the regularised x."""
        s2 = self.s ** 2
        return float(np.sum(self.beta ** 2 * alpha / (alpha + s2))) + self.outside

    def noise_variance(self, alpha: float) -> float:
        """The noise variance s^2 of largest evidence at ``alpha`` (the data's covariance s^2 I):
        s^2 = (|A x - b|^2 + alpha |x|^2) / m. At the joint maximum it equals MacKay's
        |A x - b|^2 / (m - gamma), gamma = sum s_i^2 / (s_i^2 + alpha)."""
        return self.fit_sq(alpha) / self.m

    def log_evidence_joint(self, alpha: float) -> float:
        """log p(b | alpha, s^2) at the s^2 of :meth:`noise_variance`, up to a constant, for
        b = A x + n, n ~ N(0, s^2 I), x ~ N(0, s^2 I / alpha): alpha is then the weight of
        |A x - b|^2 + alpha |x|^2, the prior's sigma s / sqrt(alpha).

        With b's covariance s^2 (I + A A^T / alpha), maximised over s^2:
        -(m log(fit / m) + sum log(1 + s_i^2 / alpha)) / 2, fit = :meth:`fit_sq` (the constant -m/2 left out).
        """
        fit = max(self.fit_sq(alpha), 1e-300)
        return -0.5 * (self.m * np.log(fit / self.m) + float(np.sum(np.log1p(self.s ** 2 / alpha))))

    def log_evidence_joint_grid(self, alphas: np.ndarray) -> np.ndarray:
        """:meth:`log_evidence_joint` at every alpha of ``alphas`` in one array operation."""
        s2, a = self.s ** 2, alphas[:, None]
        fit = np.maximum(np.sum(self.beta ** 2 * a / (a + s2), axis=1) + self.outside, 1e-300)
        return -0.5 * (self.m * np.log(fit / self.m) + np.sum(np.log1p(s2 / a), axis=1))

    def alpha_evidence_joint(self) -> tuple[float, str | None]:
        """The alpha of largest evidence jointly with the noise scale (:meth:`log_evidence_joint`),
        over :meth:`evidence_grid`, and which end of that search it lies at (``"lower"``, ``"upper"``),
        None inside it: there the evidence still grows beyond the search, and the weight is its edge."""
        grid = self.evidence_grid()
        values = -self.log_evidence_joint_grid(grid)
        k = int(np.argmin(values))
        edge = "lower" if k == 0 else "upper" if k == len(grid) - 1 else None
        return _grid_min(lambda a: -self.log_evidence_joint(a), grid, lambda g: values), edge

    def log_evidence_grid(self, alphas: np.ndarray) -> np.ndarray:
        """:meth:`log_evidence` at every alpha of ``alphas`` in one array operation."""
        s2, a = self.s ** 2, alphas[:, None]
        fit = np.sum(self.beta ** 2 * a / (a + s2), axis=1) + self.outside
        return -0.5 * (fit + np.sum(np.log1p(s2 / a), axis=1))

    def covariance(self, alpha: float) -> np.ndarray:
        """(A^T A + alpha I)^-1 A^T A (A^T A + alpha I)^-1, for unit-variance data."""
        f = self.filters(alpha)
        w = np.where(self.s > 0, f / np.where(self.s > 0, self.s, 1.0), 0.0)
        return (self.Vt.T * w ** 2) @ self.Vt

    def covariance_data(self) -> np.ndarray:
        """(A^T A)^-1 = V S^-2 V^T (on A's range), for unit-variance data: the data alone's."""
        w = np.where(self.s > 0, 1.0 / np.where(self.s > 0, self.s, 1.0), 0.0)
        return (self.Vt.T * w ** 2) @ self.Vt


def _grid_min(f, grid: np.ndarray, f_grid=None) -> float:
    """The alpha minimising ``f`` over ``grid`` (``f_grid``: f at every point in one call),
    refined between the best point's neighbours by a golden-section search in log alpha."""
    k = int(np.argmin(f_grid(grid) if f_grid is not None else [f(a) for a in grid]))
    a, b = np.log(grid[max(k - 1, 0)]), np.log(grid[min(k + 1, len(grid) - 1)])
    phi = (np.sqrt(5) - 1) / 2
    for _ in range(40):
        c, d = b - phi * (b - a), a + phi * (b - a)
        if f(np.exp(c)) < f(np.exp(d)):
            b = d
        else:
            a = c
    return float(np.exp(0.5 * (a + b)))


def tikhonov(A: np.ndarray, b: np.ndarray, rule: str | float = "gcv") -> TikhonovSolution:
    """Solve min |A x - b|^2 + alpha |x|^2 with alpha from ``rule`` (``gcv``, ``lcurve`` or a number)."""
    sys = SVDSystem(A, b)
    if isinstance(rule, str):
        alpha = sys.alpha_gcv() if rule == "gcv" else sys.alpha_lcurve()
    else:
        alpha = float(rule)
    return TikhonovSolution(x=sys.solve(alpha), alpha=alpha, rule=str(rule), covariance=sys.covariance(alpha),
                            effective_parameters=float(np.sum(sys.filters(alpha))),
                            residual_norm=float(np.sqrt(sys.residual_sq(alpha))), covariance_data=sys.covariance_data())
