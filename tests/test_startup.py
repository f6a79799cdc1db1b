"""What a command imports: calibrate loads no plotting, no experiment runner and no scipy.optimize
(each costs a noticeable share of its start-up; reports and exports import them where they need them)."""

from __future__ import annotations

import json
import subprocess
import sys

from tests.conftest import PAPER_CONFIG, ROOT

HEAVY = ("matplotlib", "scipy.optimize", "psu_opt.experiments", "psu_opt.plots")


def test_calibrate_imports_no_report_machinery(tmp_path):
    code = ("import json, sys\n"
            "from psu_opt.cli import main\n"
            f"status = main(['calibrate', {str(PAPER_CONFIG)!r}, {str(ROOT / 'tests' / 'data' / 'schema1' / 'data.csv')!r},"
            f" '--out', {str(tmp_path / 'm.yaml')!r}, '-q'])\n"
            "print(json.dumps([status, sorted(sys.modules)]))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, check=True)
    status, modules = json.loads(out.stdout.strip().splitlines()[-1])
    assert status == 0
    loaded = [m for m in modules if any(m == h or m.startswith(h + ".") for h in HEAVY)]
    assert loaded == []
