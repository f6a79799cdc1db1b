"""Command-line safety (issue 24): no output over an input, every output checked before any work,
no hang on degenerate readings, sizes within memory, and Ctrl-C as one line with exit 130."""

from __future__ import annotations

import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from psu_opt.cli import main
from tests.conftest import PAPER_CONFIG, ROOT

SCHEMA1 = ROOT / "tests" / "data" / "schema1"
POSES = ROOT / "experiments" / "poses_54.csv"
TARGETS = ROOT / "experiments" / "targets_12.csv"
ERRORS = ROOT / "experiments" / "table5_errors.yaml"

#: Every command that writes, with the file each input role is copied from. A command's argv is
#: built by ``argv(files, out)`` from the copies (by role) and the output path.
COMMANDS = {
    "compensate": ({"MODEL": PAPER_CONFIG, "TARGETS": TARGETS},
                   lambda f, out: ["compensate", f["MODEL"], f["TARGETS"], "--out", out]),
    "predict": ({"MODEL": SCHEMA1 / "model_v1.yaml", "JOINTS": SCHEMA1 / "poses.csv"},
                lambda f, out: ["predict", f["MODEL"], f["JOINTS"], "--out", out]),
    "calibrate": ({"CONFIG": PAPER_CONFIG, "DATA": SCHEMA1 / "data.csv"},
                  lambda f, out: ["calibrate", f["CONFIG"], f["DATA"], "--out", out]),
    "simulate": ({"CONFIG": PAPER_CONFIG, "POSES": POSES, "--errors": ERRORS},
                 lambda f, out: ["simulate", f["CONFIG"], f["POSES"], "--errors", f["--errors"], "--out", out]),
    "export": ({"MODEL": SCHEMA1 / "model_v1.yaml"}, lambda f, out: ["export", f["MODEL"], "--out", out]),
    "register": ({"CONFIG": PAPER_CONFIG, "READINGS": SCHEMA1 / "data.csv"},
                 lambda f, out: ["register", f["CONFIG"], f["READINGS"], "--out", out]),
    "plan": ({"CONFIG": PAPER_CONFIG, "--from-model": SCHEMA1 / "model_v1.yaml", "--fixed": SCHEMA1 / "poses.csv"},
             lambda f, out: ["plan", f["CONFIG"], "--from-model", f["--from-model"], "--fixed", f["--fixed"],
                             "--poses", "12", "--out", out, "-q"]),
}
ROLES = [(c, r) for c, (files, _) in COMMANDS.items() for r in files]
LINKS = ("plain", "symlink", "hardlink")


def _one_line(capsys, code, match, status=2):
    err = capsys.readouterr().err
    assert code == status and err.count("\n") == 1 and re.search(match, err), (code, err)


def _copies(tmp: Path, command: str) -> dict[str, str]:
    return {role: str(shutil.copy(src, tmp / f"in_{i}{src.suffix}")) for i, (role, src) in
            enumerate(COMMANDS[command][0].items())}


def _link(target: str, kind: str, where: Path) -> str:
    """An output path naming ``target``: itself, a symbolic link to it, or a hard link to it."""
    if kind == "plain":
        return target
    link = where / f"link_{kind}"
    os.symlink(target, link) if kind == "symlink" else os.link(target, link)
    return str(link)


def output_over_input(tmp: Path, command: str, role: str, kind: str) -> tuple[int, str]:
    """Run ``command`` with its output naming its ``role`` input (through ``kind``); the exit status
    and stderr, after checking that no input changed and nothing was written."""
    import contextlib
    import io

    files = _copies(tmp, command)
    before = {p: Path(p).read_bytes() for p in files.values()}
    out = _link(files[role], kind, tmp)
    listing = sorted(os.listdir(tmp))
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        code = main(COMMANDS[command][1](files, out))
    assert {p: Path(p).read_bytes() for p in files.values()} == before, (command, role, kind)
    assert sorted(os.listdir(tmp)) == listing, (command, role, kind)
    return code, err.getvalue()


@pytest.mark.parametrize("kind", LINKS)
@pytest.mark.parametrize("command,role", ROLES)
def test_an_output_that_names_an_input_is_refused(tmp_path, command, role, kind):
    code, err = output_over_input(tmp_path, command, role, kind)
    assert code == 2 and err.count("\n") == 1, err
    assert re.search(rf"--out is the same file as the {re.escape(role)} input \(.*in_\d", err), err


@pytest.mark.parametrize("role", ["CONFIG", "--from-model", "--fixed"])
def test_plan_sidecar_over_an_input_is_refused(tmp_path, capsys, role):
    files = _copies(tmp_path, "plan")
    out = files[role]
    # The certificate of --out X is X.json: make that the input.
    files[role] = shutil.move(out, out + ".json")
    before = Path(files[role]).read_bytes()
    _one_line(capsys, main(COMMANDS["plan"][1](files, out)),
              rf"the certificate OUT\.json is the same file as the {re.escape(role)} input")
    assert Path(files[role]).read_bytes() == before and not Path(out).exists()


@pytest.mark.parametrize("kind", LINKS)
@pytest.mark.parametrize("role", ["MODEL", "DATA", "--registration"])
def test_validate_report_over_an_input_is_refused(tmp_path, capsys, kind, role):
    files = {"MODEL": str(shutil.copy(SCHEMA1 / "model_v1.yaml", tmp_path / "m.yaml")),
             "DATA": str(shutil.copy(SCHEMA1 / "data.csv", tmp_path / "d.csv")),
             "--registration": str(shutil.copy(PAPER_CONFIG, tmp_path / "r.yaml"))}
    report = _link(files[role], kind, tmp_path)
    code = main(["validate", files["MODEL"], files["DATA"], "--registration", files["--registration"],
                 "--report", report])
    _one_line(capsys, code, r"exists and is not a directory|a symbolic link|is the same file as")


def test_a_path_that_resolves_to_an_input_is_refused(tmp_path, capsys):
    """``sub/../cfg.yaml`` with no ``sub`` yet: the write would create sub and replace the config."""
    cfg = shutil.copy(PAPER_CONFIG, tmp_path / "cfg.yaml")
    out = tmp_path / "sub" / ".." / "cfg.yaml"
    _one_line(capsys, main(["simulate", str(cfg), str(POSES), "--errors", str(ERRORS), "--out", str(out)]),
              r"--out is the same file as the CONFIG input")
    assert not (tmp_path / "sub").exists() and Path(cfg).read_text() == PAPER_CONFIG.read_text()


def _calibrate(tmp_path, model, report):
    data = shutil.copy(SCHEMA1 / "data.csv", tmp_path / "data.csv")
    return main(["calibrate", str(PAPER_CONFIG), str(data), "--out", str(model), "--report", str(report)])


@pytest.mark.parametrize("case,match", [
    ("file", r"exists and is not a directory"),
    ("dot", r"--report: expected a directory name other than"),
    ("symlinked folder", r"is a symbolic link; give the directory it points to, or another --report"),
    ("the model itself", r"--report and --out name the same path"),
    ("holds the data", r"--report holds the DATA input"),
    ("holds the model", r"--report holds the --out output"),
    ("user folder", r"a non-empty directory that psu-opt did not write"),
    ("long name", r"the name '.*'\.\.\. is 300 bytes long; the system takes at most 255"),
    ("under a file", r"is not a folder, where .* needs one; give another --report"),
])
def test_calibrate_report_refused_before_any_work_and_nothing_written(tmp_path, capsys, monkeypatch, case, match):
    monkeypatch.chdir(tmp_path)
    model = tmp_path / "model.yaml"
    user = tmp_path / "mine"
    user.mkdir()
    (user / "notes.txt").write_text("keep me\n")
    report = {"file": user / "notes.txt", "dot": Path("."), "symlinked folder": tmp_path / "rep",
              "the model itself": model, "holds the data": tmp_path, "holds the model": tmp_path,
              "user folder": user, "long name": tmp_path / ("r" * 300),
              "under a file": user / "notes.txt" / "rep"}[case]
    if case == "symlinked folder":
        (tmp_path / "empty").mkdir()
        os.symlink(tmp_path / "empty", report)
    if case == "holds the data":
        (tmp_path / ".psu_opt_output").write_text("")  # an earlier report's folder, which is replaced
    if case == "holds the model":
        model = tmp_path / "rep" / "model.yaml"
        report = tmp_path / "rep"
    listing = sorted(str(p) for p in tmp_path.rglob("*"))
    t = time.perf_counter()
    _one_line(capsys, _calibrate(tmp_path, model, report), match)
    assert time.perf_counter() - t < 5  # refused before the fit
    # The data file was written by _calibrate before the run; nothing else appeared.
    assert sorted(str(p) for p in tmp_path.rglob("*") if p.name != "data.csv") == [
        p for p in listing if not p.endswith("data.csv")]
    assert (user / "notes.txt").read_text() == "keep me\n"


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders")
def test_calibrate_into_a_read_only_folder_writes_nothing(tmp_path, capsys):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        _one_line(capsys, _calibrate(tmp_path, tmp_path / "m.yaml", ro / "rep"), r"cannot write there")
        assert not (tmp_path / "m.yaml").exists()
    finally:
        ro.chmod(0o755)


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_an_over_long_output_name_is_refused_up_front(tmp_path, capsys, command):
    files = _copies(tmp_path, command)
    for name, match in (("o" * 300, r"is 300 bytes long; at most 225"), ("ö" * 120, r"is 240 bytes long"),
                        ("d" * 256 + "/o.csv", r"the folder name '.*' is 256 bytes long")):
        _one_line(capsys, main(COMMANDS[command][1](files, str(tmp_path / name))), match)
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(Path(p).name for p in files.values())


def test_plan_sidecar_name_too_long_is_refused(tmp_path, capsys):
    # The poses file's name fits; its sidecar (the name + ".json") does not.
    out = tmp_path / ("p" * 222)
    _one_line(capsys, main(["plan", str(PAPER_CONFIG), "--poses", "12", "--out", str(out), "-q"]),
              r"the certificate OUT\.json: the name .* is 227 bytes long")
    assert list(tmp_path.iterdir()) == []


def test_example_refuses_a_dangling_symlink_and_any_entry(tmp_path, capsys):
    os.symlink(tmp_path / "nowhere", tmp_path / "poses_54.csv")
    _one_line(capsys, main(["example", str(tmp_path)]), r"poses_54\.csv: exists")
    assert os.path.islink(tmp_path / "poses_54.csv") and sorted(os.listdir(tmp_path)) == ["poses_54.csv"]
    os.unlink(tmp_path / "poses_54.csv")
    (tmp_path / "compensation.yaml").mkdir()
    _one_line(capsys, main(["example", str(tmp_path)]), r"compensation\.yaml: exists")
    assert sorted(os.listdir(tmp_path)) == ["compensation.yaml"]


@pytest.mark.parametrize("value,match", [("1e308", r"simulate: --noise-mm: expected a value in \[1e-06, 100\], got 1e\+308"),
                                         ("1e-9", r"expected a value in \[1e-06, 100\]"),
                                         ("inf", r"expected a finite number"), ("nan", r"expected a finite number"),
                                         ("-1", r"expected a positive value")])
def test_simulate_noise_is_range_checked_as_the_config_is(tmp_path, capsys, value, match):
    out = tmp_path / "d.csv"
    _one_line(capsys, main(["simulate", str(PAPER_CONFIG), str(POSES), "--errors", str(ERRORS), "--out", str(out),
                            "--noise-mm", value]), match)
    assert not out.exists()


@pytest.mark.parametrize("candidates,match", [
    ("1000000000000", r"--candidates: 1000000000000 candidates need about .* PB for the design .* at most \d+ here"),
    (str(10 ** 30), r"--candidates: .* at most \d+ here"),
    ("0", r"--candidates: expected a positive number of candidates, got 0"),
])
def test_plan_candidates_bounded_by_memory(tmp_path, capsys, candidates, match):
    out = tmp_path / "p.csv"
    _one_line(capsys, main(["plan", str(PAPER_CONFIG), "--poses", "12", "--candidates", candidates, "--out",
                            str(out), "-q"]), match)
    assert list(tmp_path.iterdir()) == []


# ---- degenerate readings ------------------------------------------------------------------------

def _simulated(tmp_path_factory, kind: str) -> str:
    import contextlib
    import io

    out = tmp_path_factory.mktemp(kind) / f"{kind}.csv"
    with contextlib.redirect_stdout(io.StringIO()):
        assert main(["simulate", str(PAPER_CONFIG), str(POSES), "--errors", str(ERRORS), "--out", str(out),
                     "--kind", kind]) == 0
    return out.read_text()


@pytest.fixture(scope="module")
def simulated(tmp_path_factory):
    return {k: _simulated(tmp_path_factory, k) for k in ("points", "mixed", "orientation")}


def _rows(text, change):
    lines = text.splitlines()
    head = lines[0].split(",")
    col = {c: i for i, c in enumerate(head)}
    rows = [line.split(",") for line in lines[1:]]
    change(rows, col)
    return "\n".join([lines[0]] + [",".join(r) for r in rows]) + "\n"


def _set(column, value):
    def change(rows, col):
        for r in rows:
            r[col[column]] = value(r[col[column]]) if callable(value) else value
    return change


def _identical(rows, col):
    for r in rows:
        r[col["x_mm"]], r[col["y_mm"]], r[col["z_mm"]] = rows[0][col["x_mm"]], rows[0][col["y_mm"]], rows[0][col["z_mm"]]


def _still(rows, col):
    """Each target's readings replaced by their mean: near the predictions, but not moving."""
    import numpy as np

    for t in {r[col["target"]] for r in rows}:
        mine = [r for r in rows if r[col["target"]] == t]
        mean = np.mean([[float(r[col[c]]) for c in ("x_mm", "y_mm", "z_mm")] for r in mine], axis=0)
        for r in mine:
            r[col["x_mm"]], r[col["y_mm"]], r[col["z_mm"]] = (f"{v:.6f}" for v in mean)


FAR = r"the readings lie [\d.e+]+ mm \(median\) from where the set-up puts them"
TURNED = r"the measured orientations are [\d.]+ deg \(median\) from what the set-up predicts"


@pytest.mark.parametrize("kind,change,match", [
    ("points", _set("x_mm", "1e-300"), FAR),
    ("points", _set("x_mm", "1e9"), FAR),
    ("points", _still, r"the readings hardly move between poses"),
    ("mixed", _set("x_mm", "1e-300"), FAR),
    ("mixed", _set("x_mm", "1e9"), FAR),
    ("mixed", _identical, FAR),
    ("mixed", _still, r"the readings hardly move between poses"),
    ("mixed", _set("x_mm", lambda v: f"{float(v) + 1000:.6f}"), r"the readings lie 1000 mm \(median\)"),
    ("mixed", _set("theta_deg", lambda v: f"{-float(v):.6f}"), TURNED),
    ("mixed", _set("psi_deg", "10"), TURNED),
    ("orientation", _set("theta_deg", lambda v: f"{-float(v):.6f}"), TURNED),
    ("orientation", _set("psi_deg", "10"), TURNED),
])
def test_degenerate_readings_are_refused_quickly(tmp_path, capsys, simulated, kind, change, match):
    data = tmp_path / "d.csv"
    data.write_text(_rows(simulated[kind], change))
    capsys.readouterr()
    t = time.perf_counter()
    code = main(["calibrate", str(PAPER_CONFIG), str(data), "--out", str(tmp_path / "m.yaml")])
    assert time.perf_counter() - t < 30
    _one_line(capsys, code, rf"d\.csv: {match}")
    assert not (tmp_path / "m.yaml").exists()


@pytest.mark.parametrize("kind", ["points"])
def test_the_fit_itself_fails_fast_past_the_pre_fit_checks(tmp_path, capsys, monkeypatch, simulated, kind):
    """Without the checks above, the fit still ends at once on data it cannot fit: the linear
    estimate far beyond the bounds, before any slow exact solve that cannot close."""
    import psu_opt.identification.calibrate as calibrate

    monkeypatch.setattr(calibrate, "check_readings", lambda pr: None)
    data = tmp_path / "d.csv"
    data.write_text(_rows(simulated[kind], _still))
    t = time.perf_counter()
    code = main(["calibrate", str(PAPER_CONFIG), str(data), "--out", str(tmp_path / "m.yaml")])
    assert time.perf_counter() - t < 30
    _one_line(capsys, code, r"d\.csv: the linear estimate puts \w+ at [\d.e+]+ tolerances, beyond 1000 \(and the bounds")
    assert not (tmp_path / "m.yaml").exists()


def test_validate_refuses_readings_in_metres_as_calibrate_does(tmp_path, capsys, simulated):
    data = tmp_path / "d.csv"

    def metres(rows, col):
        for r in rows:
            for c in ("x_mm", "y_mm", "z_mm"):
                r[col[c]] = f"{float(r[col[c]]) / 1000:.9f}"
    data.write_text(_rows(simulated["points"], metres))
    match = r"d\.csv: the readings look like metres, not millimetres"
    _one_line(capsys, main(["calibrate", str(PAPER_CONFIG), str(data), "--out", str(tmp_path / "m.yaml")]), match)
    for extra in ([], ["--estimate-registration", "translation"]):
        _one_line(capsys, main(["validate", str(PAPER_CONFIG), str(data), "--report", str(tmp_path / "r")] + extra),
                  match)
    assert sorted(os.listdir(tmp_path)) == ["d.csv"]


# ---- Ctrl-C -------------------------------------------------------------------------------------

#: A child that sends itself SIGINT as a module starts to import, then runs ``python -m psu_opt``.
IMPORT_HOOK = """
import os, runpy, signal, sys
MODULE = sys.argv[1]
class Hook:
    def find_spec(self, name, path=None, target=None):
        if name == MODULE:
            sys.meta_path.remove(self)
            os.kill(os.getpid(), signal.SIGINT)
        return None
sys.meta_path.insert(0, Hook())
sys.argv = ["psu-opt"] + sys.argv[2:]
runpy.run_module("psu_opt", run_name="__main__", alter_sys=True)
"""

#: A child whose IPOPT solves get SIGINT once they are under way.
IN_SOLVE = """
import os, signal, sys, threading
import psu_opt.identification.nonlinear as nl
real = nl._solver
def solver(*a, **k):
    f = real(*a, **k)
    class Interrupted:
        def __call__(self, **kw):
            threading.Timer(0.05, os.kill, (os.getpid(), signal.SIGINT)).start()
            return f(**kw)
        def stats(self):
            return f.stats()
    return Interrupted()
nl._solver = solver
from psu_opt.cli import main
sys.exit(main(sys.argv[1:]))
"""


def _robust_config(tmp_path) -> Path:
    """A config whose nonlinear fit goes to IPOPT (a robust loss), for an interrupt inside CasADi."""
    doc = yaml.safe_load(PAPER_CONFIG.read_text())
    doc["identification"] = {"robust_loss": "huber"}
    cfg = tmp_path / "robust.yaml"
    cfg.write_text(yaml.safe_dump(doc))
    return cfg


def _interrupted(done: subprocess.CompletedProcess | tuple[int, str], by_signal: bool = False) -> None:
    """Exit 130 and one line. ``by_signal``: or ended by SIGINT after that line, which a shell shows
    as 130 too; Python ends a process so once a KeyboardInterrupt passed through C code during an
    import (casadi's), however it was then handled."""
    code, err = (done.returncode, done.stderr) if isinstance(done, subprocess.CompletedProcess) else done
    assert code in ((130, -signal.SIGINT) if by_signal else (130,)), (code, err)
    assert err.splitlines() == ["psu-opt: interrupted"], (code, err)


def _env():
    return {**os.environ, "PYTHONPATH": str(ROOT)}


def _sigint_as_a_terminal_sends_it():
    """In the child before it starts: Ctrl-C's default action, which a test run in the background
    (where it is ignored, and ignored in children too) would otherwise pass on."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


@pytest.mark.parametrize("module", ["numpy", "casadi", "scipy"])
def test_ctrl_c_while_importing_is_one_line_and_130(tmp_path, module):
    done = subprocess.run([sys.executable, "-c", IMPORT_HOOK, module, "calibrate", str(PAPER_CONFIG),
                           str(SCHEMA1 / "data.csv"), "--out", str(tmp_path / "m.yaml")],
                          capture_output=True, text=True, env=_env(), timeout=120,
                          preexec_fn=_sigint_as_a_terminal_sends_it)
    _interrupted(done)
    assert not (tmp_path / "m.yaml").exists()


def test_ctrl_c_inside_ipopt_is_one_line_and_130(tmp_path):
    out = tmp_path / "m.yaml"
    done = subprocess.run([sys.executable, "-c", IN_SOLVE, "calibrate", str(_robust_config(tmp_path)),
                           str(SCHEMA1 / "data.csv"), "--out", str(out), "--method", "nonlinear",
                           "--accept-unconverged"], capture_output=True, text=True, env=_env(), timeout=120,
                          preexec_fn=_sigint_as_a_terminal_sends_it)
    _interrupted(done)
    assert not out.exists()


@pytest.mark.parametrize("delay", [0.3, 0.8, 1.4])  # the robust calibrate takes about 2 s
def test_ctrl_c_at_any_moment_of_a_calibrate_is_one_line_and_130(tmp_path, simulated, delay):
    """SIGINT from outside, as a terminal sends it, while the command imports, reads and fits."""
    data, out = tmp_path / "d.csv", tmp_path / "m.yaml"
    data.write_text(simulated["points"])
    child = subprocess.Popen([sys.executable, "-m", "psu_opt", "calibrate", str(_robust_config(tmp_path)), str(data),
                              "--out", str(out), "--method", "nonlinear"],
                             stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=_env(),
                             preexec_fn=_sigint_as_a_terminal_sends_it)
    time.sleep(delay)  # the one wait this test needs: the signal must come while the command runs
    if child.poll() is not None:
        child.communicate()
        pytest.skip(f"the calibration was done within {delay} s")
    child.send_signal(signal.SIGINT)
    _, err = child.communicate(timeout=120)
    if child.returncode == 0 and out.exists() and not err:
        pytest.skip(f"the calibration had finished its work within {delay} s (Ctrl-C while the process exits is ignored)")
    _interrupted((child.returncode, err), by_signal=True)
    assert not out.exists()


def test_ctrl_c_as_the_process_exits_is_not_a_silent_death_by_signal(tmp_path):
    """A Ctrl-C once the model is written, while the process ends: the command's own status (0) or
    the one line and 130, never the process ended by SIGINT without a word (which Python's teardown
    gave, with the default handler put back)."""
    data, out = tmp_path / "d.csv", tmp_path / "m.yaml"
    data.write_text((SCHEMA1 / "data.csv").read_text())
    for _ in range(3):
        out.unlink(missing_ok=True)
        child = subprocess.Popen([sys.executable, "-m", "psu_opt", "calibrate", str(PAPER_CONFIG), str(data),
                                  "--out", str(out), "-q"],
                                 stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=_env(),
                                 preexec_fn=_sigint_as_a_terminal_sends_it)
        while not out.exists() and child.poll() is None:
            time.sleep(0.002)
        child.send_signal(signal.SIGINT)
        _, err = child.communicate(timeout=120)
        assert child.returncode in (0, 130), (child.returncode, err)
        assert err.splitlines() == ([] if child.returncode == 0 else ["psu-opt: interrupted"]), (child.returncode, err)


@pytest.mark.parametrize("argv", [
    ["simulate", str(PAPER_CONFIG), str(POSES), "--errors", str(ERRORS), "--seed", "9" * 5000],
    ["plan", str(PAPER_CONFIG), "--poses", "9" * 5000],
    ["plan", str(PAPER_CONFIG), "--poses", "12", "--candidates", "1" * 4301],
    ["plan", str(PAPER_CONFIG), "--poses", "12", "--seed", "x" * 5000],
])
def test_numbers_of_any_length_in_options_are_one_short_line(tmp_path, capsys, argv):
    """A count or a seed of thousands of digits (past Python's int() limit of 4,300) is refused in
    one line that says how long it was, and the line does not repeat the thousands of characters."""
    with pytest.raises(SystemExit) as stop:
        main([*argv, "--out", str(tmp_path / "o.csv")])
    err = capsys.readouterr().err
    assert stop.value.code == 2 and err.count("\n") == 1 and len(err) < 300, err
    assert re.search(r"(5000|4301) (digits|characters)", err), err
    assert list(tmp_path.iterdir()) == []
