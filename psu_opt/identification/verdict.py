"""Whether a fit can be trusted, and what is likely wrong with data that cannot be fitted.

Before a fit, :func:`check_readings` compares the target readings with what the nominal model
predicts at their actuator values. Real errors of a few tolerances move a reading by millimetres;
two mistakes move it by far more and are named as such:

- a file in metres: every reading is about 1/1000 of its predicted distance from the tracker;
- swapped target labels: at a pose, each of two readings lies where the other's label predicts.

After a fit, :func:`judge` gives the verdict: whether the solve converged, and one warning line
for each of: chi^2/dof outside the range its degrees of freedom allow (99.98 % two-sided, the
stated noise against the residuals; the same test as the estimated noise scale sqrt(chi2/dof)
against its band, :func:`chi2_band`), a tolerance prior whose weight lies at an end of the
evidence's search, parameters on their bounds, many readings rejected as gross, a linearisation bias from a Gauss-Newton run that did not converge, and a base frame that is not
what the registration states (:func:`frame_findings`): a registration held at a wrong rotation is
absorbed by the registration's translation and the base-side errors at the noise floor, so the
chi^2 test cannot see it, but the size of those corrections can.
"""

from __future__ import annotations

import itertools

import numpy as np
from scipy.special import chdtri  # scipy.stats' chi2.ppf, without its 0.6 s import

from psu_opt.catalog import REGISTRATION_NAMES
from psu_opt.exceptions import InputError
from psu_opt.identification.problem import CalibrationProblem
from psu_opt.identification.records import Verdict
from psu_opt.mechanisms import build_catalog, mechanism_of

#: Two-sided probability outside which chi^2/dof is reported.
CHI2_TAIL = 1e-4
#: More readings rejected than this share (and more than MANY_REJECTED_MIN) gets a warning.
MANY_REJECTED_SHARE = 0.02
MANY_REJECTED_MIN = 3
#: A reading this far (mm) from its nominal prediction is no error of a few tolerances.
FAR_MM = 50.0
#: ... and a single reading this many times further off than the median one is a gross one.
GROSS_FACTOR = 20.0
#: Measured orientations this far (deg, median) from the nominal prediction are not of this set-up.
FAR_DEG = 5.0
#: Readings whose spread over the poses is below this share of the predicted one do not move.
STILL_SHARE = 0.1
#: ... where the predicted spread is at least this many noise sigmas.
STILL_NOISE = 100.0
#: A registration correction (``reg_*``) or a base-side error (:meth:`Mechanism.base_side
#: <psu_opt.mechanisms.interface.Mechanism.base_side>`) is named when its estimate lies beyond
#: FRAME_SCALES times its scale (:meth:`~psu_opt.catalog.Catalog.identification_scale`: its tolerance;
#: 1 mm and 0.05 deg for the registration unless the config's tolerances say otherwise) by more than
#: FRAME_SIGMAS of its sigma, so that an estimate the data hardly pin is not named for its noise.
FRAME_SCALES = 3.0
FRAME_SIGMAS = 2.0
#: Entries of each kind the warning names, the furthest first.
FRAME_SHOWN = 3


def check_readings(pr: CalibrationProblem) -> None:
    """Raise :class:`InputError` naming the likely cause when readings are in metres or labels
    are swapped, when readings or measured orientations are as a whole far from what the set-up
    predicts, or when the readings do not move with the poses (see the module docstring)."""
    if pr.R_meas is not None:
        _check_orientations(pr)
    if pr.Y is None:
        return
    # The nominal forward solve is the problem's own (cached), which the fit then reuses.
    if pr.stations is None:
        pts, _, _ = pr.model.predict(pr.meas.d_mm, pr.full(np.zeros(len(pr.names))),
                                     z0=pr.z_nominal, labels=pr.labels, check=False)
    else:  # each station's poses read through its starting registration
        pts = pr.evaluate(np.zeros(len(pr.names)), z0=pr.z_nominal, check=False).readings.reshape(pr.Y.shape)
    if not np.all(np.isfinite(pts)):
        return
    Y, mask = pr.Y, pr.mask
    dist = np.linalg.norm(Y - pts, axis=2)[mask]
    check_millimetres(pr.meas.source, Y, pts, mask)
    _check_single_readings(pr, np.linalg.norm(Y - pts, axis=2), mask)
    for p in range(pr.meas.n_poses):
        present = np.flatnonzero(mask[p])
        if len(present) < 2:
            continue
        D = np.linalg.norm(Y[p, present][:, None, :] - pts[p, present][None, :, :], axis=2)
        as_labelled = float(np.trace(D))
        if as_labelled < FAR_MM:
            continue
        best = min(itertools.permutations(range(len(present))), key=lambda s: sum(D[i, s[i]] for i in range(len(s))))
        if sum(D[i, best[i]] for i in range(len(best))) < 0.1 * as_labelled:
            names = pr.config.tracker.target_names
            moved = [names[present[i]] for i in range(len(best)) if best[i] != i]
            raise InputError(f"{pr.labels[p]}: the readings of {' and '.join(moved)} look swapped: each lies where "
                             f"another label predicts ({as_labelled:.0f} mm off as labelled, "
                             f"{sum(D[i, best[i]] for i in range(len(best))):.2g} mm relabelled)")
    if np.median(dist) > FAR_MM:
        raise InputError(f"{pr.meas.source}: the readings lie {np.median(dist):.4g} mm (median) from where the set-up "
                         "puts them at their actuator values, where errors of a few tolerances move a reading by "
                         "millimetres: these are not readings of this set-up (check the tracker registration, "
                         "psu-opt register, the targets and the columns)")
    _check_motion(pr, pts)


def check_millimetres(source: str, Y: np.ndarray, pts: np.ndarray, mask: np.ndarray) -> None:
    """Raise :class:`InputError` when (P, T, 3) readings ``Y`` look like metres: about 1/1000 of the
    distance from the tracker that the predictions ``pts`` have (``mask`` (P, T): present readings).
    ``calibrate`` and ``validate`` both ask it."""
    dist = np.linalg.norm(Y - pts, axis=2)[mask]
    if not np.all(np.isfinite(pts[mask])) or not np.median(dist) > FAR_MM:
        return
    ratio = np.median(np.linalg.norm(Y, axis=2)[mask] / np.linalg.norm(pts, axis=2)[mask])
    if 5e-4 < ratio < 2e-3:
        raise InputError(f"{source}: the readings look like metres, not millimetres: their distance from "
                         f"the tracker is {ratio:.2g} of what the set-up predicts (median); give x_mm, y_mm, z_mm in mm")


def _check_motion(pr: CalibrationProblem, pts: np.ndarray) -> None:
    """The readings of a target must move between poses as the set-up moves it: a file whose readings
    stay put (one reading repeated) while the predictions move by far more is no measurement."""
    Y, mask = pr.Y, pr.mask
    seen, moved = [], []
    for t in range(mask.shape[1]):
        rows = mask[:, t]
        if rows.sum() < 3:
            continue
        seen.append(np.sqrt(np.mean(np.sum((Y[rows, t] - Y[rows, t].mean(axis=0)) ** 2, axis=1))))
        moved.append(np.sqrt(np.mean(np.sum((pts[rows, t] - pts[rows, t].mean(axis=0)) ** 2, axis=1))))
    if moved and min(moved) > STILL_NOISE * pr.config.tracker.noise_std_mm and max(s / m for s, m in zip(seen, moved)) < STILL_SHARE:
        raise InputError(f"{pr.meas.source}: the readings hardly move between poses ({max(seen):.3g} mm RMS about "
                         f"their mean at most), while the set-up moves the targets by {max(moved):.4g} mm RMS: one "
                         "reading repeated is no measurement of these poses")


def _check_orientations(pr: CalibrationProblem) -> None:
    """Measured orientations as a whole far from the nominal model's at their actuator values (theta
    of the other sign, another angle convention, one psi for every pose) cannot be errors of a few
    tolerances, which turn the platform by a fraction of a degree."""
    from psu_opt.rotation import numeric

    angle = np.degrees(numeric.geodesic_angle(pr.R_meas, pr.R_nominal))
    if not np.all(np.isfinite(angle)):
        return
    if np.median(angle) > FAR_DEG:
        worst = int(np.argmax(angle))
        raise InputError(f"{pr.meas.source}: the measured orientations are {np.median(angle):.3g} deg (median) from what "
                         f"the set-up predicts at their actuator values (up to {angle[worst]:.3g} deg, {pr.labels[worst]}), "
                         "where errors of a few tolerances turn the platform by a fraction of a degree: check "
                         f"{', '.join(mechanism_of(pr.config).pose_columns)} (their convention and sign) against the "
                         "actuator columns")


def _check_single_readings(pr: CalibrationProblem, dist: np.ndarray, mask: np.ndarray) -> None:
    """A reading far beyond where the others put the set-up (more than FAR_MM and GROSS_FACTOR times
    the median reading's distance from its prediction) is a typo or a wrong target, named by line,
    unless a swap of labels explains it (checked after)."""
    typical = float(np.median(dist[mask]))
    far = mask & (dist > max(FAR_MM, GROSS_FACTOR * typical))
    if not far.any() or far.sum() > 0.5 * mask.sum():
        return
    names = pr.config.tracker.target_names
    for p, t in zip(*np.nonzero(far)):
        others = [u for u in np.flatnonzero(mask[p]) if u != t]
        if any(far[p, u] for u in others):
            continue  # two far readings at one pose: perhaps swapped labels, judged below
        points = pr.kind.target_readings(pr.meas)
        line = {(int(a), int(b)): int(ln) for a, b, ln in zip(points.reading_pose, points.reading_target,
                                                               points.reading_lines)}[(int(p), int(t))]
        raise InputError(f"{pr.meas.source}:{line} (pose {pr.meas.pose_ids[p]}, target {names[t]}): this reading is "
                         f"{dist[p, t]:.4g} mm from where the set-up puts it, while the median reading is {typical:.3g} "
                         "mm off: a gross reading (a typing error, another target); correct or remove it")


def chi2_band(dof: float) -> tuple[float, float] | None:
    """The range of chi2/dof the stated noise allows with ``dof`` degrees of freedom (two-sided
    CHI2_TAIL); None below one degree of freedom. The noise scale's band is its square root."""
    if not dof >= 1:
        return None
    lo, hi = chdtri(dof, np.array([1 - CHI2_TAIL / 2, CHI2_TAIL / 2])) / dof
    return float(lo), float(hi)


def judge(result, n_readings: int) -> Verdict:
    """The verdict on a :class:`~psu_opt.identification.calibrate.CalibrationResult`."""
    sv, r = result.solver, result.residuals
    warnings = []
    if not sv.success:
        warnings.append(f"the {result.method} solve did not converge ({sv.status}, {sv.iterations} iterations); "
                        "its values are the last iterate")
    band = chi2_band(r.dof)
    if band is not None:
        lo, hi = band
        if not lo <= r.chi2_per_dof <= hi:
            ratio = float(np.sqrt(r.chi2_per_dof))
            cause = ("the stated noise is too small for these data, or the model misses an effect (an error "
                     "outside the parameter set, a registration held fixed)" if r.chi2_per_dof > hi else
                     "the stated noise is larger than the residuals show")
            if result.method == "linear" and r.chi2_per_dof > hi:
                cause += ("; or the one-shot linear fit's first-order bias, which grows with the errors' size: "
                          "compare the nonlinear method")
            # The estimated noise scale is sqrt(chi2/dof): one test, said once, in both forms.
            warnings.append(f"chi2/dof {r.chi2_per_dof:.3g} is outside its expected range {lo:.3g}-{hi:.3g} for "
                            f"{r.dof:.0f} degrees of freedom: the residuals are {ratio:.3g} times the stated noise "
                            f"({r.sigma:.3g} {r.unit}; estimated sigma {ratio * r.sigma:.3g} {r.unit}, outside the "
                            f"band {np.sqrt(lo):.3g}-{np.sqrt(hi):.3g} times the stated one); {cause}; the parameter "
                            "sigma with the estimated noise are std_estimated_scale")
    if sv.prior_weight_edge is not None:
        warnings.append(prior_edge_warning(sv.prior_weight, sv.prior_weight_edge))
    if sv.at_bound:
        warnings.append(f"{len(sv.at_bound)} parameter(s) at their bounds (+/-{sv.bound_multiple:g} tolerances): "
                        f"{', '.join(sv.at_bound)}; the bounds, not the data, set them")
    k = len(result.rejected)
    if k > MANY_REJECTED_MIN and k > MANY_REJECTED_SHARE * n_readings:
        warnings.append(f"{k} of {n_readings} readings were rejected as gross; more than a few point at the set-up "
                        "(a loose nest, a moved tracker, a wrong noise figure)")
    if sv.bias_converged is False:
        warnings.append("the linearisation bias comes from a Gauss-Newton run that did not converge; it is a "
                        "lower bound")
    frame = frame_warning(result)
    if frame:
        warnings.append(frame)
    return Verdict(converged=bool(sv.success), warnings=warnings)


def prior_edge_warning(weight: float, edge: str) -> str:
    """The warning for a tolerance prior whose weight the evidence put at an end of its search."""
    if edge == "upper":
        why = ("the evidence still grows with it: the data see no error of the base parameters beyond the "
               "noise, so the prior, not the data, sets their values (near 0) and their sigma; measure more or "
               "better-spread poses, or choose a smaller identification.parameters set")
    else:
        why = ("the evidence still grows as it falls: the errors are far beyond their tolerances, the prior has no "
               "effect and the fit is plain least squares; check the tolerances and the set-up")
    return (f"the tolerance prior's weight {weight:.3g} lies at the {edge} end of the evidence's search "
            f"({'six decades above the largest' if edge == 'upper' else 'sixteen decades below the largest'} "
            f"squared singular value of the scaled Jacobian): {why}")


def frame_findings(result) -> tuple[list[tuple[str, float, float]], list[tuple[str, float, float]]]:
    """The registration corrections and the base-side errors of a fit beyond FRAME_SCALES times their
    scale by more than FRAME_SIGMAS sigma, each (name, value in the entry's unit, value / scale), the
    furthest first. Base-side errors (the mechanism's :meth:`~psu_opt.mechanisms.interface.Mechanism.base_side`)
    count only where the fit holds the registration's rotation (``fixed`` or ``translation``) and the
    data are target readings, which see the registration: there a rotation error of the registration
    can hide in them; with ``full`` the rotation is estimated, and orientation-only data do not see it."""
    cat = build_catalog(result.config)
    # Other stations' registrations start rough and are estimated in full: no frame finding of theirs.
    base = [n for n in result.identifiability.base if n in cat.index]

    def beyond(names):
        out = []
        for n in names:
            scale, value = cat.identification_scale(n), result.values[n]
            if abs(value) - FRAME_SIGMAS * result.std.get(n, 0.0) > FRAME_SCALES * scale:
                out.append((n, value, value / scale))
        return sorted(out, key=lambda t: -abs(t[2]))

    registration = beyond([n for n in base if n in REGISTRATION_NAMES])
    # Residuals in mm: target readings (alone or mixed), the kinds that see the registration.
    held = result.registration_estimate != "full" and result.residuals.unit == "mm"
    side = beyond(mechanism_of(result.config).base_side(cat, base)) if held else []
    return registration, side


def frame_warning(result) -> str | None:
    """The warning of :func:`frame_findings`' entries in plain words, or None where there are none."""
    registration, side = frame_findings(result)
    if not registration and not side:
        return None
    cat = build_catalog(result.config)

    def listed(found, what) -> str:
        shown = [f"{n} = {v:.3g} {cat.entry(n).unit} ({abs(r):.3g} {what} of {cat.identification_scale(n):g} "
                 f"{cat.entry(n).unit})" for n, v, r in found[:FRAME_SHOWN]]
        more = f" and {len(found) - FRAME_SHOWN} more" if len(found) > FRAME_SHOWN else ""
        return ", ".join(shown) + more

    parts = []
    if registration:
        parts.append("the registration correction " + listed(registration, "times its scale"))
    if side:
        parts.append("the base-side errors " + listed(side, "times its tolerance"))
    found = (f"the fit puts {' and '.join(parts)}, each beyond {FRAME_SCALES:g} times its scale by more than "
             f"{FRAME_SIGMAS:g} sigma")
    estimate = result.registration_estimate
    register = ("run psu-opt register CONFIG READINGS --out CONFIG2 on tracker readings of the base reference points "
                "(tracker.base_points_mm) for a measured registration")
    if estimate == "full":
        gauge = ", ".join(f"{g} = 0" for g in result.identifiability.gauge)
        return (f"the base frame is not the stated registration's: {found}; the base orientation is only as good "
                "as the registration's rotation, and this fit estimated it (tracker.registration.estimate: full), "
                f"so the base frame is the one its gauge defines ({gauge or 'none needed'}) and the stated "
                f"registration is that far off; {register}")
    what = "registration's rotation" if estimate == "translation" else "registration (rotation and translation)"
    return (f"the base frame may not be what the registration states: {found}; the base orientation is only as "
            f"good as the registration's rotation, which this fit holds as the config states it "
            f"(tracker.registration.estimate: {estimate}), and an error of the {what} hides in these "
            f"corrections without raising chi2/dof; {register}, or set tracker.registration.estimate: full")
