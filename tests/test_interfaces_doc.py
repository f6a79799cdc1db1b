"""docs/interfaces.md is kept in step with the command line: the same commands, the same flags."""

import argparse
import re

from psu_opt.cli import build_parser
from tests.conftest import ROOT

DOC = ROOT / "docs" / "interfaces.md"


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
