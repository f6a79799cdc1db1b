"""The sentences the edge writes about a calibration: what ``calibrate`` prints and the reports quote.

The library's records (:class:`~psu_opt.identification.CalibrationResult` and its parts) hold the
numbers; the command line and the report writers turn them into these lines. The module imports
no report machinery (no plots, no experiment runner), so that ``calibrate`` starts quickly.
"""

from __future__ import annotations

from statistics import median

from psu_opt.identification.calibrate import POOR_FACTOR, POOR_SHOWN
from psu_opt.identification.records import method_name


def calibration_lines(result, verbose: bool = False) -> list[str]:
    """The summary of a :class:`~psu_opt.identification.CalibrationResult` that ``calibrate`` prints:
    about a dozen lines, or with ``verbose`` every dependent combination, poorly determined parameter
    and rejected reading."""
    idf, sv, r = result.identifiability, result.solver, result.residuals
    out = [f"method {method_name(result.method, sv.prior_weight is not None)}: {sv.status}, {sv.iterations} iteration(s), {sv.seconds:.2f} s",
           f"identifiable: {idf.rank} of {len(result.names)} parameters "
           f"(condition number {idf.condition_number:.3g} of the tolerance-scaled H)",
           "registration: " + registration_statement(result.registration_estimate, idf.gauge)]
    if verbose:
        out += [f"  {s}" for s in idf.describe()]
    elif idf.dependent:
        out.append(f"  {len(idf.dependent)} fixed at 0 (no effect, or acting only together with others); "
                   "-v or the model file's 'fixed' says how")
    if result.poorly_determined:
        worst = sorted(result.poorly_determined.items(), key=lambda kv: -kv[1])
        shown = worst if verbose else worst[:POOR_SHOWN]
        out.append(f"poorly determined (sigma above {POOR_FACTOR:g} tolerance, data alone): {len(worst)}"
                   + (", the worst " if len(shown) < len(worst) else ": ")
                   + ", ".join(f"{n} ({v:.3g}x)" for n, v in shown))
    if sv.prior_weight is not None:
        out.append(prior_line(sv, r))
    out.append(f"residual RMS {r.rms:.4g} {r.unit} per reading, chi2/dof {r.chi2_per_dof:.3g}")
    if r.noise_scale is not None:
        out.append(noise_scale_line(r))
    out += gross_test_lines(result.gross_test, verbose)
    out += _reading_lines("rejected as gross", result.rejected, r.unit, verbose)
    out += _reading_lines("flagged", result.flagged, r.unit, verbose)
    if sv.at_bound:
        out.append(f"  at a bound: {', '.join(sv.at_bound)}")
    if result.verdict is not None:
        out += [f"WARNING: {w}" for w in result.verdict.warnings]
    return out


def prior_line(sv, r) -> str:
    """The tolerance prior's weight, chosen by the evidence jointly with the noise scale s: the prior
    sigma is s / sqrt(weight) tolerances (1 / sqrt(weight) with the stated noise)."""
    s = r.noise_scale if r.noise_scale is not None else 1.0
    edge = (f"; at the {sv.prior_weight_edge} end of the evidence's search" if sv.prior_weight_edge else "")
    return (f"tolerance prior: weight {sv.prior_weight:.3g} by the evidence, jointly with the noise scale (prior "
            f"sigma {s * sv.prior_weight ** -0.5:.3g} tolerances){edge}; sigma with and without it in the model file")


def noise_scale_line(r) -> str:
    """The estimated noise beside the stated one, its degrees of freedom and the stated noise's band."""
    band = (f", the stated noise allows {r.noise_scale_band[0]:.3g}-{r.noise_scale_band[1]:.3g}"
            if r.noise_scale_band else "")
    return (f"noise: estimated sigma {r.sigma_estimated:.3g} {r.unit}, {r.noise_scale:.3g} times the stated "
            f"{r.sigma:.3g} {r.unit} ({r.dof:.4g} degrees of freedom{band}); parameter sigma with the estimated "
            "noise in the model file (std_estimated_scale)")


#: Uncheckable readings the default summary names.
UNCHECKABLE_SHOWN = 3


def gross_test_lines(test, verbose: bool = False) -> list[str]:
    """The gross-reading test in a line (its noise scale, threshold and the readings' minimal
    detectable bias), and the readings it cannot check, counted and the first few named."""
    if test is None:
        return []
    mdb = [c.mdb for c in test.readings if c.mdb is not None]
    thr = (f"chi2_3 quantile {test.threshold_reading:.3g} (false alarms {100 * test.family_alpha:g} % over "
           f"{test.checked} readings)" if test.threshold_from != "flag_sigma" else
           f"flag_sigma^2 = {test.threshold_reading:.3g}")
    out = [f"gross-reading test: noise scale {test.scale:.3g} x stated, threshold {thr}"
           + (f"; minimal detectable bias median {median(mdb):.3g} {test.unit}, largest {max(mdb):.3g}"
              if mdb else "")]
    bad = test.uncheckable
    if bad:
        shown = bad if verbose else bad[:UNCHECKABLE_SHOWN]
        out.append(f"cannot be checked (redundancy below {test.uncheckable_below:g}, the fit follows them): "
                   f"{len(bad)} reading(s): " + ", ".join(c.where for c in shown)
                   + (f" and {len(bad) - len(shown)} more (-v lists them)" if len(shown) < len(bad) else ""))
    return out


def _reading_lines(what: str, readings: list, unit: str, verbose: bool) -> list[str]:
    """``what``: the count, then the first 10 readings (all with ``verbose``)."""
    if not readings:
        return []
    shown = readings if verbose else readings[:10]
    out = [f"{what}: {len(readings)} reading(s)"] + [f"  {f.where}: {f.sigma:.1f} sigma ({f.size:.4g} {unit})"
                                                    + (" (its pose as a whole)" if f.test == "pose" else "")
                                                    for f in shown]
    if len(shown) < len(readings):
        out.append(f"  ... {len(readings) - len(shown)} more (-v lists them)")
    return out


def registration_statement(estimate: str, gauge: list[str]) -> str:
    """One line on what was estimated of the registration and what then defines the base frame."""
    if estimate == "fixed":
        return "fixed as the config gives it; it defines the base frame"
    what = "translation estimated, rotation as given" if estimate == "translation" else "all six estimated"
    return what + "; gauge: " + (", ".join(f"{g} = 0" for g in gauge) + " (defining the base frame)" if gauge else
                                 "none needed, the data fix the base frame")
