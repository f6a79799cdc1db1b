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

Readings that fit no rigid motion of the base points (:func:`readings_misfit`). A real set-up
fits at some multiple of the tracker's noise: base points known to 0.1 mm read with a 0.015 mm
tracker leave an RMS of about 0.1 mm (7 sigma, chi2/dof in the tens), a drawing's coordinates
perhaps 0.5 mm. Readings are refused as fitting no rigid motion when

- the RMS residual is beyond both FAR_SIGMAS (100) sigma and FAR_MM (1 mm): far past any survey
  of base points a calibration to microns could use; or
- it is beyond BEYOND_SIGMAS (10) sigma and one of the first three explanations below fits BETTER
  (10) times better in RMS: a better explanation is proof, where the residual alone is not.

The explanations tried, each a fit of its own: the readings scaled (the best similarity
transform: readings in metres, inches, micrometres), a mirror image (the best orthogonal fit with
a reflection), two points' names swapped (every pair), one point off (every point left out in
turn, the rest not collinear). One point off is named where the RMS is far beyond the noise, never
a reason to refuse by itself: one nest surveyed worse than the others is a real set-up. Base points that are symmetric, or all in one plane, leave a swap
or a mirror image that fits as exactly as the truth turned half round; residuals cannot see it,
and ``register`` refuses instead a rotation more than 90 degrees from the registration's.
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
from psu_opt.rotation import numeric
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
    S = numeric.skew(R @ trk.mean(axis=0))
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
    phi = numeric.rotation_vector_from_matrix(R_new @ R_old.T)[0]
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


#: Thresholds of :func:`readings_misfit` (module docstring).
FAR_SIGMAS, FAR_MM = 100.0, 1.0
BEYOND_SIGMAS = 10.0
BETTER = 10.0
#: Explanations within this factor of the best one's RMS fit alike (the simpler is named).
ALIKE = 2.0
#: Every pair of points is tried swapped up to this many points (n (n - 1) / 2 fits, batched).
MAX_SWAP_POINTS = 80


@dataclass(frozen=True)
class Explanation:
    """A better account of readings that fit the base points badly: ``cause`` is ``units`` (the
    readings' spread is ``scale`` times the base points'), ``mirror``, ``swapped`` (``points``: the
    two names) or ``outlier`` (``points``: the one left out); ``rms_mm`` is the fit's RMS under it."""

    cause: str
    rms_mm: float
    scale: float = 1.0
    points: tuple[str, ...] = ()


@dataclass(frozen=True)
class Misfit:
    """Readings that fit the base points beyond the noise: the fit's RMS (mm) and chi2/dof, whether
    the RMS alone is far beyond the noise, the explanations that fit ``BETTER`` times better (best
    first), and whether they are refused (else: one point off, a notice)."""

    rms_mm: float
    chi2_per_dof: float
    far: bool
    explanations: tuple[Explanation, ...]
    refused: bool


def _fit_sums(base: np.ndarray, trk: np.ndarray, mirror: bool = False):
    """(sum |base - mean|^2, sum |trk - mean|^2, sum of the singular values of the best proper
    (``mirror``: improper) orthogonal fit) for (..., n, 3) batches of ``trk``: the best fit leaves
    SS = sb + st - 2 k, the best similarity fit sb - k^2 / st."""
    cb = base - base.mean(axis=-2, keepdims=True)
    ct = trk - trk.mean(axis=-2, keepdims=True)
    H = np.einsum("...ni,...nj->...ij", ct, cb)
    U, S, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(U) * np.linalg.det(Vt))
    d = np.where(d == 0, 1.0, d)
    k = S[..., 0] + S[..., 1] + (-d if mirror else d) * S[..., 2]
    return np.sum(cb ** 2, axis=(-2, -1)), np.sum(ct ** 2, axis=(-2, -1)), k


def _rms(ss, n: int):
    return np.sqrt(np.maximum(ss, 0.0) / n)


def _explanations(base: np.ndarray, trk: np.ndarray, names: tuple[str, ...]) -> list[Explanation]:
    n = len(trk)
    out = []
    sb, st, k = _fit_sums(base, trk)
    if st > 0 and k > 0:
        out.append(Explanation("units", float(_rms(sb - k ** 2 / st, n)), float(np.sqrt(st / sb))))
    sb, st, k = _fit_sums(base, trk, mirror=True)
    out.append(Explanation("mirror", float(_rms(sb + st - 2 * k, n))))
    if n <= MAX_SWAP_POINTS:
        pairs = [(i, j) for i in range(n) for j in range(i + 1, n)]
        swapped = np.repeat(trk[None], len(pairs), axis=0)
        for row, (i, j) in enumerate(pairs):
            swapped[row, [i, j]] = trk[[j, i]]
        sb, st, k = _fit_sums(base, swapped)
        best = int(np.argmin(sb + st - 2 * k))
        i, j = pairs[best]
        out.append(Explanation("swapped", float(_rms((sb + st - 2 * k)[best], n)), points=(names[i], names[j])))
    if n >= 4:
        for i in range(n):
            keep = np.arange(n) != i
            if _collinear(base[keep]) or _collinear(trk[keep]):
                continue
            sb, st, k = _fit_sums(base[keep], trk[keep])
            out.append(Explanation("outlier", float(_rms(sb + st - 2 * k, n - 1)), points=(names[i],)))
    return out


def readings_misfit(fit: RegistrationFit, base_mm: np.ndarray, tracker_mm: np.ndarray,
                    noise_std_mm: float) -> Misfit | None:
    """Why the (n, 3) readings ``tracker_mm`` fit no rigid motion of the base points ``base_mm``
    (module docstring), or None where the fit is one a real set-up gives and nothing explains it
    better."""
    rms = fit.rms_mm
    far = rms > max(FAR_SIGMAS * noise_std_mm, FAR_MM)
    if not far and rms <= BEYOND_SIGMAS * noise_std_mm:
        return None
    names = fit.names if len(fit.names) == len(tracker_mm) else tuple(f"point {k + 1}" for k in range(len(tracker_mm)))
    found = [e for e in _explanations(np.asarray(base_mm, float), np.asarray(tracker_mm, float), names)
             if e.rms_mm * BETTER <= rms]
    if not far and not found:
        return None
    # Where several fit alike (within ALIKE in RMS: four points mirrored fit as well with any one
    # left out, since three points always fit their mirror image), the simpler is named first.
    order = {"units": 0, "mirror": 1, "swapped": 2, "outlier": 3}
    best = min((e.rms_mm for e in found), default=0.0)
    found.sort(key=lambda e: (e.rms_mm > ALIKE * best, order[e.cause] if e.rms_mm <= ALIKE * best else e.rms_mm))
    return Misfit(rms, fit.chi2_per_dof, far, tuple(found), far or any(e.cause != "outlier" for e in found))
