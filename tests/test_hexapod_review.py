"""Findings of the new-user review of the hexapod (issue 26), each fixed with its test here.

Each test drives the command line as a user does and checks what the user sees: one line on stderr
naming the file and the key, status 2, and nothing written."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from psu_opt.cli import main

ROOT = Path(__file__).resolve().parents[1]


def _one_line_error(capsys, argv, *match):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and all(m in err[0] for m in match), err


@pytest.mark.parametrize("config, normals", [
    ("hexapod.yaml", {"T1": [0, 0, 1], "T2": [0, 0, 1], "T3": [0, 0, 1]}),
    ("paper_3psu_s.yaml", {"T1": [0, 0, -1], "T2": [0, 0, -1], "T3": [0, 0, -1]}),
])
def test_plan_with_no_target_in_sight_is_one_line_naming_the_line_of_sight(tmp_path, capsys, config, normals):
    # Nests facing away from the tracker (a normal's sign flipped): no candidate pose sees a target.
    # This was a traceback (NaN in the fast D path) for both mechanisms.
    raw = yaml.safe_load((ROOT / "configs" / config).read_text())
    raw["limits"] = {"line_of_sight": {"acceptance_deg": 5.0, "normals": normals}}
    cfg = tmp_path / "los.yaml"
    cfg.write_text(yaml.safe_dump(raw))
    out = tmp_path / "plan.csv"
    _one_line_error(capsys, ["-q", "plan", str(cfg), "--poses", "20", "--out", str(out)],
                    str(cfg), "limits.line_of_sight", "no target is in sight")
    assert not out.exists() and not Path(f"{out}.json").exists()
