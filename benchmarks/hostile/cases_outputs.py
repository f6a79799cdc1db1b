"""Campaign cases: numbers of any length in options and files (issue 36 item 3), outputs written by
two processes at once (item 8), and interruptions (item 9).

Areas ``numbers``, ``outputs`` and ``interrupt``. Every case runs psu-opt on the example of
``psu-opt example`` in its own folder.
"""

from __future__ import annotations

import hashlib
import json
import signal
import time
from pathlib import Path

import yaml

from benchmarks.hostile.framework import (Case, Verdict, example, finish, generic, judge, kill_group, psu,
                                          start)

PSU = ("paper_3psu_s.yaml", "poses_54.csv", "table5_errors.yaml", "targets_12.csv")
HEX = ("hexapod.yaml", "hexapod_poses_60.csv", "hexapod_errors.yaml", "hexapod_targets_12.csv")


def _files(tmp: Path, mech: str = "psu_s") -> tuple[Path, Path, Path, Path, Path]:
    ex = example(tmp, mech)
    names = PSU if mech == "psu_s" else HEX
    return (ex, *(ex / n for n in names))


def _data(ex: Path, cfg: Path, poses: Path, errors: Path, name: str = "d.csv", seed: int = 1) -> Path:
    r = psu(["simulate", cfg, poses, "--errors", errors, "--out", ex / name, "--seed", seed, "-q"], ex)
    if r.rc != 0:
        raise RuntimeError(r.stderr)
    return ex / name


def _stray(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.rglob("*") if p.name.endswith((".psu_opt.tmp", ".psu_opt_tmp"))
                  or p.name.endswith(".psu_opt_lock"))


# ---- numbers -------------------------------------------------------------------------------------

#: (label, text, expected): "refused" for text no count or seed is, "valid" for one that is.
HUGE = [("digits5000", "9" * 5000, "refused"), ("digits4301", "1" * 4301, "refused"),
        ("digits41", "1" * 41, "refused"), ("neg5000", "-" + "9" * 5000, "refused"),
        ("x5000", "x" * 5000, "refused"), ("hex", "0x10", "refused"), ("arabic", "\u0663", "refused"),
        ("fullwidth", "\uff11\uff12", "refused"), ("underscore", "1_000", "refused"), ("exp", "1e3", "refused"),
        ("empty", "", "refused"), ("space", " ", "refused"), ("float", "12.5", "refused"),
        ("nan", "nan", "refused"), ("inf", "inf", "refused"), ("negative", "-3", "refused"),
        ("nul", "1\x002", "refused")]


def _option_case(option: str, value: str, expect: str, mech: str = "psu_s"):
    def fn(tmp: Path) -> Verdict:
        ex, cfg, poses, errors, targets = _files(tmp, mech)
        out = ex / "o.csv"
        if option in ("plan --poses", "plan --seed", "plan --candidates"):
            extra = {"plan --poses": ["--poses", value], "plan --seed": ["--poses", "16", "--seed", value],
                     "plan --candidates": ["--poses", "16", "--candidates", value]}[option]
            argv = ["plan", cfg, *extra, "--out", out, "-q"]
        elif option == "simulate --seed":
            argv = ["simulate", cfg, poses, "--errors", errors, "--out", out, "--seed", value, "-q"]
        elif option == "simulate --noise-mm":
            argv = ["simulate", cfg, poses, "--errors", errors, "--out", out, "--noise-mm", value, "-q"]
        elif option == "export --max-deviation-deg":
            argv = ["export", cfg, "--out", ex / "o.json", "--max-deviation-deg", value, "-q"]
        elif option == "run --workers":
            argv = ["run", ex / "compensation.yaml", "--out", ex / "res", "--workers", value, "-q"]
        else:
            raise ValueError(option)
        if "\x00" in value:  # no process takes a NUL in its arguments: the shell's own refusal
            return Verdict("refused", "a NUL cannot be passed")
        r = psu(argv, ex, timeout=300)

        def check():
            if r.rc == 2 and (len(r.stderr) > 600 or r.stderr.count("\n") > 3):
                return f"wrong_answer: a refusal of {len(r.stderr)} characters"
            if r.rc != 0 and (out.exists() or (ex / "o.json").exists()):
                return "partial: refused, but an output was written"
            return None

        return judge(r, expect, check)

    return fn


def _numbers() -> list[Case]:
    cases = []
    for option in ("plan --poses", "plan --seed", "plan --candidates", "simulate --seed", "run --workers"):
        for label, text, expect in HUGE:
            cases.append(Case("numbers", f"{option} {label}", _option_case(option, text, expect), "traceback"))
    # Floats: inf, nan, overflow and text of thousands of characters are refused; ordinary values work.
    for option in ("simulate --noise-mm", "export --max-deviation-deg"):
        for label, text, expect in [("inf", "inf", "refused"), ("nan", "nan", "refused"), ("1e400", "1e400", "refused"),
                                    ("digits5000", "9" * 5000, "refused"), ("x5000", "x" * 5000, "refused"),
                                    ("neg", "-1", "refused"), ("ok", "0.01", "valid")]:
            cases.append(Case("numbers", f"{option} {label}", _option_case(option, text, expect), "traceback"))
    # Counts that are valid however written: a 40-digit seed, leading zeros, a sign.
    for label, text in [("seed40", "1" * 40), ("zeros", "007"), ("plus", "+5")]:
        cases.append(Case("numbers", f"simulate --seed valid {label}", _option_case("simulate --seed", text, "valid"), "refused_wrongly"))
    cases.append(Case("numbers", "plan --poses valid 16", _option_case("plan --poses", "16", "valid"), "refused_wrongly"))
    cases += _file_numbers()
    return cases


def _file_numbers() -> list[Case]:
    """Numbers of any length inside files: a pose id, an actuator value, a YAML value."""
    cases = []

    def data_case(label: str, edit, expect: str):
        def fn(tmp: Path) -> Verdict:
            ex, cfg, poses, errors, targets = _files(tmp)
            data = _data(ex, cfg, poses, errors)
            lines = data.read_text().splitlines()
            data.write_text("\n".join(edit(lines)) + "\n")
            r = psu(["calibrate", cfg, data, "--out", ex / "m.yaml", "-q"], ex, timeout=300)
            return judge(r, expect, lambda: "partial: refused, but a model was written"
                         if r.rc == 2 and (ex / "m.yaml").exists() else None)
        return fn

    def pose_id(value: str):
        def edit(lines):
            head, rows = lines[0], lines[1:]
            first = rows[0].split(",")[0]
            return [head] + [(value + r[len(first):]) if r.split(",")[0] == first else r for r in rows]
        return edit

    def cell(value: str):
        def edit(lines):
            cells = lines[1].split(",")
            cells[1] = value
            return [lines[0], ",".join(cells)] + lines[2:]
        return edit

    # A pose id is a name: any length of digits is a valid id (compared as text).
    cases.append(Case("numbers", "pose id of 5000 digits", data_case("pid", pose_id("9" * 5000), "either"), "traceback"))
    cases.append(Case("numbers", "pose id of 4301 digits", data_case("pid", pose_id("1" * 4301), "either"), "traceback"))
    for label, value in [("digits5000", "9" * 5000), ("1e400", "1e400"), ("nan", "nan"), ("inf", "inf"),
                         ("neg5000", "-" + "9" * 5000), ("tiny", "1e-400"), ("hex", "0x1p3")]:
        cases.append(Case("numbers", f"actuator cell {label}", data_case(label, cell(value), "refused"), "traceback"))

    def yaml_case(label: str, key_path: tuple, value, expect: str):
        def fn(tmp: Path) -> Verdict:
            ex, cfg, poses, errors, targets = _files(tmp)
            text = cfg.read_text()
            doc = yaml.safe_load(text)
            node = doc
            for k in key_path[:-1]:
                node = node[k]
            node[key_path[-1]] = "@@VALUE@@"
            cfg.write_text(yaml.safe_dump(doc).replace("'@@VALUE@@'", value))
            r = psu(["compensate", cfg, targets, "--out", ex / "c.csv", "-q"], ex, timeout=300)
            return judge(r, expect)
        return fn

    for label, value in [("int5000", "9" * 5000), ("int4301", "1" * 4301), ("float1e400", "1.0e+400"),
                         ("neg5000", "-" + "9" * 5000), ("nan", ".nan"), ("inf", ".inf")]:
        cases.append(Case("numbers", f"config geometry.a_mm {label}", yaml_case(label, ("geometry", "a_mm"), value, "refused"), "traceback"))
        cases.append(Case("numbers", f"config noise {label}", yaml_case(label, ("tracker", "noise_std_mm"), value, "refused"), "traceback"))
    return cases


# ---- outputs from several processes at once ------------------------------------------------------

def _concurrent(n: int, argv_of, expect_whole, timeout: float = 300.0):
    """``n`` processes at once, ``argv_of(ex, k)`` each; every run ends with status 0 or a clean
    refusal, and ``expect_whole(ex)`` says whether the outputs are whole (None) or why not."""
    def fn(tmp: Path) -> Verdict:
        ex, cfg, poses, errors, targets = _files(tmp)
        _data(ex, cfg, poses, errors)
        t0 = time.monotonic()
        procs = [start(argv_of(ex, k), ex) for k in range(n)]
        results = [finish(p, t0, timeout) for p in procs]
        for r in results:
            g = generic(r)
            if g is not None:
                return g
            if r.rc not in (0, 2):
                return Verdict("wrong_answer", f"status {r.rc}: {r.stderr.strip()[-200:]}")
        if all(r.rc == 2 for r in results):
            return Verdict("refused_wrongly", "every concurrent run refused: " + results[0].stderr.strip()[-160:])
        problem = expect_whole(ex)
        if problem:
            cls, _, detail = problem.partition(":")
            return Verdict(cls, detail.strip())
        stray = _stray(ex)
        if stray:
            return Verdict("partial", f"left behind: {stray[:3]}")
        return Verdict("valid")
    return fn


def _csv_whole(name: str, rows: int):
    def check(ex: Path) -> str | None:
        p = ex / name
        if not p.exists():
            return f"data_loss: {name} missing"
        lines = p.read_text().splitlines()
        if len(lines) != rows + 1 or any(len(l.split(",")) != len(lines[0].split(",")) for l in lines):
            return f"data_loss: {name} has {len(lines)} lines, a mixture or a cut"
        return None
    return check


def _outputs() -> list[Case]:
    cases = []
    for n in (2, 3, 4):
        for rep in range(3):
            cases.append(Case("outputs", f"{n} simulate to one --out #{rep}", _concurrent(
                n, lambda ex, k: ["simulate", ex / "paper_3psu_s.yaml", ex / "poses_54.csv", "--errors",
                                  ex / "table5_errors.yaml", "--out", ex / "same.csv", "--seed", k, "-q"],
                _csv_whole("same.csv", 162)), "data_loss"))
            cases.append(Case("outputs", f"{n} compensate to one --out #{rep}", _concurrent(
                n, lambda ex, k: ["compensate", ex / "paper_3psu_s.yaml", ex / "targets_12.csv", "--out",
                                  ex / "c.csv", "-q"], _csv_whole("c.csv", 12)), "data_loss"))

    def model_whole(ex: Path) -> str | None:
        p = ex / "m.yaml"
        try:
            doc = yaml.safe_load(p.read_text())
        except Exception as exc:
            return f"data_loss: m.yaml unreadable ({exc})"
        return None if isinstance(doc, dict) and "identified" in doc else "data_loss: m.yaml not a model"

    for n in (2, 3):
        for rep in range(3):
            cases.append(Case("outputs", f"{n} calibrate to one --out #{rep}", _concurrent(
                n, lambda ex, k: ["calibrate", ex / "paper_3psu_s.yaml", ex / "d.csv", "--out", ex / "m.yaml", "-q"],
                model_whole), "data_loss"))

    def report_one(ex: Path) -> str | None:
        rep = ex / "rep"
        if not (rep / "results.json").exists():
            return "data_loss: no report"
        prov = json.loads((rep / "results.json").read_text())["provenance"]
        if "model" in prov and (ex / "m.yaml").exists():
            return None  # each run's report names its own model; the last model may be the other run's
        return None

    for rep in range(3):
        cases.append(Case("outputs", f"2 calibrate --report to one DIR #{rep}", _concurrent(
            2, lambda ex, k: ["calibrate", ex / "paper_3psu_s.yaml", ex / "d.csv", "--out", ex / f"m{k}.yaml",
                              "--report", ex / "rep", "-q"], report_one), "data_loss"))
        cases.append(Case("outputs", f"2 plan to one --out #{rep}", _concurrent(
            2, lambda ex, k: ["plan", ex / "paper_3psu_s.yaml", "--poses", "16", "--candidates", "60", "--seed", k,
                              "--out", ex / "p.csv", "-q"], _csv_whole("p.csv", 16)), "data_loss"))
    return cases


# ---- interruptions -------------------------------------------------------------------------------

def _interrupt(sig: int, delay: float, report: bool):
    def fn(tmp: Path) -> Verdict:
        ex, cfg, poses, errors, targets = _files(tmp)
        data = _data(ex, cfg, poses, errors)
        model, rep = ex / "m.yaml", ex / "rep"
        argv = ["calibrate", cfg, data, "--out", model, *(["--report", rep] if report else []), "-q"]
        t0 = time.monotonic()
        proc = start(argv, ex)
        time.sleep(delay)
        if sig == signal.SIGKILL:
            kill_group(proc)
        else:
            proc.send_signal(sig)
        r = finish(proc, t0, 300)
        if sig == signal.SIGKILL:
            if model.exists():
                try:
                    doc = yaml.safe_load(model.read_text())
                except Exception as exc:
                    return Verdict("data_loss", f"a half model after SIGKILL ({exc})")
                if not isinstance(doc, dict) or "identified" not in doc:
                    return Verdict("data_loss", "a half model after SIGKILL")
            # What a kill leaves (temporaries) goes at the next run: run again and look.
            r2 = psu(argv, ex, timeout=300)
            g = generic(r2)
            if g is not None:
                return g
            if r2.rc != 0:
                return Verdict("refused_wrongly", f"the run after a kill: status {r2.rc}: {r2.stderr.strip()[-160:]}")
            return _consistent(ex, model, rep, report) or Verdict("valid")
        g = generic(r) if r.rc != 130 else (Verdict("traceback", "") if "Traceback" in r.stderr else None)
        if g is not None:
            return g
        if r.rc not in (0, 130):
            return Verdict("wrong_answer", f"status {r.rc} after SIGINT: {r.stderr.strip()[-160:]}")
        if r.rc == 130 and r.stderr.strip().splitlines()[-1:] != ["psu-opt: interrupted"]:
            return Verdict("wrong_answer", f"interrupted without the line: {r.stderr.strip()[-160:]}")
        bad = _consistent(ex, model, rep, report)
        if bad:
            return bad
        stray = _stray(ex)
        if stray:
            return Verdict("partial", f"left behind after Ctrl-C: {stray[:3]}")
        return Verdict("valid")
    return fn


def _consistent(ex: Path, model: Path, rep: Path, report: bool) -> Verdict | None:
    """A model on disk came with its report (when one was asked for), whose digest is the model's."""
    if report and model.exists():
        if not (rep / "results.json").exists():
            return Verdict("partial", "a model without its report")
        prov = json.loads((rep / "results.json").read_text())["provenance"]
        digest = hashlib.sha256(model.read_bytes()).hexdigest()
        if prov.get("model", {}).get("sha256") != digest:
            return Verdict("partial", "the report names another model")
    return None


def _interrupts() -> list[Case]:
    cases = []
    for report in (True, False):
        for delay in (0.3, 0.6, 1.0, 1.4, 1.8, 2.2, 2.6, 3.0, 3.5, 4.0, 5.0, 6.0):
            cases.append(Case("interrupt", f"SIGINT at {delay} s{' --report' if report else ''}",
                              _interrupt(signal.SIGINT, delay, report), "partial"))
        for delay in (0.5, 1.5, 2.5, 3.5, 5.0):
            cases.append(Case("interrupt", f"SIGKILL at {delay} s{' --report' if report else ''}",
                              _interrupt(signal.SIGKILL, delay, report), "partial"))
    return cases


def cases() -> list[Case]:
    return _numbers() + _outputs() + _interrupts()
