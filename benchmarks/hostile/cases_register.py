"""Campaign cases: ``register --in-place`` never loses a write, and ``register`` checks its readings
(issue 36, items 4 and 5).

Area ``register``. Each case writes a config (the package's 3-PSU&S or hexapod config with
``tracker.base_points_mm`` added) and base-point readings simulated from a known registration (the
truth: p_base = R p_tracker + t), runs ``psu-opt register`` as a user would, and judges:

- a run that should be taken (``valid``) must write the registration of the truth (its rotation
  and where it puts the base points, within a tolerance of the noise), and leave every other key of
  the config as it was; a wrong one is ``wrong_answer``;
- a run that should be refused must leave the config byte for byte as it was, in one line that
  names a file; an accepted one is ``wrong_answer``;
- runs at once (2 to 4 ``--in-place --station``), other writers, read-only files, links, and
  SIGKILL/SIGINT at random moments: a station or registration written by a run that said it
  succeeded and missing afterwards, a config that is not whole, or a link replaced, is
  ``data_loss``; temporaries or locks that a next run does not clear are ``partial``.
"""

from __future__ import annotations

import os
import signal
import stat
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import yaml

from benchmarks.hostile.framework import REPO, Case, Result, Verdict, finish, generic, judge, kill_group, psu, start

AREA = "register"
SOURCES = {"psu_s": REPO / "psu_opt" / "data" / "paper_3psu_s.yaml",
           "hexapod": REPO / "psu_opt" / "data" / "hexapod.yaml"}
#: The configs' own registration (identity rotation) and noise.
T0 = {"psu_s": np.array([-2400.0, 770.0, -245.0]), "hexapod": np.array([-2400.0, 770.0, 245.0])}
SIGMA = 0.015

ASYM5 = {"B1": [300.0, 0.0, 0.0], "B2": [-150.0, 259.8, 0.0], "B3": [-150.0, -259.8, 0.0],
         "B4": [0.0, 0.0, 120.0], "B5": [200.0, 200.0, 40.0]}
ASYM4 = {k: ASYM5[k] for k in ("B1", "B2", "B3", "B4")}
#: The contract's example: three points in one plane, B2 and B3 mirror images across x.
PLANAR3 = {k: ASYM5[k] for k in ("B1", "B2", "B3")}
SQUARE4 = {"B1": [250.0, 250.0, 0.0], "B2": [-250.0, 250.0, 0.0], "B3": [-250.0, -250.0, 0.0],
           "B4": [250.0, -250.0, 0.0]}
_rng12 = np.random.default_rng(12)
RANDOM12 = {f"P{k:02d}": [round(float(v), 3) for v in row]
            for k, row in enumerate(_rng12.uniform([-400, -400, -20], [400, 400, 160], (12, 3)), 1)}
SETS = {"asym5": ASYM5, "asym4": ASYM4, "planar3": PLANAR3, "square4": SQUARE4, "random12": RANDOM12}

STRAY_SUFFIXES = (".psu_opt_lock", ".psu_opt_rewrite", ".psu_opt.tmp", ".psu_opt_tmp")


# ---- the set-up ----------------------------------------------------------------------------------

def rot(axis, deg: float) -> np.ndarray:
    """The rotation by ``deg`` about ``axis`` (Rodrigues), independent of the package's own."""
    a = np.asarray(axis, float)
    a = a / np.linalg.norm(a)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    th = np.radians(deg)
    return np.eye(3) + np.sin(th) * K + (1 - np.cos(th)) * K @ K


def angle_deg(A: np.ndarray, B: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip((np.trace(A @ B.T) - 1) / 2, -1.0, 1.0))))


@dataclass
class Truth:
    """A registration p_base = R p_tracker + t."""

    R: np.ndarray
    t: np.ndarray


def truth(mech: str = "psu_s", deg: float = 0.0, axis=(0, 0, 1), shift=(0.0, 0.0, 0.0)) -> Truth:
    return Truth(rot(axis, deg), T0[mech] + np.asarray(shift, float))


def config_text(points: dict, mech: str = "psu_s", stations: dict | None = None) -> str:
    text = SOURCES[mech].read_text()
    add = "  base_points_mm:\n" + "".join(f"    {k}: {list(v)}\n" for k, v in points.items())
    if stations:
        add += "  stations:\n" + "".join(
            f"    {k}: {{rotation: {np.round(tr.R, 15).tolist()}, translation_mm: {tr.t.tolist()}}}\n"
            for k, tr in stations.items())
    return text.replace("  noise_std_mm: 0.015", add + "  noise_std_mm: 0.015", 1)


def write_config(folder: Path, points: dict, mech: str = "psu_s", name: str = "cfg.yaml",
                 stations: dict | None = None) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / name
    path.write_text(config_text(points, mech, stations))
    return path


def readings_of(points: dict, tr: Truth, noise: float = 1.0, seed: int = 0) -> np.ndarray:
    """(n, 3) tracker readings of ``points`` under ``tr``, with ``noise`` times SIGMA of noise."""
    base = np.array(list(points.values()), float)
    rng = np.random.default_rng(seed)
    return (base - tr.t) @ tr.R + noise * SIGMA * rng.standard_normal(base.shape)


def write_readings(folder: Path, names, pts: np.ndarray, name: str = "base.csv") -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / name
    path.write_text("point,x_mm,y_mm,z_mm\n" + "".join(f"{n},{x:.6f},{y:.6f},{z:.6f}\n"
                                                     for n, (x, y, z) in zip(names, pts)))
    return path


def register(cfg, readings, cwd: Path, *extra, in_place: bool = True, out=None, timeout: float = 120.0) -> Result:
    where = ["--in-place"] if in_place else ["--out", out]
    return psu(["register", cfg, readings, *where, *extra], cwd, timeout=timeout)


# ---- what a case looks at ------------------------------------------------------------------------

def stray(*folders: Path) -> list[str]:
    out = []
    for folder in folders:
        if folder.is_dir():
            out += [p.name for p in folder.iterdir() if p.name.endswith(STRAY_SUFFIXES)]
    return sorted(out)


def _block(doc: dict, key: str | None):
    tracker = doc.get("tracker") or {}
    return tracker.get("registration") if key is None else (tracker.get("stations") or {}).get(key)


def _without(doc: dict, keys) -> dict:
    """``doc`` without the registration blocks ``keys`` (None: tracker.registration), and with an
    empty ``stations`` dropped, for comparing the rest."""
    doc = yaml.safe_load(yaml.safe_dump(doc))
    tracker = doc.setdefault("tracker", {})
    for key in keys:
        if key is None:
            reg = tracker.get("registration") or {}
            reg.pop("rotation", None)
            reg.pop("translation_mm", None)
        else:
            (tracker.get("stations") or {}).pop(key, None)
    if "stations" in tracker and not tracker["stations"]:
        tracker.pop("stations")
    return doc


def load(path: Path) -> tuple[dict | None, str]:
    try:
        doc = yaml.safe_load(path.read_text())
    except Exception as exc:  # a half-written or garbled file
        return None, f"{type(exc).__name__}: {str(exc)[:80]}"
    if not isinstance(doc, dict) or not isinstance(doc.get("tracker"), dict):
        return None, "not a config"
    return doc, ""


def wrong_registration(doc: dict, key: str | None, points: dict, tr: Truth, tol_deg: float,
                       tol_mm: float) -> str | None:
    """Why the registration block ``key`` of ``doc`` is not ``tr`` (None: it is, within the
    tolerances): its rotation's angle from the truth's, and the largest distance at which it puts
    the base points (read without noise) from where they are."""
    block = _block(doc, key)
    where = "tracker.registration" if key is None else f"tracker.stations.{key}"
    if not isinstance(block, dict) or "rotation" not in block or "translation_mm" not in block:
        return f"{where} missing"
    try:
        Rw = np.array(block["rotation"], float).reshape(3, 3)
        tw = np.array(block["translation_mm"], float).reshape(3)
    except (TypeError, ValueError):
        return f"{where} is not a registration"
    base = np.array(list(points.values()), float)
    seen = (base - tr.t) @ tr.R  # each base point as the tracker sees it, without noise
    off = float(np.max(np.linalg.norm(seen @ Rw.T + tw - base, axis=1)))
    turn = angle_deg(Rw, tr.R)
    if not (turn <= tol_deg and off <= tol_mm):
        return f"{where} is {turn:.3g} deg and {off:.3g} mm from the truth (tolerance {tol_deg:g} deg, {tol_mm:g} mm)"
    return None


def tolerances(noise: float, n_points: int = 5) -> tuple[float, float]:
    """(deg, mm) within which a fit of readings with ``noise`` times SIGMA lies, with margin."""
    s = noise * SIGMA
    return max(0.005, float(np.degrees(8 * s / 250.0))), 8 * s + 0.002


def refused_check(r: Result, cfg: Path, before: bytes, says=(), folders=()) -> Callable[[], str | None]:
    """A refusal: the config byte for byte as it was, the last line a ``psu-opt: error:`` naming a
    file (and ``says``), nothing left behind."""
    def check():
        if r.rc == 0:
            return None  # judge: accepted, a wrong answer
        if cfg.read_bytes() != before:
            return "data_loss: refused, but the config changed"
        lines = r.stderr.strip().splitlines()
        last = lines[-1] if lines else ""
        errors = [line for line in lines if line.startswith("psu-opt: error:")]
        if r.rc == 2 and (len(errors) != 1 or not last.startswith("psu-opt: error: ")):
            return f"wrong_answer: not one error line: {r.stderr.strip()[-200:]}"
        if r.rc == 2 and not any(s in last for s in (cfg.name, "base", ".csv", ".yaml")):
            return f"wrong_answer: the refusal names no file: {last[:160]}"
        missing = [s for s in says if s not in last]
        if r.rc == 2 and missing:
            return f"wrong_answer: the refusal does not say {missing[0]!r}: {last[:200]}"
        left = stray(cfg.parent, *folders)
        if left:
            return f"partial: left behind {left[:3]}"
        return None
    return check


def valid_check(r: Result, cfg: Path, before_text: str, key: str | None, points: dict, tr: Truth,
                tol: tuple[float, float], out: Path | None = None, says=(), folders=()) -> Callable[[], str | None]:
    """A registration taken: written to ``out`` (or the config), right, every other key as it was."""
    def check():
        if r.rc != 0:
            return None  # judge: refused wrongly
        written = out if out is not None else cfg
        doc, why = load(written)
        if doc is None:
            return f"data_loss: {written.name} is not whole after the run ({why})"
        bad = wrong_registration(doc, key, points, tr, *tol)
        if bad:
            return f"wrong_answer: {bad}"
        if _without(doc, [key]) != _without(yaml.safe_load(before_text), [key]):
            return "data_loss: other keys of the config changed"
        if out is not None and cfg.read_text() != before_text:
            return "data_loss: --out changed the input config"
        missing = [s for s in says if s not in r.stderr]
        if missing:
            return f"wrong_answer: no notice saying {missing[0]!r}: {r.stderr.strip()[-200:]}"
        left = stray(written.parent, cfg.parent, *folders)
        if left:
            return f"partial: left behind {left[:3]}"
        return None
    return check


# ---- readings ------------------------------------------------------------------------------------

def _reading_case(points: dict, tr: Truth, expect: str, transform=None, noise: float = 1.0, seed: int = 0,
                  extra=(), says=(), key: str | None = None, tol=None, config_points: dict | None = None,
                  mech: str = "psu_s", stations: dict | None = None):
    """Readings of ``points`` under ``tr`` (``transform``ed: another unit, a swap, a mirror), fed
    to ``register --in-place`` on a config that states ``config_points`` (default ``points``)."""
    def fn(tmp: Path) -> Verdict:
        cfg = write_config(tmp, config_points or points, mech, stations=stations)
        pts = readings_of(points, tr, noise, seed)
        if transform is not None:
            pts = transform(pts)
        readings = write_readings(tmp, list(points), pts)
        before = cfg.read_bytes()
        r = register(cfg, readings, tmp, *extra)
        if expect == "refused":
            return judge(r, "refused", refused_check(r, cfg, before, says))
        return judge(r, "valid", valid_check(r, cfg, before.decode(), key, points, tr,
                                             tol or tolerances(noise, len(points)), says=says))
    return fn


def _scaled(f):
    return lambda p: p * f


def _swapped(i: int, j: int, *more):
    def t(p):
        p = p.copy()
        p[[i, j]] = p[[j, i]]
        for a, b in zip(more[::2], more[1::2]):
            p[[a, b]] = p[[b, a]]
        return p
    return t


def _mirrored(m):
    return lambda p: p * np.asarray(m, float)


def _reflected(normal, through=(0.0, 0.0, 0.0)):
    n = np.asarray(normal, float)
    n = n / np.linalg.norm(n)
    c = np.asarray(through, float)
    return lambda p: p - 2 * np.outer((p - c) @ n, n)


def _one_off(k: int, mm: float, seed: int = 3):
    d = np.random.default_rng(seed).standard_normal(3)
    d = mm * d / np.linalg.norm(d)

    def t(p):
        p = p.copy()
        p[k] += d
        return p
    return t


def _readings_cases() -> list[Case]:
    cases = []
    small = truth(deg=3.0, axis=(0.2, -0.1, 1.0), shift=(12.0, -7.0, 4.0))
    units = [("metres", 1e-3), ("centimetres", 0.1), ("decimetres", 1e-2), ("inches", 1 / 25.4), ("feet", 1 / 304.8),
             ("micrometres", 1e3)]
    for set_name in ("asym5", "planar3"):
        for unit, f in units:
            cases.append(Case(AREA, f"readings in {unit} ({set_name})", _reading_case(
                SETS[set_name], small, "refused", _scaled(f), says=(f"readings in {unit}?", "nothing was written")),
                "wrong_answer"))
    # Swapped names: every point set that is not symmetric shows them in the residuals.
    for set_name, (i, j) in [("asym5", (0, 1)), ("asym5", (0, 3)), ("asym5", (1, 2)), ("asym5", (2, 4)),
                             ("asym5", (3, 4)), ("asym4", (0, 2)), ("asym4", (1, 3)), ("planar3", (0, 1)),
                             ("random12", (2, 9))]:
        names = list(SETS[set_name])
        cases.append(Case(AREA, f"{names[i]} and {names[j]} swapped ({set_name})", _reading_case(
            SETS[set_name], small, "refused", _swapped(i, j), says=("nothing was written",)), "wrong_answer"))
    # Symmetric points: a swap is the truth turned half round, which only the turn shows.
    cases.append(Case(AREA, "B2 and B3 swapped (planar3, symmetric: a half turn)", _reading_case(
        PLANAR3, small, "refused", _swapped(1, 2), says=("add a base point that breaks the symmetry",
                                                        "--allow-large-rotation")), "wrong_answer"))
    cases.append(Case(AREA, "diagonals swapped (square4, symmetric: a half turn)", _reading_case(
        SQUARE4, small, "refused", _swapped(0, 2, 1, 3), says=("more than 90",)), "wrong_answer"))
    cases.append(Case(AREA, "neighbours swapped (square4, a mirror in the plane: a half turn)", _reading_case(
        SQUARE4, small, "refused", _swapped(0, 1, 2, 3), says=("more than 90",)), "wrong_answer"))
    # Mirror images and other reflections.
    for set_name, label, tf in [("asym5", "x mirrored", _mirrored([-1, 1, 1])),
                                ("asym5", "y mirrored", _mirrored([1, -1, 1])),
                                ("asym5", "z mirrored", _mirrored([1, 1, -1])),
                                ("asym5", "inverted (-x, -y, -z)", _mirrored([-1, -1, -1])),
                                ("asym5", "reflected in a tilted plane", _reflected([0.3, -0.5, 0.8], [2400, -770, 245])),
                                ("asym4", "y mirrored", _mirrored([1, -1, 1])),
                                ("random12", "x mirrored", _mirrored([-1, 1, 1]))]:
        cases.append(Case(AREA, f"readings {label} ({set_name})", _reading_case(
            SETS[set_name], small, "refused", tf, says=("mirror image",)), "wrong_answer"))
    for label, tf in [("x mirrored", _mirrored([-1, 1, 1])), ("y mirrored", _mirrored([1, -1, 1]))]:
        cases.append(Case(AREA, f"readings {label} (planar3: a half turn)", _reading_case(
            PLANAR3, small, "refused", tf, says=("more than 90",)), "wrong_answer"))
    # One point off: a notice at 1 mm (one nest surveyed worse: a real set-up), refused at 10 mm.
    for set_name, k in [("asym5", 0), ("asym5", 2), ("asym5", 4), ("random12", 5)]:
        name = list(SETS[set_name])[k]
        cases.append(Case(AREA, f"{name} 1 mm off ({set_name})", _reading_case(
            SETS[set_name], small, "valid", _one_off(k, 1.0), says=(f"without {name} the others fit",),
            tol=(0.3, 1.5)), "refused_wrongly"))
    cases.append(Case(AREA, "B2 1 mm off (asym4)", _reading_case(ASYM4, small, "valid", _one_off(1, 1.0),
                                                                 says=("the others fit",), tol=(0.3, 1.5)),
                      "refused_wrongly"))
    for set_name, k in [("asym5", 0), ("asym5", 3), ("asym4", 1), ("random12", 5)]:
        name = list(SETS[set_name])[k]
        cases.append(Case(AREA, f"{name} 10 mm off ({set_name})", _reading_case(
            SETS[set_name], small, "refused", _one_off(k, 10.0), says=("the others fit",)), "wrong_answer"))
    # Noise beyond the stated: the registration is still good to a fraction of a millimetre.
    for set_name in ("asym5", "planar3", "random12"):
        for f in (1.0, 5.0, 20.0):
            cases.append(Case(AREA, f"noise {f:g}x ({set_name})", _reading_case(
                SETS[set_name], small, "valid", noise=f, seed=int(f)), "refused_wrongly"))
    # Base points surveyed to 0.1 mm: chi2/dof in the tens, a real set-up.
    for set_name, seed in [("asym5", 1), ("asym5", 2), ("random12", 3)]:
        pts = SETS[set_name]
        rng = np.random.default_rng(100 + seed)
        surveyed = {k: (np.array(v) + 0.1 * rng.standard_normal(3)).round(4).tolist() for k, v in pts.items()}
        cases.append(Case(AREA, f"base points surveyed to 0.1 mm ({set_name} #{seed})", _reading_case(
            pts, small, "valid", seed=seed, config_points=surveyed, tol=(0.15, 0.8)), "refused_wrongly"))
    return cases


def _rotation_cases() -> list[Case]:
    cases = []
    for axis_name, axis in [("z", (0, 0, 1)), ("a tilted axis", (1, 1, 1))]:
        for deg in (45.0, 89.0, 91.0, 179.0):
            tr = truth(deg=deg, axis=axis, shift=(30.0, -20.0, 5.0))
            big = deg > 90
            cases.append(Case(AREA, f"turned {deg:g} deg about {axis_name}", _reading_case(
                ASYM5, tr, "refused" if big else "valid", says=("more than 90", "--allow-large-rotation") if big else ()),
                "wrong_answer" if big else "refused_wrongly"))
            if big:
                cases.append(Case(AREA, f"turned {deg:g} deg about {axis_name}, --allow-large-rotation", _reading_case(
                    ASYM5, tr, "valid", extra=("--allow-large-rotation",)), "refused_wrongly"))
    # A tracker really turned half round over symmetric base points: refused, then taken when said.
    for set_name in ("planar3", "square4"):
        tr = truth(deg=180.0, axis=(0, 0, 1), shift=(5.0, 5.0, 0.0))
        cases.append(Case(AREA, f"symmetric points half turned ({set_name})", _reading_case(
            SETS[set_name], tr, "refused", says=("add a base point",)), "wrong_answer"))
        cases.append(Case(AREA, f"symmetric points half turned ({set_name}), --allow-large-rotation", _reading_case(
            SETS[set_name], tr, "valid", extra=("--allow-large-rotation",)), "refused_wrongly"))
    # Stations: the turn is from the station's own registration; a new one has none to be far from.
    s120 = truth(deg=120.0, shift=(500.0, 0.0, 0.0))
    for label, deg, expect in [("new station at 150 deg", 150.0, "valid"), ("station S turned 45 deg further", 165.0, "valid"),
                               ("station S turned 5 deg further", 125.0, "valid"),
                               ("station S turned 100 deg further", 220.0, "refused")]:
        key = "N" if label.startswith("new") else "S"
        tr = truth(deg=deg, shift=(520.0, 10.0, 0.0))
        cases.append(Case(AREA, f"--station: {label}", _reading_case(
            ASYM5, tr, expect, extra=("--station", key), key=key, stations={"S": s120},
            says=("from tracker.stations.S's",) if expect == "refused" else ()),
            "wrong_answer" if expect == "refused" else "refused_wrongly"))
    return cases


# ---- good set-ups --------------------------------------------------------------------------------

def _good_cases() -> list[Case]:
    cases = []
    small = truth(deg=-2.0, axis=(0.1, 0.3, 1.0), shift=(-15.0, 6.0, 2.0))

    def out_case(set_name: str):
        def fn(tmp: Path) -> Verdict:
            pts = SETS[set_name]
            cfg = write_config(tmp, pts)
            readings = write_readings(tmp, list(pts), readings_of(pts, small, seed=4))
            before = cfg.read_text()
            out = tmp / "out" / "cfg2.yaml"
            out.parent.mkdir()
            r = register(cfg, readings, tmp, in_place=False, out=out)
            return judge(r, "valid", valid_check(r, cfg, before, None, pts, small, tolerances(1.0), out=out))
        return fn

    cases.append(Case(AREA, "--out (asym5)", out_case("asym5"), "wrong_answer"))
    cases.append(Case(AREA, "--out (random12)", out_case("random12"), "wrong_answer"))
    for mech in ("psu_s", "hexapod"):
        tr = truth(mech, deg=1.5, axis=(0.0, 1.0, 0.2), shift=(3.0, 2.0, 1.0))
        cases.append(Case(AREA, f"--in-place ({mech})", _reading_case(ASYM5, tr, "valid", mech=mech, seed=5),
                          "wrong_answer"))
        cases.append(Case(AREA, f"--in-place, readings in metres ({mech})", _reading_case(
            ASYM5, tr, "refused", _scaled(1e-3), mech=mech, says=("readings in metres?",)), "wrong_answer"))
    cases.append(Case(AREA, "--in-place --station B (new, asym5)", _reading_case(
        ASYM5, truth(deg=30.0, shift=(800.0, 100.0, 0.0)), "valid", extra=("--station", "B"), key="B"),
        "wrong_answer"))

    def crlf(tmp: Path) -> Verdict:
        cfg = write_config(tmp, ASYM5)
        cfg.write_bytes(b"\xef\xbb\xbf" + cfg.read_bytes().replace(b"\n", b"\r\n"))
        readings = write_readings(tmp, list(ASYM5), readings_of(ASYM5, small, seed=6))
        before = cfg.read_bytes().decode("utf-8-sig")
        r = register(cfg, readings, tmp)

        def check():
            raw = cfg.read_bytes()
            if r.rc == 0 and (not raw.startswith(b"\xef\xbb\xbf") or raw.count(b"\r\n") != raw.count(b"\n")):
                return "data_loss: the byte-order mark or the CRLF line endings were not kept"
            return valid_check(r, cfg, before, None, ASYM5, small, tolerances(1.0))()
        return judge(r, "valid", check)

    cases.append(Case(AREA, "--in-place keeps CRLF and a byte-order mark", crlf, "data_loss"))
    return cases


# ---- files: modes, folders, links ----------------------------------------------------------------

SMALL = truth(deg=2.0, axis=(0.0, 0.2, 1.0), shift=(4.0, -3.0, 1.0))


def _file_case(prepare: Callable[[Path], tuple[Path, Path, list[Path]]], expect: str, says=(),
               keep_mode: bool = True, after: Callable[[Path], str | None] | None = None):
    """``prepare(tmp)`` makes the files and returns (the CONFIG argument, the real file, folders to
    restore writable afterwards); register --in-place runs on them."""
    def fn(tmp: Path) -> Verdict:
        shown, real, restore = prepare(tmp)
        try:
            readings = write_readings(tmp / "r", list(ASYM5), readings_of(ASYM5, SMALL, seed=7))
            before = real.read_bytes() if real.exists() else b""
            st = os.stat(real) if real.exists() else None
            links = {p: os.readlink(p) for p in tmp.rglob("*") if p.is_symlink()}
            r = register(shown, readings, tmp, timeout=60)

            def check():
                for p, to in links.items():
                    if not p.is_symlink() or os.readlink(p) != to:
                        return f"data_loss: the link {p.name} was replaced"
                if st is not None:
                    now = os.stat(real)
                    if keep_mode and stat.S_IMODE(now.st_mode) != stat.S_IMODE(st.st_mode):
                        return f"data_loss: mode {stat.S_IMODE(st.st_mode):04o} became {stat.S_IMODE(now.st_mode):04o}"
                    if r.rc == 0 and (now.st_uid, now.st_gid) != (st.st_uid, st.st_gid):
                        return f"data_loss: owner {st.st_uid}:{st.st_gid} became {now.st_uid}:{now.st_gid}"
                if after is not None:
                    problem = after(tmp)
                    if problem:
                        return problem
                if expect == "refused":
                    return refused_check(r, real, before, says, folders=[p.parent for p in links])()
                return valid_check(r, real, before.decode(), None, ASYM5, SMALL, tolerances(1.0),
                                   folders=[p.parent for p in links])()

            return judge(r, expect, check)
        finally:
            for folder in restore:
                os.chmod(folder, 0o755)
    return fn


def _plain(mode: int | None = None, folder_mode: int | None = None, owner: tuple[int, int] | None = None):
    def prepare(tmp: Path):
        folder = tmp / "c"
        cfg = write_config(folder, ASYM5)
        if owner is not None:
            try:
                os.chown(cfg, *owner)
            except PermissionError:  # not root: the user's own file
                pass
        if mode is not None:
            os.chmod(cfg, mode)
        if folder_mode is not None:
            os.chmod(folder, folder_mode)
        return cfg, cfg, [folder] if folder_mode is not None else []
    return prepare


def _hard(n_links: int):
    def prepare(tmp: Path):
        cfg = write_config(tmp / "c", ASYM5)
        for k in range(1, n_links):
            os.link(cfg, tmp / "c" / f"copy{k}.yaml")
        return cfg, cfg, []
    return prepare


def _linked(kind: str):
    """A config reached through links of ``kind``; the real file (or where it would be)."""
    def prepare(tmp: Path):
        real_dir = tmp / "lab" / "configs"
        work = tmp / "work"
        work.mkdir(parents=True)
        restore = []
        if kind in ("absolute", "relative", "chain3", "relative chain", "folder link", "target folder read-only",
                    "target 0444", "target hard-linked"):
            real = write_config(real_dir, ASYM5)
        else:
            real = real_dir / "cfg.yaml"
        link = work / "cfg.yaml"
        if kind == "absolute":
            link.symlink_to(real)
        elif kind == "relative":
            link.symlink_to(os.path.relpath(real, work))
        elif kind == "chain3":
            (tmp / "a.yaml").symlink_to(real)
            (tmp / "b.yaml").symlink_to(tmp / "a.yaml")
            link.symlink_to(tmp / "b.yaml")
        elif kind == "relative chain":
            (real_dir / "current.yaml").symlink_to("cfg.yaml")
            link.symlink_to(os.path.relpath(real_dir / "current.yaml", work))
        elif kind == "folder link":
            (work / "configs").symlink_to(real_dir)
            link = work / "configs" / "cfg.yaml"
        elif kind == "dangling":
            real_dir.mkdir(parents=True)
            link.symlink_to(real)
        elif kind == "dangling into a missing folder":
            link.symlink_to(real)
        elif kind == "loop":
            (work / "a.yaml").symlink_to(work / "b.yaml")
            (work / "b.yaml").symlink_to(work / "a.yaml")
            link.symlink_to(work / "a.yaml")
        elif kind == "self loop":
            link.symlink_to("cfg.yaml")
        elif kind == "to a folder":
            real_dir.mkdir(parents=True)
            link.symlink_to(real_dir)
            real = write_config(tmp / "unused", ASYM5)
        elif kind == "to a FIFO":
            real_dir.mkdir(parents=True)
            os.mkfifo(real_dir / "pipe.yaml")
            link.symlink_to(real_dir / "pipe.yaml")
            real = write_config(tmp / "unused", ASYM5)
        elif kind == "to /dev/null":
            link.symlink_to("/dev/null")
            real = write_config(tmp / "unused", ASYM5)
        elif kind == "target folder read-only":
            link.symlink_to(real)
            os.chmod(real_dir, 0o555)
            restore = [real_dir]
        elif kind == "target 0444":
            link.symlink_to(real)
            os.chmod(real, 0o444)
        elif kind == "target hard-linked":
            link.symlink_to(real)
            os.link(real, real_dir / "other.yaml")
        else:
            raise ValueError(kind)
        if not real.exists():
            real = write_config(tmp / "unused", ASYM5)  # nothing to compare: a placeholder that must not change
        return link, real, restore
    return prepare


def _nothing_made(tmp: Path) -> str | None:
    made = tmp / "lab" / "configs" / "cfg.yaml"
    return f"data_loss: {made} was made where the dangling link points" if os.path.lexists(made) else None


def _file_cases() -> list[Case]:
    cases = []
    for mode in (0o600, 0o640, 0o644, 0o660, 0o664, 0o666, 0o604, 0o620):
        cases.append(Case(AREA, f"config mode {mode:04o} kept", _file_case(_plain(mode), "valid"), "data_loss"))
    for mode in (0o444, 0o400, 0o440, 0o000, 0o555, 0o111, 0o464):
        cases.append(Case(AREA, f"config mode {mode:04o} refused", _file_case(
            _plain(mode), "refused", says=("read-only", "nothing was written")), "data_loss"))
    for fmode, expect in [(0o555, "refused"), (0o500, "refused"), (0o700, "valid"), (0o755, "valid"),
                          (0o1777, "valid")]:
        cases.append(Case(AREA, f"config's folder mode {fmode:04o}", _file_case(
            _plain(folder_mode=fmode), expect, says=("is not writable", "write --out") if expect == "refused" else ()),
            "data_loss"))
    cases.append(Case(AREA, "config owned by another user (uid 1234) and mode 0640 kept", _file_case(
        _plain(0o640, owner=(1234, 1234)), "valid"), "data_loss"))
    for n in (2, 3):
        cases.append(Case(AREA, f"config with {n} hard links", _file_case(
            _hard(n), "refused", says=(f"has {n} hard links",)), "data_loss"))
    for kind, expect, says in [("absolute", "valid", ()), ("relative", "valid", ()), ("chain3", "valid", ()),
                               ("relative chain", "valid", ()), ("folder link", "valid", ()),
                               ("dangling", "refused", ("a symbolic link to a file that is not there",)),
                               ("dangling into a missing folder", "refused", ("a symbolic link to a file",)),
                               ("loop", "refused", ("a loop of symbolic links",)),
                               ("self loop", "refused", ("a loop of symbolic links",)),
                               ("to a folder", "refused", ("not a regular file",)),
                               ("to a FIFO", "refused", ("not a regular file",)),
                               ("to /dev/null", "refused", ("not a regular file",)),
                               ("target folder read-only", "refused", ("is not writable",)),
                               ("target 0444", "refused", ("read-only",)),
                               ("target hard-linked", "refused", ("hard links",))]:
        after = _nothing_made if kind.startswith("dangling") else None
        cases.append(Case(AREA, f"symbolic link: {kind}", _file_case(_linked(kind), expect, says, after=after),
                          "data_loss"))

    def same_as_readings(tmp: Path) -> Verdict:
        cfg = write_config(tmp, ASYM5)
        link = tmp / "readings.csv"
        link.symlink_to(cfg)
        before = cfg.read_bytes()
        r = register(cfg, link, tmp)
        return judge(r, "refused", refused_check(r, cfg, before, ("same file",)))

    cases.append(Case(AREA, "READINGS a link to the config itself", same_as_readings, "data_loss"))

    def hard_out(tmp: Path) -> Verdict:
        cfg = write_config(tmp, ASYM5)
        os.link(cfg, tmp / "copy.yaml")
        readings = write_readings(tmp, list(ASYM5), readings_of(ASYM5, SMALL, seed=8))
        before = cfg.read_text()
        r = register(cfg, readings, tmp, in_place=False, out=tmp / "new.yaml")
        return judge(r, "valid", valid_check(r, cfg, before, None, ASYM5, SMALL, tolerances(1.0), out=tmp / "new.yaml"))

    cases.append(Case(AREA, "hard-linked config with --out", hard_out, "data_loss"))
    return cases


# ---- runs at once --------------------------------------------------------------------------------

def _concurrent(n: int, same_name: bool, rnd: int, paths: str = "real", base_too: bool = False):
    """``n`` register --in-place at once; ``paths``: every run names the real file (``real``) or
    each its own way to it (``links``: the file, an absolute link, a relative link, a chain)."""
    def fn(tmp: Path) -> Verdict:
        cfg = write_config(tmp / "c", ASYM5)
        before = cfg.read_text()
        shown = [cfg] * n
        if paths == "links":
            (tmp / "abs.yaml").symlink_to(cfg)
            (tmp / "rel.yaml").symlink_to(os.path.relpath(cfg, tmp))
            (tmp / "chain.yaml").symlink_to(tmp / "abs.yaml")
            shown = [cfg, tmp / "abs.yaml", tmp / "rel.yaml", tmp / "chain.yaml"][:n]
        truths, keys, procs = [], [], []
        for k in range(n):
            tr = truth(deg=1.0 + 2.0 * k + 0.1 * rnd, axis=(0.1 * k, 0.0, 1.0), shift=(5.0 * k, -3.0 * k, 0.5 * rnd))
            key = None if base_too and k == 0 else ("S" if same_name else f"S{k + 1}")
            readings = write_readings(tmp / "r", list(ASYM5), readings_of(ASYM5, tr, seed=10 * rnd + k), f"r{k}.csv")
            truths.append(tr)
            keys.append(key)
            procs.append((start(["register", shown[k], readings, "--in-place", *(["--station", key] if key else [])],
                                tmp)))
        t0 = time.monotonic()
        results = [finish(p, t0, 180) for p in procs]
        for r in results:
            g = generic(r)
            if g is not None:
                return g
        if any(r.rc != 0 for r in results):
            bad = next(r for r in results if r.rc != 0)
            return Verdict("refused_wrongly", f"a run at once ended {bad.rc}: {bad.stderr.strip()[-160:]}")
        doc, why = load(cfg)
        if doc is None:
            return Verdict("data_loss", f"the config is not whole ({why})")
        if paths == "links" and not all(p.is_symlink() for p in shown[1:]):
            return Verdict("data_loss", "a link was replaced")
        tol = tolerances(1.0)
        if same_name:
            fits = [wrong_registration(doc, "S", ASYM5, tr, *tol) is None for tr in truths]
            if not any(fits):
                return Verdict("data_loss", "tracker.stations.S is none of the runs' fits")
            first = sum("(S had no registration)" in r.stdout for r in results)
            if first != 1:
                return Verdict("data_loss", f"{first} runs read no station S: a run read the config before another "
                                            "wrote it (a lost update)")
        else:
            for k, (tr, key) in enumerate(zip(truths, keys)):
                bad = wrong_registration(doc, key, ASYM5, tr, *tol)
                if bad:
                    return Verdict("data_loss", f"run {k + 1} said it wrote, but {bad}")
        if _without(doc, set(keys)) != _without(yaml.safe_load(before), set(keys)):
            return Verdict("data_loss", "other keys of the config changed")
        left = stray(cfg.parent, tmp)
        if left:
            return Verdict("partial", f"left behind {left[:3]}")
        return Verdict("valid")
    return fn


def _concurrent_cases() -> list[Case]:
    cases = []
    for n in (2, 3, 4):
        for rnd in range(4):
            cases.append(Case(AREA, f"{n} --in-place --station, different names #{rnd}", _concurrent(n, False, rnd),
                              "data_loss"))
        for rnd in range(3):
            cases.append(Case(AREA, f"{n} --in-place --station, one name #{rnd}", _concurrent(n, True, rnd),
                              "data_loss"))
    for rnd in range(2):
        cases.append(Case(AREA, f"3 --in-place, the registration and two stations #{rnd}",
                          _concurrent(3, False, rnd, base_too=True), "data_loss"))
        cases.append(Case(AREA, f"4 --in-place --station through links and the file #{rnd}",
                          _concurrent(4, False, rnd, paths="links"), "data_loss"))
    cases.append(Case(AREA, "3 --in-place --station, one name, through links", _concurrent(3, True, 5, paths="links"),
                      "data_loss"))
    return cases


# ---- other writers and interruptions ------------------------------------------------------------

def _other_writer(delay: float, how: str):
    """Another program (no lock) saves the config ``delay`` s into a register --in-place run, by
    rename (an editor's save) or in place. Both kept, or the run refuses and the save stays."""
    def fn(tmp: Path) -> Verdict:
        cfg = write_config(tmp, ASYM5)
        readings = write_readings(tmp, list(ASYM5), readings_of(ASYM5, SMALL, seed=9))
        saved: dict[str, str] = {}

        def editor():
            time.sleep(delay)
            text = cfg.read_text()
            new = text + "# saved by the editor\n"
            if how == "rename":
                tmpf = tmp / ".cfg.yaml.editor~"
                tmpf.write_text(new)
                os.replace(tmpf, cfg)
            else:
                with open(cfg, "r+") as fh:
                    fh.write(new)
                    fh.truncate()
            saved["read"], saved["wrote"] = text, new

        thread = threading.Thread(target=editor)
        t0 = time.monotonic()
        proc = start(["register", cfg, readings, "--in-place", "--station", "E"], tmp)
        thread.start()
        r = finish(proc, t0, 120)
        thread.join()

        def check():
            final = cfg.read_text()
            doc, why = load(cfg)
            if doc is None:
                return f"data_loss: the config is not whole ({why})"
            if "# saved by the editor" not in final:
                return "data_loss: the editor's save is gone"
            if r.rc == 0 and wrong_registration(doc, "E", ASYM5, SMALL, *tolerances(1.0)):
                if "E:" not in saved["read"]:
                    return None  # the editor read before register's rename and saved after it: the editor's loss
                return "data_loss: register said it wrote station E; it is not there"
            if r.rc == 2 and final != saved["wrote"]:
                return "data_loss: refused, but the config is not the editor's save"
            if stray(tmp):
                return f"partial: left behind {stray(tmp)[:3]}"
            return None

        return judge(r, "either", check)
    return fn


def _interrupted(sig: int, delay: float, concurrent: bool = False):
    """``sig`` to a register --in-place --station S1 run ``delay`` s in (with ``concurrent``, while a
    second run writes S2): the config is whole and holds either all of S1 or none; the next run
    (S3) works and leaves nothing behind."""
    def fn(tmp: Path) -> Verdict:
        folder = tmp / "c"
        cfg = write_config(folder, ASYM5)
        original = cfg.read_bytes()
        trs = {k: truth(deg=2.0 * k, shift=(10.0 * k, 0.0, 0.0)) for k in (1, 2, 3)}
        rd = {k: write_readings(tmp / "r", list(ASYM5), readings_of(ASYM5, trs[k], seed=k), f"r{k}.csv") for k in trs}
        t0 = time.monotonic()
        proc = start(["register", cfg, rd[1], "--in-place", "--station", "S1"], tmp)
        other = start(["register", cfg, rd[2], "--in-place", "--station", "S2"], tmp) if concurrent else None
        time.sleep(delay)
        if sig == signal.SIGKILL:
            kill_group(proc)
        else:
            try:
                os.killpg(proc.pid, signal.SIGINT)  # Ctrl-C: the terminal's whole process group
            except ProcessLookupError:
                pass
        r = finish(proc, t0, 120)
        r2 = finish(other, t0, 120) if other is not None else None
        if sig == signal.SIGINT:
            g = generic(r) if r.rc != 130 else (Verdict("traceback", "") if "Traceback" in r.stderr else None)
            if g is not None:
                return g
            if r.rc not in (0, 130):
                return Verdict("wrong_answer", f"status {r.rc} after Ctrl-C: {r.stderr.strip()[-160:]}")
            if r.rc == 130 and r.stderr.strip().splitlines()[-1:] != ["psu-opt: interrupted"]:
                return Verdict("wrong_answer", f"interrupted without the line: {r.stderr.strip()[-160:]}")
        if r2 is not None:
            g = generic(r2)
            if g is not None:
                return g
            if r2.rc != 0:
                return Verdict("refused_wrongly", f"the other run ended {r2.rc}: {r2.stderr.strip()[-160:]}")
        doc, why = load(cfg)
        if doc is None:
            return Verdict("data_loss", f"the config is not whole after the {signal.Signals(sig).name} ({why})")
        s1 = _block(doc, "S1")
        if s1 is not None and wrong_registration(doc, "S1", ASYM5, trs[1], *tolerances(1.0)):
            return Verdict("data_loss", "a station S1 that is not the run's fit")
        if r.rc == 0 and s1 is None:
            return Verdict("data_loss", "the run said it wrote S1; it is not there")
        if r2 is not None and wrong_registration(doc, "S2", ASYM5, trs[2], *tolerances(1.0)):
            return Verdict("data_loss", "the other run said it wrote S2; it is not there")
        if s1 is None and r2 is None and cfg.read_bytes() != original:
            return Verdict("data_loss", "the config changed without S1")
        if sig == signal.SIGINT and stray(folder):
            return Verdict("partial", f"left behind after Ctrl-C: {stray(folder)[:3]}")
        before_next = cfg.read_text()
        r3 = psu(["register", cfg, rd[3], "--in-place", "--station", "S3"], tmp, timeout=120)
        g = generic(r3)
        if g is not None:
            return g
        if r3.rc != 0:
            return Verdict("refused_wrongly", f"the run after the {signal.Signals(sig).name}: status {r3.rc}: "
                                              f"{r3.stderr.strip()[-160:]}")
        problem = valid_check(r3, cfg, before_next, "S3", ASYM5, trs[3], tolerances(1.0))()
        if problem:
            cls, _, detail = problem.partition(":")
            return Verdict(cls.strip(), "the next run: " + detail.strip())
        return Verdict("valid")
    return fn


def _interrupt_cases() -> list[Case]:
    cases = []
    for delay in (0.15, 0.3, 0.45, 0.55, 0.6, 0.65, 0.7, 0.75, 0.8, 0.9, 1.0, 1.2):
        cases.append(Case(AREA, f"SIGKILL at {delay:g} s", _interrupted(signal.SIGKILL, delay), "partial"))
        cases.append(Case(AREA, f"SIGINT at {delay:g} s", _interrupted(signal.SIGINT, delay), "partial"))
    for delay in (0.5, 0.7, 0.9, 1.1):
        cases.append(Case(AREA, f"SIGKILL at {delay:g} s beside another run", _interrupted(signal.SIGKILL, delay, True),
                          "data_loss"))
        cases.append(Case(AREA, f"SIGINT at {delay:g} s beside another run", _interrupted(signal.SIGINT, delay, True),
                          "data_loss"))
    for delay in (0.3, 0.5, 0.6, 0.7, 0.8, 1.0):
        for how in ("rename", "in place"):
            cases.append(Case(AREA, f"another program saves the config at {delay:g} s ({how})",
                              _other_writer(delay, how), "data_loss"))
    return cases


def cases() -> list[Case]:
    return (_readings_cases() + _rotation_cases() + _good_cases() + _file_cases() + _concurrent_cases()
            + _interrupt_cases())
