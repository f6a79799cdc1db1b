"""Structure of the experiment kinds: each function short enough to read as one step.

An experiment's ``run`` composes named steps (set-up/fit, validate, tabulate, plot); a function
that grows past the limit is a step that wants splitting.
"""

from __future__ import annotations

import ast
from pathlib import Path

EXPERIMENTS = Path(__file__).resolve().parent.parent / "psu_opt" / "experiments"
#: The most lines a function may span, ``end_lineno - lineno + 1``: signature and docstring included.
MAX_LINES = 45


def long_functions(source: str, limit: int = MAX_LINES) -> list[tuple[str, int]]:
    """(qualified name, length in lines) of every function in ``source`` longer than ``limit``,
    nested functions and methods included."""
    found: list[tuple[str, int]] = []

    def visit(node: ast.AST, prefix: str) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef)):
                name = f"{prefix}{child.name}"
                length = child.end_lineno - child.lineno + 1
                if length > limit:
                    found.append((name, length))
                visit(child, name + ".")
            elif isinstance(child, ast.ClassDef):
                visit(child, f"{prefix}{child.name}.")
            else:
                # Functions can sit inside if/try/with blocks too.
                visit(child, prefix)

    visit(ast.parse(source), "")
    return found


def test_experiment_functions_are_short():
    files = sorted(EXPERIMENTS.glob("*.py"))
    assert files, f"no experiment modules found in {EXPERIMENTS}"
    offenders = [f"{p.name}:{name} ({n} lines)" for p in files for name, n in long_functions(p.read_text())]
    assert not offenders, f"functions longer than {MAX_LINES} lines: " + ", ".join(offenders)


def test_checker_reports_a_long_function():
    body = "\n".join(f"    x{k} = {k}" for k in range(59))
    source = (f"def short():\n    return 1\n\n\ndef long_one():\n{body}\n\n\n"
              f"class Holder:\n    def method(self):\n        def inner():\n{body.replace('    ', '            ')}\n"
              "        return inner\n")
    found = dict(long_functions(source))
    assert found.get("long_one") == 60
    assert "Holder.method" in found and "Holder.method.inner" in found
    assert "short" not in found
