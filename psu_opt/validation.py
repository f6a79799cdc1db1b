"""Validation on held-out poses: how close the commanded platform gets, before and after calibration.

Orientation errors are reported as the geodesic angle (the honest single number) and as
(dpsi, dtheta, dphi) like the paper's Tables 6-7; dpsi is ill-conditioned at small tilt.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
from scipy.stats import chi2

from psu_opt.compensation import commands, predict_rotations
from psu_opt.exceptions import NumericalFailure
from psu_opt.identification import identify
from psu_opt.identification.calibrate import CHI3_MEDIAN, identify_registration
from psu_opt.rotation import geodesic_angle_np
from psu_opt.rotation import angle_errors_deg, angles_deg_for_output, angles_from_matrix_np
from psu_opt.manipulator import ManipulatorModel


@dataclass
class PoseErrors:
    """Per-pose errors: geodesic (N,) and (dpsi, dtheta, dphi) (N, 3), degrees; and the reached
    orientations (N, 3, 3) they were measured from."""

    geodesic_deg: np.ndarray
    angles_deg: np.ndarray
    reached: np.ndarray

    @property
    def geodesic_max_deg(self) -> float:
        return float(self.geodesic_deg.max())

    @property
    def geodesic_rms_deg(self) -> float:
        return float(np.sqrt(np.mean(self.geodesic_deg ** 2)))

    @property
    def max_abs_deg(self) -> np.ndarray:
        """(3,) max |dpsi|, |dtheta|, |dphi| over every pose (dpsi included where it is ill-defined;
        :meth:`table7` applies the tilt rule)."""
        return np.abs(self.angles_deg).max(axis=0)

    @property
    def rms_deg(self) -> np.ndarray:
        """(3,) RMS of dpsi, dtheta, dphi over every pose."""
        return np.sqrt(np.mean(self.angles_deg ** 2, axis=0))

    def table7(self, psi_seen: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(3,) max |dpsi|, |dtheta|, |dphi| and (3,) their RMS, as Table 7 gives them: with
        ``psi_seen`` (see :func:`psi_defined`), dpsi over those poses only (NaN if there are none)."""
        mx, rms = self.max_abs_deg.copy(), self.rms_deg.copy()
        if psi_seen is not None:
            psi = self.angles_deg[np.asarray(psi_seen, dtype=bool), 0]
            mx[0], rms[0] = (np.abs(psi).max(), np.sqrt(np.mean(psi ** 2))) if len(psi) else (np.nan, np.nan)
        return mx, rms

    def summary(self, psi_seen: np.ndarray | None = None) -> dict:
        """The figures above, for a results file; with ``psi_seen``, dpsi by the tilt rule."""
        mx, rms = self.table7(psi_seen)
        out = {"geodesic_max_deg": float(self.geodesic_deg.max()),
               "geodesic_rms_deg": float(np.sqrt(np.mean(self.geodesic_deg ** 2))),
               "max_abs_deg": dict(zip(("dpsi", "dtheta", "dphi"), mx.tolist())),
               "rms_deg": dict(zip(("dpsi", "dtheta", "dphi"), rms.tolist()))}
        if psi_seen is not None:
            out["dpsi_poses"] = int(np.count_nonzero(psi_seen))
            out["dpsi_rule"] = f"dpsi over the poses with a tilt theta of at least {PSI_MIN_TILT_DEG:g} deg"
        return out


#: Below this tilt, psi and phi are nearly the same rotation (only psi + phi is well defined), so
#: a psi error says nothing there; reports and plots show dpsi only at tilts of at least this.
PSI_MIN_TILT_DEG = 5.0


def psi_defined(theta_deg) -> np.ndarray:
    """Where a dpsi means something: the poses with a tilt theta (deg) of at least PSI_MIN_TILT_DEG.
    The one rule of every dpsi figure, table and plot."""
    return np.asarray(theta_deg, dtype=float) >= PSI_MIN_TILT_DEG


def psi_rule_text(seen: np.ndarray) -> str:
    """Over which poses a max |dpsi| is taken, for the text beside it."""
    return (f"Δψ over the {int(np.count_nonzero(seen))} of {len(seen)} poses with a tilt θ of at least "
            f"{PSI_MIN_TILT_DEG:g}°")


def pose_errors(R_target: np.ndarray, R_reached: np.ndarray) -> PoseErrors:
    return PoseErrors(np.degrees(geodesic_angle_np(R_target, R_reached)), angle_errors_deg(R_target, R_reached),
                      np.asarray(R_reached))


def held_out_errors(truth: ManipulatorModel, model: ManipulatorModel, angles_rad: np.ndarray,
                    labels: list[str] | None = None) -> tuple[PoseErrors, PoseErrors]:
    """Command each target with ``model``; measure where the ``truth`` manipulator goes.

    Returns the errors of the frame fitted to the targets (what the tracker reports) and of the
    platform frame itself, against the platform orientation the model aimed for (the target turned
    back by the model's frame offset R_off R_F). One command and one exact solve serve both.
    """
    d = commands(model, angles_rad, labels)
    R_target = truth.kinematics.rotations(angles_rad)
    measurement = truth.measurement
    pts, R_platform, _ = measurement.predict(d, truth.eps)
    R_fitted = measurement.frame_of_readings(pts, truth.eps)
    offset = np.eye(3) if model.is_nominal else model.frame_offset
    return pose_errors(R_target, R_fitted), pose_errors(R_target @ offset.T, R_platform)


def measured_errors(truth: ManipulatorModel, model: ManipulatorModel, angles_rad: np.ndarray,
                    labels: list[str] | None = None) -> PoseErrors:
    """Command each target with ``model``; read the ``truth`` manipulator's targets with the tracker,
    and refer the readings to the base frame with the *model's* registration.

    This is what a lab can check from new measurements, and it scores the model in the base frame
    that its own registration and gauge define (the true base frame is not observable when the
    registration is estimated).
    """
    d = commands(model, angles_rad, labels)
    pts, _, _ = truth.measurement.predict(d, truth.eps)
    seen = model.measurement.frame_of_readings(pts, model.eps)
    return pose_errors(model.kinematics.rotations(angles_rad), seen)


def compensation_errors(truth: ManipulatorModel, model: ManipulatorModel, angles_rad: np.ndarray,
                        labels: list[str] | None = None) -> PoseErrors:
    """The fitted-frame errors of :func:`held_out_errors`."""
    return held_out_errors(truth, model, angles_rad, labels)[0]


@dataclass
class CrossValidation:
    """Leave-one-pose-out: each pose predicted by a model fitted to the others, and in-sample."""

    held_out: PoseErrors
    in_sample: PoseErrors
    predicted_deg: np.ndarray
    fits: list


def measured_rotations(config, meas, model: ManipulatorModel | None = None) -> np.ndarray:
    """(P, 3, 3) measured orientations: the angles of orientation-only data, or the frames fitted to
    each pose's target readings, referred to the base through ``model``'s registration (the
    config's without a model)."""
    return meas.kind_spec.measured_rotations(meas, ManipulatorModel.nominal(config) if model is None else model)


def leave_one_out(config, meas, names, method: str = "iterated", progress=None) -> CrossValidation:
    """Predict each pose's measured orientation from a model identified on the other poses.

    ``meas`` are orientation-only data or target readings (then a pose's orientation is the frame
    fitted to its targets, read through the registration of the fit that predicts it); ``names``
    the parameter set (a subset name or list). The in-sample errors use one model fitted to every
    pose, for comparison: held-out errors are the honest figure of what compensation with such a
    model would leave.
    """
    P = meas.n_poses
    predicted, R_meas = np.zeros((P, 3, 3)), np.zeros((P, 3, 3))
    fits = []
    for k in range(P):
        train = meas.subset(np.array([j for j in range(P) if j != k]))
        fit = identify(config, train, method, names)
        fits.append(fit)
        if progress is not None:
            progress()
        predicted[k] = predict_rotations(fit.model, meas.d_mm[k:k + 1])[0]
        R_meas[k] = measured_rotations(config, meas.subset(np.array([k])), fit.model)[0]
    full = identify(config, meas, method, names)
    in_pred = predict_rotations(full.model, meas.d_mm)
    R_in = measured_rotations(config, meas, full.model)
    return CrossValidation(held_out=pose_errors(R_meas, predicted), in_sample=pose_errors(R_in, in_pred),
                           predicted_deg=angles_deg_for_output(angles_from_matrix_np(predicted)), fits=[full] + fits)


@dataclass
class NestedValidation:
    """Nested leave-one-pose-out: for each held-out pose, the parameter set an inner leave-one-out
    on the other poses chose, and that set's prediction of the held-out pose."""

    held_out: PoseErrors
    #: Per outer fold, the index of the chosen candidate set, and the inner scores of every set.
    chosen: list[int]
    inner_scores: np.ndarray


def nested_leave_one_out(config, meas, candidates: list, method: str = "iterated", progress=None) -> NestedValidation:
    """Choose among ``candidates`` (parameter sets) by leave-one-pose-out *inside* each outer fold,
    and score the choice on the pose that fold holds out: the selection never sees that pose.

    The inner criterion is the held-out maximum geodesic error. A fit on the poses without {k, j}
    serves outer fold k's inner fold j and outer fold j's inner fold k alike, so each is done once."""
    P = meas.n_poses
    cache: dict = {}

    def model(si: int, out: frozenset):
        if (si, out) not in cache:
            keep = np.array([j for j in range(P) if j not in out])
            cache[si, out] = identify(config, meas.subset(keep), method, candidates[si]).model
        return cache[si, out]

    def error(si: int, out: frozenset, j: int) -> float:
        m = model(si, out)
        R = measured_rotations(config, meas.subset(np.array([j])), m)
        return float(pose_errors(R, predict_rotations(m, meas.d_mm[j:j + 1])).geodesic_deg[0])

    scores = np.zeros((P, len(candidates)))
    predicted, R_meas, chosen = np.zeros((P, 3, 3)), np.zeros((P, 3, 3)), []
    for k in range(P):
        for si in range(len(candidates)):
            scores[k, si] = max(error(si, frozenset((k, j)), j) for j in range(P) if j != k)
        best = int(np.argmin(scores[k]))
        chosen.append(best)
        m = model(best, frozenset((k,)))
        predicted[k] = predict_rotations(m, meas.d_mm[k:k + 1])[0]
        R_meas[k] = measured_rotations(config, meas.subset(np.array([k])), m)[0]
        if progress is not None:
            progress()
    return NestedValidation(pose_errors(R_meas, predicted), chosen, scores)


# ---- new measurements against a model (psu-opt validate) ----------------------------------------

@dataclass
class Validation:
    """A model checked against readings it was not fitted on.

    ``after`` and ``before`` are the orientation errors, measured against predicted, of the model
    and of the nominal model; ``rms`` is the RMS per reading of the kept readings (mm for target
    readings, deg for orientations) against the stated ``sigma``; ``rejected`` are the readings
    left out as gross (file:line, size in sigma), ``warnings`` the verdict.
    """

    source: str
    kind: str
    pose_ids: tuple[str, ...]
    predicted_deg: np.ndarray
    measured_deg: np.ndarray
    after: PoseErrors
    before: PoseErrors
    unit: str
    rms: float
    sigma: float
    chi2_per_dof: float
    dof: int
    rejected: list[tuple[str, float]]
    warnings: list[str]
    registration: str
    #: (n, 3) residuals of every reading in sigma units, and the group each belongs to (its target,
    #: or "pose" for orientation-only data); the rejected ones included.
    normalized: np.ndarray | None = None
    groups: tuple[str, ...] = ()
    gross: np.ndarray | None = None
    #: The registration used, in words (see :func:`registration_text`).
    registration_text: str = ""
    #: Far-off target readings only: the RMS per reading, mm, with the registration estimated
    #: from them (a diagnosis of a registration that is grossly wrong); None where not checked.
    registration_rms: float | None = None

    @property
    def psi_seen(self) -> np.ndarray:
        """The poses whose measured tilt makes a Δψ meaningful (:func:`psi_defined`)."""
        return psi_defined(self.measured_deg[:, 1])


#: A residual RMS per reading more than this many sigma is checked against a registration estimated
#: from the same readings: if that fit explains it (REGISTRATION_EXPLAINS times smaller), the
#: registration is grossly wrong, which no calibration error can stand in for.
GROSS_RMS_SIGMA = 100.0
REGISTRATION_EXPLAINS = 10.0


def registration_text(registration: str, station_source: str | None = None) -> str:
    """What ``validate`` used as the tracker registration, in words."""
    start = f"the registration of {station_source}" if station_source else "the model's registration"
    if registration in ("translation", "full"):
        what = "translation" if registration == "translation" else "rotation and translation"
        return f"estimated from these readings ({what}, the model's errors held), starting from {start}"
    if registration == "given":
        return f"as given by {station_source} (--registration)" if station_source else "as given (--registration)"
    return "the model's (that of the station it was calibrated at)"


def validate(model: ManipulatorModel, meas, registration: str = "model", station=None,
             station_source: str | None = None) -> Validation:
    """Check ``model`` against new measurements ``meas`` (target readings or orientation-only).

    ``registration``: ``model`` (the model's own), ``translation`` or ``full`` (estimated from
    these readings with the model's errors held, for a tracker that was moved; the model is then
    judged with six (or three) parameters fitted to the same data, a small optimism). ``station``
    is a registration to start from or, with ``model``, to use (for example from ``psu-opt
    register``); ``station_source`` names the file it came from, for the output.
    """
    labels = [meas.pose_where(k) for k in range(meas.n_poses)]
    points = meas.kind_spec.target_readings(meas)
    if points is not None:
        # Readings in metres are refused as calibrate refuses them, before a registration is fitted to them.
        from psu_opt.identification.verdict import check_millimetres

        start = model if station is None else dataclasses.replace(model, registration=station)
        Y, mask = points.points_array(start.measurement.n_targets)
        check_millimetres(meas.source, Y, start.measurement.predict(
            meas.d_mm, start.eps, labels=labels, check=False)[0], mask)
    fitted = 0
    given_model = model
    if registration in ("translation", "full"):
        model = identify_registration(model, meas, registration, station)[0]
        fitted = 3 if registration == "translation" else 6
    elif station is not None:
        model = dataclasses.replace(model, registration=station)
        registration = "given"
    nominal = dataclasses.replace(ManipulatorModel.nominal(model.config), registration=model.registration)
    R_pred = predict_rotations(model, meas.d_mm, labels)
    R_nom = predict_rotations(nominal, meas.d_mm, labels)
    seen = meas.kind_spec.validation_residuals(meas, model, labels, R_pred)
    R_meas, res, where, groups, unit, sigma = (seen.R_measured, seen.residuals, seen.where, seen.groups, seen.unit,
                                               seen.sigma)
    norms = np.linalg.norm(res, axis=1) / sigma
    scale = max(1.0, float(np.median(norms)) / CHI3_MEDIAN)
    flag = model.config.identification.flag_sigma * scale
    gross = norms > flag
    kept = norms[~gross]
    dof = int(res.shape[1] * len(kept)) - fitted
    chi2_dof = float(np.sum(kept ** 2) / max(dof, 1))
    val = Validation(source=meas.source, kind=meas.kind, pose_ids=tuple(meas.pose_ids),
                     predicted_deg=angles_deg_for_output(angles_from_matrix_np(R_pred)),
                     measured_deg=angles_deg_for_output(angles_from_matrix_np(R_meas)),
                     after=pose_errors(R_meas, R_pred), before=pose_errors(R_meas, R_nom), unit=unit,
                     rms=float(np.sqrt(np.mean(kept ** 2))) * sigma, sigma=float(sigma), chi2_per_dof=chi2_dof,
                     dof=dof, rejected=[(w, float(n)) for w, n, g in zip(where, norms, gross) if g], warnings=[],
                     registration=registration, normalized=res / sigma, groups=groups, gross=gross,
                     registration_text=registration_text(registration, station_source))
    val.registration_rms = _registration_check(val, given_model, meas, station)
    val.warnings = _validation_warnings(val, len(norms), station_source)
    return val


def _registration_check(val: Validation, model: ManipulatorModel, meas, station) -> float | None:
    """For target readings far off (RMS above GROSS_RMS_SIGMA sigma) with a registration that was not
    estimated: the RMS per reading with this station's registration estimated from the readings
    (rotation and translation, the model's errors held); None where not checked."""
    if val.unit != "mm" or val.registration in ("translation", "full") or not val.rms > GROSS_RMS_SIGMA * val.sigma:
        return None
    try:
        return float(identify_registration(model, meas, "full", station)[2].rms)
    except NumericalFailure:  # the chain does not close with the registration estimated: not checked
        return None


def _validation_warnings(val: Validation, n: int, station_source: str | None = None) -> list[str]:
    out = []
    wrong = val.registration_rms is not None and val.registration_rms * REGISTRATION_EXPLAINS < val.rms
    if wrong:
        used = (f"the registration of {station_source}" if val.registration == "given" and station_source
                else "the registration given" if val.registration == "given" else "the model's registration")
        fix = ("give this station's registration (--registration CONFIG, from psu-opt register) or estimate it "
               "(--estimate-registration full)" if val.registration == "model" else
               "check that it is this station's, or estimate it (--estimate-registration full)")
        out.append(f"the tracker registration is grossly wrong for these readings: RMS {val.rms:.4g} mm per reading, "
                   f"{val.rms / val.sigma:.3g} times the stated sigma {val.sigma:.3g} mm, far more than any calibration "
                   f"error explains; with the registration estimated from these readings the RMS is "
                   f"{val.registration_rms:.4g} mm. The figures above were computed with {used}: {fix}")
    elif val.registration_rms is not None:
        out.append(f"the readings are far from what the model predicts: RMS {val.rms:.4g} mm per reading, "
                   f"{val.rms / val.sigma:.3g} times the stated sigma {val.sigma:.3g} mm, and estimating the "
                   f"registration does not explain it (RMS {val.registration_rms:.4g} mm): check that the readings "
                   "are of this manipulator and its targets, in mm")
    if val.dof >= 1:
        lo, hi = chi2.ppf([5e-5, 1 - 5e-5], val.dof) / val.dof
        if not lo <= val.chi2_per_dof <= hi:
            advice = ""
            if val.unit == "mm" and val.registration_rms is None:
                if val.registration == "model":
                    advice = ("; if the tracker was moved, give its registration (--registration) or estimate it "
                              "(--estimate-registration)")
                elif val.registration == "given":
                    advice = ("; if the registration given is not this station's, estimate it "
                              "(--estimate-registration)")
            out.append(f"the model does not predict these readings to the stated noise: chi2/dof "
                       f"{val.chi2_per_dof:.3g} outside {lo:.3g}-{hi:.3g} (RMS {val.rms:.4g} {val.unit} per reading "
                       f"against sigma {val.sigma:.3g} {val.unit} per coordinate)" + advice)
    if len(val.rejected) > 3 and len(val.rejected) > 0.02 * n:
        out.append(f"{len(val.rejected)} of {n} readings are gross (more than the snooping threshold off)")
    return out
