"""Covariances, whitening and noise of tracker readings.

The residual is written once, per pose, as a CasADi Function of the predicted readings and
platform rotation, the error vector, the measured data and the whitening factors
(:mod:`psu_opt.measurement.kind_specs`); every reading is a block of three rows whitened by its
covariance C = L L^T (:func:`_whiten`, and its numeric twin :func:`whiten_np`).

A target reading's covariance is, in the tracker frame (where its residual is formed), the
file's own per-reading uncertainties ``ux_mm,uy_mm,uz_mm`` (diagonal) where it has them, else the
tracker's error model (``tracker.noise``: radial and transverse sigma about the beam, see
:class:`psu_opt.setup_records.TrackerNoise`), else sigma^2 I with the config's ``noise_std_mm``
(:func:`reading_covariances`). Simulated readings draw their noise from the same covariances
(:func:`draw_noise`).
"""

from __future__ import annotations

import casadi as cs
import numpy as np

from psu_opt.config import Config
from psu_opt.measurement.records import PointMeasurements


def _whiten(l9, v):
    """L^-1 v for a lower-triangular L (row-major 9-vector), by forward substitution: for an
    isotropic L = sigma I it is v / sigma to the last bit."""
    r0 = v[0] / l9[0]
    r1 = (v[1] - l9[3] * r0) / l9[4]
    r2 = (v[2] - l9[6] * r0 - l9[7] * r1) / l9[8]
    return cs.vertcat(r0, r1, r2)


def whiten_np(L: np.ndarray, E: np.ndarray) -> np.ndarray:
    """The numeric twin of the residual's whitening: L^-1 per reading block of (P, 3 G, ...) ``E``
    (errors or their derivatives), by the same forward substitution, for (P, 9 G) factors ``L``."""
    P, G = L.shape[0], L.shape[1] // 9
    l = L.reshape((P, G, 9) + (1,) * (E.ndim - 2))
    e = E.reshape((P, G, 3) + E.shape[2:])
    r0 = e[:, :, 0] / l[:, :, 0]
    r1 = (e[:, :, 1] - l[:, :, 3] * r0) / l[:, :, 4]
    r2 = (e[:, :, 2] - l[:, :, 6] * r0 - l[:, :, 7] * r1) / l[:, :, 8]
    return np.stack([r0, r1, r2], axis=2).reshape(E.shape)


def _cholesky_rows(cov: np.ndarray) -> np.ndarray:
    """(P, G, 3, 3) covariances -> (P, 9 G) row-major Cholesky factors."""
    P = cov.shape[0]
    return np.linalg.cholesky(cov).reshape(P, -1)


def _isotropic(sigma: float, P: int, G: int) -> np.ndarray:
    return np.broadcast_to(sigma ** 2 * np.eye(3), (P, G, 3, 3)).copy()


def reading_covariances(config: Config, xyz_mm: np.ndarray, u_mm: np.ndarray | None = None) -> np.ndarray | None:
    """(M, 3, 3) covariance (mm^2, tracker frame) of target readings ``xyz_mm`` (M, 3): their own
    uncertainties ``u_mm`` (M, 3) where given (diagonal), else the tracker's error model; None
    where neither is given (the isotropic ``noise_std_mm`` then applies, to the last bit as before)."""
    if u_mm is not None:
        return np.einsum("mi,ij->mij", np.asarray(u_mm, dtype=float) ** 2, np.eye(3))
    if config.tracker.noise is not None:
        return config.tracker.noise.covariances(xyz_mm)
    return None


def draw_noise(sigma, shape: tuple[int, ...], rng: np.random.Generator) -> np.ndarray:
    """Reading noise of ``shape`` (..., 3): ``sigma`` one isotropic sigma (mm), or (..., 3, 3) lower
    Cholesky factors of each reading's covariance."""
    z = rng.standard_normal(shape)
    if np.ndim(sigma) == 0:
        return sigma * z
    return np.einsum("...ij,...j->...i", sigma, z)


def _stated_sigma(config: Config, meas: PointMeasurements) -> float:
    """The one sigma (mm) a summary states for target readings: the config's ``noise_std_mm``, or,
    where readings carry their own covariance, its RMS per coordinate over the readings."""
    cov = reading_covariances(config, meas.xyz_mm, meas.u_mm)
    if cov is None or not len(cov):
        return float(config.tracker.noise_std_mm)
    return float(np.sqrt(np.mean(np.trace(cov, axis1=1, axis2=2)) / 3.0))
