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
