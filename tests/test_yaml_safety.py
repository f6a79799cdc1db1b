"""YAML that a person did not mean: alias bombs, recursive aliases, YAML 1.1 forms, nesting past 100
levels and duplicate keys are refused in one line naming the file and line, in every file psu-opt
reads (issue 24); and no message formats more of a user's value than it shows."""

from __future__ import annotations

import glob
import re
import subprocess
import sys

import pytest
import yaml

from psu_opt.cli import main
from psu_opt.exceptions import InputError
from psu_opt.io import MAX_YAML_ALIAS_NODES, dump_yaml, load_yaml, short_key, short_repr
from tests.conftest import PAPER_CONFIG, ROOT, assert_one_line as _one_line, paper_config_file as _config

POSES = ROOT / "experiments" / "poses_54.csv"
TARGETS = ROOT / "experiments" / "targets_12.csv"
MODEL = ROOT / "tests" / "data" / "schema1" / "model_v1.yaml"


def _bomb(width: int = 9, depth: int = 9) -> str:
    """A "billion laughs" flow sequence on one line: ``width ** depth`` strings once expanded."""
    levels = ["&l0 [" + ", ".join(["lol"] * width) + "]"]
    levels += [f"&l{k} [" + ", ".join([f"*l{k - 1}"] * width) + "]" for k in range(1, depth)]
    return "[" + ", ".join(levels) + "]"


def _with_value(doc: dict, keys: tuple, value_text: str) -> tuple[str, int]:
    """YAML text of ``doc`` with the value at ``keys`` written as ``value_text``, and its line."""
    node = doc
    for k in keys[:-1]:
        node = node[k]
    node[keys[-1]] = "PLACEHOLDER"
    text = yaml.safe_dump(doc, sort_keys=False)
    line = next(n for n, t in enumerate(text.splitlines(), 1) if "PLACEHOLDER" in t)
    return text.replace("PLACEHOLDER", value_text), line


def _config_doc():
    return yaml.safe_load(PAPER_CONFIG.read_text())


def _errors_doc():
    return {"errors": {"dd_1": 0.3, "dl_1": -0.2}}


def _experiment_doc():
    return {"kind": "workspace", "config": str(PAPER_CONFIG),
            "options": {"grid": {"psi": 4, "theta": 3, "phi": 2}, "random_poses": 20, "margin_deg": 5.0}}


def _model_doc():
    return yaml.safe_load(MODEL.read_text())


# Every kind of YAML file a command reads, the key the bomb goes to, and the command that reads it.
FILES = {
    "config": (_config_doc, ("geometry", "a_mm"),
               lambda f, out: ["compensate", str(f), str(TARGETS), "--out", str(out)]),
    "errors": (_errors_doc, ("errors", "dd_1"),
               lambda f, out: ["simulate", str(PAPER_CONFIG), str(POSES), "--errors", str(f), "--out", str(out)]),
    "experiment": (_experiment_doc, ("options", "grid", "psi"),
                   lambda f, out: ["run", str(f), "--out", str(out), "-q"]),
    "model": (_model_doc, ("identified", "dd_1", "value"),
              lambda f, out: ["predict", str(f), str(ROOT / "tests" / "data" / "schema1" / "poses.csv"),
                              "--out", str(out)]),
}


@pytest.mark.parametrize("kind", sorted(FILES))
def test_an_alias_bomb_is_refused_at_its_line_by_the_loader(tmp_path, kind):
    make, keys, _ = FILES[kind]
    text, line = _with_value(make(), keys, _bomb())
    path = tmp_path / f"{kind}.yaml"
    path.write_text(text)
    with pytest.raises(InputError) as err:
        load_yaml(path)
    msg = str(err.value)
    assert "\n" not in msg and msg.startswith(f"{path}:{line}: alias *l")
    assert f"past {MAX_YAML_ALIAS_NODES:,} nodes" in msg


@pytest.mark.parametrize("kind", sorted(FILES))
def test_an_alias_bomb_in_every_file_a_command_reads_is_one_line_and_no_output(tmp_path, capsys, kind):
    make, keys, argv = FILES[kind]
    text, line = _with_value(make(), keys, _bomb())
    path, out = tmp_path / f"{kind}.yaml", tmp_path / "out"
    path.write_text(text)
    assert main(argv(path, out)) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"{path}:{line}: alias *l" in err, err
    assert not out.exists() and [p.name for p in tmp_path.iterdir()] == [path.name]


def test_an_alias_bomb_returns_promptly_through_the_command_line(tmp_path):
    """The whole command in its own process, with a generous limit: a hang fails here, not forever."""
    text, line = _with_value(_config_doc(), ("geometry", "a_mm"), _bomb(12, 12))
    path = tmp_path / "cfg.yaml"
    path.write_text(text)
    done = subprocess.run([sys.executable, "-m", "psu_opt", "compensate", str(path), str(TARGETS), "--out",
                           str(tmp_path / "c.csv")], capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert done.returncode == 2 and done.stderr.count("\n") == 1 and f"cfg.yaml:{line}: alias" in done.stderr


@pytest.mark.parametrize("text, line, match", [
    ("a: &a [1, *a]\n", 1, r"alias \*a refers to the node that contains it"),
    ("a: &a {b: [*a]}\n", 1, r"alias \*a refers to the node that contains it"),
    # Mappings bomb as well as lists; the line is that of the alias that crosses the bound.
    ("x0: &m0 {" + ", ".join(f"k{i}: v" for i in range(10)) + "}\n"
     + "".join(f"x{k}: &m{k} {{" + ", ".join(f"k{i}: *m{k - 1}" for i in range(10)) + "}\n" for k in range(1, 8)),
     5, r"alias \*m3 expands the document past"),
    ("a: &a [x]\nb: {<<: *a}\n", 2, r"'<<' merge keys are YAML 1.1 only"),
])
def test_recursive_aliases_mapping_bombs_and_merge_keys(tmp_path, text, line, match):
    path = tmp_path / "f.yaml"
    path.write_text(text)
    with pytest.raises(InputError, match=rf"^{re.escape(str(path))}:{line}: {match}"):
        load_yaml(path)


def test_aliases_a_person_writes_still_load(tmp_path, cfg):
    """A target's coordinates given once and reused, and a modest shared block: read as written."""
    text = PAPER_CONFIG.read_text()
    doc = _config_doc()
    first = next(iter(doc["tracker"]["targets_mm"]))
    doc["tracker"]["targets_mm"][first] = "PLACEHOLDER"
    text = yaml.safe_dump(doc, sort_keys=False).replace("PLACEHOLDER", "&p " + str(cfg.tracker.targets_mm[0]).replace(
        "(", "[").replace(")", "]"))
    text += "\n# a shared block, used a hundred times\n"
    path = tmp_path / "cfg.yaml"
    path.write_text(text)
    assert load_yaml(path) == yaml.safe_load(text)
    path.write_text("a: &a [1.5, 2.5, 3.5]\nb: [" + ", ".join(["*a"] * 100) + "]\n")
    assert load_yaml(path)["b"] == [[1.5, 2.5, 3.5]] * 100


# Every YAML 1.1 form that YAML 1.2 reads otherwise: what the message says it is, and what to write.
YAML11 = [
    ("0240", r"'0240' is a YAML 1\.1 octal integer, 160, and YAML 1\.2 reads it as 240; write 240"),
    ("-017", r"'-017' is a YAML 1\.1 octal integer, -15, and YAML 1\.2 reads it as -17; write -17"),
    ("2:40", r"'2:40' is a YAML 1\.1 base-60 number, 160, and text in YAML 1\.2; write 160, or quote it"),
    ("1:30.5", r"'1:30\.5' is a YAML 1\.1 base-60 number, 90\.5"),
    ("1_60", r"'1_60' is read as 160 by YAML 1\.1, which drops underscores, and as text by YAML 1\.2; write 160"),
    ("1_000.5", r"'1_000\.5' is read as 1000\.5 by YAML 1\.1"),
    ("0x1F", r"'0x1F' is a hexadecimal integer, 31; write 31"),
    ("0b101", r"'0b101' is a YAML 1\.1 binary integer, 5, and text in YAML 1\.2; write 5"),
    ("08", r"'08' has a leading zero: YAML 1\.1 reads it as text and YAML 1\.2 as 8; write 8"),
    ("on", r"'on' is read as the boolean true by YAML 1\.1 and as text by YAML 1\.2; write true for the boolean, "
           r"or quote it \('on'\) for text"),
    ("NO", r"'NO' is read as the boolean false by YAML 1\.1"),
    ("yes", r"'yes' is read as the boolean true"),
    ("Off", r"'Off' is read as the boolean false"),
]


@pytest.mark.parametrize("kind", sorted(FILES))
@pytest.mark.parametrize("form, match", YAML11)
def test_yaml11_forms_are_refused_naming_the_line_and_what_to_write(tmp_path, kind, form, match):
    make, keys, _ = FILES[kind]
    text, line = _with_value(make(), keys, form)
    path = tmp_path / f"{kind}.yaml"
    path.write_text(text)
    with pytest.raises(InputError, match=rf"^{re.escape(str(path))}:{line}: {match}"):
        load_yaml(path)


def test_a_yaml11_boolean_as_a_key_and_through_a_command(tmp_path, capsys):
    path = tmp_path / "e.yaml"
    path.write_text("errors:\n  dd_1: 0.3\n  on: 0.1\n")
    assert main(["simulate", str(PAPER_CONFIG), str(POSES), "--errors", str(path), "--out",
                 str(tmp_path / "d.csv")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"e.yaml:3: 'on' is read as the boolean true by YAML 1.1" in err
    assert not (tmp_path / "d.csv").exists()


@pytest.mark.parametrize("text, value", [
    ("1.6e2", 160.0), ("-1e-3", -0.001), ("160", 160), ("-7", -7), ("0", 0), ("0.5", 0.5), ("+2.5", 2.5),
    ("true", True), ("False", False), ("TRUE", True), (".inf", float("inf")), ("~", None),
    ("y", "y"), ("n", "n"), ("0o17", "0o17"), ("'0240'", "0240"), ('"on"', "on"), ("'2:40'", "2:40"),
])
def test_yaml12_forms_read_as_yaml12_does(tmp_path, text, value):
    path = tmp_path / "f.yaml"
    path.write_text(f"a: {text}\n")
    assert load_yaml(path) == {"a": value}


def test_an_integer_too_long_to_convert_is_one_line(tmp_path):
    path = tmp_path / "f.yaml"
    path.write_text("a:\n  b: " + "7" * 5000 + "\n")
    with pytest.raises(InputError, match=rf"^{re.escape(str(path))}:2: an integer of 5000 digits"):
        load_yaml(path)


def test_every_yaml_file_in_the_repository_still_reads_as_before():
    files = [f for pattern in ("configs", "experiments", "psu_opt/data", "tests/data")
             for f in glob.glob(str(ROOT / pattern / "**" / "*.yaml"), recursive=True)]
    assert len(files) >= 15
    for f in files:
        assert load_yaml(f) == yaml.safe_load(open(f, encoding="utf-8")), f


def test_what_psu_opt_writes_it_reads_back_the_same(tmp_path):
    doc = {"names": ["08", "1.6e2", "1e5", "on", "0240", "2:40", "1_0", "y", "T1"], "x": 1.6e2, "ok": True}
    path = tmp_path / "f.yaml"
    path.write_text(dump_yaml(doc))
    assert load_yaml(path) == doc


class Counted:
    """An element that counts how often a message formats it."""

    calls = 0

    def __repr__(self) -> str:
        Counted.calls += 1
        return "c"


@pytest.fixture
def counted():
    Counted.calls = 0
    return [Counted()] * 100_000


def test_short_repr_walks_no_more_than_it_shows(counted):
    expected = repr([Counted()] * 30)[:60] + "..."
    Counted.calls = 0
    assert short_repr(counted) == expected and Counted.calls <= 25
    nested = counted
    for _ in range(8):
        nested = [nested] * 100
    assert short_repr({"k": nested}, 30).startswith("{'k': [[[[[[[[[c, c") and Counted.calls <= 60
    loop: list = []
    loop.append(loop)
    assert short_repr(loop, 10) == "[" * 10 + "..."
    assert short_repr(10 ** 5000).startswith("<an integer of about 5001 digits")
    assert short_key("k" * 100, 10) == "k" * 10 + "..." and short_key(3) == "3"
    for v in ([], (), (1,), {1: [2, (3,)]}, "a'b", None, 1.5, {2}, set()):
        assert short_repr(v) == repr(v)


def test_every_message_bounds_the_value_it_shows(counted, cfg):
    """Config, errors, experiment options and model files: a huge value, one short line."""
    from psu_opt.config import config_from_dict, config_to_dict
    from psu_opt.mechanisms import build_catalog
    from psu_opt.experiments.options import read_options
    from psu_opt.experiments.planning import PlanningOptions
    from psu_opt.experiments.verify import VerifyOptions
    from psu_opt.experiments.workspace import WorkspaceOptions
    from psu_opt.manipulator import model_from_dict

    doc = config_to_dict(cfg)
    cases = [
        lambda: config_from_dict({**doc, "geometry": {**doc["geometry"], "a_mm": counted}}, source="c.yaml"),
        lambda: config_from_dict({**doc, "identification": {"method": counted}}, source="c.yaml"),
        lambda: build_catalog(cfg).vector({"dd_1": counted}, where="e.yaml: errors"),
        lambda: build_catalog(cfg).subset([counted], where="identification.parameters"),
        lambda: read_options("x.yaml", WorkspaceOptions, {"random_poses": counted}),
        lambda: read_options("x.yaml", VerifyOptions, {"scales": counted}),
        lambda: read_options("x.yaml", PlanningOptions, {"poses": counted}),
        lambda: model_from_dict({**_model_doc(), "psu_opt_model": counted}, "m.yaml"),
    ]
    for case in cases:
        Counted.calls = 0
        with pytest.raises(InputError) as err:
            case()
        assert Counted.calls <= 30 and len(str(err.value)) < 300 and "\n" not in str(err.value), str(err.value)


def test_a_yaml_exponent_without_a_point_is_a_number(tmp_path):
    cfg = _config(tmp_path, text=PAPER_CONFIG.read_text().replace("a_mm: 160.0", "a_mm: 1.6e2"))
    assert main(["compensate", str(cfg), str(TARGETS), "--out", str(tmp_path / "o.csv")]) == 0


def test_yaml_nested_more_than_100_levels_deep_is_refused(tmp_path, capsys):
    cfg = _config(tmp_path, text="geometry: " + "[" * 20000 + "]" * 20000 + "\n")
    _one_line(capsys, main(["compensate", str(cfg), str(TARGETS), "--out", str(tmp_path / "o.csv")]),
              r"cfg\.yaml: nested more than 100 levels deep")


def test_a_duplicate_yaml_key_is_refused_naming_its_line(tmp_path, capsys):
    cfg = _config(tmp_path, text=PAPER_CONFIG.read_text().replace("  a_mm: 160.0", "  a_mm: 160.0\n  a_mm: 170.0"))
    _one_line(capsys, main(["compensate", str(cfg), str(TARGETS), "--out", str(tmp_path / "o.csv")]),
              r"cfg\.yaml: malformed YAML at line \d+.*duplicate key 'a_mm'")
