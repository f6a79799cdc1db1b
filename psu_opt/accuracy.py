"""Predicted accuracy: the parameter covariance propagated through the model to the pose.

What is predicted is the error of the pose the tracker reports, the frame fitted (least squares)
to the platform's targets, in the base frame: the frame that compensation aims at a target and
that :func:`psu_opt.validation.held_out_errors` scores first. At commands ``d`` (a pose's), the
first-order change of that frame per unit error is

    J = d(theta, p) / d(eps)  at fixed d,

from the exact derivatives of the readings (:meth:`MeasurementModel.jacobians`, implicit through
the closure) and the linearised fit of a rigid frame to them: the rotation part is the least-squares
theta of dq_t - mean(dq) = theta x (q_t - mean(q)), the origin's dp = mean(dq) - theta x (R l_mean).
So a target offset (lc_*) moves the fitted frame as it moves the targets, which the platform's own
twist (``linear_model(chain).jc_poses``) leaves out. The frame is the one seen through the model's
own registration, in the base frame that its registration and gauge define (as
:func:`psu_opt.validation.measured_errors` and ``validate`` at the calibration's station see it):
the registration entries' columns are their readings' change, so an estimated registration's
uncertainty and its correlation with the chain's errors are carried. With the registration fixed
this is the error in the true base frame (:func:`psu_opt.validation.held_out_errors`). Where the
catalog has a measured-frame rotation (frame_*, orientation readings), the orientation is that of
the measured frame R_fit R_F, which compensation aims at the target: its entries turn it about the
fitted frame's own axes.

With C the calibration's covariance of its base parameters (catalog units), the predicted error
at a pose is sqrt(tr(Jw C Jw^T)) (rad, reported in deg) for the orientation, the RMS of the
geodesic angle, and on mechanisms with a position sqrt(tr(Jv C Jv^T)) mm for the origin O' of
the fitted frame. The dependent parameters (fixed at 0, their effect carried by the base ones)
contribute nothing: they are what the readings cannot see. C is the one the fit states: for the
nonlinear and iterated methods (A^T W A + lambda I)^-1 (the data with the tolerance prior, where
the fit has one), for ``linear`` Tikhonov's regularised covariance, which leaves out its shrinkage
bias. C is for the stated tracker noise.

The workspace sample is :data:`WORKSPACE_POSES` poses drawn uniformly over the config's workspace
with the fixed seed :data:`WORKSPACE_SEED` (the unreachable ones left out), so that two calibrations
of one machine are summarised over the same poses.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from psu_opt.exceptions import InputError

#: The workspace sample calibrate summarises the predicted accuracy over, and its seed.
WORKSPACE_POSES = 200
WORKSPACE_SEED = 20270
#: The columns ``compensate --predicted-error`` adds (the position's only where the mechanism has one).
PREDICTED_COLUMNS = ("predicted_orientation_error_deg", "predicted_position_error_mm")
#: The model-file field that keeps the summary and the covariance it was computed from.
FIELD = "predicted_accuracy"


@dataclass
class PredictedAccuracy:
    """Predicted 1-sigma (RMS) error per pose: orientation (deg, geodesic) and, on mechanisms
    with a position, of the fitted frame's origin (mm); ``None`` where there is none."""

    orientation_deg: np.ndarray
    position_mm: np.ndarray | None = None

    @property
    def n(self) -> int:
        return len(self.orientation_deg)

    def summary(self) -> dict:
        """Median and 95th percentile of each part (the file fields)."""
        out = {"poses": self.n, "orientation_deg": _stats(self.orientation_deg)}
        if self.position_mm is not None:
            out["position_mm"] = _stats(self.position_mm)
        return out

    def line(self, where: str | None = None) -> str:
        """The one line calibrate prints."""
        o = _stats(self.orientation_deg)
        text = (f"predicted accuracy over {where or f'{self.n} workspace poses'}: orientation median "
                f"{o['median']:.3g} deg, 95th percentile {o['p95']:.3g} deg")
        if self.position_mm is not None:
            p = _stats(self.position_mm)
            text += f"; position median {p['median']:.3g} mm, 95th percentile {p['p95']:.3g} mm"
        return text


def _stats(x: np.ndarray) -> dict:
    x = np.asarray(x, dtype=float)
    return {"median": float(np.median(x)), "p95": float(np.percentile(x, 95)), "rms": float(np.sqrt(np.mean(x ** 2)))}


# ---- the covariance -------------------------------------------------------------------------

def result_covariance(result) -> tuple[list[str], np.ndarray]:
    """(base names, covariance in catalog units) of a :class:`CalibrationResult`."""
    from psu_opt.identification.problem import identification_scales

    names = list(result.identifiability.base)
    cov = result.covariance_scaled
    if cov is None:
        raise ValueError("the calibration result has no covariance")
    cat = result.model.catalog
    own = [k for k, n in enumerate(names) if n in cat.index]
    if len(own) < len(names):  # other stations' registrations: the catalog's block (their marginal covariance)
        names, cov = [names[k] for k in own], np.asarray(cov, dtype=float)[np.ix_(own, own)]
    s = identification_scales(cat, names) / cat.scales(names)  # tolerance units -> catalog units
    return names, np.asarray(cov, dtype=float) * np.outer(s, s)


def model_covariance(model) -> tuple[list[str], np.ndarray] | None:
    """(names, covariance in catalog units) that calibrate wrote into ``model``'s file; ``None``
    for a nominal model or a file written before it was kept."""
    rec = model.record.get(FIELD) if model.record else None
    if not isinstance(rec, dict) or "covariance" not in rec:
        return None
    where = f"{model.source}: {FIELD}"
    names = rec.get("parameters")
    if not isinstance(names, list) or not all(isinstance(n, str) and n in model.catalog.index for n in names):
        raise InputError(f"{where}.parameters: expected a list of the catalog's error names")
    try:
        C = np.array(rec["covariance"], dtype=float)
    except (TypeError, ValueError):
        C = np.zeros(0)
    if C.shape != (len(names), len(names)) or not np.all(np.isfinite(C)):
        raise InputError(f"{where}.covariance: expected a finite {len(names)} x {len(names)} matrix")
    return names, C


def covariance_record(result, accuracy: PredictedAccuracy) -> dict:
    """The model-file field: the workspace summary and the covariance it was propagated from."""
    names, C = result_covariance(result)
    return {"seed": WORKSPACE_SEED, **accuracy.summary(),
            "parameters": names, "covariance": C.tolist(),
            "what": "predicted 1-sigma error of the frame fitted to the targets, sqrt(tr(J C J^T)), from the "
                    "covariance of the base parameters (catalog units) at the stated tracker noise"}


# ---- the propagation ------------------------------------------------------------------------

def workspace_sample(config, n: int = WORKSPACE_POSES, seed: int = WORKSPACE_SEED) -> np.ndarray:
    """(m, k) reachable poses (internal units) drawn uniformly over the workspace, seeded."""
    from psu_opt.mechanisms import nominal_kinematics, sample_poses

    poses = sample_poses(config, n, np.random.default_rng(seed))
    return poses[nominal_kinematics(config).reachable_poses(poses)]


def frame_jacobians(model, d_mm: np.ndarray, names: list[str]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """At commands ``d_mm`` (N, n_act) on ``model``'s chain: the (measured) frame's rotation (N, 3, k)
    in rad and the fitted frame's origin (N, 3, k) in mm per catalog unit of each of ``names``, and the base-frame
    target positions (N, T, 3) they were linearised at."""
    meas = model.measurement
    cat = model.catalog
    eps = model.eps
    pts, _, z = meas.predict(np.asarray(d_mm, dtype=float), eps)
    q = meas.base_from_readings(pts, eps)
    Pe, _ = meas.jacobians(z, np.asarray(d_mm, dtype=float), eps)
    N, T = q.shape[:2]
    idx = np.array([cat.index[n] for n in names], dtype=int)
    dq = Pe[:, :, idx].reshape(N, T, 3, len(idx))
    dq = np.einsum("ij,ntjk->ntik", meas.R_tracker, dq) * cat.scales(names)
    theta, dp = _fit_linearised(q, dq, meas.targets)
    if meas.frame_index is not None:
        # The measured frame R_fit R_F (what compensation aims at the target): R_F = Rx(a) Ry(b) Rz(g)
        # turns it about the fitted frame's own axes, first order R_fit (da, db, dg) in base axes.
        from psu_opt.measurement.tracker import fit_rotation_np

        R = fit_rotation_np(meas.targets, q)
        for axis, k in enumerate(meas.frame_index):
            if int(k) in idx:
                j = int(np.flatnonzero(idx == k)[0])
                theta[:, :, j] += R[:, :, axis] * cat.scales([names[j]])[0]
    return theta, dp, q


def _fit_linearised(q: np.ndarray, dq: np.ndarray, targets: np.ndarray):
    """The least-squares rigid frame's first-order change (dtheta, dp) for target points ``q``
    (N, T, 3) moved by ``dq`` (N, T, 3, k): (N, 3, k) each."""
    c = q - q.mean(axis=1, keepdims=True)
    A = -_skew(c)                                     # dq_t - mean = theta x c_t = -[c_t]x theta
    N, T = q.shape[:2]
    A = A.reshape(N, 3 * T, 3)
    rel = (dq - dq.mean(axis=1, keepdims=True)).reshape(N, 3 * T, -1)
    theta = np.linalg.solve(np.einsum("nri,nrj->nij", A, A), np.einsum("nri,nrk->nik", A, rel))
    # The origin p = mean(q) - R l_mean, with R l_mean = mean(q) - p0 at the linearisation point.
    R_l = _frame_lever(q, targets)
    dp = dq.mean(axis=1) + np.einsum("nij,njk->nik", _skew(R_l), theta)
    return theta, dp


def _frame_lever(q: np.ndarray, targets: np.ndarray) -> np.ndarray:
    """(N, 3) R l_mean: the nominal targets' centroid turned by the frame fitted to ``q``."""
    from psu_opt.measurement.tracker import fit_rotation_np

    R = fit_rotation_np(targets, q)
    return np.einsum("nij,j->ni", R, targets.mean(axis=0))


def _skew(v: np.ndarray) -> np.ndarray:
    v = np.asarray(v, dtype=float)
    o = np.zeros(v.shape[:-1])
    x, y, w = v[..., 0], v[..., 1], v[..., 2]
    return np.stack([np.stack([o, -w, y], -1), np.stack([w, o, -x], -1), np.stack([-y, x, o], -1)], -2)


def predicted_accuracy(source, poses: np.ndarray | None = None, d_mm: np.ndarray | None = None,
                       covariance: tuple[list[str], np.ndarray] | None = None) -> PredictedAccuracy:
    """Predicted error per pose of a :class:`CalibrationResult` or a calibrated
    :class:`ManipulatorModel` (its file's covariance): at ``poses`` (the mechanism's, internal
    units; commanded by their nominal inverse) or at commands ``d_mm``; the workspace sample when
    neither is given. ``covariance`` (names, C in catalog units) overrides the source's."""
    from psu_opt.mechanisms import mechanism_of

    model = getattr(source, "model", None) if hasattr(source, "covariance_scaled") else source
    if covariance is None:
        covariance = result_covariance(source) if model is not source else model_covariance(model)
    if covariance is None:
        raise InputError(f"{model.source}: no parameter covariance (a nominal model, or a model file written "
                         "before calibrate kept one): calibrate again to predict its accuracy")
    names, C = covariance
    if d_mm is None:
        if poses is None:
            poses = workspace_sample(model.config)
        d_mm = model.kinematics.inverse_poses(poses)
    d_mm = np.atleast_2d(np.asarray(d_mm, dtype=float))
    if not names:
        zero = np.zeros(len(d_mm))
        return PredictedAccuracy(zero, zero.copy() if mechanism_of(model.config).has_position else None)
    Jw, Jv, _ = frame_jacobians(model, d_mm, names)
    rot = np.sqrt(np.maximum(np.einsum("nik,kl,nil->n", Jw, C, Jw), 0.0))
    pos = None
    if mechanism_of(model.config).has_position:
        pos = np.sqrt(np.maximum(np.einsum("nik,kl,nil->n", Jv, C, Jv), 0.0))
    return PredictedAccuracy(np.degrees(rot), pos)


def frame_fit_noise(model, d_mm: np.ndarray, sigma_mm: float, mask: np.ndarray | None = None,
                    covariances: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The RMS error that the readings' own noise gives the frame fitted to them, per pose:
    (orientation deg, origin mm), for the readings at commands ``d_mm``, each target read with
    isotropic ``sigma_mm`` per coordinate, or with its own 3x3 ``covariances`` (N, T, 3, 3) in the
    base frame; ``mask`` (N, T) the targets present. The fit is linear in the readings to first
    order, M (N, 6, 3T), so the covariance is M Sigma M^T."""
    meas = model.measurement
    d_mm = np.atleast_2d(np.asarray(d_mm, dtype=float))
    pts = meas.predict(d_mm, model.eps)[0]
    q = meas.base_from_readings(pts, model.eps)
    N, T = q.shape[:2]
    m = np.ones((N, T), dtype=bool) if mask is None else np.asarray(mask, dtype=bool)
    rot, pos = np.zeros(N), np.zeros(N)
    R_l = _frame_lever(q, meas.targets)
    for k in range(N):
        keep = np.flatnonzero(m[k])
        qk = q[k, keep]
        # The fit's response to a unit move of each coordinate of each present target.
        unit = np.eye(3 * len(keep)).reshape(1, len(keep), 3, 3 * len(keep))
        c = qk - qk.mean(axis=0)
        A = (-_skew(c)).reshape(3 * len(keep), 3)
        rel = (unit[0] - unit[0].mean(axis=0, keepdims=True)).reshape(3 * len(keep), -1)
        theta = np.linalg.solve(A.T @ A, A.T @ rel)
        dp = unit[0].mean(axis=0) + _skew(R_l[k]) @ theta
        if covariances is None:
            S = sigma_mm ** 2 * np.eye(3 * len(keep))
        else:
            S = np.zeros((3 * len(keep), 3 * len(keep)))
            for i, t in enumerate(keep):
                S[3 * i:3 * i + 3, 3 * i:3 * i + 3] = covariances[k, t]
        rot[k] = np.sqrt(max(np.trace(theta @ S @ theta.T), 0.0))
        pos[k] = np.sqrt(max(np.trace(dp @ S @ dp.T), 0.0))
    return np.degrees(rot), pos


# ---- against a validation -------------------------------------------------------------------

@dataclass
class AccuracyCheck:
    """The predicted accuracy beside the measured error of a validation, over its poses.

    ``measured_*``: the RMS over the poses of the measured-minus-predicted error (validate's
    "after"); ``noise_*``: the RMS that the validation readings' own noise gives that error (the
    frame fitted to the present targets, :func:`frame_fit_noise`, each reading with its covariance,
    the stated sigma or the tracker's model; 3 sigma^2 per orientation-only reading); ``net_*``: sqrt(max(measured^2 - noise^2, 0)), the model's
    error with the readings' noise removed, to compare with ``predicted_*``, the RMS of the
    predicted error at the same commands. Position parts are ``None`` without a position.
    """

    poses: int
    predicted_orientation_deg: float
    measured_orientation_deg: float
    noise_orientation_deg: float
    predicted_position_mm: float | None = None
    measured_position_mm: float | None = None
    noise_position_mm: float | None = None

    @staticmethod
    def _net(measured: float, noise: float) -> float:
        return float(np.sqrt(max(measured ** 2 - noise ** 2, 0.0)))

    @property
    def net_orientation_deg(self) -> float:
        return self._net(self.measured_orientation_deg, self.noise_orientation_deg)

    @property
    def net_position_mm(self) -> float | None:
        if self.measured_position_mm is None:
            return None
        return self._net(self.measured_position_mm, self.noise_position_mm)

    def parts(self) -> list[tuple[str, str, float, float, float, float]]:
        """(what, unit, predicted, measured, noise, net) of the orientation and, where there is one, the position."""
        out = [("orientation", "deg", self.predicted_orientation_deg, self.measured_orientation_deg,
                self.noise_orientation_deg, self.net_orientation_deg)]
        if self.predicted_position_mm is not None:
            out.append(("position", "mm", self.predicted_position_mm, self.measured_position_mm,
                        self.noise_position_mm, self.net_position_mm))
        return out

    @staticmethod
    def sentence(what, unit, predicted, measured, noise, net) -> str:
        """One part in words: the measured RMS against sqrt(predicted^2 + noise^2), and net against predicted."""
        expected = float(np.hypot(predicted, noise))
        net_text = (f"with the noise removed {net:.3g} {unit} against the predicted {predicted:.3g} {unit}" if net > 0 else
                    "with the noise removed nothing is left: these readings cannot resolve an error of the "
                    "predicted size")
        return (f"{what}: measured RMS {measured:.3g} {unit}, expected {expected:.3g} {unit} from the predicted "
                f"{predicted:.3g} {unit} and the readings' own noise {noise:.3g} {unit} (sqrt(predicted^2 + noise^2)); "
                + net_text)

    def lines(self) -> list[str]:
        """What validate prints: predicted against measured, the method named."""
        return ([f"predicted accuracy against the measured error over these {self.poses} poses (RMS; the readings' "
                 "noise is that of the frame fitted to them; net = sqrt(measured^2 - noise^2)):"]
                + [f"  {self.sentence(*p)}" for p in self.parts()])

    def to_dict(self) -> dict:
        out = {"poses": self.poses, "method": "net = sqrt(max(measured_rms^2 - noise_rms^2, 0)); noise: the frame "
               "fitted to readings with the stated sigma",
               "orientation_deg": {"predicted_rms": self.predicted_orientation_deg,
                                   "measured_rms": self.measured_orientation_deg,
                                   "noise_rms": self.noise_orientation_deg, "net_rms": self.net_orientation_deg}}
        if self.predicted_position_mm is not None:
            out["position_mm"] = {"predicted_rms": self.predicted_position_mm, "measured_rms": self.measured_position_mm,
                                  "noise_rms": self.noise_position_mm, "net_rms": self.net_position_mm}
        return out


def accuracy_check(model, meas, val) -> AccuracyCheck | None:
    """The predicted accuracy of ``model`` beside validation ``val`` of it on ``meas``; ``None``
    where the model has no covariance (a nominal model, or an older model file)."""
    if model_covariance(model) is None:
        return None
    d = np.asarray(meas.d_mm, dtype=float)
    acc = predicted_accuracy(model, d_mm=d)
    rms = lambda x: float(np.sqrt(np.mean(np.asarray(x, dtype=float) ** 2)))  # noqa: E731
    points = meas.kind_spec.target_readings(meas)
    if points is not None:
        _, mask = points.points_array(model.measurement.n_targets)
        sigma_mm = float(val.sigma) if val.unit == "mm" else float(model.config.tracker.noise_std_mm)
        covs = None
        if points is meas:  # target readings alone: each reading's own covariance (the tracker's model, or
            # ux/uy/uz), base axes
            R = model.measurement.R_tracker
            covs = np.einsum("ij,ptjk,lk->ptil", R, meas.kind_spec.covariances(model.config, meas, mask.shape[1]), R)
        rot, pos = frame_fit_noise(model, d, sigma_mm, mask, covs)
    else:  # orientation-only readings: sigma (deg) per component of the rotation
        rot, pos = np.full(len(d), np.sqrt(3.0) * float(val.sigma)), None
    a = val.after
    check = AccuracyCheck(len(d), rms(acc.orientation_deg), rms(a.geodesic_deg), rms(rot))
    if acc.position_mm is not None and a.position_mm is not None and pos is not None:
        check.predicted_position_mm, check.measured_position_mm = rms(acc.position_mm), rms(a.position_mm)
        check.noise_position_mm = rms(pos)
    return check
