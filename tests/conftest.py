"""Problem factories shared by the tests. All randomness is seeded."""

from __future__ import annotations

import os
import re
import shutil
import sys
import tempfile

# One BLAS thread in each test process, as the CLI sets for its commands (psu_opt/cli/__init__.py),
# before NumPy loads: with pytest-xdist's two workers on two cores, two OpenBLAS threads each
# oversubscribe the cores and the small SVDs and QRs the fits make stall in the threads' spinning
# (the in-process calls of tests/test_registration.py, test_fast_path.py and test_verdict.py ran
# about 3x slower under -n 2). A value the user set is kept.
_USER_BLAS = "OPENBLAS_NUM_THREADS" in os.environ
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")
if not _USER_BLAS and "numpy" in sys.modules:  # a plugin loaded NumPy first: limit its pool now
    from threadpoolctl import threadpool_limits

    threadpool_limits(limits=1)

from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import pytest  # noqa: E402
import yaml  # noqa: E402

from psu_opt.config import config_to_dict, load_config  # noqa: E402
from psu_opt.mechanisms.psu_s.kinematics import kinematics_for  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
PAPER_CONFIG = ROOT / "configs" / "paper_3psu_s.yaml"
#: The shipped experiments' inputs that the command-line tests hand to psu-opt.
TARGETS = ROOT / "experiments" / "targets_12.csv"
POSES = ROOT / "experiments" / "poses_54.csv"
ERRORS = ROOT / "experiments" / "table5_errors.yaml"
#: The package's own data files.
DATA = ROOT / "psu_opt" / "data"

#: The compiled-library cache (psu_opt.compiled) this run made, removed at its end; None where the
#: run was given one (PSU_OPT_CACHE set) or is an xdist worker (it inherits the controller's).
_OWN_CACHE: Path | None = None


def pytest_configure(config):
    """One compiled-library cache per test run, shared by the xdist workers and the CLI subprocesses
    (they inherit the environment), and never the user's own cache."""
    global _OWN_CACHE
    if not os.environ.get("PSU_OPT_CACHE"):
        _OWN_CACHE = Path(tempfile.mkdtemp(prefix="psu_opt_test_cache_"))
        os.environ["PSU_OPT_CACHE"] = str(_OWN_CACHE)


def pytest_unconfigure(config):
    if _OWN_CACHE is not None:
        shutil.rmtree(_OWN_CACHE, ignore_errors=True)


@pytest.fixture(scope="session")
def cfg():
    return load_config(PAPER_CONFIG)


@pytest.fixture(scope="session")
def kin(cfg):
    return kinematics_for(cfg.geometry, cfg.workspace)


def random_angles(cfg, n: int, rng: np.random.Generator, margin_deg: float = 0.0) -> np.ndarray:
    """(n, 3) angles in rad drawn uniformly over the workspace widened by ``margin_deg``."""
    lo, hi = cfg.workspace.bounds_rad(margin_deg).T
    return rng.uniform(lo, hi, size=(n, 3))


@pytest.fixture
def config_dict(cfg):
    return config_to_dict(cfg)


@pytest.fixture
def write_config(tmp_path):
    def _write(data, name="cfg.yaml"):
        p = tmp_path / name
        p.write_text(yaml.safe_dump(data))
        return p
    return _write


#: Table 5's given errors (paper units: mm, deg), by catalog name.
TABLE5_GIVEN = dict(zip(
    ["dd_1", "dx01_1", "dy01_1", "da01_1", "db01_1", "dl_1", "dz76_1",
     "dd_2", "dx01_2", "dy01_2", "da01_2", "db01_2", "dl_2", "dz76_2",
     "dd_3", "dx01_3", "dy01_3", "da01_3", "db01_3", "dl_3", "dz76_3",
     "dh", "dh0", "lc_T1_x", "lc_T1_y", "lc_T1_z"],
    [0.8, 0.4, 0.3, 0.05, 0.01, 1.0, 0.2, 0.7, 0.5, 0.2, 0.1, 0.01, 1.0, 0.3,
     0.5, 0.1, 0.2, 0.06, 0.02, 1.0, 0.4, 0.8, 0.8, 0.5, 0.6, 0.8]))


def workspace_poses(cfg, n: int, seed: int) -> np.ndarray:
    """(n, 3) nominal actuator values at poses drawn uniformly over the workspace."""
    rng = np.random.default_rng(seed)
    return kinematics_for(cfg.geometry, cfg.workspace).inverse_poses(random_angles(cfg, n, rng))


def with_registration(cfg, estimate: str):
    """``cfg`` with ``tracker.registration.estimate`` replaced (fixed, translation or full)."""
    import dataclasses

    return dataclasses.replace(cfg, tracker=dataclasses.replace(cfg.tracker, registration_estimate=estimate))


def with_identification(cfg, **options):
    """``cfg`` with identification options replaced."""
    import dataclasses

    return dataclasses.replace(cfg, identification=dataclasses.replace(cfg.identification, **options))


def clarabel_fails(monkeypatch):
    """Make every cvxpy solve with Clarabel raise a SolverError (a forced failure), others run."""
    import cvxpy as cp

    original = cp.Problem.solve

    def solve(self, *args, solver=None, **kwargs):
        if solver == cp.CLARABEL:
            raise cp.error.SolverError("NumericalError (simulated)")
        return original(self, *args, solver=solver, **kwargs)

    monkeypatch.setattr(cp.Problem, "solve", solve)


@pytest.fixture
def captured(monkeypatch):
    """The figures the plots module would save, kept open for the test to read."""
    from psu_opt import plots

    figs = []
    monkeypatch.setattr(plots, "_save", lambda fig, path: figs.append(fig))
    yield figs
    import matplotlib.pyplot as plt

    for f in figs:
        plt.close(f)


def psu_s_errors(coordinates, geodesic):
    """PoseErrors of the 3-PSU&S from (N, 3) Δψ, Δθ, Δφ and (N,) geodesic errors, deg (plots only read these)."""
    from psu_opt.mechanisms.psu_s import PSU_S
    from psu_opt.validation import PoseErrors

    return PoseErrors(np.asarray(geodesic), np.asarray(coordinates), None, PSU_S.error_names, PSU_S.error_units,
                      rules=dict(PSU_S.coordinate_rules))


def tilt_defined(theta_deg):
    """The 3-PSU&S's coordinate_defined at poses of these tilts (deg)."""
    from psu_opt.mechanisms.psu_s import PSU_S

    theta = np.radians(np.asarray(theta_deg, dtype=float))
    return PSU_S.coordinate_defined(np.column_stack([np.zeros_like(theta), theta, np.zeros_like(theta)]))


def assert_one_line(capsys, code, match):
    """A command's status ``code`` is 2 and its stderr one line in which ``match`` (a regular
    expression) is found."""
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and re.search(match, err), (code, err)


def paper_config_file(tmp_path, mutate=None, text=None):
    """``tmp_path/cfg.yaml``: the paper's config with ``mutate(doc)`` applied to its dict, or
    ``text`` (str or bytes) as it is."""
    p = tmp_path / "cfg.yaml"
    if text is not None:
        p.write_bytes(text if isinstance(text, bytes) else text.encode())
        return p
    doc = yaml.safe_load(PAPER_CONFIG.read_text())
    if mutate:
        mutate(doc)
    p.write_text(yaml.safe_dump(doc))
    return p


def assert_refused(capsys, argv, match, status=2):
    """``psu-opt argv`` (paths allowed) exits ``status`` with one line on stderr, no traceback, in
    which ``match`` (a regular expression) is found; that stderr."""
    from psu_opt.cli import main

    code = main([str(a) for a in argv])
    err = capsys.readouterr().err
    assert code == status and err.count("\n") == 1 and "Traceback" not in err and re.search(match, err), (code, err)
    return err


@pytest.fixture(scope="session")
def readings(tmp_path_factory):
    """Twelve poses of simulated 3-PSU&S readings (no noise) and their rows."""
    import csv

    from psu_opt.cli import main

    d = tmp_path_factory.mktemp("readings")
    poses = d / "poses.csv"
    poses.write_text("".join((DATA / "poses_54.csv").read_text().splitlines(keepends=True)[:13]))
    assert main(["-q", "simulate", str(PAPER_CONFIG), str(poses), "--errors", str(DATA / "table5_errors.yaml"),
                 "--out", str(d / "data.csv")]) == 0
    with open(d / "data.csv", newline="") as f:
        return d, list(csv.DictReader(f))


@pytest.fixture(scope="session")
def log(readings):
    """The controller's log of ``readings``: pose,d1_mm,d2_mm,d3_mm."""
    d, rows = readings
    lines = {r["pose"]: f"{r['pose']},{r['d1_mm']},{r['d2_mm']},{r['d3_mm']}\n" for r in rows}
    (d / "log.csv").write_text("pose,d1_mm,d2_mm,d3_mm\n" + "".join(lines.values()))
    return d / "log.csv"
