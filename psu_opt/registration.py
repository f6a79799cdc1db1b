"""The tracker registration from readings of base reference points (``psu-opt register``).

The lab's usual route: the tracker measures a few reference points fixed to the base (nests on
the base plate, the rail feet), whose coordinates in the base frame are known
(``tracker.base_points_mm``). The registration is the rigid transform

    p_base = R p_tracker + t

that best fits them in the least-squares sense (Kabsch on the centred points, then t from the
centroids). With isotropic reading noise sigma (the config's ``tracker.noise_std_mm``), to first
order the rotation error w (base axes) has covariance sigma^2 R (sum_k |c_k|^2 I - c_k c_k^T)^-1 R^T
for the centred tracker points c_k, and t = mean(p_base) - R mean(p_tracker) has covariance
sigma^2 / n I + [m]x Cov(w) [m]x^T with m = R mean(p_tracker); their cross-covariance is
Cov(w) [m]x^T (t = t0 + [m]x w - R mean(e), and the mean noise is independent of the centred).

How far the fit moved the registration from the one the config had: the translation change
dt = t_new - t_old with sigma sqrt(u^T Cov(t) u) along u = dt / |dt|, and the geodesic angle of
R_new R_old^T (the length of its rotation vector phi) with sigma sqrt(v^T Cov(w) v), v = phi / |phi|:
to first order the angle changes by v . w, exactly, since the rotation's Jacobian leaves phi's own
direction as it is. For a change of zero the direction is undefined, and the sigma given is that
of the worst-determined direction (the largest eigenvalue's root).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from psu_opt.config import Config, Registration
from psu_opt.exceptions import InputError
from psu_opt.io import read_table
from psu_opt.rotation import rotation_vector_np, skew_np
from psu_opt.measurement import POINT_COLUMNS, fit_rotation_np, orientation_noise_cov


@dataclass(frozen=True)
class RegistrationFit:
    """A fitted registration with its residuals and first-order uncertainty."""

    registration: Registration
    names: tuple[str, ...]
    #: (n, 3) base-frame residuals p_base - (R p_tracker + t) per point, mm.
    residuals_mm: np.ndarray
    #: One sigma of the rotation (rad, base axes x, y, z) and of the translation (mm).
    rotation_std_rad: np.ndarray
    translation_std_mm: np.ndarray
    #: Sum of squared residuals over sigma^2 per degree of freedom (3n - 6).
    chi2_per_dof: float
    #: (6, 6) first-order covariance of (w rad, base axes x, y, z; t mm x, y, z).
    covariance: np.ndarray

    @property
    def rms_mm(self) -> float:
        return float(np.sqrt(np.mean(np.sum(self.residuals_mm ** 2, axis=1))))


def _collinear(points: np.ndarray) -> bool:
    sv = np.linalg.svd(points - points.mean(axis=0), compute_uv=False)
    return len(points) < 3 or sv[1] <= 1e-6 * max(sv[0], 1.0)


def fit_registration(base_mm: np.ndarray, tracker_mm: np.ndarray, noise_std_mm: float,
                     names: tuple[str, ...] = (), source: str = "register",
                     base_source: str = "tracker.base_points_mm") -> RegistrationFit:
    """Best-fit p_base = R p_tracker + t for (n, 3) matching points; n >= 3, not collinear (the
    readings, from ``source``, nor the base coordinates, from ``base_source``: either leaves the
    rotation about their line free)."""
    base, trk = np.asarray(base_mm, dtype=float), np.asarray(tracker_mm, dtype=float)
    for points, where, what in ((trk, source, "points"), (base, base_source, "base coordinates")):
        if _collinear(points):
            raise InputError(f"{where}: {len(points)} {what}{' that are collinear' if len(points) >= 3 else ''}; "
                             "at least three non-collinear base points are needed")
    R = fit_rotation_np(trk, base[None])[0]
    t = base.mean(axis=0) - R @ trk.mean(axis=0)
    res = base - (trk @ R.T + t)
    cov_w = R @ orientation_noise_cov(trk, noise_std_mm) @ R.T
    S = skew_np(R @ trk.mean(axis=0))
    cov_t = noise_std_mm ** 2 / len(trk) * np.eye(3) + S @ cov_w @ S.T
    cov = np.block([[cov_w, cov_w @ S.T], [S @ cov_w, cov_t]])
    dof = 3 * len(trk) - 6
    chi2 = float(np.sum(res ** 2)) / noise_std_mm ** 2
    return RegistrationFit(Registration(tuple(map(tuple, R.tolist())), tuple(t.tolist())), tuple(names), res,
                           np.sqrt(np.diag(cov_w)), np.sqrt(np.diag(cov_t)),
                           chi2 / dof if dof > 0 else float("nan"), cov)


@dataclass(frozen=True)
class RegistrationMove:
    """How far a fitted registration lies from an earlier one, with the fit's one sigma."""

    #: t_new - t_old, mm (base frame).
    translation_mm: np.ndarray
    distance_mm: float
    distance_std_mm: float
    #: The geodesic angle between the rotations, deg.
    angle_deg: float
    angle_std_deg: float


def _std_along(direction: np.ndarray, cov: np.ndarray) -> float:
    norm = float(np.linalg.norm(direction))
    if norm == 0.0:
        return float(np.sqrt(max(np.linalg.eigvalsh(cov).max(), 0.0)))
    u = direction / norm
    return float(np.sqrt(max(u @ cov @ u, 0.0)))


def registration_move(fit: RegistrationFit, old: Registration) -> RegistrationMove:
    """The change from ``old`` to the fitted registration (module docstring)."""
    R_new, R_old = np.array(fit.registration.rotation), np.array(old.rotation)
    dt = np.array(fit.registration.translation_mm) - np.array(old.translation_mm)
    phi = rotation_vector_np(R_new @ R_old.T)[0]
    return RegistrationMove(dt, float(np.linalg.norm(dt)), _std_along(dt, fit.covariance[3:, 3:]),
                            float(np.degrees(np.linalg.norm(phi))),
                            float(np.degrees(_std_along(phi, fit.covariance[:3, :3]))))


def move_line(move: RegistrationMove, what: str) -> str:
    """The line ``register`` prints: how far the registration moved from ``what``."""
    d = move.translation_mm
    return (f"moved from {what}: translation {move.distance_mm:.4g} mm (sigma {move.distance_std_mm:.2g} mm; "
            f"{d[0]:+.4f}, {d[1]:+.4f}, {d[2]:+.4f} mm in x, y, z), rotation {move.angle_deg:.4g} deg "
            f"(sigma {move.angle_std_deg:.2g} deg)")


def read_base_point_readings(path: str | Path, config: Config) -> tuple[tuple[str, ...], np.ndarray, np.ndarray]:
    """(names, base coordinates (n, 3), tracker readings (n, 3)) from a ``point,x_mm,y_mm,z_mm`` CSV."""
    known = dict(config.tracker.base_points_mm)
    if not known:
        raise InputError(f"{config.source}: tracker.base_points_mm: missing; register needs the base "
                         "coordinates of the reference points")
    table = read_table(path, numeric=POINT_COLUMNS, text=("point",))
    names = tuple(str(n) for n in table.columns["point"])
    seen: dict[str, int] = {}
    for k, name in enumerate(names):
        if name not in known:
            raise InputError(f"{table.where(k)}: unknown base point {name!r} "
                             f"(tracker.base_points_mm has: {', '.join(known)})")
        if name in seen:
            raise InputError(f"{table.where(k)}: base point {name} was already read at line "
                             f"{int(table.lines[seen[name]])}")
        seen[name] = k
    return names, np.array([known[n] for n in names], dtype=float), table.matrix(POINT_COLUMNS)


def registered_config(config: Config, fit: RegistrationFit) -> Config:
    """``config`` with the fitted registration written in (what is estimated stays the config's)."""
    reg = fit.registration
    return dataclasses.replace(config, tracker=dataclasses.replace(
        config.tracker, registration_rotation=reg.rotation, registration_translation_mm=reg.translation_mm))


def fit_lines(fit: RegistrationFit, noise_std_mm: float) -> list[str]:
    """The summary ``register`` prints: the transform's sigma, then the residual of every point."""
    rot = np.degrees(fit.rotation_std_rad)
    out = [f"registration from {len(fit.names)} base points: residual RMS {fit.rms_mm:.4g} mm against "
           f"{noise_std_mm:g} mm noise per coordinate (chi2/dof {fit.chi2_per_dof:.3g})",
           f"  sigma: rotation {rot[0]:.2g}, {rot[1]:.2g}, {rot[2]:.2g} deg about x, y, z; translation "
           f"{fit.translation_std_mm[0]:.2g}, {fit.translation_std_mm[1]:.2g}, {fit.translation_std_mm[2]:.2g} mm"]
    for name, r in zip(fit.names, fit.residuals_mm):
        out.append(f"  {name}: residual ({r[0]:+.4f}, {r[1]:+.4f}, {r[2]:+.4f}) mm, |r| = {math.hypot(*r):.4f} mm")
    return out
