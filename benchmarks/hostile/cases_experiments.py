"""Campaign cases: every shipped experiment runs (issue 36 item 12), and hostile experiment files.

Area ``experiments``. Each file of experiments/ is run as ``psu-opt run FILE --out DIR``: whole
where that takes about a minute or less (the Table 6 model selection whole, since it is the file
that used to end in status 2; the main job whole), and as a cut-down copy (its options with the
sizes cut, the same kinds and code paths) where the whole takes minutes. Then experiment files a
user could write wrongly, or a hostile one could: not a mapping, alias bombs, deep nesting,
unknown keys and kinds, seeds and options of every wrong type and size, configs, data and parts
that are missing, directories or FIFOs, studies that nest, parameter sets the catalog lacks or
names twice, a Table 6 point twice, and a selection whose only candidate fails in a fold. Each
refusal must be one line naming the file and key (or line) at fault, and leave no output.
"""

from __future__ import annotations

import json
import os
import re
from pathlib import Path
from typing import Callable

import yaml

from benchmarks.hostile.framework import REPO, Case, Result, Verdict, judge, psu, without_timings

AREA = "experiments"
EXPERIMENTS = REPO / "experiments"
CONFIG = REPO / "configs" / "paper_3psu_s.yaml"
TABLE6_CONFIG = REPO / "configs" / "paper_3psu_s_table6.yaml"
TABLE6 = EXPERIMENTS / "paper_table6.csv"
NO_FRAME = ["dd_1", "dd_2", "dd_3", "dl_1", "dl_2", "dl_3"]

#: Files run whole (about a minute or less each on two cores); the others (linear_vs_nonlinear,
#: hexapod_planning and hexapod_study: 3 to 6 minutes each) are cut down.
WHOLE = ("compensation.yaml", "full_study.yaml", "hexapod_calibration.yaml", "hexapod_linear_vs_nonlinear.yaml",
         "paper_table6.yaml", "paper_table6_nested.yaml", "pose_planning.yaml", "pose_planning_main.yaml",
         "sensitivity.yaml", "simulate_calibration.yaml", "verify_error_model.yaml", "workspace_study.yaml")


def _shipped() -> list[str]:
    return sorted(p.name for p in EXPERIMENTS.glob("*.yaml") if "kind" in (yaml.safe_load(p.read_text()) or {}))


def _cut(kind: str, o: dict) -> dict:
    o = dict(o)
    if kind == "linear_vs_nonlinear":
        o.update(error_scale=o.get("error_scale", [1.0])[:1], home_offset_mm=[0.0], noise_mm=o.get("noise_mm", [0.015])[:1],
                 repetitions=1, validation_poses=10, poses=[o.get("headline_poses", 54)])
    elif kind == "pose_planning":
        poses = o.get("poses", "auto")
        o.update(poses=[max(poses) if isinstance(poses, list) else 30], criteria=["D", "K"], grid=False,
                 random_designs=2, candidates=60, validation_poses=10)
    return o


def _copy(src: Path, folder: Path, cut: bool) -> Path:
    """``src`` with its config and the files its options name made absolute (cut down with ``cut``,
    a study's parts too)."""
    spec = yaml.safe_load(src.read_text())
    cfg = Path(spec["config"])
    spec["config"] = str(cfg if cfg.is_absolute() else (src.parent / cfg).resolve())
    options = {}
    for key, value in (spec.get("options") or {}).items():
        named = isinstance(value, str) and (src.parent / value).is_file()
        options[key] = str((src.parent / value).resolve()) if named else value
    if spec["kind"] == "study":
        options["parts"] = [str(_copy(src.parent / part, folder, cut)) for part in options["parts"]]
    spec["options"] = _cut(spec["kind"], options) if cut else options
    out = folder / f"copy_{src.name}"
    out.write_text(yaml.safe_dump(spec, sort_keys=False))
    return out


def _written(out: Path) -> str | None:
    """What a successful run must have written: a readable results.json and a report."""
    try:
        results = json.loads((out / "results.json").read_text())
    except (OSError, ValueError) as exc:
        return f"partial: no readable results.json ({exc.__class__.__name__})"
    if not (out / "report.md").is_file() or not (out / "report.md").read_text().strip():
        return "partial: no report.md"
    if "provenance" not in results:
        return "partial: results.json without its provenance"
    return None


def _nested_failures(out: Path) -> str | None:
    """The Table 6 selection: the set without the frame failed in folds 1, 2, 7 and 8, with why."""
    nested = json.loads((out / "results.json").read_text()).get("nested", {})
    folds = sorted(f["fold"] for f in nested.get("failed", []) if f["set"] == NO_FRAME)
    if folds != ["1", "2", "7", "8"] or not all("cannot determine" in f["reason"] for f in nested["failed"]):
        return f"wrong_answer: the failed folds are {folds}, not 1, 2, 7, 8"
    if "Failed: dd_1, dd_2, dd_3, dl_1, dl_2, dl_3 in 4 of 12 folds" not in (out / "report.md").read_text():
        return "wrong_answer: the report does not say which folds failed"
    return None


def _shipped_case(name: str, whole: bool):
    def fn(tmp: Path) -> Verdict:
        exp = EXPERIMENTS / name if whole else _copy(EXPERIMENTS / name, tmp, cut=True)
        out = tmp / "out"
        r = psu(["run", exp, "--out", out, "-q"], tmp, timeout=900)

        def check():
            if r.rc != 0:
                return None
            return _written(out) or (_nested_failures(out) if name == "paper_table6_nested.yaml" else None)
        return judge(r, "valid", check)
    return fn


def _same_on_two_workers(tmp: Path) -> Verdict:
    """The cut-down linear-vs-nonlinear sweep on two processes: the trials of one (times aside)."""
    exp = _copy(EXPERIMENTS / "linear_vs_nonlinear.yaml", tmp, cut=True)
    spec = yaml.safe_load(exp.read_text())
    spec["options"]["repetitions"] = 2
    exp.write_text(yaml.safe_dump(spec))
    one = psu(["run", exp, "--out", tmp / "one", "-q"], tmp, timeout=600)
    two = psu(["run", exp, "--out", tmp / "two", "--workers", "2", "-q"], tmp, timeout=600)


    def check():
        if one.rc != 0:
            return f"refused_wrongly: the one-worker run: {one.stderr.strip()[-160:]}"
        if two.rc != 0:
            return None
        a, b = (json.loads((tmp / d / "results.json").read_text())["trials"] for d in ("one", "two"))
        key = lambda t: json.dumps(t["key"], sort_keys=True)  # noqa: E731
        return None if {key(t): without_timings(t) for t in a} == {key(t): without_timings(t) for t in b} else \
            "wrong_answer: the trials differ between one and two workers"
    return judge(two, "valid", check)


# ---- hostile experiment files --------------------------------------------------------------------

def _refusal(r: Result, match: str | None, out: Path) -> str | None:
    lines = [line for line in r.stderr.splitlines() if line.strip() and not line.startswith("WARNING ")]
    if r.rc != 2:
        return None
    if len(lines) != 1 or not lines[0].startswith("psu-opt"):
        return f"wrong_answer: not one line: {lines[-3:]}"
    if len(lines[0]) > 600:
        return f"wrong_answer: a line of {len(lines[0])} characters"
    if match and not re.search(match, lines[0]):
        return f"wrong_answer: the line does not say /{match}/: {lines[0][:200]}"
    if out.exists():
        return f"partial: {out.name} written by a refused run"
    return None


def _hostile(write: Callable[[Path], Path], expect: str = "refused", match: str | None = None,
             args: Callable[[Path, Path], list] | None = None):
    """A case: ``write(tmp)`` makes the experiment file; refused in one line matching ``match``
    (or ``expect`` "valid"/"either")."""
    def fn(tmp: Path) -> Verdict:
        exp = write(tmp)
        out = tmp / "out"
        argv = args(exp, out) if args else ["run", exp, "--out", out, "-q"]
        r = psu(argv, tmp, timeout=300)
        return judge(r, expect, lambda: _refusal(r, match, out) if r.rc == 2 else
                     (_written(out) if r.rc == 0 and not args else None))
    return fn


def _text(body: str, name: str = "e.yaml"):
    def write(tmp: Path) -> Path:
        (tmp / name).write_text(body)
        return tmp / name
    return write


def _spec(kind: str, options: dict | None = None, config: Path | str = CONFIG, **top):
    def write(tmp: Path) -> Path:
        spec = {"kind": kind, "config": str(config), **top}
        if options is not None:
            spec["options"] = options
        (tmp / "e.yaml").write_text(yaml.safe_dump(spec, sort_keys=False))
        return tmp / "e.yaml"
    return write


def _table6(rows=None, extra: str | None = None, **options):
    """A paper_data experiment on a copy of Table 6 (``rows``: which, 0-based; ``extra``: a line added)."""
    def write(tmp: Path) -> Path:
        lines = TABLE6.read_text().splitlines()
        body = [lines[0]] + [lines[1 + k] for k in (range(12) if rows is None else rows)]
        (tmp / "t6.csv").write_text("\n".join(body + ([extra] if extra else [])) + "\n")
        return _spec("paper_data", {"data": str(tmp / "t6.csv"), **options}, TABLE6_CONFIG)(tmp)
    return write


def _bomb(tmp: Path) -> Path:
    lines = ['a: &a ["x","x","x","x","x","x","x","x","x"]']
    for prev, name in zip("abcdef", "bcdefg"):
        lines.append(f"{name}: &{name} [{','.join([f'*{prev}'] * 9)}]")
    (tmp / "e.yaml").write_text("\n".join(lines + ["kind: [*g]"]) + "\n")
    return tmp / "e.yaml"


def _fifo(which: str):
    def write(tmp: Path) -> Path:
        if which == "experiment":
            os.mkfifo(tmp / "e.yaml")
            return tmp / "e.yaml"
        os.mkfifo(tmp / "t6.csv")
        return _spec("paper_data", {"data": str(tmp / "t6.csv")}, TABLE6_CONFIG)(tmp)
    return write


def _loop(tmp: Path) -> Path:
    (tmp / "a.yaml").symlink_to(tmp / "b.yaml")
    (tmp / "b.yaml").symlink_to(tmp / "a.yaml")
    return tmp / "a.yaml"


def _study(parts_of: Callable[[Path], list[str]]):
    def write(tmp: Path) -> Path:
        return _spec("study", {"parts": parts_of(tmp)})(tmp)
    return write


def _self_study(tmp: Path) -> Path:
    return _spec("study", {"parts": [str(tmp / "e.yaml")]})(tmp)


NINES = "9" * 5000

HOSTILE = [
    ("not_a_mapping", _text("- kind\n- config\n"), "refused", r"e\.yaml: expected a mapping"),
    ("empty_file", _text(""), "refused", r"e\.yaml: expected a mapping"),
    ("binary", lambda t: (t / "e.yaml").write_bytes(b"\xff\xfe\x00k\x00i") and t / "e.yaml", "refused", r"not UTF-8"),
    ("alias_bomb", _bomb, "refused", r"alias bomb"),
    ("nested_2000_deep", _text("a: " + "[" * 2000 + "]" * 2000 + "\n"), "refused", r"nested more than"),
    ("no_kind", _text(f"config: {CONFIG}\n"), "refused", r"e\.yaml: kind: required key is missing"),
    ("kind_a_list", _spec(["study"]), "refused", r"e\.yaml: kind: unknown experiment kind"),
    ("kind_unknown", _spec("calibrate_everything"), "refused", r"e\.yaml: kind: unknown experiment kind"),
    ("top_key_unknown", _spec("verify_error_model", colour="red"), "refused", r"e\.yaml: colour: unknown key"),
    ("seed_negative", _spec("verify_error_model", seed=-1), "refused", r"e\.yaml: seed: expected a non-negative"),
    ("seed_float", _spec("verify_error_model", seed=1.5), "refused", r"e\.yaml: seed: expected a non-negative"),
    ("seed_bool", _spec("verify_error_model", seed=True), "refused", r"e\.yaml: seed: expected a non-negative"),
    ("seed_text", _spec("verify_error_model", seed="0"), "refused", r"e\.yaml: seed: expected a non-negative"),
    ("seed_5000_digits", _text(f"kind: verify_error_model\nconfig: {CONFIG}\nseed: {NINES}\n"), "refused",
     r"e\.yaml:3: an integer of 5000 digits"),
    ("seed_50_digits", _spec("verify_error_model", seed=int("9" * 50)), "either", None),
    ("option_unknown", _spec("verify_error_model", {"bogus": 1}), "refused", r"e\.yaml: options\.bogus: unknown option"),
    ("option_nan", _spec("compensation", {"noise_mm": float("nan")}), "refused", r"e\.yaml: options\.noise_mm"),
    ("option_1e308", _spec("compensation", {"poses": 1e308}), "refused", r"e\.yaml: options\.poses"),
    ("option_5000_digits", _text(f"kind: compensation\nconfig: {CONFIG}\noptions: {{poses: {NINES}}}\n"), "refused",
     r"e\.yaml:3: an integer of 5000 digits"),
    ("option_wrong_type", _spec("paper_data", {"nested": "yes", "compare": [["frame_a"]]}, TABLE6_CONFIG), "refused",
     r"e\.yaml: options\.nested"),
    ("compare_a_string", _spec("paper_data", {"compare": "frame_a"}, TABLE6_CONFIG), "refused", r"options\.compare"),
    ("compare_empty_set", _spec("paper_data", {"compare": [[]]}, TABLE6_CONFIG), "refused", r"options\.compare"),
    ("compare_unknown_name", _table6(compare=[["frame_a"], ["bogus_1"]]), "refused",
     r"e\.yaml: options\.compare\[1\]: unknown error name 'bogus_1'"),
    ("compare_name_twice", _table6(compare=[["frame_a", "frame_a"]]), "refused",
     r"e\.yaml: options\.compare\[0\]: error name 'frame_a' listed twice"),
    ("nested_without_compare", _table6(nested=True), "refused", r"options\.nested: needs the parameter sets"),
    ("nested_only_a_set_that_fails", _table6(nested=True, compare=[NO_FRAME]), "refused",
     r"no candidate parameter set can be fitted without pose 1 .*cannot determine dd_1"),
    ("config_missing", _spec("verify_error_model", config="nope.yaml"), "refused", r"nope\.yaml: cannot read file"),
    ("config_a_directory", _spec("verify_error_model", config="/tmp"), "refused", r"is a directory"),
    ("config_a_number", _text("kind: verify_error_model\nconfig: 5\n"), "refused", r"e\.yaml: config: expected a path"),
    ("config_is_an_experiment", _spec("verify_error_model", config=EXPERIMENTS / "verify_error_model.yaml"), "refused",
     r"verify_error_model\.yaml"),
    ("hexapod_for_paper_data", _spec("paper_data", {"data": str(TABLE6)}, REPO / "configs" / "hexapod.yaml"), "refused",
     r"e\.yaml: kind: paper_data is the 3-PSU&S's"),
    ("experiment_a_fifo", _fifo("experiment"), "refused", r"not a regular file"),
    ("data_a_fifo", _fifo("data"), "refused", r"t6\.csv: not a regular file"),
    ("data_missing", _spec("paper_data", {"data": "nope.csv"}, TABLE6_CONFIG), "refused", r"nope\.csv: cannot read"),
    ("data_a_directory", _spec("paper_data", {"data": "/tmp"}, TABLE6_CONFIG), "refused", r"is a directory"),
    ("data_point_twice", _table6(rows=list(range(12)) + [0]), "refused", r"t6\.csv:14: point 1 appears twice"),
    ("data_nan", _table6(rows=range(11), extra="12,345,20,40,nan,20.1,41.7,345,20,40"), "refused",
     r"t6\.csv:13: column 'psi_before'"),
    ("data_three_poses", _table6(rows=range(3)), "refused", r"t6\.csv: too few poses"),
    ("data_header_only", _table6(rows=[]), "refused", r"t6\.csv: no data rows"),
    ("data_eleven_poses", _table6(rows=range(11)), "valid", None),
    ("data_words", _table6(rows=range(11), extra="12,345,20,forty,1,2,3,4,5,6"), "refused", r"t6\.csv:13"),
    ("study_of_itself", _self_study, "refused", r"studies do not nest"),
    ("study_part_missing", _study(lambda t: ["nope.yaml"]), "refused", r"options\.parts: nope\.yaml"),
    ("study_part_a_directory", _study(lambda t: ["/tmp"]), "refused", r"options\.parts: /tmp"),
    ("study_part_a_config", _study(lambda t: [str(CONFIG)]), "refused", r"options\.parts: .*geometry: unknown key"),
    ("study_part_the_main_job", _study(lambda t: [str(EXPERIMENTS / "full_study.yaml")]), "refused",
     r"studies do not nest"),
    ("criteria_unknown", _spec("pose_planning", {"errors": "tolerance", "criteria": ["D", "Z"], "poses": [16]}),
     "refused", r"e\.yaml: options\.criteria"),
    ("criteria_twice", _spec("pose_planning", {"errors": "tolerance", "criteria": ["D", "D"], "poses": [16]}),
     "refused", r"e\.yaml: options\.criteria"),
    ("limb_4", _spec("verify_error_model", {"limb": 4}), "refused", r"e\.yaml: options\.limb"),
    ("pose_names_mismatch", _spec("verify_error_model", {"pose_names": ["a"]}), "refused", r"e\.yaml: options\.poses_deg"),
    ("grid_zero", _spec("workspace", {"grid": {"psi": 0, "theta": 0, "phi": 0}, "random_poses": 0}), "refused",
     r"e\.yaml: options\.grid"),
    ("methods_empty", _spec("simulate_calibration", {"methods": [], "repetitions": 1}), "refused",
     r"e\.yaml: options\.methods"),
    ("error_scale_1e9", _spec("linear_vs_nonlinear", {"error_scale": [1e9]}), "refused", r"e\.yaml: options\.error_scale"),
    ("one_repetition", _spec("simulate_calibration", {"repetitions": 1, "validation_poses": 10,
                                                      "target_sets": [["T1", "T2", "T3"]], "errors": "tolerance"}),
     "valid", None),
    ("title_30000_characters", _spec("verify_error_model", title="| # <script> " * 2500), "valid", None),
    ("title_a_number", _spec("verify_error_model", title=5), "valid", None),
    ("symlink_loop", _loop, "refused", r"a\.yaml"),
]


def _out_holds_inputs(tmp: Path) -> Verdict:
    """--out the folder that holds the experiment and its data: refused, nothing touched."""
    exp = _table6()(tmp)
    before = sorted(p.name for p in tmp.iterdir())
    r = psu(["run", exp, "--out", tmp, "--force", "-q"], tmp, timeout=120)
    return judge(r, "refused", lambda: None if sorted(p.name for p in tmp.iterdir()) == before
                 else "data_loss: the folder of the inputs changed")


def cases() -> list[Case]:
    out = [Case(AREA, f"shipped_{'whole' if name in WHOLE else 'cut'}_{name[:-5]}", _shipped_case(name, name in WHOLE),
                "refused_wrongly") for name in _shipped()]
    out.append(Case(AREA, "shipped_cut_linear_vs_nonlinear_two_workers", _same_on_two_workers, "wrong_answer"))
    out.append(Case(AREA, "out_is_the_folder_of_the_inputs", _out_holds_inputs, "data_loss"))
    out += [Case(AREA, name, _hostile(write, expect, match), "traceback" if expect == "refused" else "refused_wrongly")
            for name, write, expect, match in HOSTILE]
    return out
