"""Campaign cases: the same readings given twice (issue 36 item 7). Area ``readings``.

``calibrate`` and ``validate`` take several files of target readings as one record. The same
readings given twice count twice (every sigma too small by up to sqrt 2, and a second station's
registration fitted to readings that are the first's): one file given twice, under another path
(``./``, absolute, a symbolic or hard link), a copy (other line endings, spellings, row or column
order, pose ids, a station column added), a file with a station column given twice or beside a
part of itself, a part of a file beside the whole, a station repeated inside one file. Each must
be refused in one line naming both files, and nothing written. The neighbours must run: two
stations' files, files sharing some readings, a pose measured twice in one file, a file split
in two.

The example files, their readings and the models are made once per campaign process (:func:`base`).
"""

from __future__ import annotations

import atexit
import os
import shutil
import tempfile
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import yaml

from benchmarks.hostile.framework import STATION_B, Case, Verdict, judge, psu

AREA = "readings"


@dataclass
class Base:
    """The example's config (with station B), its readings and the models calibrated from them."""

    folder: Path
    config: Path
    hexapod: Path
    model: Path
    stations_model: Path

    def file(self, name: str) -> Path:
        return self.folder / name


_LOCK = threading.Lock()
_BASE: list = []


def _run(args, cwd: Path) -> None:
    r = psu(args, cwd, timeout=600)
    if r.rc != 0:
        raise RuntimeError(f"psu-opt {' '.join(map(str, args[:2]))} failed: {r.stderr.strip()[-300:]}")


def base() -> Base:
    with _LOCK:
        if not _BASE:
            try:
                _BASE.append(_build())
            except Exception as exc:  # every case fails with it, none builds again
                _BASE.append(exc)
        if isinstance(_BASE[0], Exception):
            raise _BASE[0]
        return _BASE[0]


def _build() -> Base:
    root = Path(tempfile.mkdtemp(prefix="psu_opt_hostile_readings_"))
    atexit.register(shutil.rmtree, root, True)
    ex, hx = root / "ex", root / "hx"
    _run(["example", ex, "-q"], root)
    _run(["example", hx, "--mechanism", "gough_stewart", "-q"], root)
    doc = yaml.safe_load((ex / "paper_3psu_s.yaml").read_text())
    doc["tracker"]["stations"] = {"B": STATION_B}
    cfg = ex / "cfg.yaml"
    cfg.write_text(yaml.safe_dump(doc, sort_keys=False))
    sim = lambda out, seed, *extra: _run(["simulate", cfg, ex / "poses_54.csv", "--errors", ex / "table5_errors.yaml",
                                          "--out", ex / out, "--seed", seed, "-q", *extra], ex)
    sim("a.csv", 1)
    sim("b.csv", 2)
    sim("sb.csv", 3, "--station", "B")
    sim("o.csv", 4, "--kind", "orientation")
    sim("x.csv", 5, "--kind", "mixed")
    a, sb = (ex / "a.csv").read_text().splitlines(), (ex / "sb.csv").read_text().splitlines()
    (ex / "two.csv").write_text("\n".join([a[0] + ",station"] + [r + ",A" for r in a[1:]] + sb[1:]) + "\n")
    _run(["simulate", hx / "hexapod.yaml", hx / "hexapod_poses_60.csv", "--errors", hx / "hexapod_errors.yaml", "--out",
          ex / "h.csv", "--seed", 1, "-q"], hx)
    _run(["calibrate", cfg, ex / "a.csv", "--out", ex / "model.yaml", "-q"], ex)
    _run(["calibrate", cfg, ex / "two.csv", "--out", ex / "stations.yaml", "-q"], ex)
    return Base(ex, cfg, hx / "hexapod.yaml", ex / "model.yaml", ex / "stations.yaml")


# ---- rewriting a readings file -------------------------------------------------------------------

def _lines(path: Path) -> list[str]:
    return path.read_text().splitlines()


def _crlf(lines):
    return "\r\n".join(lines) + "\r\n"


def _padded(lines):
    """Numbers with trailing zeros and spaces around them."""
    return "\n".join([lines[0]] + [",".join(f" {c}00 " if "." in c else c for c in r.split(",")) for r in lines[1:]])


def _exponent(lines):
    """Numbers in exponent form (1234.5 as 1.2345e+03)."""
    def cell(c):
        try:
            return f"{float(c):.12e}" if "." in c else c
        except ValueError:
            return c
    return "\n".join([lines[0]] + [",".join(cell(c) for c in r.split(",")) for r in lines[1:]])


def _shuffled(lines):
    return "\n".join([lines[0]] + lines[1:][::-1])


def _columns_permuted(lines):
    rows = [r.split(",") for r in lines]
    order = list(range(len(rows[0])))[::-1]
    return "\n".join(",".join(r[k] for k in order) for r in rows)


def _renamed_poses(lines):
    return "\n".join([lines[0]] + ["p" + r for r in lines[1:]])


def _station_added(lines):
    return "\n".join([lines[0] + ",station"] + [r + ",X" for r in lines[1:]])


def _bom(lines):
    return "\ufeff" + "\n".join(lines)


def _first_half(lines):
    return "\n".join(lines[:1 + (len(lines) - 1) // 2])


def _second_half(lines):
    return "\n".join([lines[0]] + lines[1 + (len(lines) - 1) // 2:])


def _one_changed(lines):
    cells = lines[5].split(",")
    cells[-1] = f"{float(cells[-1]) + 0.001:.9f}"
    return "\n".join(lines[:5] + [",".join(cells)] + lines[6:])


# ---- a case --------------------------------------------------------------------------------------

def _case(name: str, build: Callable[[Path, Base], list], expect: str, command: str = "calibrate",
          names: Callable[[list], list[str]] | None = None) -> Case:
    """``command`` on the files ``build(tmp, base)`` makes (paths, as given on the command line,
    relative to ``tmp``); a refusal must name ``names(files)`` (default: the last file and the
    first of the others it repeats, by the files' base names)."""
    def fn(tmp: Path) -> Verdict:
        b = base()
        files = build(tmp, b)
        out = tmp / "m.yaml"
        if command == "calibrate":
            config = b.hexapod if any("hex" in str(f) for f in files) else b.config
            argv = ["calibrate", config, *files, "--out", out, "-q"]
        elif command == "validate":
            argv = ["validate", b.model, *files, "-q"]
        elif command == "validate_stations":
            argv = ["validate", b.stations_model, *files, "-q"]
        else:
            raise ValueError(command)
        r = psu(argv, tmp, timeout=300)
        want = names(files) if names is not None else [Path(str(f)).name for f in files[-2:]]

        def check() -> str | None:
            if r.rc == 2 and out.exists():
                return "partial: refused, but a model was written"
            if r.rc == 2 and expect == "refused":
                last = r.stderr.strip().splitlines()[-1]
                missing = [n for n in want if n not in last]
                if missing:
                    return f"wrong_answer: refused without naming {missing[0]}: {last[-160:]}"
            return None

        return judge(r, expect, check)

    return Case(AREA, f"{name} ({command})", fn, "refused_wrongly" if expect == "valid" else "wrong_answer")


def _copy(name: str, to: str | None = None, text: Callable[[list], str] | None = None):
    """``name`` copied into tmp (as ``to``), rewritten by ``text``."""
    def make(tmp: Path, b: Base) -> Path:
        dest = tmp / (to or name)
        dest.parent.mkdir(parents=True, exist_ok=True)
        if text is None:
            shutil.copy(b.file(name), dest)
        else:
            dest.write_text(text(_lines(b.file(name))) + "\n", newline="")
        return dest.relative_to(tmp)
    return make


def _files(*makers):
    return lambda tmp, b: [m(tmp, b) for m in makers]


def _same(name: str, *spellings: str):
    """``name`` copied once, then given as each of ``spellings`` (``{}``: tmp's absolute path)."""
    def build(tmp: Path, b: Base) -> list:
        _copy(name)(tmp, b)
        return [s.format(tmp) for s in spellings]
    return build


def _linked(kind: str):
    def build(tmp: Path, b: Base) -> list:
        _copy("a.csv")(tmp, b)
        if kind == "symlink":
            (tmp / "l.csv").symlink_to("a.csv")
        elif kind == "chain":
            (tmp / "l1.csv").symlink_to("a.csv")
            (tmp / "l.csv").symlink_to("l1.csv")
        elif kind == "hardlink":
            os.link(tmp / "a.csv", tmp / "l.csv")
        elif kind == "dir":
            (tmp / "d").mkdir()
            (tmp / "d" / "l.csv").symlink_to("../a.csv")
            return ["a.csv", "d/l.csv"]
        return ["a.csv", "l.csv"]
    return build


def _dotdot(tmp: Path, b: Base) -> list:
    (tmp / "s").mkdir()
    return _same("a.csv", "a.csv", "s/../a.csv")(tmp, b)


def _within_file_repeat(tmp: Path, b: Base) -> list:
    lines = _lines(b.file("two.csv"))
    again = [r.rsplit(",", 1)[0] + ",C" for r in lines[1:] if r.endswith(",B")]
    (tmp / "rep.csv").write_text("\n".join(lines + again) + "\n")
    return ["rep.csv"]


def _pose_twice(tmp: Path, b: Base) -> list:
    """One file in which every pose is read twice (the second time under another id, other readings)."""
    a, b2 = _lines(b.file("a.csv")), _lines(b.file("b.csv"))
    (tmp / "twice.csv").write_text("\n".join(a + ["r" + r for r in b2[1:]]) + "\n")
    return ["twice.csv"]


def _shared_rows(tmp: Path, b: Base) -> list:
    a, b2 = _lines(b.file("a.csv")), _lines(b.file("b.csv"))
    _copy("a.csv")(tmp, b)
    (tmp / "shared.csv").write_text("\n".join([b2[0]] + a[1:7] + b2[7:]) + "\n")
    return ["a.csv", "shared.csv"]


def cases() -> list[Case]:
    c = _case
    refused = [
        c("one file twice", _same("a.csv", "a.csv", "a.csv"), "refused"),
        c("one file twice", _same("a.csv", "a.csv", "a.csv"), "refused", "validate"),
        c("one file three times", _same("a.csv", "a.csv", "a.csv", "a.csv"), "refused"),
        c("one file twice among others", lambda t, b: [_copy("a.csv")(t, b), _copy("b.csv")(t, b), "a.csv"], "refused",
          names=lambda f: ["a.csv"]),
        c("a.csv and ./a.csv", _same("a.csv", "a.csv", "./a.csv"), "refused"),
        c("relative and absolute path", _same("a.csv", "a.csv", "{}/a.csv"), "refused"),
        c("a.csv and s/../a.csv", _dotdot, "refused"),
        c("a symbolic link to it", _linked("symlink"), "refused"),
        c("a chain of two links", _linked("chain"), "refused"),
        c("a link in another folder", _linked("dir"), "refused"),
        c("a hard link", _linked("hardlink"), "refused"),
        c("a hard link", _linked("hardlink"), "refused", "validate"),
        c("a copy", _files(_copy("a.csv"), _copy("a.csv", "copy.csv")), "refused"),
        c("a copy in another folder, same name", _files(_copy("a.csv", "x/a.csv"), _copy("a.csv", "y/a.csv")), "refused"),
        c("a copy with CRLF", _files(_copy("a.csv"), _copy("a.csv", "crlf.csv", _crlf)), "refused"),
        c("a copy with CRLF", _files(_copy("a.csv"), _copy("a.csv", "crlf.csv", _crlf)), "refused", "validate"),
        c("a copy with padded numbers", _files(_copy("a.csv"), _copy("a.csv", "pad.csv", _padded)), "refused"),
        c("a copy in exponent form", _files(_copy("a.csv"), _copy("a.csv", "exp.csv", _exponent)), "refused"),
        c("a copy with its rows reversed", _files(_copy("a.csv"), _copy("a.csv", "rev.csv", _shuffled)), "refused"),
        c("a copy with its columns reversed", _files(_copy("a.csv"), _copy("a.csv", "cols.csv", _columns_permuted)),
          "refused"),
        c("a copy with other pose ids", _files(_copy("a.csv"), _copy("a.csv", "ids.csv", _renamed_poses)), "refused"),
        c("a copy with a station column", _files(_copy("a.csv"), _copy("a.csv", "st.csv", _station_added)), "refused"),
        c("a copy with a byte-order mark", _files(_copy("a.csv"), _copy("a.csv", "bom.csv", _bom)), "refused"),
        c("a copy given first", _files(_copy("a.csv", "copy.csv"), _copy("a.csv")), "refused"),
        c("a file with a station column twice", _files(_copy("two.csv"), _copy("two.csv", "again.csv")), "refused"),
        c("a file with a station column twice", _files(_copy("two.csv"), _copy("two.csv", "again.csv")), "refused",
          "validate_stations"),
        c("a file with a station column, the same path twice", _same("two.csv", "two.csv", "two.csv"), "refused",
          "validate_stations"),
        c("a station column file beside its station A part", _files(_copy("two.csv"), _copy("a.csv")), "refused"),
        c("its station A part first", _files(_copy("a.csv"), _copy("two.csv")), "refused"),
        c("the first half of a file beside it", _files(_copy("a.csv"), _copy("a.csv", "half.csv", _first_half)),
          "refused"),
        c("the second half first", _files(_copy("a.csv", "half.csv", _second_half), _copy("a.csv")), "refused",
          names=lambda f: ["half.csv", "a.csv"]),
        c("a third file repeating the first", _files(_copy("a.csv"), _copy("b.csv"), _copy("a.csv", "c.csv")),
          "refused", names=lambda f: ["c.csv", "a.csv"]),
        c("a station repeated under another name in one file", _within_file_repeat, "refused",
          names=lambda f: ["rep.csv"]),
        c("orientation-only file twice", _files(_copy("o.csv"), _copy("o.csv", "o2.csv")), "refused"),
        c("mixed file twice", _files(_copy("x.csv"), _copy("x.csv", "x2.csv")), "refused"),
        c("hexapod file twice", _files(_copy("h.csv", "hex1.csv"), _copy("h.csv", "hex2.csv")), "refused"),
        c("hexapod copy with CRLF", _files(_copy("h.csv", "hex1.csv"), _copy("h.csv", "hex2.csv", _crlf)), "refused"),
    ]
    valid = [
        c("one file", _files(_copy("a.csv")), "valid"),
        c("two stations' files", _files(_copy("a.csv"), _copy("b.csv")), "valid"),
        c("two stations' files", _files(_copy("a.csv", "A.csv"), _copy("sb.csv")), "valid", "validate_stations"),
        c("a file with a station column", _files(_copy("two.csv")), "valid"),
        c("a file with a station column", _files(_copy("two.csv")), "valid", "validate_stations"),
        c("files sharing six readings", _shared_rows, "valid"),
        c("every pose read twice in one file", _pose_twice, "valid"),
        c("a file split in two", _files(_copy("a.csv", "h1.csv", _first_half), _copy("a.csv", "h2.csv", _second_half)),
          "valid"),
        c("a copy with one reading moved 1 um", _files(_copy("a.csv"), _copy("a.csv", "near.csv", _one_changed)),
          "either"),
    ]
    return refused + valid
