"""Experiments through `psu-opt run`: real results, provenance, and bad experiment files."""

import json

import numpy as np
import pytest
import yaml

from psu_opt.cli import main
from tests.conftest import ROOT


def test_verify_error_model_experiment(tmp_path):
    out = tmp_path / "ver"
    assert main(["run", str(ROOT / "experiments" / "verify_error_model.yaml"), "--out", str(out), "-q"]) == 0
    res = json.loads((out / "results.json").read_text())
    # Table 2 poses II and III are unreachable with Table 3's geometry; pose I is reachable.
    assert res["paper_poses_reachable"] == [True, False, False]
    slopes = np.array(list(res["convergence"]["slope"].values()))
    assert len(slopes) == 18 and np.all(np.abs(slopes - 2) < 0.05)
    # At the Table 1 magnitudes the deviation is second order: error / lever arm, at most about
    # 1 mm / 75 mm for the S-joint heights; a first-order mistake would give O(1).
    assert 1e-4 < res["max_relative_orientation_deviation"] < 3e-2
    assert res["provenance"]["experiment"]["seed"] == 0
    for f in ("report.md", "fig5_comparison.png", "convergence.png", "config.yaml", "experiment.yaml"):
        assert (out / f).exists()
    assert "UNREACHABLE" in (out / "report.md").read_text()


@pytest.mark.parametrize("spec,match", [
    ({"kind": "nope", "config": "c.yaml"}, r"kind: unknown experiment kind 'nope'"),
    ({"kind": "workspace", "config": "c.yaml", "options": {"grid_size": 3}}, r"options\.grid_size: unknown option"),
    ({"kind": "workspace", "config": "c.yaml", "options": {"random_poses": "many"}}, r"options\.random_poses: expected int"),
    ({"kind": "workspace", "config": "c.yaml", "seed": -1}, r"seed: expected a non-negative integer"),
    ({"kind": "workspace", "config": "missing.yaml"}, r"missing\.yaml: cannot read file"),
    ({"kind": "workspace", "config": "c.yaml", "colour": "red"}, r"colour: unknown key"),
])
def test_bad_experiment_files(tmp_path, capsys, spec, match):
    import re
    (tmp_path / "c.yaml").write_text((ROOT / "configs" / "paper_3psu_s.yaml").read_text())
    exp = tmp_path / "e.yaml"
    exp.write_text(yaml.safe_dump(spec))
    out = tmp_path / "out"
    assert main(["run", str(exp), "--out", str(out), "-q"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and re.search(match, err), err
    assert not out.exists()


def _check_table6_run(out):
    """What paper_table6.yaml's run must give (its results in ``out``); the results, for more checks."""
    res = json.loads((out / "results.json").read_text())
    s = res["summary"]
    # The paper's Table 7 "before" maxima, recomputed from its Table 6 through Eq. (1) and (38).
    before = s["before (measured)"]["max_abs_deg"]
    assert abs(before["dpsi"] - 1.9749) < 1e-4 and abs(before["dtheta"] - 0.2351) < 1e-4
    assert abs(before["dphi"] - 1.7481) < 1e-4
    held = s["this model, held out (leave one pose out)"]
    inside = s["this model, in-sample"]
    assert held["geodesic_rms_deg"] > inside["geodesic_rms_deg"]
    # Calibration from the before data predicts unseen poses far better than the nominal model.
    assert held["geodesic_max_deg"] < 0.25 * s["before (measured)"]["geodesic_max_deg"]
    assert "Table 7 is not the maximum of Table 6" in (out / "report.md").read_text()
    # Every leave-one-out fit was checked and recorded: 12 held out plus the one on all poses.
    assert len(res["verdicts"]) == 13 and all(v["converged"] for v in res["verdicts"].values())
    return res


def test_paper_table6_experiment_reproduces_table7_before_and_validates_held_out(tmp_path):
    """paper_table6.yaml without its ``compare`` sets (each is one more leave-one-pose-out of 13 fits):
    a compared set runs in tests/test_html_report.py's study, the file as it is under ``slow``, below."""
    doc = yaml.safe_load((ROOT / "experiments" / "paper_table6.yaml").read_text())
    doc["config"] = str(ROOT / "configs" / "paper_3psu_s_table6.yaml")
    doc["options"] = {**doc["options"], "data": str(ROOT / "experiments" / doc["options"]["data"]),
                      "compare": []}
    exp = tmp_path / "paper_table6.yaml"
    exp.write_text(yaml.safe_dump(doc))
    out = tmp_path / "t6"
    assert main(["run", str(exp), "--out", str(out), "-q"]) == 0
    assert _check_table6_run(out)["compare"] == []


@pytest.mark.slow
def test_the_paper_table6_file_as_it_is_with_its_four_compared_sets(tmp_path):
    out = tmp_path / "t6"
    assert main(["run", str(ROOT / "experiments" / "paper_table6.yaml"), "--out", str(out), "-q"]) == 0
    res = _check_table6_run(out)
    assert len(res["compare"]) == 4 and "## Other parameter sets" in (out / "report.md").read_text()


def _small_paper_data(tmp_path):
    """A paper_data experiment on 12 simulated orientation readings and four parameters (no
    ``compare``): the same kind as paper_table6.yaml, a few fits instead of its nested search."""
    cfg_doc = yaml.safe_load((ROOT / "configs" / "paper_3psu_s.yaml").read_text())
    cfg_doc["identification"] = {"parameters": ["dd_1", "dd_2", "dl_1", "dl_3"], "method": "iterated"}
    (tmp_path / "cfg.yaml").write_text(yaml.safe_dump(cfg_doc))
    (tmp_path / "errors.yaml").write_text("errors: {dd_1: 0.5, dl_3: -0.4, dl_1: 0.3}\n")
    assert main(["simulate", str(tmp_path / "cfg.yaml"), str(ROOT / "experiments" / "targets_12.csv"), "--errors",
                 str(tmp_path / "errors.yaml"), "--out", str(tmp_path / "data.csv"), "--kind", "orientation",
                 "--seed", "3"]) == 0
    exp = tmp_path / "paper_data.yaml"
    exp.write_text(yaml.safe_dump({"kind": "paper_data", "config": "cfg.yaml", "options": {"data": "data.csv"}}))
    return exp


def test_study_runs_its_parts_into_one_report(tmp_path):
    part2 = _small_paper_data(tmp_path)
    exp = tmp_path / "study.yaml"
    exp.write_text(yaml.safe_dump({"kind": "study", "config": str(ROOT / "configs" / "paper_3psu_s.yaml"),
                                   "options": {"parts": [str(ROOT / "experiments" / "verify_error_model.yaml"),
                                                         str(part2)]}}))
    out = tmp_path / "out"
    assert main(["run", str(exp), "--out", str(out), "-q"]) == 0
    res = json.loads((out / "results.json").read_text())
    assert list(res["parts"]) == ["1_verify_error_model", "2_paper_data"]
    # Each part's figures are renamed and the report points at the renamed files.
    text = (out / "report.md").read_text()
    for f in ("part1_fig5_comparison.png", "part2_fig13_errors.png"):
        assert (out / f).exists() and f"]({f})" in text
    # A part's results are its own run's: the same as running the part alone.
    alone = tmp_path / "alone"
    assert main(["run", str(part2), "--out", str(alone), "-q"]) == 0
    solo = json.loads((alone / "results.json").read_text())
    assert res["parts"]["2_paper_data"]["identified"] == solo["identified"]


def test_pose_planning_study_ranks_planned_above_random_and_says_what_it_found(tmp_path):
    exp = tmp_path / "plan.yaml"
    exp.write_text(yaml.safe_dump({
        "kind": "pose_planning", "config": str(ROOT / "configs" / "paper_3psu_s.yaml"), "seed": 3,
        "options": {"errors": str(ROOT / "experiments" / "table5_errors.yaml"), "poses": [16, 30],
                    "reference_poses": 30, "candidates": 120, "criteria": ["D"], "random_designs": 3,
                    "validation_poses": 50}}))
    out = tmp_path / "out"
    assert main(["run", str(exp), "--out", str(out), "-q"]) == 0
    res = json.loads((out / "results.json").read_text())
    for n in ("16", "30"):
        d, rand = res["sweep"][n]["D"], res["sweep"][n]["random"]
        side = d["certificate"]
        assert side["planned_design"]["criterion"] > side["random_designs"]["criterion_median"]
        assert d["mean_sigma_tol"] < rand["mean_sigma_tol"]["median"]
        assert d["condition"] < rand["condition"]["median"]
        assert "grid" in res["sweep"][n] and res["sweep"][n]["grid"]["poses"] > 0
    # The headline is the computed one: the smallest N whose D design reaches the reference.
    ref = res["reference"]["geodesic_max_deg"]["median"]
    hits = [int(n) for n in ("16", "30") if res["sweep"][n]["D"]["geodesic_max_deg"] <= ref]
    text = (out / "report.md").read_text()
    expected = (f"reaches it is {min(hits)}" if hits and min(hits) > 16 else
                "already at N = 16, the smallest N tried: the smallest such N is at or below 16" if hits else
                "no D- or K-optimal design of the sweep's sizes")
    assert expected in text and f"{ref:.3g} deg" in text
    assert (out / "planning_error.png").stat().st_size > 1000


def test_the_planning_headline_follows_the_numbers():
    """The same code path says a different thing when the numbers say so."""
    from psu_opt.experiments.planning import _headline

    sweep = {10: {"D": {"geodesic_max_deg": 0.02}, "K": {"failed": "x"}}, 20: {"D": {"geodesic_max_deg": 0.008}}}
    assert "reaches it is 20" in _headline(sweep, 0.01, 54, ["D", "K"])
    # at the sweep's edge: not "the smallest N is 10", which is only the smallest tried
    edge = _headline(sweep, 0.03, 54, ["D", "K"])
    assert "already at N = 10, the smallest N tried: the smallest such N is at or below 10" in edge
    assert "reaches it is 10" not in edge
    assert "no D- or K-optimal design" in _headline(sweep, 0.001, 54, ["D", "K"])


@pytest.mark.parametrize("kind", ["orientation", "points"])
def test_paper_data_reads_any_measurement_file(tmp_path, kind):
    """Not only the paper's Table 6 columns: the contract's measurement files, orientation-only or
    target readings, go through the same leave-one-pose-out report, without the paper's columns."""
    cfg_doc = yaml.safe_load((ROOT / "configs" / "paper_3psu_s.yaml").read_text())
    cfg_doc["identification"] = {"parameters": ["dd_1", "dd_2", "dl_1", "dl_3"], "method": "iterated"}
    (tmp_path / "cfg.yaml").write_text(yaml.safe_dump(cfg_doc))
    (tmp_path / "errors.yaml").write_text("errors: {dd_1: 0.5, dl_3: -0.4, dl_1: 0.3}\n")
    data = tmp_path / "data.csv"
    assert main(["simulate", str(tmp_path / "cfg.yaml"), str(ROOT / "experiments" / "targets_12.csv"), "--errors",
                 str(tmp_path / "errors.yaml"), "--out", str(data), "--kind", kind, "--seed", "3"]) == 0
    exp = tmp_path / "exp.yaml"
    exp.write_text(yaml.safe_dump({"kind": "paper_data", "config": "cfg.yaml", "options": {"data": "data.csv"}}))
    assert main(["run", str(exp), "--out", str(tmp_path / "out"), "-q"]) == 0
    res = json.loads((tmp_path / "out" / "results.json").read_text())
    text = (tmp_path / "out" / "report.md").read_text()
    held = res["summary"]["this model, held out (leave one pose out)"]
    assert held["geodesic_max_deg"] < 0.1 * res["summary"]["before (measured)"]["geodesic_max_deg"]
    words = {"orientation": "orientation readings", "points": "target readings"}[kind]  # not "points data"
    assert "paper after" not in text and f"12 poses of {words}" in text
    assert len(res["verdicts"]) == 13


def test_the_verification_sentence_follows_the_computed_deviation():
    """The comparison with the paper's 'around 1e-3' is computed, not fixed prose."""
    from psu_opt.experiments.verify import _deviation_text

    assert "close to the paper's 'around 1e-3'" in _deviation_text(1.2e-3, 75.0)
    far = _deviation_text(1.54e-2, 75.0)
    assert "15 times the paper's 'around 1e-3'" in far and "not consistent" in far
    assert "0.013 for Δh" in far


def test_nested_leave_one_out_with_one_candidate_is_plain_leave_one_out():
    """With nothing to choose, the nested procedure must reduce to leave-one-pose-out itself (on the
    first 7 of Table 6's 12 poses: 28 fits instead of 78, the same code path)."""
    from psu_opt.config import load_config
    from psu_opt.experiments.compensation import read_orientation_data
    from psu_opt.validation import leave_one_out, nested_leave_one_out

    cfg = load_config(ROOT / "configs" / "paper_3psu_s_table6.yaml")
    meas, _, _ = read_orientation_data(ROOT / "experiments" / "paper_table6.csv", cfg)
    meas = meas.subset(np.arange(7))
    names = ["frame_a", "frame_b", "frame_g", "dd_1", "dd_2", "dd_3"]
    nested = nested_leave_one_out(cfg, meas, [names], "iterated")
    plain = leave_one_out(cfg, meas, names, "iterated")
    assert nested.chosen == [0] * meas.n_poses
    assert np.allclose(nested.held_out.geodesic_deg, plain.held_out.geodesic_deg, atol=1e-9)


def test_the_nested_sentences_follow_the_numbers():
    from types import SimpleNamespace

    from psu_opt.experiments.compensation import PaperDataOptions, _nested_text

    ctx = SimpleNamespace(options=PaperDataOptions(compare=(("a",), ("b",))))
    held = SimpleNamespace(geodesic_max_deg=0.3, geodesic_rms_deg=0.2)
    compare = [["a", 1, 1, 0, 0, 0.25, 0.1], ["b", 1, 1, 0, 0, 0.4, 0.2]]
    paper = SimpleNamespace(geodesic_max_deg=0.25, geodesic_rms_deg=0.18)
    text = _nested_text(ctx, SimpleNamespace(held_out=held, chosen=[0, 0, 1]), compare, paper, 3)
    assert "the nested figure is above it" in text and "the nested maximum is above the paper's" in text
    assert "a in 2 of 3 folds; b in 1 of 3 folds" in text
    held.geodesic_max_deg = 0.2
    text = _nested_text(ctx, SimpleNamespace(held_out=held, chosen=[0, 0, 1]), compare, paper, 3)
    assert "the nested figure is below it" in text and "below the paper's" in text


def test_the_improvement_sentence_follows_the_tables():
    from types import SimpleNamespace

    import psu_opt.experiments.compensation as comp

    before = SimpleNamespace(max_abs=np.array([1.9749, 0.2351, 1.7481]))
    after = SimpleNamespace(max_abs=np.array([0.5387, 0.1051, 0.1928]))
    text = comp._improvement_text(before, after)
    assert "56.0% from Table 7" in text and "55.3% from the maxima" in text and "Neither reproduces it." in text
    # Had Table 6's maxima given the claim, the sentence would say so.
    after.max_abs = np.array([0.5387, 0.2351 * (1 - 0.534), 0.1928])
    assert "Table 6 reproduces it; Table 7 does not." in comp._improvement_text(before, after)
