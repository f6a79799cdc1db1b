"""The set-up records every mechanism shares: the tracker, the identification options and the config.

This module imports nothing from psu_opt, so every layer may use the records. A mechanism's own
records (geometry, workspace, limits) live in its package. They are read and
checked from YAML by :mod:`psu_opt.config`, which re-exports them.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np


@dataclass(frozen=True)
class Registration:
    """The tracker frame in the base frame: p_base = rotation @ p_tracker + translation_mm."""

    rotation: tuple[tuple[float, float, float], ...]
    translation_mm: tuple[float, float, float]

    def rotation_array(self) -> np.ndarray:
        return np.array(self.rotation, dtype=float)

    def translation_array(self) -> np.ndarray:
        return np.array(self.translation_mm, dtype=float)

    def to_dict(self) -> dict:
        return {"rotation": [list(row) for row in self.rotation], "translation_mm": list(self.translation_mm)}


@dataclass(frozen=True)
class TrackerNoise:
    """A laser tracker's own error model (``tracker.noise``), as its datasheet states it.

    Along the beam (the distance meter) sigma_r = ``radial_mm`` + ``radial_per_m_mm`` L, across it
    (the angle encoders) sigma_t = ``transverse_mm`` + ``transverse_per_m_mm`` L, L the range in
    metres from the tracker's head ``origin_mm`` (tracker frame) to the reading. A reading's
    covariance is C = sigma_r^2 u u^T + sigma_t^2 (I - u u^T), u the beam's unit direction, in the
    tracker frame. Every sigma is 1 sigma, in mm.
    """

    radial_mm: float
    transverse_mm: float
    transverse_per_m_mm: float = 0.0
    radial_per_m_mm: float = 0.0
    origin_mm: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def sigmas_mm(self, range_m) -> tuple[np.ndarray, np.ndarray]:
        """(sigma along the beam, sigma across it) in mm at ``range_m`` metres."""
        L = np.asarray(range_m, dtype=float)
        return self.radial_mm + self.radial_per_m_mm * L, self.transverse_mm + self.transverse_per_m_mm * L

    def covariances(self, readings_mm: np.ndarray) -> np.ndarray:
        """(..., 3, 3) covariance (mm^2, tracker frame) of readings (..., 3) in the tracker frame.

        A reading at the head itself has no beam direction; it gets the constants' sigma_t
        isotropically (sigma_r = sigma_t there would be the same), which no real reading needs."""
        v = np.asarray(readings_mm, dtype=float) - np.asarray(self.origin_mm, dtype=float)
        dist = np.linalg.norm(v, axis=-1)
        u = v / np.where(dist > 0, dist, 1.0)[..., None]
        s_r, s_t = self.sigmas_mm(dist / 1000.0)
        uu = u[..., :, None] * u[..., None, :]
        cov = (s_r ** 2)[..., None, None] * uu + (s_t ** 2)[..., None, None] * (np.eye(3) - uu)
        at_head = dist == 0
        if np.any(at_head):
            cov[at_head] = self.transverse_mm ** 2 * np.eye(3)
        return cov

    def per_coordinate_mm(self, range_m: float) -> float:
        """The RMS per-coordinate sigma at ``range_m``: sqrt((sigma_r^2 + 2 sigma_t^2) / 3), the one
        number a summary states for this model."""
        s_r, s_t = self.sigmas_mm(range_m)
        return float(np.sqrt((s_r ** 2 + 2.0 * s_t ** 2) / 3.0))

    def to_dict(self) -> dict:
        out = {"radial_mm": self.radial_mm, "transverse_mm": self.transverse_mm,
               "transverse_per_m_mm": self.transverse_per_m_mm}
        if self.radial_per_m_mm:
            out["radial_per_m_mm"] = self.radial_per_m_mm
        if any(self.origin_mm):
            out["origin_mm"] = list(self.origin_mm)
        return out


@dataclass(frozen=True)
class Tracker:
    """Laser-tracker set-up: datum targets in O'-uvw, registration, noise.

    ``registration_rotation`` and ``registration_translation_mm`` give the tracker frame in the
    base frame: p_base = rotation @ p_tracker + translation.
    """

    target_names: tuple[str, ...]
    targets_mm: tuple[tuple[float, float, float], ...]
    registration_rotation: tuple[tuple[float, float, float], ...]
    registration_translation_mm: tuple[float, float, float]
    noise_std_mm: float
    #: What calibration estimates of the registration: fixed, translation or full.
    registration_estimate: str = "translation"
    #: Base reference points for ``psu-opt register``: (name, (x, y, z) mm in the base frame).
    base_points_mm: tuple[tuple[str, tuple[float, float, float]], ...] = ()
    #: The tracker's own error model (``tracker.noise``), or None for the isotropic ``noise_std_mm``.
    #: Where it is given, ``noise_std_mm`` is the one number that stands for it where a summary,
    #: a registration fit or an orientation sigma needs one: the model's RMS per-coordinate sigma
    #: at the range of the base frame's origin (:meth:`representative_noise_mm`); every fit
    #: weighs each reading by its own covariance (:meth:`TrackerNoise.covariances`).
    noise: TrackerNoise | None = None
    #: The other tracker stations' registrations (``tracker.stations``, as ``register --station``
    #: writes them): (name, registration), each the start of that station's full estimate.
    stations: tuple[tuple[str, Registration], ...] = ()
    #: The base station's name (``tracker.base_station``): the station whose registration is
    #: ``tracker.registration``; None: the first station in the data, in file order.
    base_station: str | None = None

    def station_registration(self, name: str) -> Registration | None:
        """The given registration of station ``name`` (``tracker.stations``), None where not given."""
        return dict(self.stations).get(name)

    def targets_array(self) -> np.ndarray:
        """(K, 3) nominal target coordinates in O'-uvw, mm."""
        return np.array(self.targets_mm, dtype=float)

    @property
    def registration(self) -> Registration:
        """The registration as the config states it."""
        return Registration(self.registration_rotation, self.registration_translation_mm)

    @property
    def noise_words(self) -> str:
        """How the stated noise reads in a report: the isotropic sigma, or the error model's."""
        if self.noise is None:
            return f"sigma {self.noise_std_mm:g} mm"
        return f"per-reading covariance (tracker error model; about {self.noise_std_mm:.3g} mm per coordinate)"


def representative_noise_mm(noise: TrackerNoise, rotation, translation_mm) -> float:
    """The one sigma that stands for ``noise``: its RMS per-coordinate sigma at the range from the
    tracker's head to the base frame's origin (p_tracker = R^T (0 - t))."""
    R, t = np.asarray(rotation, dtype=float), np.asarray(translation_mm, dtype=float)
    at = R.T @ (-t) - np.asarray(noise.origin_mm, dtype=float)
    return noise.per_coordinate_mm(float(np.linalg.norm(at)) / 1000.0)


#: What calibration estimates of the tracker registration (``tracker.registration.estimate``).
REGISTRATION_ESTIMATES = ("fixed", "translation", "full")
#: Pose-design criteria (:mod:`psu_opt.design.criteria`).
CRITERIA = ("D", "A", "E", "K")
#: Forms of the controller export (:mod:`psu_opt.export`): the effective geometry as JSON or YAML, or a grid.
EXPORT_FORMATS = ("json", "yaml", "grid")
#: Identification methods, best first (see :mod:`psu_opt.identification`).
METHODS = ("nonlinear", "iterated", "linear")
ROBUST_LOSSES = ("none", "huber", "cauchy")
REGULARIZATION_RULES = ("gcv", "lcurve")
PRIORS = ("tolerance", "none")


@dataclass(frozen=True)
class Identification:
    """Options of the ``identification`` section; every field has a documented default.

    - ``parameters``: the error set to identify, a named subset of the catalog (``full``,
      ``paper-26``, ``paper-18-types``) or a list of catalog names. Entries the data cannot see
      are found and fixed at zero, never estimated (see :mod:`psu_opt.identification.identifiability`).
    - ``method``: ``nonlinear`` (IPOPT on the exact chain), ``iterated`` (Gauss-Newton) or
      ``linear`` (one-shot Tikhonov, Eq. 37).
    - ``bound_multiple``: nonlinear bounds are +/- this many tolerances on every parameter.
    - ``robust_loss``/``robust_scale_sigma``: ``huber`` (pseudo-Huber) or ``cauchy`` on each
      reading's residual norm, with the kink at this many sigma; ``none`` is plain least squares.
    - ``flag_sigma``: by default (None) a reading is flagged when its leverage-corrected statistic
      over the robust noise scale exceeds the chi2_3 quantile corrected for the number of readings
      (:func:`psu_opt.identification.calibrate.gross_test`); a number replaces that quantile by
      ``flag_sigma`` squared (a reading this many sigma off, leverage-corrected).
    - ``rank_rtol``: singular values below this fraction of the largest count as zero.
    - ``regularization``: rule for Tikhonov's alpha, ``gcv`` or ``lcurve`` (corner).
    - ``orientation_noise_deg``: sigma of orientation-only readings; by default it follows from
      the tracker noise and the target layout (a least-squares frame fit).
    - ``max_iterations``: iteration limit of the iterated and nonlinear solves.
    - ``prior``: ``tolerance`` (MAP: the design tolerances as a Gaussian prior on the base
      parameters of the iterated and nonlinear solves, its weight chosen by the evidence) or
      ``none`` (plain least squares).
    """

    parameters: str | tuple[str, ...] = "full"
    method: str = "nonlinear"
    bound_multiple: float = 50.0
    robust_loss: str = "none"
    robust_scale_sigma: float = 3.0
    flag_sigma: float | None = None
    rank_rtol: float = 1e-8
    regularization: str = "gcv"
    orientation_noise_deg: float | None = None
    max_iterations: int = 100
    prior: str = "tolerance"


@dataclass(frozen=True)
class Config:
    """A validated manipulator + measurement set-up."""

    #: The mechanism's own records (for the 3-PSU&S :mod:`psu_opt.mechanisms.psu_s.setup`): its
    #: nominal dimensions, its prescribed workspace and what the set-up can measure.
    geometry: Any
    workspace: Any
    tracker: Tracker
    tolerances: tuple[tuple[str, float], ...] = ()
    identification: Identification = field(default_factory=Identification)
    limits: Any = None
    source: str = field(default="<memory>", compare=False)
    #: The config's ``mechanism:`` key (:mod:`psu_opt.mechanisms`); the 3-PSU&S when absent.
    mechanism: str = "psu_s"

    def tolerance_overrides(self) -> dict[str, float]:
        """Tolerances given in the config, by catalog name, in catalog units."""
        return dict(self.tolerances)
