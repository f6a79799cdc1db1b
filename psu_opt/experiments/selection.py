"""Model selection by nested leave-one-pose-out, where a candidate may fail to fit in a fold.

For each outer fold k (pose k held out), an inner leave-one-pose-out on the other poses scores
every candidate parameter set by its held-out maximum geodesic error; the best is fitted to the
poses without k and predicts pose k, so the selection never sees it (as
:func:`psu_opt.validation.nested_leave_one_out`, with the same fits and the same numbers where
every fit succeeds). A fit on the poses without {k, j} serves outer fold k's inner fold j and
outer fold j's inner fold k alike, so each is done once.

A candidate whose fit, or whose prediction from it, fails on the poses of a fold counts as
failed in that outer fold: it is not chosen there, its inner score is NaN, and the reason is kept
(:class:`FoldFailure`); the selection goes on with the other candidates. A fit fails with a
:class:`~psu_opt.exceptions.NumericalFailure` (the readings cannot determine the set there, a
chain that does not close) or an :class:`~psu_opt.exceptions.InputError` (too few poses left
for the set once gross readings are rejected, readings that are no errors of the set's set-up):
each is the candidate's, on those poses. Only a fold where every candidate fails ends it, in one
line that gives each candidate's reason. (Readings that are wrong for every set fail the
experiment's own fits, before any selection.)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from psu_opt.compensation import predict_frames, predict_rotations
from psu_opt.exceptions import InputError, NumericalFailure

#: What a candidate's fit or prediction on a fold's poses may fail with.
FIT_FAILURES = (NumericalFailure, InputError)
from psu_opt.identification import identify
from psu_opt.mechanisms import mechanism_of
from psu_opt.rotation import numeric
from psu_opt.validation import PoseErrors, measured_frames, measured_rotations, pose_errors


@dataclass(frozen=True)
class FoldFailure:
    """A candidate that failed in an outer fold: ``candidate`` (its index), ``fold`` (the pose the
    outer fold holds out), ``without`` (the poses the failed fit or prediction left out, sorted)
    and ``reason`` (the failure's line, without the readings' file name)."""

    candidate: int
    fold: int
    without: tuple[int, ...]
    reason: str


@dataclass(frozen=True)
class Selection:
    """The nested selection: the held-out errors of the chosen sets' predictions, the chosen
    candidate per outer fold, the inner scores ((P, candidates), deg; NaN where the candidate
    failed) and the failures."""

    held_out: PoseErrors
    chosen: list[int]
    inner_scores: np.ndarray
    failures: list[FoldFailure]

    def failed(self, candidate: int, fold: int) -> bool:
        return any(f.candidate == candidate and f.fold == fold for f in self.failures)


def failure_reason(exc: Exception, source: str) -> str:
    """A failure's line without the readings' file name that leads it."""
    text = str(exc)
    return text[len(source) + 2:] if source and text.startswith(f"{source}: ") else text


class _Folds:
    """The fits of the candidates on the poses of each fold, each made once, and what they predict."""

    def __init__(self, config, meas, candidates: list, method: str):
        self.config, self.meas, self.candidates, self.method = config, meas, candidates, method
        self.source = str(getattr(meas, "source", ""))
        self.fits: dict = {}

    def model(self, si: int, out: frozenset):
        """The model of candidate ``si`` fitted without the poses ``out``; raises its failure."""
        if (si, out) not in self.fits:
            keep = np.array([j for j in range(self.meas.n_poses) if j not in out])
            try:
                self.fits[si, out] = identify(self.config, self.meas.subset(keep), self.method,
                                              self.candidates[si]).model
            except FIT_FAILURES as exc:
                self.fits[si, out] = exc
        found = self.fits[si, out]
        if isinstance(found, Exception):
            raise found
        return found

    def inner(self, si: int, k: int) -> float | FoldFailure:
        """Candidate ``si``'s inner score in outer fold ``k`` (deg), or its failure there."""
        meas, worst = self.meas, -np.inf
        for j in range(meas.n_poses):
            if j == k:
                continue
            out = frozenset((k, j))
            try:
                m = self.model(si, out)
                R = measured_rotations(self.config, meas.subset(np.array([j])), m)
                worst = max(worst, float(np.degrees(numeric.geodesic_angle(R, predict_rotations(m, meas.d_mm[j:j + 1])))[0]))
            except FIT_FAILURES as exc:
                return FoldFailure(si, k, tuple(sorted(out)), failure_reason(exc, self.source))
        return worst

    def predict(self, k: int, scores: np.ndarray, failures: list[FoldFailure]) -> tuple[int, tuple, tuple]:
        """(chosen candidate, predicted frame, measured frame) of outer fold ``k``: the best-scored
        candidate that can be fitted without pose k and predict it (a failure marks it in
        ``scores`` and ``failures``, and the next is tried)."""
        meas = self.meas
        open_ = [si for si in range(len(self.candidates)) if not np.isnan(scores[k, si])]
        while open_:
            best = min(open_, key=lambda si: scores[k, si])  # the first of equal scores, as argmin
            try:
                m = self.model(best, frozenset((k,)))
                return best, predict_frames(m, meas.d_mm[k:k + 1]), measured_frames(self.config,
                                                                                   meas.subset(np.array([k])), m)
            except FIT_FAILURES as exc:
                failures.append(FoldFailure(best, k, (k,), failure_reason(exc, self.source)))
                scores[k, best] = np.nan
                open_.remove(best)
        why = "; ".join(f"{', '.join(self.candidates[f.candidate])}: {f.reason}" for f in failures if f.fold == k)
        raise NumericalFailure(f"{self.source}: nested leave-one-pose-out: no candidate parameter set can be fitted "
                               f"without pose {meas.pose_ids[k]} ({why[:300]})")


def nested_selection(config, meas, candidates: list, method: str = "iterated", progress=None) -> Selection:
    """Choose among ``candidates`` (parameter sets, lists of names) by nested leave-one-pose-out on
    ``meas``, candidates that fail in a fold counted as failed there (see the module)."""
    folds = _Folds(config, meas, candidates, method)
    scores = np.full((meas.n_poses, len(candidates)), np.nan)
    predicted, measured, chosen, failures = [], [], [], []
    for k in range(meas.n_poses):
        for si in range(len(candidates)):
            found = folds.inner(si, k)
            if isinstance(found, FoldFailure):
                failures.append(found)
            else:
                scores[k, si] = found
        best, frame, seen = folds.predict(k, scores, failures)
        chosen.append(best)
        predicted.append(frame)
        measured.append(seen)
        if progress is not None:
            progress()
    return Selection(_frame_errors(config, measured, predicted), chosen, scores, failures)


def _frame_errors(config, measured: list, predicted: list) -> PoseErrors:
    """The pose errors of per-pose predicted (R, p) frames against measured ones."""
    def stack(frames):
        R = np.concatenate([f[0] for f in frames])
        return R, (None if frames[0][1] is None else np.concatenate([f[1] for f in frames]))

    (R_seen, p_seen), (R_pred, p_pred) = stack(measured), stack(predicted)
    return pose_errors(mechanism_of(config), R_seen, R_pred, p_seen, p_pred)
