"""Synthetic tracker data (:func:`simulate`): the exact chain's readings with the config's noise,
in any kind."""

from __future__ import annotations

import numpy as np

from psu_opt.config import Config
from psu_opt.exceptions import OptionError
from psu_opt.io import short_repr
from psu_opt.mechanisms import mechanism_of
from psu_opt.measurement.records import ORIENTATION_SOURCES, Measurements
from psu_opt.measurement.tracker import measurement_model
from psu_opt.measurement.whitening import draw_noise
from psu_opt.measurement.kind_specs import KINDS


def simulate(config: Config, d_mm: np.ndarray, eps: np.ndarray, rng: np.random.Generator,
             kind: str = "points", noise_std_mm: float | None = None,
             pose_ids: tuple[str, ...] | None = None, source: str = "<simulated>",
             labels: list[str] | None = None, orientation_source: str = "independent") -> Measurements:
    """Synthetic tracker data of ``kind`` (a name in :data:`KINDS`) from the exact chain with
    errors ``eps`` (full vector, internal units).

    Every coordinate of every target reading gets Gaussian noise of ``noise_std_mm`` where it is
    given; otherwise the config's noise: its isotropic ``noise_std_mm``, or, with ``tracker.noise``,
    a draw from each reading's covariance under the tracker's error model (at its noise-free
    reading). Orientation-only data are the frames fitted to those noisy targets, as in Sec. 6,
    turned by the measured-frame rotation (``frame_*`` entries). Mixed data (Eq. 35) are the target
    readings and, as each pose's measured orientation, the frame fitted to an independent noisy
    reading of the targets, turned the same way; with ``orientation_source="targets"``, the frame
    fitted to the pose's own simulated readings (written in the ``orientation_source`` column).
    """
    if kind not in KINDS:
        raise OptionError("{kind}: expected one of " + ", ".join(KINDS) + f", got {short_repr(kind)}", ("kind",))
    if orientation_source not in ORIENTATION_SOURCES:
        raise OptionError("{orientation_source}: expected one of " + ", ".join(ORIENTATION_SOURCES)
                          + f", got {short_repr(orientation_source)}", ("orientation_source",))
    model = measurement_model(config)
    d = np.atleast_2d(np.asarray(d_mm, dtype=float))
    ids = pose_ids or tuple(str(k) for k in range(len(d)))
    sigma = config.tracker.noise_std_mm if noise_std_mm is None else noise_std_mm
    clean, _, _ = model.predict(d, eps, labels=labels or [f"pose {p}" for p in ids])
    if noise_std_mm is None and config.tracker.noise is not None:
        sigma = np.linalg.cholesky(config.tracker.noise.covariances(clean))
        pts = clean + draw_noise(sigma, clean.shape, rng)
    else:  # one isotropic sigma: the draw as it always was
        pts = clean + sigma * rng.standard_normal(clean.shape)
    base = dict(source=source, pose_ids=ids, pose_lines=np.arange(len(d)) + 2, d_mm=d,
                actuator_columns=mechanism_of(config).actuator_columns)
    meas = KINDS[kind].simulate(model, clean, pts, eps, rng, sigma, base)
    if orientation_source == "targets":
        meas = KINDS[kind].orientation_from_targets(model, meas, pts, eps, base)
    return meas
