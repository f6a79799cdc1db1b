"""The package's import graph has no cycles, between modules nor between packages.

Imports are read from the source with ``ast``, at module level and inside functions alike, so a
lazy import that hides a cycle is caught too. The module graph is then collapsed to psu_opt's
top-level packages and modules (``psu_opt.mechanisms.psu_s.chain`` counts as ``psu_opt.mechanisms``), and
that graph must be acyclic as well: no package may import one that imports it back, whichever
modules the two imports run through. No layer table is drawn; the order is whatever the graph is.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "psu_opt"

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


def package_of(module: str) -> str:
    """The top-level package or module of psu_opt that ``module`` belongs to (psu_opt itself: "psu_opt")."""
    return ".".join(module.split(".")[:2])


def package_graph(graph: dict[str, set[str]]) -> dict[str, set[str]]:
    """``graph`` collapsed to top-level packages; imports within one package are left out."""
    out: dict[str, set[str]] = {}
    for m, targets in graph.items():
        p = package_of(m)
        out.setdefault(p, set()).update(package_of(t) for t in targets if package_of(t) != p)
    return out


def reaches(graph: dict[str, set[str]], start: str, goal: str) -> bool:
    """Whether ``start`` imports ``goal``, directly or through other modules."""
    seen, todo = set(), [start]
    while todo:
        v = todo.pop()
        if v == goal:
            return True
        if v not in seen:
            seen.add(v)
            todo.extend(graph.get(v, ()))
    return False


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


def test_a_cycle_between_packages_counts_though_no_module_imports_back(tmp_path):
    pkg = tmp_path / "pkg"
    for sub in ("a", "b"):
        (pkg / sub).mkdir(parents=True)
        (pkg / sub / "__init__.py").write_text("")
    (pkg / "__init__.py").write_text("")
    (pkg / "a" / "low.py").write_text("")
    (pkg / "a" / "high.py").write_text("from pkg.b import mid\n")
    (pkg / "b" / "mid.py").write_text("from pkg.a import low\n")
    graph = import_graph(pkg)
    assert cycles(graph) == []
    assert cycles(package_graph(graph)) == [["pkg.a", "pkg.b"]]


def test_no_package_imports_another_that_imports_it_back():
    assert cycles(package_graph(import_graph(PACKAGE))) == []


def test_the_setup_records_import_nothing_of_the_package():
    assert import_graph(PACKAGE)["psu_opt.setup_records"] == set()


@pytest.mark.parametrize("consumer, below", [("psu_opt.identification.calibrate", "psu_opt.manipulator"),
                                             ("psu_opt.validation", "psu_opt.compensation"),
                                             ("psu_opt.config", "psu_opt.catalog"),
                                             ("psu_opt.config", "psu_opt.mechanisms"),
                                             ("psu_opt.mechanisms.psu_s.chain", "psu_opt.mechanisms.psu_s.kinematics")])
def test_a_consumer_sits_above_what_it_uses(consumer, below):
    graph = import_graph(PACKAGE)
    assert reaches(graph, consumer, below)
    assert not reaches(graph, below, consumer)


def mechanism_packages() -> list[str]:
    """The mechanism packages: psu_opt.mechanisms.<name>, one directory each."""
    root = PACKAGE / "mechanisms"
    return sorted(f"psu_opt.mechanisms.{d.name}" for d in root.iterdir() if (d / "__init__.py").exists())


def test_only_the_registry_reaches_into_a_mechanism_package():
    """The seam: a mechanism's package is imported by itself and by the registry, by no one else;
    the rest of psu_opt reaches a machine through psu_opt.mechanisms and its interface."""
    graph = import_graph(PACKAGE)
    packages = mechanism_packages()
    assert "psu_opt.mechanisms.psu_s" in packages
    for mech in packages:
        outside = sorted(m for m, targets in graph.items()
                         if m != "psu_opt.mechanisms" and not (m == mech or m.startswith(mech + "."))
                         and any(t == mech or t.startswith(mech + ".") for t in targets))
        assert outside == [], f"{mech} is imported from outside its package: {outside}"


def test_a_mechanism_package_imports_nothing_above_the_registry():
    """A mechanism's modules import only the shared layers beneath the registry (so that a new one
    cannot close a cycle through the config, the measurement model or the command line)."""
    allowed = {"psu_opt.catalog", "psu_opt.disk_cache", "psu_opt.exceptions", "psu_opt.io", "psu_opt.numerics",
               "psu_opt.reader", "psu_opt.rotation", "psu_opt.sampled_maximum", "psu_opt.setup_records", "psu_opt.mechanisms.interface"}
    graph = import_graph(PACKAGE)
    for mech in mechanism_packages():
        for m, targets in graph.items():
            if m == mech or m.startswith(mech + "."):
                above = sorted(t for t in targets if not (t == mech or t.startswith(mech + "."))
                               and not any(t == a or t.startswith(a + ".") for a in allowed))
                assert above == [], f"{m} imports {above}"
        # ...and not the registry itself, which imports every mechanism (the graph leaves out imports
        # of a module's own parents, so read the source).
        for f in (PACKAGE / "mechanisms" / mech.rsplit(".", 1)[1]).rglob("*.py"):
            for node in ast.walk(ast.parse(f.read_text())):
                if isinstance(node, ast.ImportFrom) and not node.level:
                    assert node.module != "psu_opt.mechanisms", f"{f} imports the registry"


def test_the_seam_rule_catches_a_reach_into_a_mechanism(tmp_path):
    pkg = tmp_path / "psu_opt"
    (pkg / "mechanisms" / "toy").mkdir(parents=True)
    for f in ("__init__.py", "mechanisms/__init__.py", "mechanisms/toy/__init__.py", "mechanisms/toy/kin.py"):
        (pkg / f).write_text("")
    (pkg / "mechanisms" / "__init__.py").write_text("from psu_opt.mechanisms.toy import kin\n")
    (pkg / "measurement.py").write_text("from psu_opt.mechanisms.toy.kin import x\n")
    graph = import_graph(pkg)
    assert "psu_opt.mechanisms.toy.kin" in graph["psu_opt.measurement"]
    assert "psu_opt.mechanisms.toy" in graph["psu_opt.mechanisms"]
