"""docs/interfaces.md is kept in step with the command line (the same commands, the same flags)
and with the copy that ships in the package (psu_opt/data/interfaces.md), which --help names."""

import argparse
import fnmatch
import re
import tomllib
from pathlib import Path

from psu_opt.cli import build_parser, contract_path
from tests.conftest import ROOT

DOC = ROOT / "docs" / "interfaces.md"
SHIPPED = ROOT / "psu_opt" / "data" / "interfaces.md"
#: What a user does not have: the project's own working files.
STALE = ("INTERFACES.md", "PAPER_NOTES", "shared/")


def _documented() -> dict[str, set[str]]:
    """{command: flags} from the command table of the doc."""
    out = {}
    for line in DOC.read_text().splitlines():
        m = re.match(r"\| `psu-opt (\w+) (.*?)` \|", line)
        if m:
            out[m.group(1)] = set(re.findall(r"(?<![\w-])(--?[a-z][\w-]*)", m.group(2))) - set(COMMON)
    return out


#: Flags every command takes, documented once beside the table.
COMMON = ("-h", "--help", "-v", "--verbose", "-q", "--quiet")


def _implemented() -> dict[str, set[str]]:
    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    return {name: {o for act in p._actions for o in act.option_strings if o not in COMMON}
            for name, p in sub.choices.items()}


def test_the_doc_lists_every_command_and_no_other():
    assert sorted(_documented()) == sorted(_implemented())


def test_the_doc_lists_every_flag_of_every_command_and_no_other():
    doc, cli = _documented(), _implemented()
    assert {c: sorted(doc[c]) for c in cli} == {c: sorted(cli[c]) for c in cli}


def test_the_shipped_contract_is_docs_interfaces_md():
    """The contract is kept once: the package's copy is a link to docs/interfaces.md, which a wheel
    takes as a file (setuptools follows the link)."""
    assert SHIPPED.is_symlink() and SHIPPED.resolve() == DOC.resolve(), (
        "psu_opt/data/interfaces.md should be a symbolic link to ../../docs/interfaces.md (the contract kept once)")
    assert SHIPPED.read_bytes() == DOC.read_bytes()


def test_the_wheel_takes_the_contract():
    """setuptools' package-data for psu_opt matches data/interfaces.md (a wheel built with
    `pip wheel --no-deps .` holds psu_opt/data/interfaces.md)."""
    patterns = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["package-data"]["psu_opt"]
    assert any(fnmatch.fnmatch("data/interfaces.md", p) for p in patterns), patterns


def _helps() -> dict[str, str]:
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return {"psu-opt": parser.format_help(), **{name: p.format_help() for name, p in sub.choices.items()}}


def test_help_names_where_the_installed_contract_is():
    path = contract_path()
    assert Path(path).resolve() == SHIPPED.resolve()
    assert path in " ".join(_helps()["psu-opt"].split())  # wrapped at spaces only, never inside the path


def test_no_help_text_doc_or_source_names_files_a_user_does_not_have():
    found = {name: s for name, text in _helps().items() for s in STALE if s in text}
    files = [ROOT / "README.md", ROOT / "experiments" / "README.md", DOC, SHIPPED,
             *sorted((ROOT / "experiments").glob("*.yaml")), *sorted((ROOT / "psu_opt").rglob("*.py"))]
    found |= {str(f.relative_to(ROOT)): s for f in files for s in STALE if s in f.read_text(encoding="utf-8")}
    assert not found
