"""Every shipped experiment runs: each file in experiments/ with its sizes cut down (the default
suite), and each file whole (``slow``); the paper's Table 6 model selection with a candidate the
readings cannot determine in some folds counts it as failed there and goes on."""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
import pytest
import yaml

from psu_opt.cli import main
from psu_opt.config import load_yaml
from tests.conftest import ROOT

EXPERIMENTS = ROOT / "experiments"
#: Every experiment file shipped (the YAML files with a kind; table5_errors.yaml is data).
SHIPPED = sorted(p.name for p in EXPERIMENTS.glob("*.yaml") if "kind" in (load_yaml(p) or {}))

#: The Table 6 candidate without the measured frame's rotation, that the readings cannot determine
#: without poses 1 and 2 (and 2 and 7, 2 and 8): dd_1 lies along directions they hardly see.
NO_FRAME = ["dd_1", "dd_2", "dd_3", "dl_1", "dl_2", "dl_3"]
FRAME = ["frame_a", "frame_b", "frame_g"]
DD = ["dd_1", "dd_2", "dd_3"]
#: The Table 6 poses a cut-down nested selection keeps (the first 7, both tilts): 28 fits per
#: candidate instead of 78. (With 6 or fewer, the rejection of gross readings leaves too few poses
#: in some folds: the candidates then fail there, which is not what the cut-down run is for.)
CUT_POSES = list(range(7))


def _first(value):
    return [value[0]] if isinstance(value, list) else value


#: Per kind, the cut-down options laid over a file's own: the same code paths, a fraction of the work.
def _cut(kind: str, options: dict) -> dict:
    o = dict(options)
    if kind == "linear_vs_nonlinear":
        o.update(error_scale=_first(o.get("error_scale", [1.0])), home_offset_mm=[0.0],
                 noise_mm=_first(o.get("noise_mm", [0.015])), repetitions=1, validation_poses=10)
        o["poses"] = [o.get("headline_poses", 54)]
    elif kind == "pose_planning":
        poses = o.get("poses", "auto")
        o.update(poses=[max(poses) if isinstance(poses, list) else 30], criteria=["D"], grid=False,
                 random_designs=2, candidates=60, validation_poses=10)
    elif kind == "simulate_calibration":
        o.update(repetitions=1, validation_poses=10, target_sets=_first(o.get("target_sets", [["T1", "T2", "T3"]])))
    elif kind == "compensation":
        o.update(poses=30, validation_poses=10, table_poses=3)
    elif kind == "paper_data":
        o["compare"] = [FRAME, FRAME + DD] if o.get("nested") else _first(o.get("compare", []))
    elif kind == "workspace":
        o.update(grid={"psi": 6, "theta": 3, "phi": 2}, random_poses=50)
    elif kind == "sensitivity":
        o.update(workspace_sample={"mode": "random", "count": 40}, draws=40, joint={"poses": 60, "exact_subsample": 10})
    elif kind == "verify_error_model":
        o.update(scales=[0.01, 1.0])
    return o


def _cut_copy(src: Path, folder: Path) -> Path:
    """A cut-down copy of the experiment ``src`` in ``folder``: its config and the files its
    options name made absolute, a study's parts cut down as well."""
    spec = load_yaml(src)
    cfg = Path(spec["config"])
    spec["config"] = str(cfg if cfg.is_absolute() else (src.parent / cfg).resolve())
    options = {}
    for key, value in (spec.get("options") or {}).items():
        named = isinstance(value, str) and (src.parent / value).is_file()
        options[key] = str((src.parent / value).resolve()) if named else value
    if spec["kind"] == "paper_data" and options.get("nested"):
        lines = Path(options["data"]).read_text().splitlines()
        options["data"] = str(folder / "cut_poses.csv")
        Path(options["data"]).write_text("\n".join([lines[0]] + [lines[1 + k] for k in CUT_POSES]) + "\n")
    if spec["kind"] == "study":  # its first two parts, cut down: each part runs cut down on its own as well
        options["parts"] = [str(_cut_copy(src.parent / part, folder)) for part in options["parts"][:2]]
    spec["options"] = _cut(spec["kind"], options)
    out = folder / f"cut_{src.name}"
    out.write_text(yaml.safe_dump(spec, sort_keys=False))
    return out


@pytest.mark.parametrize("name", SHIPPED)
def test_every_shipped_experiment_runs_cut_down(tmp_path, capsys, name):
    exp = _cut_copy(EXPERIMENTS / name, tmp_path)
    with warnings.catch_warnings(record=True) as caught:  # no NaN statistics on the way (one repetition's spread)
        warnings.simplefilter("always", RuntimeWarning)
        code = main(["run", str(exp), "--out", str(tmp_path / "out"), "-q"])
    captured = capsys.readouterr()
    assert code == 0, captured.err[-2000:]
    assert not [str(w.message) for w in caught if issubclass(w.category, RuntimeWarning)]
    results = json.loads((tmp_path / "out" / "results.json").read_text())
    assert results["provenance"]["experiment"]["kind"] == load_yaml(EXPERIMENTS / name)["kind"]
    assert (tmp_path / "out" / "report.md").read_text().strip()


def test_a_candidate_that_cannot_be_fitted_in_a_fold_fails_there_and_the_selection_goes_on(tmp_path, capsys,
                                                                                            monkeypatch):
    """The cut-down Table 6 selection with its second set made to fail wherever poses 1 and 3 are
    both left out (as the readings fail the set without the frame without poses 1 and 2, below):
    it fails in those two folds only, with the reason kept, and the first set is chosen there."""
    import psu_opt.experiments.selection as selection
    from psu_opt.exceptions import SingularDesign

    real = selection.identify

    def identify(config, meas, method, names):
        if list(names) == FRAME + DD and not {"1", "3"} & set(meas.pose_ids):
            raise SingularDesign(f"{meas.source}: these readings cannot determine dd_1 in this parameter set (made up)")
        return real(config, meas, method, names)

    monkeypatch.setattr(selection, "identify", identify)
    exp = _cut_copy(EXPERIMENTS / "paper_table6_nested.yaml", tmp_path)
    assert main(["run", str(exp), "--out", str(tmp_path / "out"), "-q"]) == 0, capsys.readouterr().err
    nested = json.loads((tmp_path / "out" / "results.json").read_text())["nested"]
    assert nested["failed"] == [{"set": FRAME + DD, "fold": fold, "without": ["1", "3"],
                                 "reason": "these readings cannot determine dd_1 in this parameter set (made up)"}
                                for fold in ("1", "3")]
    scores = nested["inner_scores"]
    assert [row[1] is None for row in scores] == [True, False, True, False, False, False, False]  # poses 1 and 3
    assert all(isinstance(row[0], float) for row in scores)
    assert nested["chosen"][0] == nested["chosen"][2] == FRAME
    report = (tmp_path / "out" / "report.md").read_text()
    assert f"Failed: {', '.join(FRAME + DD)} in 2 of 7 folds (without 1, 3)" in report
    assert report.count("| 1, 3 | these readings cannot determine dd_1 in this parameter set (made up) |") == 2


@pytest.mark.slow
def test_the_table6_model_selection_counts_the_set_without_the_frame_as_failed_in_four_folds(tmp_path, capsys):
    assert main(["run", str(EXPERIMENTS / "paper_table6_nested.yaml"), "--out", str(tmp_path / "out"), "-q"]) == 0, \
        capsys.readouterr().err
    nested = json.loads((tmp_path / "out" / "results.json").read_text())["nested"]
    failed = {(tuple(f["set"]), f["fold"], tuple(f["without"])) for f in nested["failed"]}
    assert failed == {(tuple(NO_FRAME), fold, without) for fold, without in
                      [("1", ("1", "2")), ("2", ("1", "2")), ("7", ("2", "7")), ("8", ("2", "8"))]}
    assert all("cannot determine dd_1" in f["reason"] and "no model written" in f["reason"] for f in nested["failed"])
    col = [row[3] for row in nested["inner_scores"]]  # NO_FRAME is the fourth compare set
    assert [k for k, v in enumerate(col) if v is None] == [0, 1, 6, 7]
    assert all(nested["chosen"][k] != NO_FRAME for k in (0, 1, 6, 7))
    report = (tmp_path / "out" / "report.md").read_text()
    assert "Failed: dd_1, dd_2, dd_3, dl_1, dl_2, dl_3 in 4 of 12 folds (without 1, 2, 7, 8)" in report
    assert report.count("these readings cannot determine dd_1, dl_1 in this parameter set") == 4


def test_a_set_the_readings_cannot_determine_is_told_from_readings_that_fit_no_set_up():
    """Without poses 1 and 2, the set without the frame puts dd_1 beyond 1000 tolerances along
    directions the readings hardly see: a SingularDesign naming dd_1 (not "no errors of this
    set-up"); the same readings with the frame are fitted."""
    from psu_opt.exceptions import SingularDesign
    from psu_opt.experiments.compensation import read_orientation_data
    from psu_opt.experiments.runner import load_experiment
    from psu_opt.identification import identify

    _, config = load_experiment(EXPERIMENTS / "paper_table6_nested.yaml")
    meas = read_orientation_data(EXPERIMENTS / "paper_table6.csv", config)[0]
    without = meas.subset(np.arange(2, meas.n_poses))
    with pytest.raises(SingularDesign, match=r"cannot determine dd_1, dl_1 in this parameter set: the linear estimate "
                                             r"puts dd_1 at 1\.01e\+03 tolerances, beyond 1000"):
        identify(config, without, "iterated", NO_FRAME)
    fit = identify(config, without, "iterated", FRAME + NO_FRAME)
    assert max(abs(v) for v in fit.values.values()) < 50


def test_the_selection_with_nothing_failing_is_validations_nested_leave_one_out():
    """Where every candidate is fitted in every fold, the selection that tolerates failures makes
    the same choices, scores and held-out errors as psu_opt.validation's (on 6 of Table 6's poses)."""
    from psu_opt.experiments.compensation import read_orientation_data
    from psu_opt.experiments.runner import load_experiment
    from psu_opt.experiments.selection import nested_selection
    from psu_opt.validation import nested_leave_one_out

    _, config = load_experiment(EXPERIMENTS / "paper_table6_nested.yaml")
    meas = read_orientation_data(EXPERIMENTS / "paper_table6.csv", config)[0].subset(np.arange(6))
    candidates = [FRAME, FRAME + DD]
    ours, theirs = nested_selection(config, meas, candidates), nested_leave_one_out(config, meas, candidates)
    assert ours.failures == [] and ours.chosen == theirs.chosen
    assert np.array_equal(ours.inner_scores, theirs.inner_scores)
    assert np.array_equal(ours.held_out.geodesic_deg, theirs.held_out.geodesic_deg)


@pytest.mark.slow
@pytest.mark.parametrize("name", SHIPPED)
def test_every_shipped_experiment_runs_whole(tmp_path, capsys, name):
    code = main(["run", str(EXPERIMENTS / name), "--out", str(tmp_path / "out"), "-q"])
    captured = capsys.readouterr()
    assert code == 0, captured.err[-2000:]
    assert (tmp_path / "out" / "results.json").is_file()


def _table6(tmp_path, rows=None, **options) -> Path:
    data = tmp_path / "t6.csv"
    lines = (EXPERIMENTS / "paper_table6.csv").read_text().splitlines()
    data.write_text("\n".join([lines[0]] + [lines[1 + k] for k in (rows or range(12))]) + "\n")
    exp = tmp_path / "e.yaml"
    exp.write_text(yaml.safe_dump({"kind": "paper_data", "config": str(ROOT / "configs" / "paper_3psu_s_table6.yaml"),
                                   "options": {"data": str(data), **options}}))
    return exp


@pytest.mark.parametrize("make,match", [
    (lambda t: _table6(t, compare=[FRAME, ["bogus_1"]]), r"e\.yaml: options\.compare\[1\]: unknown error name 'bogus_1'"),
    (lambda t: _table6(t, compare=[["frame_a", "frame_a"]]), r"e\.yaml: options\.compare\[0\]: error name 'frame_a' listed twice"),
    (lambda t: _table6(t, rows=[0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 0]),
     r"t6\.csv:14: point 1 appears twice \(line 2\); the Table 6 layout has one row per test point"),
    (lambda t: _table6(t, nested=True, compare=[NO_FRAME]),
     r"nested leave-one-pose-out: no candidate parameter set can be fitted without pose 1 \(dd_1, dd_2, dd_3, dl_1, "
     r"dl_2, dl_3: these readings cannot determine dd_1"),
])
def test_what_no_table6_experiment_can_run_is_one_line_naming_its_key(tmp_path, capsys, make, match):
    """A compare set with a name the catalog lacks, or a name twice, is refused by its key in the
    experiment (not as the config's identification.parameters); a test point given twice (counted
    twice, every sigma too small); a selection whose only candidate fails in a fold."""
    import re

    code = main(["run", str(make(tmp_path)), "--out", str(tmp_path / "out"), "-q"])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and re.search(match, err), err
    assert not (tmp_path / "out").exists()


def test_a_planning_criterion_that_does_not_exist_is_refused_by_its_key(tmp_path, capsys):
    exp = tmp_path / "p.yaml"
    exp.write_text(yaml.safe_dump({"kind": "pose_planning", "config": str(ROOT / "configs" / "paper_3psu_s.yaml"),
                                   "options": {"errors": "tolerance", "criteria": ["D", "Z"], "poses": [16]}}))
    assert main(["run", str(exp), "--out", str(tmp_path / "out"), "-q"]) == 2
    err = capsys.readouterr().err
    assert "p.yaml: options.criteria: expected a list of distinct criteria among D, A, E, K, got ['D', 'Z']" in err, err
