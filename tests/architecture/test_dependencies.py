"""The package graph: dependencies point one way and no module imports itself round a cycle.

``pipeline`` (the DPI-Mapping method) needs numpy, scipy and numba only; the simulator's sensing and
physics (``testbed.sensing``, ``testbed.sim``) need nothing of ``detectors``. Every import counts,
at module level or inside a function, since a lazy import is still a dependency.
"""

from __future__ import annotations

import ast
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("pipeline", "detectors", "testbed")


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _imports(path: Path, module: str) -> set[str]:
    """Absolute names of everything ``path`` imports (relative imports resolved)."""
    tree = ast.parse(path.read_text(), str(path))
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*anchor, base] if base else anchor)
            out.add(base)
            out.update(f"{base}.{a.name}" for a in node.names)  # ``from pkg import module``
    return out


def _graph() -> dict[str, set[str]]:
    modules = {_module_name(p): p for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.py")}
    graph = {}
    for name, path in modules.items():
        graph[name] = {m for m in _imports(path, name) if m in modules and m != name}
    return graph


GRAPH = _graph()
ALL_IMPORTS = {
    _module_name(p): _imports(p, _module_name(p))
    for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.py")
}


def _top(name: str) -> str:
    return name.split(".")[0]


def test_the_graph_was_read():
    """Guards the checks below against an empty or mis-rooted graph."""
    assert "pipeline.mapper" in GRAPH and "testbed.sensing.camera" in GRAPH
    assert "pipeline.kalman" in GRAPH["pipeline.mapper"]


def test_pipeline_imports_only_numpy_scipy_numba_and_itself():
    allowed = {"numpy", "scipy", "numba", "pipeline", "__future__"}
    stdlib = set(sys.stdlib_module_names)
    bad = {
        (mod, imp) for mod, imps in ALL_IMPORTS.items() if _top(mod) == "pipeline"
        for imp in imps if imp and _top(imp) not in allowed | stdlib
    }
    assert not bad, sorted(bad)


@pytest.mark.parametrize("package", ["testbed.sensing", "testbed.sim"])
def test_simulator_parts_import_nothing_from_detectors(package):
    bad = {
        (mod, imp) for mod, imps in ALL_IMPORTS.items()
        if mod == package or mod.startswith(package + ".")
        for imp in imps if _top(imp) == "detectors"
    }
    assert not bad, sorted(bad)


def test_detectors_do_not_depend_on_the_experiments():
    """``detectors`` may use the simulator (camera geometry, renderer, files), never the wiring."""
    wiring = ("testbed.experiments", "testbed.commands", "testbed.swarm", "testbed.cli")
    bad = {
        (mod, imp) for mod, imps in ALL_IMPORTS.items() if _top(mod) == "detectors"
        for imp in imps if imp.startswith(wiring)
    }
    assert not bad, sorted(bad)


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found = []
    counter = 0
    for root in sorted(graph):
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = counter
        counter += 1
        stack.append(root)
        on_stack.add(root)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is not None:
                if child not in index:
                    index[child] = low[child] = counter
                    counter += 1
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(graph[child]))))
                elif child in on_stack:
                    low[node] = min(low[node], index[child])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[node])
            if low[node] == index[node]:
                comp = []
                while True:
                    m = stack.pop()
                    on_stack.discard(m)
                    comp.append(m)
                    if m == node:
                        break
                if len(comp) > 1:
                    found.append(sorted(comp))
    return found


def test_cycle_finder_finds_a_known_cycle():
    g = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}
    assert _cycles(g) == [["a", "b", "c"]]


def _without_package_inits(graph):
    """A package's ``__init__`` re-exporting its own modules is not a cycle of design: drop the
    edges from a package to its own submodules."""
    return {m: {d for d in deps if not d.startswith(m + ".")} for m, deps in graph.items()}


def test_no_import_cycles():
    assert _cycles(_without_package_inits(GRAPH)) == []
