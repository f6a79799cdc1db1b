"""What the report and the results say of the nested model selection (:mod:`.selection`) of the
``paper_data`` experiment beyond its figure: the best fitted compare row, and the candidates that
failed in a fold, with why."""

from __future__ import annotations

import numpy as np

from psu_opt.experiments.report import markdown_table
from psu_opt.experiments.selection import Selection


def best_row(compare: list[list]) -> list | None:
    """The compare row with the lowest held-out maximum, among the sets that were fitted."""
    fitted = [row for row in compare if row[5] is not None]
    return min(fitted, key=lambda row: row[5]) if fitted else None


def failures_text(nested: Selection, sets: list[str], pose_ids) -> str:
    """The paragraph and table of the candidates that failed in a fold ("" where none did):
    ``sets`` the candidates as text, ``pose_ids`` the poses' labels."""
    failures = getattr(nested, "failures", [])
    if not failures:
        return ""
    ids, n_poses = list(pose_ids), len(pose_ids)
    rows = [[sets[f.candidate], ids[f.fold], ", ".join(ids[j] for j in f.without), f.reason] for f in failures]
    folds = {si: sorted({f.fold for f in failures if f.candidate == si}) for si in range(len(sets))}
    said = "; ".join(f"{sets[si]} in {len(k)} of {n_poses} folds (without {', '.join(ids[j] for j in k)})"
                     for si, k in folds.items() if k)
    return ("\n\nA set that could not be fitted in a fold (or predicted from) counts as failed there: it was not "
            f"chosen in that fold, and the selection went on with the others. Failed: {said}. Each failure, the fold "
            "(the pose held out), the poses the failed fit left out, and why:\n\n" +
            markdown_table(["set", "fold", "fit without", "why"], rows))


def nested_results(compare_sets, nested: Selection, meas) -> dict:
    """What results.json records of the nested selection among ``compare_sets`` (the options'
    parameter sets): the failed candidates' inner scores are None, and each failure is listed."""
    ids = meas.pose_ids
    scores = [[None if np.isnan(v) else float(v) for v in row] for row in nested.inner_scores]
    return {**nested.held_out.summary(), "chosen": [list(compare_sets[i]) for i in nested.chosen],
            "inner_scores": scores,
            "failed": [{"set": list(compare_sets[f.candidate]), "fold": ids[f.fold],
                        "without": [ids[j] for j in f.without], "reason": f.reason} for f in nested.failures]}
