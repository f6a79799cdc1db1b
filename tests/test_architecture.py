"""The package's layers: every module imports only its own layer or the ones below, never in a cycle.

Imports are read from the source with ``ast``, at module level and inside functions alike, so a
lazy import that hides a cycle is caught too.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "psu_opt"

#: Bottom to top. A name is a module or package relative to psu_opt ("" is psu_opt itself); a
#: module belongs to the longest name that is it or a package above it.
LAYERS = [
    ["exceptions"],
    ["", "io"],
    ["kinematics.rotation"],
    ["errors.catalog"],
    ["config"],
    ["kinematics.model", "kinematics"],
    ["errors.chain", "errors"],
    ["error_model", "sensitivity"],
    ["measurement"],
    ["registration"],
    ["model"],
    ["compensation"],
    ["identification"],
    ["validation", "design", "export"],
    ["plots"],
    ["experiments"],
    ["cli", "__main__"],
]


def import_graph(root: Path) -> dict[str, set[str]]:
    """{module: modules of the package it imports}, dotted names; imports of a package that
    contains the importer (its own parents) are left out, since every submodule import runs them."""
    mods = {}
    for f in root.rglob("*.py"):
        parts = f.relative_to(root.parent).with_suffix("").parts
        mods[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = f
    graph = {m: set() for m in mods}
    for m, f in mods.items():
        pkg = m.split(".") if f.name == "__init__.py" else m.split(".")[:-1]
        for node in ast.walk(ast.parse(f.read_text())):
            if isinstance(node, ast.ImportFrom):
                if node.level:
                    base = ".".join(pkg[: len(pkg) - node.level + 1] + ([node.module] if node.module else []))
                else:
                    base = node.module or ""
                targets = [base] + [f"{base}.{a.name}" for a in node.names]
            elif isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            else:
                continue
            graph[m] |= {t for t in targets if t in mods and t != m and not m.startswith(t + ".")}
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan)."""
    index, low, stack, on, out = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def layer_of(module: str) -> int:
    rel = module[len("psu_opt."):] if module.startswith("psu_opt.") else ("" if module == "psu_opt" else module)
    best, layer = -1, None
    for k, names in enumerate(LAYERS):
        for name in names:
            if rel == name or (name and rel.startswith(name + ".")):
                if len(name) > best:
                    best, layer = len(name), k
    if layer is None:
        raise AssertionError(f"{module} is in no layer; add it to LAYERS")
    return layer


def test_the_cycle_finder_finds_cycles_and_only_them():
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert cycles({"a": {"b"}, "b": set(), "c": {"a", "b"}}) == []


def test_a_lazy_import_counts(tmp_path):
    pkg = tmp_path / "pkg"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "low.py").write_text("def f():\n    from pkg.high import g\n    return g\n")
    (pkg / "high.py").write_text("from pkg import low\n")
    assert cycles(import_graph(pkg)) == [["pkg.high", "pkg.low"]]


def test_no_module_imports_another_that_imports_it_back():
    assert cycles(import_graph(PACKAGE)) == []


def test_every_module_imports_only_its_layer_or_lower():
    graph = import_graph(PACKAGE)
    upward = [f"{m} (layer {layer_of(m)}) imports {t} (layer {layer_of(t)})"
              for m, targets in sorted(graph.items()) for t in sorted(targets) if layer_of(t) > layer_of(m)]
    assert upward == []


@pytest.mark.parametrize("module, below", [("psu_opt.identification.calibrate", "psu_opt.model"),
                                           ("psu_opt.validation", "psu_opt.compensation")])
def test_the_model_layer_sits_below_its_consumers(module, below):
    assert layer_of(module) > layer_of(below)
