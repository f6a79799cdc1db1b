"""The README's first two commands: one installs and runs the main job, the other installs the test
extra and runs the suite, and .ci/run runs that same install and test command."""

import re
import shlex

from tests.conftest import ROOT


def _bash_blocks() -> list[str]:
    return re.findall(r"```bash\n(.*?)```", (ROOT / "README.md").read_text(), flags=re.S)


def test_the_first_command_installs_and_runs_the_main_job_on_a_shipped_experiment():
    first = shlex.split(_bash_blocks()[0].strip())
    assert first[:3] == ["pip", "install", "."]
    run = first[first.index("psu-opt"):]
    assert run[1] == "run" and (ROOT / run[2]).is_file() and "--out" in run


def test_the_second_command_installs_the_test_extra_and_runs_pytest_as_ci_does():
    second = shlex.split(_bash_blocks()[1].strip())
    assert second[:4] == ["pip", "install", "-e", ".[test]"]
    tests = second[second.index("python"):]
    assert tests[:3] == ["python", "-m", "pytest"]
    ci = (ROOT / ".ci" / "run").read_text()
    assert "pip install --quiet -e '.[test]'" in ci
    ci_pytest = shlex.split(next(line for line in ci.splitlines() if line.startswith("python -m pytest")).split("|")[0])
    # CI adds only -p no:cacheprovider (a clean clone keeps no cache) and 2>&1 (for its log).
    assert [a for a in ci_pytest if a not in ("-p", "no:cacheprovider", "2>&1")] == tests
