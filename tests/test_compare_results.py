"""The results comparison that refactors are judged by (benchmarks/compare_results.py)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

_SPEC = importlib.util.spec_from_file_location(
    "compare_results", Path(__file__).resolve().parents[1] / "benchmarks" / "compare_results.py")
compare = importlib.util.module_from_spec(_SPEC)
_SPEC.loader.exec_module(compare)


def test_numbers_within_rtol_agree_and_timings_are_skipped():
    old = {"a": 1.0, "b": [2.0, {"c": 3}], "seconds": 5.0, "part": {"fit_time_s": 1.0}}
    new = {"a": 1.0 + 5e-10, "b": [2.0, {"c": 3}], "seconds": 9.0, "part": {"fit_time_s": 7.0}}
    numeric, discrete, n = compare.differences(old, new)
    assert (numeric, discrete, n) == ([], [], 3)


def test_a_changed_number_a_changed_outcome_and_a_missing_key_are_each_reported():
    old = {"a": 1.0, "set": ["dx", "dy"], "ok": True, "gone": 1}
    new = {"a": 1.0 + 1e-8, "set": ["dx", "dz"], "ok": False}
    numeric, discrete, _ = compare.differences(old, new)
    assert [d.split(":")[0] for d in numeric] == ["/a"]
    assert sorted(d.split(":")[0] for d in discrete) == ["/gone", "/ok", "/set[1]"]
