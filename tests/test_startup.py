"""What a command imports: calibrate loads no plotting, no experiment runner and no scipy.optimize
(each costs a noticeable share of its start-up; reports and exports import them where they need them)."""

from __future__ import annotations

import json
import subprocess
import sys

from tests.conftest import PAPER_CONFIG, ROOT

HEAVY = ("matplotlib", "scipy.optimize", "psu_opt.experiments", "psu_opt.plots")


def _after(statement: str):
    """(the value of ``statement``, the sorted names in sys.modules) after it runs in a fresh
    interpreter, with psu_opt.cli's main imported."""
    code = ("import json, sys\n"
            "from psu_opt.cli import main\n"
            f"status = {statement}\n"
            "print(json.dumps([status, sorted(sys.modules)]))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_calibrate_imports_no_report_machinery(tmp_path):
    status, modules = _after(f"main(['calibrate', {str(PAPER_CONFIG)!r}, "
                             f"{str(ROOT / 'tests' / 'data' / 'schema1' / 'data.csv')!r}, '--out', "
                             f"{str(tmp_path / 'm.yaml')!r}, '-q'])")
    assert status == 0
    loaded = [m for m in modules if any(m == h or m.startswith(h + ".") for h in HEAVY)]
    assert loaded == []


def test_calibrate_and_validate_import_no_scipy_stats_and_no_other_mechanism(tmp_path):
    """scipy.stats (0.2 s beyond scipy.special) and the hexapod's package stay out of a 3-PSU&S
    calibrate and validate; validate's chi2 band is scipy.stats' own formula, 2 gammaincinv(k/2, q)."""
    data = ROOT / "tests" / "data" / "schema1" / "data.csv"
    model = tmp_path / "m.yaml"
    status, modules = _after(f"[main(['calibrate', {str(PAPER_CONFIG)!r}, {str(data)!r}, '--out', {str(model)!r}, '-q']),"
                             f" main(['validate', {str(model)!r}, {str(data)!r}])]")
    assert status[0] == 0 and status[1] in (0, 4)
    assert [m for m in modules if m == "scipy.stats" or m.startswith("psu_opt.mechanisms.gough_stewart")] == []
    import numpy as np
    from scipy.special import gammaincinv
    from scipy.stats import chi2

    q = np.array([5e-5, 1 - 5e-5])
    for k in (1, 3, 7.5, 448.3):
        assert np.array_equal(chi2.ppf(q, k), 2 * gammaincinv(k / 2, q))


def test_a_sweep_worker_loads_no_matplotlib():
    """A worker imports the trial's module (psu_opt.experiments.linear_nonlinear and what it
    imports) and draws nothing: matplotlib (0.3-0.4 s of its start-up) is imported where a figure is."""
    _, modules = _after("__import__('psu_opt.experiments.linear_nonlinear') and 0")
    assert [m for m in modules if m.split(".")[0] == "matplotlib"] == []
