"""Campaign cases: model files checked as inputs (issue 36 item 6). Area ``model``.

Each case takes a model that ``psu-opt calibrate`` wrote from the example's data (the 3-PSU&S, the
hexapod, and a 3-PSU&S model of two tracker stations), tampers with it (the covariance, the
parameter lists, the values and their sigma and units, the stations, the schema fields, the YAML
itself, the file cut short at many points) and runs a command that takes a model (predict,
compensate --predicted-error, export, validate, plan --from-model). A tampered model must be
refused in one line; a neighbour that a careful user would take as the same model (the identified
mapping sorted by a YAML tool, numerical noise in the covariance) must run, and then give the
untampered model's outputs; a run that takes a tampered model and answers otherwise is a
``wrong_answer``.

The untouched models and their outputs are made once per campaign process (:func:`base`).
"""

from __future__ import annotations

import atexit
import copy
import csv
import io
import shutil
import tempfile
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import yaml

from benchmarks.hostile.framework import STATION_B, Case, Result, Verdict, judge, psu

AREA = "model"
FILES = {"psu_s": ("paper_3psu_s.yaml", "poses_54.csv", "table5_errors.yaml", "targets_12.csv"),
         "gough_stewart": ("hexapod.yaml", "hexapod_poses_60.csv", "hexapod_errors.yaml", "hexapod_targets_12.csv")}


# ---- the untouched models, made once -----------------------------------------------------------

@dataclass
class Base:
    """One mechanism's example, its data, the model calibrate wrote and that model's outputs."""

    folder: Path
    config: Path
    #: The actuator values of the data's poses (what predict takes).
    joints: Path
    targets: Path
    data: Path
    validation: Path
    model: Path
    predict: bytes
    compensate: bytes
    #: The two-station model and its stations' readings (3-PSU&S only).
    stations: Path | None = None
    station_data: tuple[Path, Path] | None = None


_LOCK = threading.Lock()
_BASES: dict[str, Base | Exception] = {}


def _run(args, cwd: Path) -> Result:
    r = psu(args, cwd, timeout=600)
    if r.rc != 0:
        raise RuntimeError(f"psu-opt {' '.join(map(str, args[:2]))} failed: {r.stderr.strip()[-300:]}")
    return r


def base(mech: str) -> Base:
    with _LOCK:
        if mech not in _BASES:
            try:
                _BASES[mech] = _build(mech)
            except Exception as exc:  # every case of this mechanism fails with it, none builds again
                _BASES[mech] = exc
        if isinstance(_BASES[mech], Exception):
            raise _BASES[mech]
        return _BASES[mech]


def _joints(data: Path, to: Path) -> Path:
    """The actuator values of each pose of the readings ``data`` (the joints predict takes)."""
    rows = list(csv.reader(io.StringIO(data.read_text())))
    cols = [k for k, c in enumerate(rows[0]) if c.startswith("d") and c.endswith("_mm")]
    seen, out = set(), [",".join(rows[0][k] for k in cols)]
    for row in rows[1:]:
        if row[0] not in seen:
            seen.add(row[0])
            out.append(",".join(row[k] for k in cols))
    to.write_text("\n".join(out) + "\n")
    return to


def _build(mech: str) -> Base:
    root = Path(tempfile.mkdtemp(prefix=f"psu_opt_hostile_model_{mech}_"))
    atexit.register(shutil.rmtree, root, True)
    ex = root / "ex"
    _run(["example", ex, "--mechanism", mech, "-q"], root)
    cfg, poses, errors, targets = (ex / n for n in FILES[mech])
    for name, seed in (("d.csv", 1), ("v.csv", 5)):
        _run(["simulate", cfg, poses, "--errors", errors, "--out", ex / name, "--seed", seed, "-q"], ex)
    _run(["calibrate", cfg, ex / "d.csv", "--out", ex / "model.yaml", "-q"], ex)
    joints = _joints(ex / "d.csv", ex / "joints.csv")
    _run(["predict", ex / "model.yaml", joints, "--out", ex / "p.csv", "-q"], ex)
    _run(["compensate", ex / "model.yaml", targets, "--predicted-error", "--out", ex / "c.csv", "-q"], ex)
    out = Base(ex, cfg, joints, targets, ex / "d.csv", ex / "v.csv", ex / "model.yaml", (ex / "p.csv").read_bytes(),
               (ex / "c.csv").read_bytes())
    if mech == "psu_s":
        doc = yaml.safe_load(cfg.read_text())
        doc["tracker"]["stations"] = {"B": STATION_B}
        two = ex / "two.yaml"
        two.write_text(yaml.safe_dump(doc, sort_keys=False))
        _run(["simulate", two, poses, "--errors", errors, "--out", ex / "A.csv", "--seed", 3, "-q"], ex)
        _run(["simulate", two, poses, "--errors", errors, "--out", ex / "B.csv", "--seed", 2, "--station", "B", "-q"],
             ex)
        _run(["calibrate", two, ex / "A.csv", ex / "B.csv", "--out", ex / "stations.yaml", "-q"], ex)
        out.stations, out.station_data = ex / "stations.yaml", (ex / "A.csv", ex / "B.csv")
    return out


_PARSED: dict[Path, dict] = {}


def parsed(path: Path) -> dict:
    """The model file at ``path`` parsed (a fresh copy each time)."""
    with _LOCK:
        if path not in _PARSED:
            _PARSED[path] = yaml.load(path.read_text(), Loader=yaml.CSafeLoader)
        return copy.deepcopy(_PARSED[path])


def dump(data: dict) -> str:
    return yaml.dump(data, Dumper=yaml.CSafeDumper, sort_keys=False)


# ---- running a command on a model --------------------------------------------------------------

def _same(got: bytes, want: bytes, rtol: float) -> bool:
    """The same CSV: every cell the same text, but a ``predicted_*`` column's to ``rtol`` (a
    predicted error, from a covariance that rounding moves)."""
    if got == want:
        return True
    a, b = (list(csv.reader(io.StringIO(t.decode(errors="replace")))) for t in (got, want))
    if len(a) != len(b) or not a or a[0] != b[0]:
        return False
    loose = [c.startswith("predicted_") for c in a[0]]
    for x, y in zip(a[1:], b[1:]):
        if len(x) != len(y):
            return False
        for cx, cy, lo in zip(x, y, loose):
            if cx != cy and not (lo and abs(float(cx) - float(cy)) <= rtol * abs(float(cy))):
                return False
    return True


def run_model(tmp: Path, b: Base, model: Path, command: str, expect: str, compare: bool = True) -> Verdict:
    """``command`` on ``model``, judged as ``expect``; where it runs and ``compare``, its output
    must be the untampered model's (byte for byte, but compensate's predicted error to 1e-4)."""
    out = tmp / "out"
    if command == "predict":
        argv, want, rtol = ["predict", model, b.joints, "--out", out], b.predict, 0.0
    elif command == "compensate":
        argv, want, rtol = ["compensate", model, b.targets, "--predicted-error", "--out", out], b.compensate, 1e-4
    elif command == "export":
        argv, want = ["export", model, "--out", out], None
    elif command == "validate":
        argv, want = ["validate", model, b.validation], None
        out = tmp / "nothing"
    elif command == "validate_stations":
        argv, want = ["validate", model, *b.station_data], None
        out = tmp / "nothing"
    elif command == "plan":
        argv, want = ["plan", "--from-model", model, "--poses", "60", "--candidates", "200", "--out", out], None
    else:
        raise ValueError(command)
    r = psu([*argv, "-q"], tmp, timeout=300)

    def check() -> str | None:
        if r.rc == 2 and out.exists():
            return "partial: refused, but an output was written"
        if r.rc == 0 and compare and want is not None:
            if not out.exists():
                return "wrong_answer: status 0 and no output"
            if not _same(out.read_bytes(), want, rtol):
                return f"wrong_answer: the model was taken and its {command} output differs from the untampered model's"
        return None

    return judge(r, expect, check)


def _edit_case(mech: str, name: str, change: Callable[[dict], None], command: str, expect: str = "refused",
               compare: bool = True, which: str = "model") -> Case:
    def fn(tmp: Path) -> Verdict:
        b = base(mech)
        data = parsed(getattr(b, which))
        change(data)
        model = tmp / "m.yaml"
        model.write_text(dump(data))
        return run_model(tmp, b, model, command, expect, compare and which == "model")

    probe = "refused_wrongly" if expect == "valid" else "wrong_answer"
    return Case(AREA, f"{mech} {name} ({command})", fn, probe)


def _text_case(mech: str, name: str, edit: Callable[[str], str | bytes], command: str, expect: str = "refused",
               which: str = "model") -> Case:
    def fn(tmp: Path) -> Verdict:
        b = base(mech)
        text = edit(getattr(b, which).read_text())
        model = tmp / "m.yaml"
        if isinstance(text, bytes):
            model.write_bytes(text)
        else:
            model.write_text(text)
        return run_model(tmp, b, model, command, expect)

    return Case(AREA, f"{mech} {name} ({command})", fn, "refused_wrongly" if expect == "valid" else "wrong_answer")


# ---- tampering: the covariance -----------------------------------------------------------------

def _cov(data) -> np.ndarray:
    return np.array(data["predicted_accuracy"]["covariance"], dtype=float)


def _set_cov(data, C) -> None:
    data["predicted_accuracy"]["covariance"] = np.asarray(C).tolist()


def _cov_change(f: Callable[[np.ndarray], np.ndarray]) -> Callable[[dict], None]:
    return lambda data: _set_cov(data, f(_cov(data)))


def _correlated(C):
    C = C.copy()
    C[0, 1] = C[1, 0] = 3 * np.sqrt(C[0, 0] * C[1, 1])
    return C


def _negative_eigen(C):
    """An eigenvalue of -10 % of the largest, the diagonal kept (the rest moved off it)."""
    w, V = np.linalg.eigh(C)
    w[0] = -0.1 * w[-1]
    D = V @ np.diag(w) @ V.T
    D[np.diag_indices_from(D)] = np.diag(C)
    return D


def _sign_flipped(C):
    """Every off-diagonal entry's sign flipped: the same variances, another (not PSD) matrix."""
    D = -C
    D[np.diag_indices_from(D)] = np.diag(C)
    return D


def _asymmetric(C):
    C = C.copy()
    C[2, 0] = -C[0, 2] + 0.5 * np.sqrt(C[0, 0] * C[2, 2])
    return C


def _triangular(C):
    return np.triu(C)


def _noise(C):
    """Rounding noise: every entry moved by up to 1e-9 of itself, the two halves apart (seeded)."""
    rng = np.random.default_rng(36)
    return C * (1 + 1e-9 * rng.uniform(-1, 1, C.shape))


def _permuted_consistently(data):
    """Names and matrix permuted together (a correct covariance in another order)."""
    names = data["predicted_accuracy"]["parameters"]
    C = _cov(data)
    p = np.arange(len(names))[::-1]
    data["predicted_accuracy"]["parameters"] = [names[k] for k in p]
    _set_cov(data, C[np.ix_(p, p)])


def _row_dropped(data):
    data["predicted_accuracy"]["covariance"] = data["predicted_accuracy"]["covariance"][:-1]


def _row_short(data):
    data["predicted_accuracy"]["covariance"][3] = data["predicted_accuracy"]["covariance"][3][:-1]


def _cell(value):
    def change(data):
        data["predicted_accuracy"]["covariance"][1][2] = value
    return change


def _diag_cell(value):
    def change(data):
        data["predicted_accuracy"]["covariance"][1][1] = value
    return change


def _acc(key, value):
    def change(data):
        if value is _DELETE:
            del data["predicted_accuracy"][key]
        else:
            data["predicted_accuracy"][key] = value
    return change


_DELETE = object()


def _cov_names(f):
    def change(data):
        f(data["predicted_accuracy"]["parameters"])
    return change


def _swap01(seq):
    seq[0], seq[1] = seq[1], seq[0]


def _dup1(seq):
    seq[1] = seq[0]


def _covariance_cases(mech: str) -> list[Case]:
    e = lambda name, change, command="compensate", expect="refused", compare=True: _edit_case(
        mech, f"covariance {name}", change, command, expect, compare)
    return [
        e("correlation beyond 1", _cov_change(_correlated)),
        e("correlation beyond 1", _cov_change(_correlated), "validate"),
        e("a negative eigenvalue, diagonal kept", _cov_change(_negative_eigen)),
        e("off-diagonal signs flipped", _cov_change(_sign_flipped)),
        e("asymmetric entry", _cov_change(_asymmetric)),
        e("asymmetric entry", _cov_change(_asymmetric), "export"),
        e("upper triangle only", _cov_change(_triangular)),
        e("all zero", _cov_change(np.zeros_like)),
        e("scaled by 4", _cov_change(lambda C: 4 * C)),
        e("a negative variance", _diag_cell(-1e-4)),
        e("a variance of zero", _diag_cell(0.0)),
        e("NaN entry", _cell(float("nan"))),
        e("inf entry", _cell(float("inf"))),
        e("text entry", _cell("0.1")),
        e("bool entry", _cell(True)),
        e("null entry", _cell(None)),
        e("1e308 entry", _cell(1e308)),
        e("a row dropped", _row_dropped),
        e("a row short", _row_short),
        e("a mapping", _acc("covariance", {"a": 1})),
        e("a string", _acc("covariance", "[[1, 0], [0, 1]]")),
        e("missing", _acc("covariance", _DELETE)),
        e("names missing", _acc("parameters", _DELETE)),
        e("names reordered", _cov_names(_swap01)),
        e("names duplicated", _cov_names(_dup1)),
        e("a name dropped", _cov_names(lambda s: s.pop())),
        e("an unknown name added", _cov_names(lambda s: s.append("no_such_error"))),
        e("names and matrix permuted together", _permuted_consistently, expect="either"),
        e("rounding noise (1e-9 of each entry)", _cov_change(_noise), expect="valid"),
        e("predicted_accuracy removed", lambda d: d.pop("predicted_accuracy"), "predict", expect="valid"),
        e("predicted_accuracy removed", lambda d: d.pop("predicted_accuracy"), "compensate"),
        e("predicted_accuracy a list", lambda d: d.__setitem__("predicted_accuracy", [1, 2]), "predict"),
    ]


# ---- tampering: the identified set -------------------------------------------------------------

def _params(f):
    def change(data):
        f(data["parameters"])
    return change


def _identified_sorted(data):
    data["identified"] = dict(sorted(data["identified"].items()))


def _identified_drop(k):
    def change(data):
        data["identified"].pop(list(data["identified"])[k])
    return change


def _identified_add_fixed(data):
    name = next(iter(data["fixed"]))
    first = next(iter(data["identified"].values()))
    data["identified"][name] = {"value": 0.0, "std": first["std"], "unit": first["unit"]}


def _identified_rename(data):
    items = list(data["identified"].items())
    fixed = next(iter(data["fixed"]))
    items[0] = (fixed, items[0][1])
    data["identified"] = dict(items)


def _fixed_drop(data):
    data["fixed"].pop(next(iter(data["fixed"])))


def _fixed_add_identified(data):
    data["fixed"][next(iter(data["identified"]))] = "fixed at 0"


def _swap_identified_parameters(data):
    """Two identified errors swapped in the record's parameters (the list that orders the covariance)."""
    p = data["parameters"]
    i, j = [k for k, n in enumerate(p) if n in data["identified"]][:2]
    p[i], p[j] = p[j], p[i]


def _swap_fixed_parameters(data):
    p = data["parameters"]
    i, j = [k for k, n in enumerate(p) if n in data["fixed"]][:2]
    p[i], p[j] = p[j], p[i]


def _parameter_cases(mech: str) -> list[Case]:
    e = lambda name, change, command="predict", expect="refused": _edit_case(mech, f"parameters {name}", change,
                                                                             command, expect)
    return [
        e("reordered", _swap_identified_parameters),
        e("reordered", _swap_identified_parameters, "compensate"),
        e("two fixed errors reordered (they order nothing)", _swap_fixed_parameters, expect="valid"),
        e("duplicated", _params(_dup1)),
        e("one listed twice more", _params(lambda s: s.append(s[2]))),
        e("an identified one dropped", _params(lambda s: s.remove(next(iter(s))))),
        e("an unknown name added", _params(lambda s: s.append("no_such_error"))),
        e("another station's entry added", _params(lambda s: s.append("reg_x@Z"))),
        e("a number among them", _params(lambda s: s.append(7))),
        e("a string", lambda d: d.__setitem__("parameters", "full")),
        e("identified: an entry dropped", _identified_drop(-1)),
        e("identified: an entry dropped", _identified_drop(0), "export"),
        e("identified: a fixed error added", _identified_add_fixed),
        e("identified: an entry renamed to a fixed error", _identified_rename),
        e("identified: an unknown name", lambda d: d["identified"].__setitem__("no_such", {"value": 0.0})),
        e("fixed: an entry dropped", _fixed_drop),
        e("fixed: an identified error added", _fixed_add_identified),
        e("fixed: an unknown name", lambda d: d["fixed"].__setitem__("no_such", "x")),
        e("identified sorted by a YAML tool", _identified_sorted, expect="valid"),
        e("identified sorted by a YAML tool", _identified_sorted, "compensate", expect="valid"),
    ]


# ---- tampering: values, sigma, units -----------------------------------------------------------

def _first(data) -> tuple[str, dict]:
    return next(iter(data["identified"].items()))


def _value(f):
    def change(data):
        name, entry = _first(data)
        entry["value"] = f(entry["value"], data, name)
    return change


def _entry(key, value):
    def change(data):
        name, entry = _first(data)
        if value is _DELETE:
            del entry[key]
        else:
            entry[key] = value
    return change


def _entry_text(key: str, text: str):
    """identified's first entry's ``key`` written as the YAML text ``text``."""
    def edit(source: str) -> str:
        data = yaml.load(source, Loader=yaml.CSafeLoader)
        name, entry = _first(data)
        entry[key] = "@@SENTINEL@@"
        return dump(data).replace("'@@SENTINEL@@'", text)
    return edit


def _config_bound(value):
    def change(data):
        data["config"].setdefault("identification", {})["bound_multiple"] = value
    return change


def _far_value_with_room(data):
    _config_bound(10000.0)(data)
    name, entry = _first(data)
    entry["value"] = 1000 * abs(entry["std"]) + 10.0


def _far_value_no_solver_bound(data):
    data["solver"].pop("bound_multiple")
    name, entry = _first(data)
    entry["value"] = 1000 * abs(entry["std"]) + 10.0


def _std_scaled(factor):
    def change(data):
        name, entry = _first(data)
        entry["std"] *= factor
    return change


def _unit(value):
    return _entry("unit", value)


def _value_cases(mech: str) -> list[Case]:
    e = lambda name, change, command="predict", expect="refused", compare=True: _edit_case(
        mech, f"value {name}", change, command, expect, compare)
    t = lambda name, key, text, command="predict": _text_case(mech, f"{key} as {name}", _entry_text(key, text), command)
    cases = [
        e("far beyond the bounds", lambda d: _first(d)[1].__setitem__("value", 1e3 * abs(_first(d)[1]["std"]) + 50.0)),
        e("beyond the bounds, the config's bound raised", _far_value_with_room),
        e("beyond the bounds, solver.bound_multiple removed", _far_value_no_solver_bound),
        e("the config's bound_multiple changed", _config_bound(80.0)),
        e("edited within the bounds (a hand-tuned model)", _value(lambda v, d, n: v * 0.5), expect="valid",
          compare=False),
        e("std scaled by 2 (not its covariance's)", _std_scaled(2.0), "compensate"),
        e("std within 1e-8 of its covariance's", _std_scaled(1 + 1e-8), "compensate", expect="valid"),
        e("std removed", _entry("std", _DELETE)),
        e("unit removed", _entry("unit", _DELETE)),
        e("unit m for mm or rad for deg", lambda d: _unit("rad" if _first(d)[1]["unit"] == "deg" else "m")(d)),
        e("unit of the other kind", lambda d: _unit("mm" if _first(d)[1]["unit"] == "deg" else "deg")(d)),
        e("unit upper case", lambda d: _unit(_first(d)[1]["unit"].upper())(d)),
        e("unit null", _unit(None)),
        e("entry a number", lambda d: d["identified"].__setitem__(_first(d)[0], 0.1)),
        e("entry without value", lambda d: _first(d)[1].pop("value")),
    ]
    for label, text in [("NaN", ".nan"), ("inf", ".inf"), ("-inf", "-.inf"), ("text", "'0.1'"), ("bool", "true"),
                        ("null", "null"), ("1e400", "1.0e+400"), ("1e308", "1.0e+308"), ("5000 digits", "9" * 5000),
                        ("a list", "[0.1]")]:
        cases.append(t(label, "value", text))
    for label, text in [("negative", "-0.01"), ("NaN", ".nan"), ("inf", ".inf"), ("-inf", "-.inf"), ("text", "'0.1'"),
                        ("1e308", "1.0e+308"), ("5000 digits", "9" * 5000)]:
        cases.append(t(label, "std", text, "export"))
    return cases


# ---- tampering: stations -----------------------------------------------------------------------

def _moved(data):
    data["stations"]["B"]["translation_mm"][0] += 5.0


def _turned(data):
    c, s = np.cos(np.radians(1.0)), np.sin(np.radians(1.0))
    R = np.array(data["stations"]["B"]["rotation"]) @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    data["stations"]["B"]["rotation"] = R.tolist()


def _sheared(data):
    data["stations"]["B"]["rotation"][0][1] += 0.01


def _renamed(data):
    data["stations"] = {"C": data["stations"]["B"]}


def _station_cases() -> list[Case]:
    e = lambda name, change, command="validate_stations", expect="refused": _edit_case(
        "psu_s", f"stations {name}", change, command, expect, which="stations")
    return [
        e("untouched", lambda d: None, expect="valid"),
        e("untouched", lambda d: None, "predict", expect="either"),
        e("B moved 5 mm", _moved),
        e("B turned 1 deg", _turned),
        e("B's rotation sheared", _sheared),
        e("B renamed C", _renamed),
        e("another station C", lambda d: d["stations"].__setitem__("C", d["stations"]["B"])),
        e("stations removed", lambda d: d.pop("stations")),
        e("base_station removed", lambda d: d.pop("base_station")),
        e("base_station renamed", lambda d: d.__setitem__("base_station", "Z")),
        e("base_station is B", lambda d: d.__setitem__("base_station", "B")),
        e("station_fit removed", lambda d: d.pop("station_fit")),
        e("station_fit removed and B moved", lambda d: (d.pop("station_fit"), _moved(d))),
        e("B's entries removed from parameters", lambda d: d.__setitem__(
            "parameters", [n for n in d["parameters"] if not n.endswith("@B")])),
        e("stations a list", lambda d: d.__setitem__("stations", [1])),
    ]


# ---- schema fields and the config --------------------------------------------------------------

def _set(key, value):
    def change(data):
        if value is _DELETE:
            data.pop(key, None)
        else:
            data[key] = value
    return change


def _estimate_changed(data):
    data["registration"]["estimate"] = "full" if data["registration"].get("estimate") != "full" else "fixed"


def _tolerance_of_first(factor):
    def change(data):
        name = _first(data)[0]
        tol = data["config"].setdefault("tolerances", {})
        tol[name] = factor
    return change


def _schema_cases(mech: str) -> list[Case]:
    e = lambda name, change, command="predict", expect="refused": _edit_case(mech, f"schema {name}", change,
                                                                             command, expect)
    return [
        e("psu_opt_model 3", _set("psu_opt_model", 3)),
        e("psu_opt_model 0", _set("psu_opt_model", 0)),
        e("psu_opt_model text '2'", _set("psu_opt_model", "2")),
        e("psu_opt_model true", _set("psu_opt_model", True)),
        e("psu_opt_model null", _set("psu_opt_model", None)),
        e("psu_opt_model removed", _set("psu_opt_model", _DELETE)),
        e("psu_opt_model 10^400", _set("psu_opt_model", 10 ** 400)),
        e("an unknown key", _set("notes", "tweaked")),
        e("config removed", _set("config", _DELETE)),
        e("config a list", _set("config", [1, 2])),
        e("identified removed", _set("identified", _DELETE)),
        e("identified a list", _set("identified", [1, 2])),
        e("registration rotation not a rotation", lambda d: d["registration"]["rotation"][0].__setitem__(0, 2.0)),
        e("registration estimate not the config's", _estimate_changed),
        e("registration translation text", lambda d: d["registration"].__setitem__("translation_mm", "x")),
        e("a tolerance that puts a value beyond the bounds", _tolerance_of_first(1e-9)),
        e("solver.bound_multiple 1e400", lambda d: d["solver"].__setitem__("bound_multiple", float("inf"))),
    ]


# ---- the YAML itself ---------------------------------------------------------------------------

def _bomb(source: str) -> str:
    lines = ["a0: &a0 [x, x, x, x, x, x, x, x, x, x]"]
    lines += [f"a{k}: &a{k} [" + ", ".join([f"*a{k - 1}"] * 10) + "]" for k in range(1, 9)]
    return source + "\n".join(lines) + "\n"


def _recursive(source: str) -> str:
    return source.replace("method:", "loop: &l [*l]\nmethod:", 1)


def _row_aliased(source: str) -> str:
    data = yaml.load(source, Loader=yaml.CSafeLoader)
    rows = data["predicted_accuracy"]["covariance"]
    rows[1] = rows[0]  # the dumper writes an anchor and an alias: row 1 is row 0
    return yaml.dump(data, Dumper=yaml.CSafeDumper, sort_keys=False)


def _entry_aliased(source: str) -> str:
    data = yaml.load(source, Loader=yaml.CSafeLoader)
    names = list(data["identified"])
    data["identified"][names[1]] = data["identified"][names[0]]
    return yaml.dump(data, Dumper=yaml.CSafeDumper, sort_keys=False)


def _duplicate_key(source: str) -> str:
    lines = source.splitlines(keepends=True)
    k = next(i for i, line in enumerate(lines) if line.startswith("identified:"))
    return "".join(lines[:k + 5] + lines[k + 1:k + 5] + lines[k + 5:])


def _yaml_cases(mech: str) -> list[Case]:
    t = lambda name, edit, command="predict", expect="refused": _text_case(mech, f"yaml {name}", edit, command, expect)
    return [
        t("alias bomb appended", _bomb),
        t("recursive alias", _recursive),
        t("a covariance row aliased to another", _row_aliased, "compensate"),
        t("an identified entry aliased to another", _entry_aliased),
        t("a duplicated identified entry", _duplicate_key),
        t("nested 200 deep", lambda s: s + "deep: " + "[" * 200 + "]" * 200 + "\n"),
        t("3 MB of comment", lambda s: s + ("# " + "x" * 1000 + "\n") * 3000),
        t("a NUL byte", lambda s: s.replace("method:", "method\x00:", 1)),
        t("a python tag", lambda s: s.replace("method: ", "method: !!python/object:os.system ", 1)),
        t("empty", lambda s: ""),
        t("a comment only", lambda s: "# nothing\n"),
        t("binary junk", lambda s: bytes(range(256)) * 40),
        t("a tab in the indentation", lambda s: s.replace("\n  ", "\n\t", 1)),
        t("UTF-8 byte-order mark", lambda s: "\ufeff" + s, expect="either"),
        t("CRLF line endings", lambda s: s.replace("\n", "\r\n"), expect="valid"),
    ]


# ---- truncation --------------------------------------------------------------------------------

def _cut_at(fraction: float):
    return lambda s: s[:int(len(s) * fraction)]


def _cut_at_line(marker: str, after: int = 0, chars: int | None = None):
    """The file cut ``after`` lines past the first line that starts with ``marker`` (and then,
    with ``chars``, that many characters into the next line)."""
    def edit(s: str) -> str:
        lines = s.splitlines(keepends=True)
        k = next(i for i, line in enumerate(lines) if line.startswith(marker)) + after
        return "".join(lines[:k]) + ("" if chars is None else lines[k][:chars])
    return edit


def _identified_end(s: str) -> str:
    lines = s.splitlines(keepends=True)
    k = next(i for i, line in enumerate(lines) if line.startswith("identified:"))
    end = next(i for i in range(k + 1, len(lines)) if not lines[i].startswith(" "))
    return "".join(lines[:end])


def _last_line_cut(chars_from_end: int):
    def edit(s: str) -> str:
        lines = s.rstrip("\n").splitlines(keepends=True)
        return "".join(lines[:-1]) + lines[-1][:max(len(lines[-1]) - chars_from_end, 0)]
    return edit


def _covariance_end_cut(s: str) -> str:
    """Cut inside the covariance's last number (its last variance), six characters short."""
    lines = s.splitlines(keepends=True)
    k = next(i for i, line in enumerate(lines) if line.startswith("  what:")) - 1
    return "".join(lines[:k]) + lines[k][:len(lines[k]) - 6]


def _truncation_cases(mech: str, points: int) -> list[Case]:
    cases = []
    for k in range(1, points):
        f = k / points
        command = "predict" if k % 2 else "compensate"
        cases.append(_text_case(mech, f"cut at {f:.0%} of the file", _cut_at(f), command, "either"))
    if mech == "psu_s":
        for name, edit, command in [
            ("cut after 'identified:'", _cut_at_line("identified:", 1), "predict"),
            ("cut inside identified's first value", _cut_at_line("identified:", 2, 12), "predict"),
            ("cut inside the parameters list", _cut_at_line("parameters:", 10), "predict"),
            ("cut inside config", _cut_at_line("config:", 20), "predict"),
            ("cut at the end of identified", _identified_end, "predict"),
            ("cut at the end of identified", _identified_end, "compensate"),
            ("cut inside the covariance's last variance", _covariance_end_cut, "compensate"),
            ("cut inside the last line", _last_line_cut(5), "compensate"),
        ]:
            cases.append(_text_case(mech, name, edit, command, "either"))
    return cases


# ---- plan --from-model -------------------------------------------------------------------------

def _plan_cases() -> list[Case]:
    return [
        _edit_case("psu_s", "untouched", lambda d: None, "plan", "valid"),
        _edit_case("psu_s", "covariance not positive semi-definite", _cov_change(_negative_eigen), "plan"),
        _edit_case("psu_s", "parameters reordered", _swap_identified_parameters, "plan"),
    ]


def cases() -> list[Case]:
    out = (_covariance_cases("psu_s") + _parameter_cases("psu_s") + _value_cases("psu_s") + _station_cases()
           + _schema_cases("psu_s") + _yaml_cases("psu_s") + _truncation_cases("psu_s", 30) + _plan_cases())
    hexapod = "gough_stewart"
    out += [c for c in _covariance_cases(hexapod) if "entry" not in c.name or "asymmetric" in c.name]
    out += [c for c in _parameter_cases(hexapod) if "identified" in c.name or "reordered" in c.name]
    out += [c for c in _value_cases(hexapod) if "as " not in c.name]
    out += _truncation_cases(hexapod, 10)
    return out
