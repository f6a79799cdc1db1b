"""Campaign cases: ``psu-opt import`` against hostile input (issue 36, items 2, 3 and 10).

Area ``import``. Three families:

- hostile ``--names`` patterns: nested quantifiers against long names (catastrophic backtracking),
  huge repeat counts, deep nesting, long patterns, invalid syntax, the regex package's own syntax,
  missing or idle groups, unicode, empty; and ordinary patterns, whose result is checked;
- hostile exports: pose ids of any length, names of any length, unit lines of every kind, the
  SpatialAnalyzer and Leica layouts and their near-misses, delimiters, byte-order marks, line
  endings, NUL bytes, very long lines, duplicate names, files that are no text;
- valid exports whose imported file is read back: each row's pose, actuator values, target and
  coordinates must be the ones the export and the log give (else ``wrong_answer``).

A refusal must be one line (status 2) that writes nothing; a valid run's output is checked row
by row. Every case runs ``psu-opt import`` on the paper's config (targets T1, T2, T3) and a
controller log of poses 1, 2 and 3.
"""

from __future__ import annotations

import csv
import os
import shutil
from pathlib import Path
from typing import Callable, Sequence

from benchmarks.hostile.framework import REPO, Case, Result, Verdict, judge, psu

AREA = "import"
CONFIG = REPO / "configs" / "paper_3psu_s.yaml"
HEX_CONFIG = REPO / "configs" / "hexapod.yaml"
REGEX = r"P(?P<pose>\d+)_(?P<target>T\d)"
#: The controller's log: pose -> (d1_mm, d2_mm, d3_mm).
LOG = {"1": (400.5, 401.5, 402.5), "2": (410.0, 411.0, 412.0), "3": (420.25, 421.25, 422.25)}
#: The readings every ordinary export holds, in file order: (pose, target, x, y, z) in mm.
POINTS = [(p, t, 100.0 * int(p) + k + 0.125, -50.0 * int(p) - k, 7.5 * k + int(p))
          for p in ("1", "2", "3") for k, t in enumerate(("T1", "T2", "T3"))]
#: Millimetres per unit, as a file or --unit states it.
MM = {"mm": 1.0, "m": 1000.0, "in": 25.4, "µm": 1e-3}


# ---- the files ---------------------------------------------------------------------------------

def log_text(ids: dict[str, str] | None = None, columns: int = 3) -> str:
    """The log as CSV; ``ids`` respells pose ids (``{"1": "007"}``)."""
    head = "pose," + ",".join(f"d{i}_mm" for i in range(1, columns + 1))
    rows = [",".join([(ids or {}).get(p, p)] + [repr(v) for v in (vals + vals)[:columns]]) for p, vals in LOG.items()]
    return head + "\n" + "\n".join(rows) + "\n"


def name_of(p: str, t: str) -> str:
    return f"P{p}_{t}"


def sa(points=POINTS, header: str | None = "Collection Group Target X Y Z", comments=("// Units: Millimeters",),
       sep: str = " ", names: Callable[[str, str], str] = name_of, scale: float = 1.0, eol: str = "\n",
       extra_rows: Sequence[str] = (), first_rows: Sequence[str] = ()) -> str:
    """A SpatialAnalyzer ASCII export of ``points`` (coordinates in mm divided by ``scale``)."""
    fields = header.split(sep) if header else ["Collection", "Group", "Target", "X", "Y", "Z"]
    lines = list(comments) + ([header] if header else []) + list(first_rows)
    for p, t, x, y, z in points:
        cells = {"collection": "A", "group": "B", "target": names(p, t), "x": repr(x / scale), "y": repr(y / scale),
                 "z": repr(z / scale)}
        lines.append(sep.join(cells[f.strip().lower()] for f in fields))
    return eol.join(lines + list(extra_rows)) + eol


def leica(points=POINTS, point_col: bool = True, target: Callable[[int], str] = lambda k: "RRR 1.5in",
          unit: str = "mm", sep: str = ",", u95: bool = True, names: Callable[[str, str], str] = name_of) -> str:
    """A Leica tracker CSV of ``points``: per-axis and total U(95), the reflector in Target."""
    k = MM[unit]
    head = [f"X [{unit}]", f"Y [{unit}]", f"Z [{unit}]"] + (
        [f"U(95) [{unit}]", f"U(95) X [{unit}]", f"U(95) Y [{unit}]", f"U(95) Z [{unit}]"] if u95 else []) + \
        (["Point"] if point_col else []) + ["Target", "Temperature [°C]", "Time Stamp"]
    lines = [sep.join(head)]
    for j, (p, t, x, y, z) in enumerate(points):
        cells = [repr(x / k), repr(y / k), repr(z / k)] + (
            [repr(0.028 / k), repr(0.02 / k), repr(0.01 / k), repr(0.016 / k)] if u95 else []) + \
            ([names(p, t)] if point_col else []) + [target(j), "20.1", "12.03.2024 10:15:02"]
        lines.append(sep.join(cells))
    return "\n".join(lines) + "\n"


# ---- running and judging -----------------------------------------------------------------------

def _run(tmp: Path, export: str | bytes, args: Sequence[str], log: str | None = None, config: Path = CONFIG,
         timeout: float = 90.0, encoding: str = "utf-8") -> tuple[Result, Path]:
    cfg = tmp / config.name
    shutil.copyfile(config, cfg)
    src = tmp / "export.txt"
    src.write_bytes(export if isinstance(export, bytes) else export.encode(encoding))
    (tmp / "log.csv").write_text(log if log is not None else log_text(), encoding="utf-8")
    out = tmp / "data.csv"
    r = psu(["import", cfg, src, "--actuators", tmp / "log.csv", "--out", out, *args], tmp, timeout=timeout)
    return r, out


def _problem(r: Result, out: Path, expect: str, want, scale: float, log_ids: dict[str, str] | None) -> str | None:
    """What only an import can show: a refusal of more than one line, or one that wrote; a result
    whose rows are not the export's readings with the log's actuator values."""
    if r.rc == 2:
        if out.exists():
            return "partial: refused, but the output was written"
        lines = [line for line in r.stderr.strip().splitlines() if line.strip()]
        if len(lines) != 1 or len(lines[0]) > 1200:
            return f"wrong_answer: a refusal of {len(lines)} lines, {len(r.stderr)} characters"
        return None
    if r.rc != 0:
        return None
    if want is None:
        return None
    if not out.exists():
        return "wrong_answer: status 0 and no output"
    with open(out, newline="", encoding="utf-8") as f:
        rows = list(csv.DictReader(f))
    want = POINTS if want is True else want
    order = {p: k for k, p in enumerate(LOG)}
    expected = sorted(want, key=lambda w: order[w[0]])  # the log's pose order, then the export's (stable)
    if len(rows) != len(expected):
        return f"wrong_answer: {len(rows)} rows, expected {len(expected)}"
    for row, (p, t, x, y, z) in zip(rows, expected):
        pid = (log_ids or {}).get(p, p)
        if row.get("pose") != pid or row.get("target") != t:
            return f"wrong_answer: pose/target {row.get('pose')}/{row.get('target')}, expected {pid}/{t}"
        d = [float(row[f"d{i}_mm"]) for i in (1, 2, 3)]
        if any(abs(a - b) > 1e-9 for a, b in zip(d, LOG[p])):
            return f"wrong_answer: pose {pid} has actuator values {d}, the log says {LOG[p]}"
        got = [float(row[c]) for c in ("x_mm", "y_mm", "z_mm")]
        if any(abs(g - w) > 1e-6 * max(1.0, abs(w)) for g, w in zip(got, (x, y, z))):
            return f"wrong_answer: {pid}/{t} at {got}, expected {(x, y, z)} (scale {scale})"
    return None


def case(name: str, export, args: Sequence[str], expect: str, want=None, probes: str = "", log: str | None = None,
         scale: float = 1.0, log_ids: dict[str, str] | None = None, config: Path = CONFIG,
         encoding: str = "utf-8") -> Case:
    """A case that imports ``export`` (text or bytes) with ``args`` and
    expects ``expect``; ``want`` (True: :data:`POINTS`) is checked row by row on a valid run."""
    def fn(tmp: Path) -> Verdict:
        r, out = _run(tmp, export, args, log, config, encoding=encoding)
        return judge(r, expect, lambda: _problem(r, out, expect, want, scale, log_ids))
    return Case(AREA, name, fn, probes or ("wrong_answer" if expect == "valid" else "traceback"))


def names(pattern: str, *extra: str) -> list[str]:
    return ["--names", pattern, *extra]


# ---- hostile --names patterns ------------------------------------------------------------------

#: Nested and overlapping quantifiers, each with the name that makes it backtrack.
BACKTRACK = [
    ("(a+)+", r"(?P<pose>(a+)+)(?P<target>)$", "a" * 5000 + "b"),
    ("(a|aa)+", r"(?P<pose>(a|aa)+)(?P<target>)$", "a" * 5000 + "b"),
    ("(a|a?)+", r"(?P<pose>(a|a?)+)(?P<target>)b", "a" * 3000),
    ("(a*)*b", r"(?P<pose>(a*)*)(?P<target>b)", "a" * 100000),
    ("(x+x+)+y", r"(?P<pose>(x+x+)+)(?P<target>y)", "x" * 5000),
    ("(\\w+\\s?)*$", r"(?P<pose>(\w+\s?)*)(?P<target>)!", "ab" * 3000),
    ("(.*a){12}", r"(?P<pose>(.*a){12})(?P<target>)", "a" * 20000 + "b"),
    ("(\\d+)*T", r"(?P<pose>(\d+)*)(?P<target>T)", "1" * 5000 + "x"),
    ("(\\d|\\d\\d)+_", r"P(?P<pose>(\d|\d\d)+)_(?P<target>T\d)", "P" + "1" * 5000 + "_X"),
    ("backref \\w+", r"(?P<pose>\w+)(?P<target>)(?P=pose)", "ab" * 30000 + "c"),
    ("(.+)+ with a digit", r"(?P<pose>(.+)+)\d(?P<target>)", "x" * 4000),
    ("([a-z]+)*$", r"(?P<pose>([a-z]+)*)(?P<target>)$", "abc" * 2000 + "1"),
    ("(?:a+?)+?", r"(?P<pose>(?:a+?)+?)(?P<target>)c", "a" * 5000),
    ("(a+)+ on 100k", r"(?P<pose>(a+)+)(?P<target>)$", "a" * 100000 + "!"),
    ("(P\\d+)+ long id", r"(?P<pose>(P\d+)+)_(?P<target>T\d)", "P1" * 20000 + "_"),
]


def _pattern_cases() -> list[Case]:
    cases = []
    for label, pattern, name in BACKTRACK:
        export = sa(first_rows=[f"A B {name} 1.0 2.0 3.0"])
        cases.append(case(f"names backtracking {label}", export, names(pattern), "refused", probes="hang"))
        cases.append(case(f"names backtracking {label} --skip-unmatched", export,
                          names(pattern, "--skip-unmatched"), "refused", probes="hang"))
    # Huge and borderline repeat counts (a{n} is built n times over at compile time).
    for label, pattern, expect in [
        ("{99999999}", r"P(?P<pose>\d{99999999})_(?P<target>T\d)", "refused"),
        ("{4294967295}", r"P(?P<pose>\d{4294967295})_(?P<target>T\d)", "refused"),
        ("{4294967296}", r"P(?P<pose>\d{4294967296})_(?P<target>T\d)", "refused"),
        ("{40 digits}", "P(?P<pose>\\d{" + "9" * 40 + "})_(?P<target>T\\d)", "refused"),
        ("{1001}", r"P(?P<pose>\d{1001})_(?P<target>T\d)", "refused"),
        ("{0,99999}", r"P(?P<pose>\d{0,99999})_(?P<target>T\d)", "refused"),
        ("{99999,}", r"P(?P<pose>\d{99999,})_(?P<target>T\d)", "refused"),
        ("{,99999}", r"P(?P<pose>\d{,99999})_(?P<target>T\d)", "refused"),
        ("nested {100}{100}{100}", r"(?:(?:(?:x{100}){100}){100})?P(?P<pose>\d+)_(?P<target>T\d)", "refused"),
        ("nested {1000}{1000}", r"(?:(?:x{1000}){1000})?P(?P<pose>\d+)_(?P<target>T\d)", "refused"),
        ("sequence of {1000}", "(?:" + "x{1000}" * 11 + ")?" + REGEX, "refused"),
        ("{1,1000} valid", r"P(?P<pose>\d{1,1000})_(?P<target>T\d)", "valid"),
        ("{1,4} valid", r"P(?P<pose>\d{1,4})_(?P<target>T\d{1})", "valid"),
        ("{0,1000}{0,1000} valid", r"(?:(?:x{0,1000}){0,1000})P(?P<pose>\d+)_(?P<target>T\d)", "valid"),
    ]:
        cases.append(case(f"names repeat {label}", sa(), names(pattern), expect, want=True))
    # Deep nesting, in every kind of group.
    for label, opener in [("(", "("), ("(?:", "(?:"), ("(?=", "(?="), ("(?>", "(?>"), ("(?P<g..>", None)]:
        for depth in (21, 200, 5000):
            if opener is None:
                open_ = "".join(f"(?P<g{k}>" for k in range(depth))
            else:
                open_ = opener * depth
            pattern = open_ + "x?" + ")" * depth + REGEX
            cases.append(case(f"names nesting {label} x{depth}", sa(), names(pattern), "refused", probes="traceback"))
    cases.append(case("names nesting 20 (?: valid", sa(), names("(?:" * 20 + "x?" + ")" * 20 + REGEX), "valid",
                      want=True))
    # Long patterns.
    for n in (1001, 5000, 100_000):
        cases.append(case(f"names long {n} chars", sa(), names("(?:x?)" * ((n - len(REGEX)) // 6 + 1) + REGEX),
                          "refused"))
    cases.append(case("names long 990 chars valid", sa(), names("x?" * ((990 - len(REGEX)) // 2) + REGEX), "valid",
                      want=True))
    cases.append(case("names long unclosed sets", sa(), names("[" * 9999), "refused", probes="hang"))
    cases.append(case("names long escapes", sa(), names("\\N{" * 3000), "refused", probes="hang"))
    # Invalid syntax and the regex package's own syntax.
    for label, pattern in [("(", "("), (")", ")"), ("[", "["), ("*", "*"), ("a**", "a**"), ("trailing \\", "P\\"),
                           ("open group", "P(?P<pose>"), ("numeric group", r"(?P<1>\d)(?P<target>T\d)"),
                           ("bad escape", r"P(?P<pose>\q)_(?P<target>T\d)"),
                           ("group twice", r"(?P<pose>\d)(?P<pose>\d)(?P<target>T\d)"),
                           ("regex's (?<name>)", r"P(?<pose>\d+)_(?<target>T\d)"),
                           ("regex's \\p{L}", r"\p{L}(?P<pose>\d+)_(?P<target>T\d)"),
                           ("regex's (?R)", r"P(?P<pose>\d(?R)?)_(?P<target>T\d)"),
                           ("regex's (?&name)", r"P(?P<pose>\d(?&pose)?)_(?P<target>T\d)"),
                           ("regex's fuzzy {e<=1}", r"(?:P(?P<pose>\d+)_(?P<target>T\d)){e<=1}"),
                           ("regex's POSIX class", r"P(?P<pose>[[:digit:]]+)_(?P<target>T\d)"),
                           ("regex's (?V1)", r"(?V1)P(?P<pose>\d+)_(?P<target>T\d)"),
                           ("regex's \\K", r"P\K(?P<pose>\d+)_(?P<target>T\d)"),
                           ("regex's branch reset", r"(?|P(?P<pose>\d+))_(?P<target>T\d)"),
                           ("flags in the middle", r"P(?P<pose>\d+)(?i)_(?P<target>T\d)"),
                           ("bad lookbehind", r"(?<=\d+)P(?P<pose>\d+)_(?P<target>T\d)")]:
        cases.append(case(f"names syntax {label}", sa(), names(pattern), "refused"))
    # Missing, misspelt and idle groups.
    for label, pattern in [("no pose", r"P\d+_(?P<target>T\d)"), ("no target", r"P(?P<pose>\d+)_T\d"),
                           ("neither", r"P\d+_T\d"), ("Pose", r"P(?P<Pose>\d+)_(?P<target>T\d)"),
                           ("unicode pôse", r"P(?P<pôse>\d+)_(?P<target>T\d)"),
                           ("idle target", r"P(?P<pose>\d+)_T\d|(?P<target>T\d)"),
                           ("idle pose", r"(?P<pose>\d+)|P\d+_(?P<target>T\d)"),
                           ("empty pose", r"P(?P<pose>\d*?)\d*_(?P<target>T\d)"),
                           ("empty target", r"P(?P<pose>\d+)_(?P<target>)T\d"),
                           ("swapped", r"P(?P<target>\d+)_(?P<pose>T\d)"),
                           ("empty", ""), ("space", " "), ("dot star", ".*")]:
        cases.append(case(f"names groups {label}", sa(), names(pattern), "refused"))
    # Unicode in patterns and names.
    cases.append(case("names unicode arabic digits", sa(names=lambda p, t: f"P{chr(0x660 + int(p))}_{t}"),
                      names(REGEX), "refused"))
    cases.append(case("names unicode fullwidth digits", sa(names=lambda p, t: f"P{chr(0xFF10 + int(p))}_{t}"),
                      names(REGEX), "refused"))
    cases.append(case("names unicode fullwidth, ASCII only", sa(names=lambda p, t: f"P{chr(0xFF10 + int(p))}_{t}"),
                      names(r"(?a)P(?P<pose>\d+)_(?P<target>T\d)"), "refused"))
    cases.append(case("names unicode literal valid", sa(names=lambda p, t: f"Punkt·{p}–{t}"),
                      names(r"Punkt·(?P<pose>\d+)–(?P<target>T\d)"), "valid", want=True))
    cases.append(case("names unicode literal cp1252 valid", sa(names=lambda p, t: f"Punkt·{p}–{t}"),
                      names(r"Punkt·(?P<pose>\d+)–(?P<target>T\d)"), "valid", want=True, encoding="cp1252"))
    cases.append(case("names emoji in pattern", sa(), names("🔧" + REGEX), "refused"))
    cases.append(case("names newline in pattern", sa(), names("P(?P<pose>\\d+)\n_(?P<target>T\\d)"), "refused"))
    cases.append(case("names escape codes in pattern", sa(), names("\x1b[31m" + REGEX), "refused"))
    # Ordinary patterns: the result is checked.
    for label, pattern, namer in [
        ("plain", REGEX, name_of),
        ("ignorecase", r"(?i)p(?P<pose>\d+)_(?P<target>T\d)", lambda p, t: f"p{p}_{t}"),
        ("target first", r"(?P<target>T\d)-P(?P<pose>\d+)", lambda p, t: f"{t}-P{p}"),
        ("prefix lazy", r".*?P(?P<pose>\d+)_(?P<target>T\d)", lambda p, t: f"Job4_P{p}_{t}"),
        ("verbose", r"(?x) P (?P<pose> \d+ ) _ (?P<target> T \d )", name_of),
        ("possessive", r"P(?P<pose>\d++)_(?P<target>T\d)", name_of),
        ("atomic", r"P(?>(?P<pose>\d+))_(?P<target>T\d)", name_of),
        ("set", r"P(?P<pose>[0-9]+)[_\-](?P<target>T[1-3])", lambda p, t: f"P{p}-{t}"),
        ("zero padded", r"P(?P<pose>\d+)_(?P<target>T\d)", lambda p, t: f"P{int(p):04d}_{t}"),
        ("lookahead", r"(?=P\d)P(?P<pose>\d+)_(?P<target>T\d)(?<!_)", name_of),
    ]:
        cases.append(case(f"names valid {label}", sa(names=namer), names(pattern), "valid", want=True))
    cases.append(case("names valid --skip-unmatched past base points", sa(extra_rows=[
        f"A B Base{k} 1.0 2.0 3.0" for k in range(4)]), names(REGEX, "--skip-unmatched"), "valid", want=True))
    return cases


# ---- hostile exports ---------------------------------------------------------------------------

def _id_cases() -> list[Case]:
    cases = []
    for label, pid, expect in [("5000 digits", "9" * 5000, "refused"), ("4301 digits", "1" * 4301, "refused"),
                               ("19 digits", "1" * 19, "refused"), ("40 zeros and 1", "0" * 40 + "1", "refused")]:
        export = sa(first_rows=[f"A B P{pid}_T1 1.0 2.0 3.0"])
        cases.append(case(f"pose id in a name {label}", export, names(REGEX), expect))
        log = log_text() + pid + ",1,2,3\n"
        cases.append(case(f"pose id in the log {label}", sa(), names(REGEX), expect, log=log))
    cases.append(case("pose id 18 digits valid", sa(names=lambda p, t: f"P{'0' * 17}{p}_{t}"), names(REGEX), "valid",
                      want=True))
    cases.append(case("pose id 18 digits in the log valid", sa(), names(REGEX), "valid", want=True,
                      log=log_text({"1": "0" * 17 + "1"}), log_ids={"1": "0" * 17 + "1"}))
    cases.append(case("pose id 001 in the log valid", sa(), names(REGEX), "valid", want=True,
                      log=log_text({"1": "001"}), log_ids={"1": "001"}))
    cases.append(case("pose id +2 in the log valid", sa(), names(REGEX), "valid", want=True,
                      log=log_text({"2": "+2"}), log_ids={"2": "+2"}))
    cases.append(case("pose id 7 and 007 in the log", sa(), names(REGEX), "refused",
                      log=log_text() + "003,1,2,3\n"))
    cases.append(case("pose id unknown", sa(extra_rows=["A B P4_T1 1 2 3"]), names(REGEX), "refused"))
    cases.append(case("pose id text of 5000 chars in the log", sa(), names(REGEX), "valid", want=True,
                      log=log_text() + "x" * 5000 + ",1,2,3\n"))
    cases.append(case("pose id arabic digit in the log", sa(names=lambda p, t: f"P{chr(0x660 + int(p))}_{t}"),
                      names(REGEX), "valid", want=True,
                      log=log_text({p: chr(0x660 + int(p)) for p in LOG}),
                      log_ids={p: chr(0x660 + int(p)) for p in LOG}))
    return cases


def _name_cases() -> list[Case]:
    cases = []
    for n in (1000, 100_000):
        long_name = "P1_T1" + "x" * n
        cases.append(case(f"names huge {n} unmatched", sa(first_rows=[f"A B {long_name} 1 2 3"]), names(REGEX),
                          "refused"))
        cases.append(case(f"names huge {n} --skip-unmatched valid", sa(first_rows=[f"A B {long_name} 1 2 3"]),
                          names(REGEX, "--skip-unmatched"), "valid", want=True))
    cases.append(case("names huge 100000 matched by x* valid", sa(names=lambda p, t: f"P{p}_{t}" + "x" * 100_000),
                      names(REGEX + "x*"), "valid", want=True))
    cases.append(case("names field over the csv limit", sa(first_rows=["A B " + "y" * 200_000 + " 1 2 3"]),
                      names(REGEX), "refused"))
    cases.append(case("names duplicate", sa(extra_rows=["A B P1_T1 9 9 9"]), names(REGEX), "refused"))
    cases.append(case("names duplicate via 007", sa(extra_rows=["A B P001_T1 9 9 9"]), names(REGEX), "refused"))
    cases.append(case("names duplicate --order valid", sa(), ["--order", "T1,T2,T3"], "valid", want=True))
    cases.append(case("names unknown target", sa(names=lambda p, t: f"P{p}_{t.replace('3', '9')}"), names(REGEX),
                      "refused"))
    cases.append(case("names quoted with spaces valid", sa(names=lambda p, t: f'"Pose {p} {t}"'),
                      names(r"Pose (?P<pose>\d+) (?P<target>T\d)"), "valid", want=True))
    cases.append(case("names with control characters", sa(names=lambda p, t: f"P{p}_{t}\x07"), names(REGEX),
                      "refused"))
    return cases


def _unit_cases() -> list[Case]:
    cases = []
    for word, unit in [("Millimeters", "mm"), ("Meters", "m"), ("Inches", "in"), ("Micrometers", "µm"),
                       ("mm", "mm"), ("m", "m"), ("in", "in"), ("um", "µm"), ("µm", "µm"), ("Microns", "µm"),
                       ("Millimetres", "mm"), ("Metres", "m")]:
        cases.append(case(f"units // Units: {word}", sa(comments=(f"// Units: {word}",), scale=MM[unit]),
                          names(REGEX), "valid", want=True, scale=MM[unit], probes="refused_wrongly"))
    for word, unit in [("Millimeters", "mm"), ("Meters", "m"), ("Inches", "in")]:
        cases.append(case(f"units // Linear Units: {word}", sa(comments=(f"// Linear Units: {word}",),
                                                                scale=MM[unit]),
                          names(REGEX), "valid", want=True, scale=MM[unit], probes="refused_wrongly"))
    for angle in ("Degrees", "Radians", "Gons", "DMS"):
        cases.append(case(f"units // Angular Units: {angle} then Linear", sa(
            comments=(f"// Angular Units: {angle}", "// Linear Units: Meters"), scale=1000.0), names(REGEX), "valid",
            want=True, probes="refused_wrongly"))
        cases.append(case(f"units // Angular Units: {angle} and --unit in", sa(
            comments=(f"// Angular Units: {angle}",), scale=25.4), names(REGEX, "--unit", "in"), "valid", want=True,
            probes="refused_wrongly"))
    cases.append(case("units angular alone, no --unit", sa(comments=("// Angular Units: Degrees",)), names(REGEX),
                      "refused"))
    cases.append(case("units both on one line", sa(comments=("// Angular Units: Degrees, Linear Units: Inches",),
                                                     scale=25.4), names(REGEX), "valid", want=True,
                      probes="refused_wrongly"))
    cases.append(case("units temperature line", sa(comments=("// Temperature Units: Celsius", "// Units: Meters"),
                                                    scale=1000.0), names(REGEX), "valid", want=True,
                      probes="refused_wrongly"))
    cases.append(case("units stated twice alike", sa(comments=("// Units: Meters", "// Linear Units: m"),
                                                      scale=1000.0), names(REGEX), "valid", want=True))
    for label, comments, args in [("Degrees as length", ("// Units: Degrees",), []),
                                  ("Furlongs", ("// Units: Furlongs",), []), ("Feet", ("// Linear Units: Feet",), []),
                                  ("conflict", ("// Units: Millimeters", "// Linear Units: Meters"), []),
                                  ("against --unit", ("// Units: Meters",), ["--unit", "mm"]),
                                  ("none stated", (), []),
                                  ("unit of 5000 chars", ("// Units: " + "m" * 5000,), [])]:
        cases.append(case(f"units refused {label}", sa(comments=comments), names(REGEX, *args), "refused"))
    cases.append(case("units --unit m agrees", sa(comments=("// Units: Meters",), scale=1000.0),
                      names(REGEX, "--unit", "m"), "valid", want=True))
    return cases


def _layout_cases() -> list[Case]:
    """The SpatialAnalyzer and Leica layouts the contract documents, and their near-misses."""
    cases = []
    for label, header, sep in [("Collection Group Target X Y Z", "Collection Group Target X Y Z", " "),
                               ("Group Target X Y Z", "Group Target X Y Z", " "),
                               ("Target X Y Z", "Target X Y Z", " "), ("Target,X,Y,Z", "Target,X,Y,Z", ","),
                               ("Target;X;Y;Z", "Target;X;Y;Z", ";"), ("Target tab X Y Z", "Target\tX\tY\tZ", "\t"),
                               ("Collection,Group,Target,X,Y,Z", "Collection,Group,Target,X,Y,Z", ",")]:
        cases.append(case(f"layout SA {label}", sa(header=header, sep=sep), names(REGEX), "valid", want=True,
                          probes="refused_wrongly"))
    for label, fields, sep in [("6 fields", "Collection Group Target X Y Z", " "),
                               ("5 fields", "Group Target X Y Z", " "), ("4 fields", "Target X Y Z", " "),
                               ("4 fields comma", "Target,X,Y,Z", ","), ("4 fields ;", "Target;X;Y;Z", ";")]:
        export = "// Units: Millimeters\n" + sa(header=fields, sep=sep, comments=()).split("\n", 1)[1]
        cases.append(case(f"layout SA no header {label}", export, names(REGEX), "valid", want=True,
                          probes="refused_wrongly"))
    cases.append(case("layout SA no header, no units, --unit mm", sa(header="Target X Y Z", comments=()).split(
        "\n", 1)[1], names(REGEX, "--unit", "mm"), "valid", want=True, probes="refused_wrongly"))
    cases.append(case("layout point file name;x;y;z;; valid", "".join(
        f"{name_of(p, t)};{x!r};{y!r};{z!r};;\n" for p, t, x, y, z in POINTS), names(REGEX, "--unit", "mm"), "valid",
        want=True, probes="refused_wrongly"))
    cases.append(case("layout SA header in a comment", "// Units: Millimeters\n// Target X Y Z\n" + "".join(
        f"{name_of(p, t)} {x!r} {y!r} {z!r}\n" for p, t, x, y, z in POINTS), names(REGEX), "valid", want=True,
        probes="refused_wrongly"))
    cases.append(case("layout SA one value in Target --names", sa(header="Target X Y Z", names=lambda p, t: "RRR1.5in"),
                      names(REGEX), "refused"))
    cases.append(case("layout SA one value in Target --order valid", sa(header="Target X Y Z",
                                                                        names=lambda p, t: "RRR1.5in"),
                      ["--order", "T1,T2,T3"], "valid", want=True, probes="refused_wrongly"))
    cases.append(case("layout SA names that read like reflectors valid", sa(
        header="Target X Y Z", names=lambda p, t: f'"RRR 1.5in {p} {t}"'),
        names(r"RRR 1\.5in (?P<pose>\d+) (?P<target>T\d)"), "valid", want=True, probes="refused_wrongly"))
    cases.append(case("layout SA single row valid", sa(points=POINTS[:1], header="Target X Y Z"), names(REGEX),
                      "valid", want=POINTS[:1]))
    cases.append(case("layout SA an empty Target", sa(header="Target,X,Y,Z", sep=",", names=lambda p, t: ""
                                                   if (p, t) == ("2", "T2") else name_of(p, t)),
                      names(REGEX), "refused"))
    # Leica: the reflector in Target, the name in Point (or none).
    cases.append(case("layout Leica Point and Target valid", leica(), names(REGEX), "valid", want=True))
    cases.append(case("layout Leica semicolons valid", leica(sep=";"), names(REGEX), "valid", want=True))
    cases.append(case("layout Leica tabs in m valid", leica(sep="\t", unit="m"), names(REGEX), "valid", want=True))
    cases.append(case("layout Leica no Point --names", leica(point_col=False), names(REGEX), "refused"))
    cases.append(case("layout Leica no Point --order valid", leica(point_col=False), ["--order", "T1,T2,T3"], "valid",
                      want=True))
    mixed = ["RRR 1.5in", "RRR 0.5in", "CCR 7/8in"]
    cases.append(case("layout Leica mixed reflectors --names", leica(point_col=False, target=lambda k: mixed[k % 3]),
                      names(REGEX), "refused"))
    cases.append(case("layout Leica mixed reflectors --order valid", leica(point_col=False,
                                                                           target=lambda k: mixed[k % 3]),
                      ["--order", "T1,T2,T3"], "valid", want=True, probes="refused_wrongly"))
    cases.append(case("layout Leica names in Target valid", leica(point_col=False, target=lambda k: name_of(
        *POINTS[k][:2])), names(REGEX), "valid", want=True, probes="refused_wrongly"))
    cases.append(case("layout Leica Target with blanks --order valid", leica(point_col=False, target=lambda k: ""
                                                                             if k % 2 else "RRR 1.5in"),
                      ["--order", "T1,T2,T3"], "valid", want=True, probes="refused_wrongly"))
    cases.append(case("layout Leica ft column", leica().replace("Y [mm]", "Y [ft]"), names(REGEX), "refused"))
    cases.append(case("layout Leica U(95) X only", leica().replace("U(95) Y [mm]", "Ux [mm]"), names(REGEX),
                      "refused"))
    cases.append(case("layout Leica decimal comma", leica(sep=";").replace(".125;", ",125;"), names(REGEX),
                      "refused"))
    cases.append(case("layout Leica hexapod valid", leica(), names(REGEX), "valid", want=True, config=HEX_CONFIG,
                      log=log_text(columns=6)))
    # Near-misses: a column short, a field too many, numbers where names should be.
    near = [("Target X Y (no Z)", "// Units: Millimeters\nTarget X Y\n" + "".join(
                f"{name_of(p, t)} {x} {y}\n" for p, t, x, y, z in POINTS)),
            ("3 fields no header", "// Units: Millimeters\n" + "".join(f"{x} {y} {z}\n" for _, _, x, y, z in POINTS)),
            ("7 fields no header", "// Units: Millimeters\n" + "".join(
                f"A B C {name_of(p, t)} {x} {y} {z}\n" for p, t, x, y, z in POINTS)),
            ("no header, a word in Z", "// Units: Millimeters\n" + "".join(
                f"{name_of(p, t)} {x} {y} zz\n" for p, t, x, y, z in POINTS)),
            ("header, a row short", sa(extra_rows=["A B P3_T1 1.0 2.0"])),
            ("header, a row long", sa(extra_rows=["A B P3_T1 1.0 2.0 3.0 4.0"])),
            ("header twice", sa() + "Collection Group Target X Y Z\n"),
            ("X twice", "// Units: Millimeters\nTarget X X Y Z\n" + "".join(
                f"{name_of(p, t)} {x} {x} {y} {z}\n" for p, t, x, y, z in POINTS)),
            ("coordinate 1e400", sa(extra_rows=["A B P3_T9 1e400 2 3"])),
            ("coordinate nan", sa(extra_rows=["A B P3_T9 nan 2 3"])),
            ("coordinate 5000 digits", sa(extra_rows=["A B P3_T9 " + "9" * 5000 + " 2 3"])),
            ("only a header", "// Units: Millimeters\nCollection Group Target X Y Z\n"),
            ("only comments", "// Units: Millimeters\n// nothing\n"),
            ("empty", ""),
            ("a spreadsheet", b"PK\x03\x04" + b"\x00" * 100),
            ("binary", bytes(range(256)) * 8)]
    for label, export in near:
        cases.append(case(f"layout near-miss {label}", export, names(REGEX), "refused"))
    return cases


def _byte_cases() -> list[Case]:
    """Delimiters, byte-order marks, line endings, NUL bytes and very long lines."""
    cases = []
    base = sa()
    for label, data, expect in [
        ("UTF-8 BOM", b"\xef\xbb\xbf" + base.encode(), "valid"),
        ("UTF-16 LE BOM", base.encode("utf-16"), "valid"),
        ("UTF-16 BE BOM", b"\xfe\xff" + base.encode("utf-16-be"), "valid"),
        ("UTF-16 no BOM", base.encode("utf-16-le"), "refused"),
        ("UTF-8 BOM twice", b"\xef\xbb\xbf\xef\xbb\xbf" + base.encode(), "refused"),
        ("Latin-1 comment", ("// Temperatur 20 °C, µ\n" + base).encode("latin-1"), "valid"),
        ("cp1252 comment", ("// Station – A ‰\n" + base).encode("cp1252"), "valid"),
        ("CRLF", base.replace("\n", "\r\n").encode(), "valid"),
        ("CR only", base.replace("\n", "\r").encode(), "valid"),
        ("mixed line ends", "".join(line + ("\r\n" if k % 2 else "\n") for k, line in
                                    enumerate(base.splitlines())).encode(), "valid"),
        ("no final newline", base.rstrip("\n").encode(), "valid"),
        ("blank lines between", base.replace("\n", "\n\n").encode(), "valid"),
        ("trailing spaces", base.replace("\n", "   \n").encode(), "valid"),
        ("many spaces between", base.replace(" ", "     ").encode(), "valid"),
        ("tabs and spaces", base.replace(" ", " \t ").encode(), "valid"),
        ("NUL in a name", base.replace("P2_T2", "P2\x00_T2").encode(), "refused"),
        ("NUL at the end", base.encode() + b"\x00", "refused"),
        ("a comment of 100000 chars", ("// " + "c" * 100_000 + "\n" + base).encode(), "valid"),
        ("a line of 1000000 chars", (base + "A B P3_T1 1 2 " + "3" * 1_000_000 + "\n").encode(), "refused"),
        ("100000 fields on a line", (base + " ".join(["1"] * 100_000) + "\n").encode(), "refused"),
        ("invalid UTF-8 after a BOM", b"\xef\xbb\xbf" + base.encode() + b"\xff\xfe\xfa\n", "refused"),
        ("lone surrogate bytes", base.encode() + b"\xed\xa0\x80\n", "either"),
    ]:
        cases.append(case(f"bytes {label}", data, names(REGEX), expect,
                          want=True if expect in ("valid", "either") else None, probes="refused_wrongly"
                          if expect == "valid" else "traceback"))
    for sep in (",", ";", "\t"):
        cases.append(case(f"bytes trailing separator {sep!r}", sa(header="Target" + sep + "X" + sep + "Y" + sep + "Z",
                                                                   sep=sep).replace("\n", sep + "\n").replace(
            "// Units: Millimeters" + sep, "// Units: Millimeters"), names(REGEX), "valid", want=True))

    def fifo_case(tmp: Path) -> Verdict:
        os.mkfifo(tmp / "export.fifo")
        shutil.copyfile(CONFIG, tmp / CONFIG.name)
        (tmp / "log.csv").write_text(log_text())
        r = psu(["import", tmp / CONFIG.name, tmp / "export.fifo", "--names", REGEX, "--actuators", tmp / "log.csv",
                 "--out", tmp / "data.csv"], tmp, timeout=60)
        return judge(r, "refused", lambda: _problem(r, tmp / "data.csv", "refused", None, 1.0, None))

    cases.append(Case(AREA, "bytes a FIFO for the export", fifo_case, "hang"))
    # 9,000 readings for the log's 3 poses: by order, the count does not fit.
    cases.append(case("bytes 9000 readings --order", sa(points=[(p, t, x + 1e-3 * j, y, z) for j in range(1000)
                                                                for (p, t, x, y, z) in POINTS]),
                      ["--order", "T1,T2,T3"], "refused"))
    return cases


def _many_case() -> Case:
    """An export of 30,000 ordinary readings (10,000 poses) imports whole within the match budget."""
    poses = [str(k) for k in range(1, 10_001)]

    def fn(tmp: Path) -> Verdict:
        log = "pose,d1_mm,d2_mm,d3_mm\n" + "".join(f"{p},400,401,402\n" for p in poses)
        export = "// Units: Millimeters\nTarget X Y Z\n" + "".join(
            f"P{p}_T{k} {p}.5 {k} 3\n" for p in poses for k in (1, 2, 3))
        r, out = _run(tmp, export, names(REGEX), log)

        def check():
            if r.rc != 0:
                return None
            lines = out.read_text().splitlines()
            if len(lines) != 30_001 or lines[-1].split(",")[0] != "10000" or lines[-1].split(",")[4] != "T3":
                return f"wrong_answer: {len(lines)} lines, last {lines[-1][:60]}"
            return None

        return judge(r, "valid", check)

    return Case(AREA, "many readings 30000 valid", fn, "refused_wrongly")


def cases() -> list[Case]:
    return _pattern_cases() + _id_cases() + _name_cases() + _unit_cases() + _layout_cases() + _byte_cases() + [
        _many_case()]
