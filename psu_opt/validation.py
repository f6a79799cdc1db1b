"""Validation on held-out poses: how close the commanded platform gets, before and after calibration.

Orientation errors are reported as the geodesic angle (the honest single number) and as
(dpsi, dtheta, dphi) like the paper's Tables 6-7; dpsi is ill-conditioned at small tilt.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
from scipy.special import gammaincinv  # chi2.ppf(q, k) is 2 gammaincinv(k/2, q): scipy.stats costs 0.2 s more to import

from psu_opt.compensation import commands, predict_frames, predict_rotations
from psu_opt.exceptions import NumericalFailure, spell_options
from psu_opt.identification import identify
from psu_opt.identification.calibrate import CHI3_MEDIAN, identify_registration
from psu_opt.manipulator import ManipulatorModel
from psu_opt.mechanisms import mechanism_of
from psu_opt.rotation import numeric

#: validate's gross-reading threshold (sigma) where identification.flag_sigma is unset.
VALIDATE_FLAG_SIGMA = 5.0


@dataclass
class PoseErrors:
    """Per-pose errors of reached poses against targets, in the general form of a mechanism's poses:
    the geodesic orientation error (N,) deg; the position error of the platform's reference point
    (N,) mm where the mechanism's poses have a position (else None); and the per-coordinate errors
    ``coordinates`` (N, k), named ``names`` in ``units`` (for the 3-PSU&S dpsi, dtheta, dphi in deg,
    the paper's Table 7). ``reached`` are the orientations (N, 3, 3) they were measured from, and
    ``rules`` the mechanism's :attr:`~psu_opt.mechanisms.interface.Mechanism.coordinate_rules`."""

    geodesic_deg: np.ndarray
    coordinates: np.ndarray
    reached: np.ndarray
    names: tuple[str, ...]
    units: tuple[str, ...]
    position_mm: np.ndarray | None = None
    rules: dict = dataclasses.field(default_factory=dict)

    @property
    def angles_deg(self) -> np.ndarray:
        """The per-coordinate errors of a mechanism whose pose is its orientation (the 3-PSU&S's
        dpsi, dtheta, dphi, deg)."""
        if any(u != "deg" for u in self.units):
            raise ValueError(f"angles_deg: the pose errors {self.names} are not all angles")
        return self.coordinates

    @property
    def geodesic_max_deg(self) -> float:
        return float(self.geodesic_deg.max())

    @property
    def geodesic_rms_deg(self) -> float:
        return float(np.sqrt(np.mean(self.geodesic_deg ** 2)))

    @property
    def max_abs(self) -> np.ndarray:
        """(k,) max |error| per coordinate over every pose (rules not applied; :meth:`table` applies them)."""
        return np.abs(self.coordinates).max(axis=0)

    @property
    def rms(self) -> np.ndarray:
        """(k,) RMS per coordinate over every pose."""
        return np.sqrt(np.mean(self.coordinates ** 2, axis=0))

    def table(self, defined: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(k,) max |error| and (k,) RMS per coordinate; with ``defined`` ((N, k) bool, the
        mechanism's :meth:`~psu_opt.mechanisms.interface.Mechanism.coordinate_defined` at the
        targets), a coordinate with a rule over the poses where it is defined only (NaN if none)."""
        mx, rms = self.max_abs.copy(), self.rms.copy()
        if defined is not None:
            for j, name in enumerate(self.names):
                if name in self.rules:
                    v = self.coordinates[np.asarray(defined, dtype=bool)[:, j], j]
                    mx[j], rms[j] = (np.abs(v).max(), np.sqrt(np.mean(v ** 2))) if len(v) else (np.nan, np.nan)
        return mx, rms

    def summary(self, defined: np.ndarray | None = None) -> dict:
        """The figures above, for a results file: geodesic, position where there is one, and per
        coordinate grouped by unit (``max_abs_deg``, ``rms_deg``, ...); with ``defined``, the rules
        applied and recorded."""
        mx, rms = self.table(defined)
        out = {"geodesic_max_deg": self.geodesic_max_deg, "geodesic_rms_deg": self.geodesic_rms_deg}
        if self.position_mm is not None:
            out["position_max_mm"] = float(self.position_mm.max())
            out["position_rms_mm"] = float(np.sqrt(np.mean(self.position_mm ** 2)))
        for unit in dict.fromkeys(self.units):
            cols = [j for j, u in enumerate(self.units) if u == unit]
            out[f"max_abs_{unit}"] = {self.names[j]: float(mx[j]) for j in cols}
            out[f"rms_{unit}"] = {self.names[j]: float(rms[j]) for j in cols}
        if defined is not None:
            for j, name in enumerate(self.names):
                if name in self.rules:
                    out[f"{name}_poses"] = int(np.count_nonzero(np.asarray(defined, dtype=bool)[:, j]))
                    out[f"{name}_rule"] = f"{name} over the poses {self.rules[name].where}"
        return out


def rule_text(mech, defined: np.ndarray, plain: bool = False) -> str:
    """Over which poses the coordinates with a rule are taken, for the text beside a table or figure
    (for the 3-PSU&S "Δψ over the 10 of 13 poses with a tilt θ of at least 5°"; ``plain``: "dpsi over
    ... theta of at least 5 deg (below it psi is ill-defined)"); empty where there are none."""
    defined = np.asarray(defined, dtype=bool)
    parts = []
    for j, name in enumerate(mech.error_names):
        rule = mech.coordinate_rules.get(name)
        if rule is not None:
            count = f"over the {int(np.count_nonzero(defined[:, j]))} of {len(defined)} poses"
            parts.append(f"{name} {count} {rule.where} ({rule.why})" if plain else
                         f"{mech.error_symbols[j]} {count} {rule.where_text}")
    return "; ".join(parts)


def pose_errors(mech, R_target: np.ndarray, R_reached: np.ndarray, p_target: np.ndarray | None = None,
                p_reached: np.ndarray | None = None) -> PoseErrors:
    """The errors of reached frames against target frames, in ``mech``'s pose coordinates; the
    position error only where the mechanism's poses have a position (and both positions are given)."""
    position = None
    if mech.has_position and p_target is not None and p_reached is not None:
        position = np.linalg.norm(np.asarray(p_reached) - np.asarray(p_target), axis=1)
    return PoseErrors(np.degrees(numeric.geodesic_angle(R_target, R_reached)),
                      mech.coordinate_errors(R_target, p_target, R_reached, p_reached), np.asarray(R_reached),
                      tuple(mech.error_names), tuple(mech.error_units), position, dict(mech.coordinate_rules))


def held_out_errors(truth: ManipulatorModel, model: ManipulatorModel, poses: np.ndarray,
                    labels: list[str] | None = None) -> tuple[PoseErrors, PoseErrors]:
    """Command each target pose (the mechanism's, internal units) with ``model``; measure where the
    ``truth`` manipulator goes.

    Returns the errors of the frame fitted to the targets (what the tracker reports) and of the
    platform frame itself, against the platform orientation the model aimed for (the target turned
    back by the model's frame offset R_off R_F). One command and one exact solve serve both.
    """
    mech = mechanism_of(truth.config)
    d = commands(model, poses, labels)
    R_target, p_target = mech.frames_of(truth.kinematics, poses)
    measurement = truth.measurement
    pts, R_platform, z = measurement.predict(d, truth.eps)
    R_fitted, p_fitted = measurement.frame_of_readings(pts, truth.eps), None
    offset = np.eye(3) if model.is_nominal else model.frame_offset
    R_aim, p_aim, p_platform = R_target @ offset.T, None, None
    if mech.has_position:
        p_fitted = measurement.origin_of_readings(pts, R_fitted, truth.eps)
        # The platform's O' where the truth goes, and where the model aimed it: the target frame's
        # origin moved back by the model's fitted-frame offset c_off.
        n = len(z)
        E = np.broadcast_to(truth.eps, (n, len(truth.eps)))
        p_platform = np.asarray(measurement.mapped(truth.chain.platform, n)(z.T, E.T)[1]).T
        p_aim = p_target - R_aim @ (np.zeros(3) if model.is_nominal else model.measurement.offset_origin(model.eps))
    return (pose_errors(mech, R_target, R_fitted, p_target, p_fitted),
            pose_errors(mech, R_aim, R_platform, p_aim, p_platform))


def measured_errors(truth: ManipulatorModel, model: ManipulatorModel, poses: np.ndarray,
                    labels: list[str] | None = None) -> PoseErrors:
    """Command each target with ``model``; read the ``truth`` manipulator's targets with the tracker,
    and refer the readings to the base frame with the *model's* registration.

    This is what a lab can check from new measurements, and it scores the model in the base frame
    that its own registration and gauge define (the true base frame is not observable when the
    registration is estimated).
    """
    mech = mechanism_of(model.config)
    d = commands(model, poses, labels)
    pts, _, _ = truth.measurement.predict(d, truth.eps)
    seen = model.measurement.frame_of_readings(pts, model.eps)
    R_target, p_target = mech.frames_of(model.kinematics, poses)
    p_seen = model.measurement.origin_of_readings(pts, seen, model.eps) if mech.has_position else None
    return pose_errors(mech, R_target, seen, p_target, p_seen)


def compensation_errors(truth: ManipulatorModel, model: ManipulatorModel, poses: np.ndarray,
                        labels: list[str] | None = None) -> PoseErrors:
    """The fitted-frame errors of :func:`held_out_errors`."""
    return held_out_errors(truth, model, poses, labels)[0]


@dataclass
class CrossValidation:
    """Leave-one-pose-out: each pose predicted by a model fitted to the others, and in-sample."""

    held_out: PoseErrors
    in_sample: PoseErrors
    #: (P, k) the held-out predictions as poses (the mechanism's pose columns, their units).
    predicted: np.ndarray
    fits: list


def measured_rotations(config, meas, model: ManipulatorModel | None = None) -> np.ndarray:
    """(P, 3, 3) measured orientations: the angles of orientation-only data, or the frames fitted to
    each pose's target readings, referred to the base through ``model``'s registration (the
    config's without a model)."""
    return meas.kind_spec.measured_rotations(meas, ManipulatorModel.nominal(config) if model is None else model)


def measured_frames(config, meas, model: ManipulatorModel | None = None) -> tuple[np.ndarray, np.ndarray | None]:
    """(P, 3, 3) measured orientations (:func:`measured_rotations`) and, where the mechanism's poses
    have a position, the (P, 3) mm origins of the frames fitted to each pose's target readings
    (None otherwise)."""
    model = ManipulatorModel.nominal(config) if model is None else model
    R = meas.kind_spec.measured_rotations(meas, model)
    if not mechanism_of(config).has_position:
        return R, None
    Y, mask = meas.kind_spec.target_readings(meas).points_array(model.measurement.n_targets)
    return R, model.measurement.origin_of_readings(Y, R, model.eps, mask)


def _frame_errors(mech, measured, predicted) -> PoseErrors:
    """:func:`pose_errors` of predicted (R, p) frames against measured ones (p None without a position)."""
    return pose_errors(mech, measured[0], predicted[0], measured[1], predicted[1])


def _stack(frames: list) -> tuple[np.ndarray, np.ndarray | None]:
    """Per-pose (R (1, 3, 3), p (1, 3) or None) frames as one (R (P, 3, 3), p (P, 3) or None)."""
    R = np.concatenate([f[0] for f in frames])
    return R, (None if frames[0][1] is None else np.concatenate([f[1] for f in frames]))


def leave_one_out(config, meas, names, method: str = "iterated", progress=None) -> CrossValidation:
    """Predict each pose's measured orientation from a model identified on the other poses.

    ``meas`` are orientation-only data or target readings (then a pose's orientation is the frame
    fitted to its targets, read through the registration of the fit that predicts it); ``names``
    the parameter set (a subset name or list). The in-sample errors use one model fitted to every
    pose, for comparison: held-out errors are the honest figure of what compensation with such a
    model would leave.
    """
    P = meas.n_poses
    predicted, measured = [], []
    fits = []
    for k in range(P):
        train = meas.subset(np.array([j for j in range(P) if j != k]))
        fit = identify(config, train, method, names)
        fits.append(fit)
        if progress is not None:
            progress()
        predicted.append(predict_frames(fit.model, meas.d_mm[k:k + 1]))
        measured.append(measured_frames(config, meas.subset(np.array([k])), fit.model))
    predicted, measured = _stack(predicted), _stack(measured)
    full = identify(config, meas, method, names)
    mech = mechanism_of(config)
    return CrossValidation(held_out=_frame_errors(mech, measured, predicted),
                           in_sample=_frame_errors(mech, measured_frames(config, meas, full.model),
                                                   predict_frames(full.model, meas.d_mm)),
                           predicted=mech.poses_to_output(mech.poses_of(*predicted)), fits=[full] + fits)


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
        return float(np.degrees(numeric.geodesic_angle(R, predict_rotations(m, meas.d_mm[j:j + 1])))[0])

    scores = np.zeros((P, len(candidates)))
    predicted, measured, chosen = [], [], []
    for k in range(P):
        for si in range(len(candidates)):
            scores[k, si] = max(error(si, frozenset((k, j)), j) for j in range(P) if j != k)
        best = int(np.argmin(scores[k]))
        chosen.append(best)
        m = model(best, frozenset((k,)))
        predicted.append(predict_frames(m, meas.d_mm[k:k + 1]))
        measured.append(measured_frames(config, meas.subset(np.array([k])), m))
        if progress is not None:
            progress()
    return NestedValidation(_frame_errors(mechanism_of(config), _stack(measured), _stack(predicted)), chosen, scores)


# ---- new measurements against a model (psu-opt validate) ----------------------------------------

@dataclass
class Validation:
    """A model checked against readings it was not fitted on.

    ``after`` and ``before`` are the pose errors (:class:`PoseErrors`), measured against predicted,
    of the model and of the nominal model; ``rms`` is the RMS per reading of the kept readings (mm for target
    readings, deg for orientations) against the stated ``sigma``; ``rejected`` are the readings
    left out as gross (file:line, size in sigma), ``warnings`` the verdict.
    """

    source: str
    kind: str
    #: The model's mechanism (its ``mechanism:`` key).
    mechanism: str
    pose_ids: tuple[str, ...]
    #: (P, k) predicted and measured poses, in the mechanism's pose columns and their units.
    predicted: np.ndarray
    measured: np.ndarray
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

    def spelled(self, spell=lambda name: name) -> tuple[str, list[str]]:
        """The registration text and the warnings, each option they name written as ``spell(name)``
        (the CLI and the report writers give a flag's spelling; the default is the plain name)."""
        return (spell_options(self.registration_text, VALIDATION_OPTIONS, spell),
                [spell_options(w, VALIDATION_OPTIONS, spell) for w in self.warnings])

    #: (P, k) where each pose coordinate's error means something at the measured poses (the
    #: mechanism's :meth:`~psu_opt.mechanisms.interface.Mechanism.coordinate_defined`).
    defined: np.ndarray | None = None


#: A residual RMS per reading more than this many sigma is checked against a registration estimated
#: from the same readings: if that fit explains it (REGISTRATION_EXPLAINS times smaller), the
#: registration is grossly wrong, which no calibration error can stand in for.
GROSS_RMS_SIGMA = 100.0
REGISTRATION_EXPLAINS = 10.0


#: The options that validation's sentences (its warnings, its registration text) name as ``{name}``.
VALIDATION_OPTIONS = ("registration", "estimate_registration")
#: The steps of :func:`validate`, for a progress display (each is reported, also where it had nothing to do).
VALIDATE_STEPS = ("tracker registration", "predictions, the model's and the nominal", "residuals", "checks")


def registration_text(registration: str, station_source: str | None = None) -> str:
    """What ``validate`` used as the tracker registration, in words; the options it names stand as
    ``{registration}`` (:data:`VALIDATION_OPTIONS`), for the edge to spell as flags."""
    start = f"the registration of {station_source}" if station_source else "the model's registration"
    if registration in ("translation", "full"):
        what = "translation" if registration == "translation" else "rotation and translation"
        return f"estimated from these readings ({what}, the model's errors held), starting from {start}"
    if registration == "given":
        return f"as given by {station_source} ({{registration}})" if station_source else "as given ({registration})"
    return "the model's (that of the station it was calibrated at)"


def validate(model: ManipulatorModel, meas, registration: str = "model", station=None,
             station_source: str | None = None, progress=None) -> Validation:
    """Check ``model`` against new measurements ``meas`` (target readings or orientation-only).

    ``registration``: ``model`` (the model's own), ``translation`` or ``full`` (estimated from
    these readings with the model's errors held, for a tracker that was moved; the model is then
    judged with six (or three) parameters fitted to the same data, a small optimism). ``station``
    is a registration to start from or, with ``model``, to use (for example from ``psu-opt
    register``); ``station_source`` names the file it came from, for the output.
    ``progress(step)``, when given, is called as each of VALIDATE_STEPS is done.
    """
    done = progress or (lambda step: None)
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
    done(VALIDATE_STEPS[0])
    nominal = dataclasses.replace(ManipulatorModel.nominal(model.config), registration=model.registration)
    R_pred, p_pred = predict_frames(model, meas.d_mm, labels)
    R_nom, p_nom = predict_frames(nominal, meas.d_mm, labels)
    done(VALIDATE_STEPS[1])
    seen = meas.kind_spec.validation_residuals(meas, model, labels, R_pred)
    R_meas, res, where, groups, unit, sigma = (seen.R_measured, seen.residuals, seen.where, seen.groups, seen.unit,
                                               seen.sigma)
    # Each residual whitened by its own covariance where the readings carry one (the tracker's error
    # model, ux/uy/uz columns), else by the stated sigma.
    white = (res / sigma if seen.covariances is None else
             np.linalg.solve(np.linalg.cholesky(seen.covariances), res[:, :, None])[:, :, 0])
    norms = np.linalg.norm(white, axis=1)
    raw = np.linalg.norm(res, axis=1)
    scale = max(1.0, float(np.median(norms)) / CHI3_MEDIAN)
    # validate keeps its 5-sigma snooping threshold where the config leaves flag_sigma unset (the
    # calibration's gross-reading test, with its leverage correction, is calibrate's).
    given = model.config.identification.flag_sigma
    flag = (VALIDATE_FLAG_SIGMA if given is None else given) * scale
    gross = norms > flag
    kept = norms[~gross]
    dof = int(res.shape[1] * len(kept)) - fitted
    chi2_dof = float(np.sum(kept ** 2) / max(dof, 1))
    mech = mechanism_of(model.config)
    p_meas = seen.p_measured if mech.has_position else None
    measured = mech.poses_of(R_meas, p_meas)
    val = Validation(source=meas.source, kind=meas.kind, mechanism=mech.name, pose_ids=tuple(meas.pose_ids),
                     predicted=mech.poses_to_output(mech.poses_of(R_pred, p_pred)), measured=mech.poses_to_output(measured),
                     after=pose_errors(mech, R_meas, R_pred, p_meas, p_pred),
                     before=pose_errors(mech, R_meas, R_nom, p_meas, p_nom), unit=unit,
                     rms=float(np.sqrt(np.mean(raw[~gross] ** 2))), sigma=float(sigma), chi2_per_dof=chi2_dof,
                     dof=dof, rejected=[(w, float(n)) for w, n, g in zip(where, norms, gross) if g], warnings=[],
                     registration=registration, normalized=white, groups=groups, gross=gross,
                     registration_text=registration_text(registration, station_source),
                     defined=mech.coordinate_defined(measured))
    done(VALIDATE_STEPS[2])
    val.registration_rms = _registration_check(val, given_model, meas, station)
    val.warnings = _validation_warnings(val, len(norms), station_source)
    done(VALIDATE_STEPS[3])
    return val


def validate_by_station(model: ManipulatorModel, meas, progress=None) -> list[tuple[str | None, Validation]]:
    """:func:`validate` station by station: each station's readings through the model's
    registration of that station (:meth:`ManipulatorModel.at_station`); one-station data (no
    station column) as :func:`validate` checks them, under the name None. A one-station model
    checks data of one named station as its own. ``progress(step)``, when given, is called as each
    of VALIDATE_STEPS is done, station by station (``station NAME: step`` where stations are named)."""
    names = getattr(meas, "stations", ())
    if getattr(meas, "pose_station", None) is None:
        return [(None, validate(model, meas, progress=progress))]

    def at(name):
        return None if progress is None else (lambda step: progress(f"station {name}: {step}"))

    if not model.stations and len(names) == 1:
        return [(names[0], validate(model, meas.at_station(names[0]), progress=at(names[0])))]
    return [(name, validate(model.at_station(name), meas.at_station(name), progress=at(name))) for name in names]


def merged_validation(vals: list[tuple[str | None, Validation]]) -> Validation:
    """The first station's validation with every station's normalised residuals, groups and gross
    flags (the residual figures of a calibration report)."""
    first = vals[0][1]
    if len(vals) == 1:
        return first
    return dataclasses.replace(first, normalized=np.concatenate([v.normalized for _, v in vals]),
                               groups=sum((tuple(v.groups) for _, v in vals), ()),
                               gross=np.concatenate([v.gross for _, v in vals]))


def station_table(vals: list[tuple[str | None, Validation]]) -> list[list]:
    """[station, poses, readings kept, RMS per reading, chi2/dof, orientation error RMS (deg) after] per station."""
    return [[name, len(v.pose_ids), int(np.sum(~v.gross)), v.rms, v.chi2_per_dof, v.after.geodesic_rms_deg]
            for name, v in vals]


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
        fix = ("give this station's registration ({registration} CONFIG, from psu-opt register) or estimate it "
               "({estimate_registration} full)" if val.registration == "model" else
               "check that it is this station's, or estimate it ({estimate_registration} full)")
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
        lo, hi = 2 * gammaincinv(val.dof / 2, np.array([5e-5, 1 - 5e-5])) / val.dof
        if not lo <= val.chi2_per_dof <= hi:
            advice = ""
            if val.unit == "mm" and val.registration_rms is None:
                if val.registration == "model":
                    advice = ("; if the tracker was moved, give its registration ({registration}) or estimate it "
                              "({estimate_registration})")
                elif val.registration == "given":
                    advice = ("; if the registration given is not this station's, estimate it "
                              "({estimate_registration})")
            out.append(f"the model does not predict these readings to the stated noise: chi2/dof "
                       f"{val.chi2_per_dof:.3g} outside {lo:.3g}-{hi:.3g} (RMS {val.rms:.4g} {val.unit} per reading "
                       f"against sigma {val.sigma:.3g} {val.unit} per coordinate)" + advice)
    if len(val.rejected) > 3 and len(val.rejected) > 0.02 * n:
        out.append(f"{len(val.rejected)} of {n} readings are gross (more than the snooping threshold off)")
    return out
