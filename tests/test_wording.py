"""Sentences a user reads: computed words that say what was computed."""

import pytest

from psu_opt.cli import main
from psu_opt.design.criteria import percent_at_least
from tests.conftest import PAPER_CONFIG, ROOT


@pytest.mark.parametrize("x,digits,shown", [
    (0.38931, 2, "38.93%"), (0.9696, 2, "96.96%"), (0.999999, 3, "99.999%"),  # rounded down, never up
    (3.14e-5, 2, "0.0031%"), (9.99e-5, 2, "0.0099%"), (4.4e-7, 3, "0.000044%"),  # two significant digits, not 0.00%
    (1.2345e-13, 2, "1.2e-11%"), (0.0, 2, "0.00%"),
])
def test_a_lower_bound_never_reads_as_zero_or_above_itself(x, digits, shown):
    assert percent_at_least(x, digits) == shown
    assert float(shown.rstrip("%")) / 100 <= x


@pytest.mark.parametrize("kind,words", [("points", "target readings"), ("orientation", "orientation readings"),
                                        ("mixed", "target readings with their poses' orientations (mixed)")])
def test_simulate_counts_readings_in_words_not_the_kind_name(tmp_path, capsys, kind, words):
    out = tmp_path / "d.csv"
    assert main(["simulate", str(PAPER_CONFIG), str(ROOT / "experiments" / "poses_54.csv"), "--errors",
                 str(ROOT / "experiments" / "table5_errors.yaml"), "--out", str(out), "--kind", kind]) == 0
    text = capsys.readouterr().out
    n = 54 if kind == "orientation" else 162
    assert text.startswith(f"wrote {n} {words} at 54 poses"), text
    assert "points readings" not in text
