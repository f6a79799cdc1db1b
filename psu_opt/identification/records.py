"""Typed records of a fit: the solver's status, the residual summary and the flagged readings.

Every consumer reads these fields by name; ``to_dict`` is only for writing them to a file.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field


#: What a measurement file of each kind holds, for the sentences that count it ("162 target
#: readings"): the kind's own name ("points") is a file format, not a word for readings.
KIND_READINGS = {"points": "target readings", "orientation": "orientation readings",
                 "mixed": "target readings with their poses' orientations (mixed)"}


def readings_of(kind: str) -> str:
    """The words for readings of a measurement ``kind`` (the kind itself where it has none)."""
    return KIND_READINGS.get(kind, f"{kind} readings")


def method_name(method: str, prior: bool) -> str:
    """A method as every output names it: ``nonlinear`` with the tolerance prior is a MAP estimate,
    without it plain least squares (the linear-vs-nonlinear study runs both)."""
    if method == "linear":
        return "linear (one-shot Tikhonov, Eq. 37)"
    what = "MAP with the tolerance prior" if prior else "no prior"
    if method == "iterated":
        return f"iterated (Gauss-Newton on the exact chain, {what})"
    if method == "nonlinear":
        return f"nonlinear (bounded, {what})"
    return method


def _without_none(d: dict) -> dict:
    return {k: v for k, v in d.items() if v is not None}


@dataclass
class SolverStatus:
    """How the solve ended. ``success`` is False for a solve that stopped without converging; its
    values are then the last iterate."""

    status: str
    success: bool
    iterations: int
    #: Tikhonov's alpha of the one-shot linear solve (the start of every method), its rule and the
    #: effective number of parameters sum s^2 / (s^2 + alpha).
    alpha: float
    alpha_rule: str
    effective_parameters: float
    seconds: float = 0.0
    #: IPOPT only: its own time, the base parameters at a bound, and the bounds in tolerances.
    ipopt_seconds: float | None = None
    at_bound: list[str] | None = None
    bound_multiple: float | None = None
    #: Linear method only: whether the Gauss-Newton run behind the stated linearisation bias converged.
    bias_converged: bool | None = None
    #: The tolerance prior (iterated and nonlinear): its weight lambda, x ~ N(0, I / lambda) in
    #: tolerance units, chosen by the evidence; None without a prior.
    prior_weight: float | None = None
    #: Where the evidence's search for ``prior_weight`` ended at one of its ends: ``"upper"``
    #: (six decades above the largest s^2: the data barely see the parameters, the prior sets
    #: them) or ``"lower"`` (the prior has no effect); None inside the search or without a prior.
    prior_weight_edge: str | None = None
    #: Nonlinear only: the route that gave the solution: "gauss-newton" (the fast path: no bound
    #: and no robust weight active at its solution) or "ipopt"; and why IPOPT was needed.
    route: str | None = None
    ipopt_because: str | None = None
    #: Linear method only: what its ``std`` is (Tikhonov's regularised sigma, not the data alone's,
    #: which is ``std_without_prior``), in words.
    std_is: str | None = None

    def to_dict(self) -> dict:
        return _without_none(dataclasses.asdict(self))


@dataclass
class PoseRMS:
    pose: str
    rms: float


@dataclass
class ResidualSummary:
    """Residual statistics in user units (``unit``: mm for target readings, deg for orientations)."""

    unit: str
    rms: float
    max: float
    chi2: float
    dof: float
    chi2_per_dof: float
    #: The stated noise in ``unit`` (one sigma).
    sigma: float
    per_pose: list[PoseRMS] = field(default_factory=list)
    #: Mixed data (Eq. 35) only: the RMS of the orientation rows, deg (the rest is the readings').
    orientation_rms_deg: float | None = None
    #: The estimated noise scale s = sqrt(chi2 / dof): the noise is s times the stated one (the
    #: estimated sigma is s * ``sigma``), from ``dof`` degrees of freedom (m - gamma); and the
    #: band [lo, hi] of s that the stated noise allows (chi^2 with ``dof`` degrees of freedom,
    #: two-sided CHI2_TAIL of :mod:`~psu_opt.identification.verdict`).
    noise_scale: float | None = None
    noise_scale_band: list[float] | None = None

    @property
    def sigma_estimated(self) -> float | None:
        """The estimated noise in ``unit`` (one sigma): ``noise_scale`` times the stated ``sigma``."""
        return None if self.noise_scale is None else self.noise_scale * self.sigma

    def to_dict(self, per_pose: bool = True) -> dict:
        out = dataclasses.asdict(self)
        if not per_pose:
            del out["per_pose"]
        if out["orientation_rms_deg"] is None:  # only mixed data (Eq. 35) have it
            del out["orientation_rms_deg"]
        for key in ("noise_scale", "noise_scale_band"):
            if out[key] is None:
                del out[key]
        if self.noise_scale is not None:
            out["sigma_estimated"] = self.sigma_estimated
        return out


@dataclass
class FlaggedReading:
    """A reading found gross: where it is, its residual in sigma and in units, and the test.

    ``line`` is its line in the measurement file (a pose's line for orientation-only data), which
    names it uniquely across subsets of the data. ``sigma`` and ``size`` are its residual against
    the fit without the readings flagged (in stated sigma, and in the unit). ``test`` is the test
    that found it: ``reading`` (its own leverage-corrected statistic) or ``pose`` (all of its
    pose's readings jointly: a pose shifted as a whole); ``statistic`` is that test's statistic
    over the robust noise scale squared and ``threshold`` the value it exceeded.
    """

    where: str
    pose: str
    target: str | None
    sigma: float
    size: float
    line: int = 0
    test: str = "reading"
    statistic: float | None = None
    threshold: float | None = None
    #: The reading's redundancy, trace(I - J_i C J_i^T) / 3 (whitened), in the fit it was found in.
    redundancy: float | None = None

    def to_dict(self) -> dict:
        return _without_none(dataclasses.asdict(self))


@dataclass
class ReadingCheck:
    """What the gross-reading test can see of one reading: its redundancy (the share of its noise
    left in its residual, trace(I - J_i C J_i^T) / 3 of the whitened problem; 0: the reading alone
    fixes what it measures) and its minimal detectable bias ``mdb`` in the unit (a bias of this
    size along an average direction is found with the stated power; None where it cannot be checked)."""

    where: str
    line: int
    redundancy: float
    mdb: float | None

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


@dataclass
class GrossTest:
    """The gross-reading test of a fit (see :func:`psu_opt.identification.calibrate.gross_test`).

    ``scale`` is the robust noise scale over the stated noise (median statistic over its chi2
    median, two-sided, held to ``scale_range``); ``alpha_reading`` the per-reading false-alarm
    rate (Sidak-corrected from ``family_alpha`` over the ``checked`` readings) and
    ``threshold_reading`` the chi2_3 quantile for it (or ``flag_sigma`` squared, where the config
    sets it: ``threshold_from``); ``alpha_pose`` likewise over the poses tested jointly. ``power``
    is the probability at which each reading's minimal detectable bias (``readings``) is found.
    ``uncheckable`` names the readings whose redundancy is below ``uncheckable_below``: no test
    can see a blunder there, the fit follows them."""

    scale: float
    scale_range: tuple[float, float]
    family_alpha: float
    alpha_reading: float
    threshold_reading: float
    threshold_from: str
    alpha_pose: float | None
    poses_tested: int
    checked: int
    power: float
    noncentrality: float
    uncheckable_below: float
    unit: str
    readings: list[ReadingCheck] = field(default_factory=list)

    @property
    def uncheckable(self) -> list[ReadingCheck]:
        return [c for c in self.readings if c.mdb is None]

    def to_dict(self) -> dict:
        out = dataclasses.asdict(self)
        out["scale_range"] = list(self.scale_range)
        out["uncheckable"] = [c.where for c in self.uncheckable]
        return out


@dataclass
class Verdict:
    """Whether a fit can be trusted: did it converge, and what a careful user should look at."""

    converged: bool
    warnings: list[str] = field(default_factory=list)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)
