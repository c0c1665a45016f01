"""The package's import graph has no cycle.

The nodes are softac's top-level units: the package itself (``softac/__init__.py``), each top-level module
(``softac.sweep``) and each subpackage (``softac.nets``, all its modules together). An edge is any import of
one unit by another, wherever it stands (a module's top, a function's body, a ``TYPE_CHECKING`` block): an
import moved into a function still makes the two units depend on each other, it only hides the cycle until a
call runs into a half-initialised module. Parsed with ``ast``, nothing imported, so the test takes milliseconds.
"""

from __future__ import annotations

import ast
from collections import defaultdict
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src"
PACKAGE = "softac"


def _unit(module: str) -> str:
    """``softac.nets.heads`` -> ``softac.nets``; ``softac`` stays ``softac``."""
    return ".".join(module.split(".")[:2])


def _is_submodule(src: Path, name: str) -> bool:
    root = src / PACKAGE
    return (root / name).is_dir() or (root / f"{name}.py").is_file()


def _imported(src: Path, node: ast.Import | ast.ImportFrom, module: str, is_package: bool) -> list[str]:
    """The modules ``node`` (in ``module``) imports, relative imports resolved; ``from softac import x`` is
    ``softac.x`` where ``x`` is a module or subpackage, else ``softac`` itself."""
    if isinstance(node, ast.Import):
        return [a.name for a in node.names]
    if node.level:
        base = module.split(".") if is_package else module.split(".")[:-1]
        base = base[:len(base) - (node.level - 1)]
        target = ".".join(base + ([node.module] if node.module else []))
    else:
        target = node.module or ""
    if target == PACKAGE:
        return [f"{PACKAGE}.{a.name}" if _is_submodule(src, a.name) else PACKAGE for a in node.names]
    return [target]


def import_graph(src: Path = SRC) -> dict[str, dict[str, list[str]]]:
    """``graph[a][b]``: where (``path:line``) unit ``a`` imports unit ``b``."""
    graph: dict[str, dict[str, list[str]]] = defaultdict(lambda: defaultdict(list))
    for path in sorted((src / PACKAGE).rglob("*.py")):
        parts = list(path.relative_to(src).with_suffix("").parts)
        is_package = parts[-1] == "__init__"
        module = ".".join(parts[:-1] if is_package else parts)
        here = _unit(module)
        graph[here]  # every unit is a node, importing or not
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
            if not isinstance(node, (ast.Import, ast.ImportFrom)):
                continue
            for target in _imported(src, node, module, is_package):
                if target == PACKAGE or target.startswith(PACKAGE + "."):
                    there = _unit(target)
                    if there != here:
                        graph[here][there].append(f"{path.relative_to(src)}:{node.lineno}")
    return graph


def cycles(graph) -> list[list[str]]:
    """The strongly connected components of more than one unit (Tarjan), each as one cycle through them."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    found = []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(_cycle_through(graph, set(component)))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def _cycle_through(graph, component: set[str]) -> list[str]:
    """One cycle inside ``component``: from its first unit, a shortest path back to it."""
    start = min(component)
    paths = {start: [start]}
    frontier = [start]
    while frontier:
        nxt = []
        for v in frontier:
            for w in sorted(graph[v]):
                if w == start:
                    return paths[v] + [start]
                if w in component and w not in paths:
                    paths[w] = paths[v] + [w]
                    nxt.append(w)
        frontier = nxt
    raise AssertionError(f"no cycle in {component}")  # a strongly connected component always has one


def describe(graph, cycle: list[str]) -> str:
    return " -> ".join(cycle) + "  (" + "; ".join(
        f"{a} -> {b} at {', '.join(graph[a][b])}" for a, b in zip(cycle, cycle[1:])) + ")"


def test_the_package_import_graph_has_no_cycle():
    graph = import_graph()
    assert len(graph) > 20, sorted(graph)  # the scan found the package's units
    found = cycles(graph)
    assert not found, "import cycles between softac's units:\n" + "\n".join(describe(graph, c) for c in found)


def _write(root: Path, files: dict[str, str]) -> Path:
    for name, text in files.items():
        path = root / PACKAGE / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    return root


def test_the_scan_sees_function_level_relative_and_package_imports(tmp_path):
    src = _write(tmp_path, {
        "__init__.py": "from softac.a import f\n",
        "a.py": "def f():\n    from softac import __version__\n",
        "b/__init__.py": "from .c import g\n",
        "b/c.py": "def g():\n    import softac.d\n",
        "d.py": "from softac.b.c import g\n",
        "e.py": "from softac import a\n",
    })
    graph = import_graph(src)
    assert {a: sorted(b) for a, b in graph.items()} == {
        "softac": ["softac.a"], "softac.a": ["softac"], "softac.b": ["softac.d"], "softac.d": ["softac.b"],
        "softac.e": ["softac.a"]}
    assert sorted(cycles(graph)) == [["softac", "softac.a", "softac"], ["softac.b", "softac.d", "softac.b"]]
    assert describe(graph, ["softac.b", "softac.d", "softac.b"]) == (
        "softac.b -> softac.d -> softac.b  (softac.b -> softac.d at softac/b/c.py:2; "
        "softac.d -> softac.b at softac/d.py:1)")


@pytest.mark.parametrize("edges, expected", [
    ({"a": ["b"], "b": ["c"], "c": []}, []),
    ({"a": ["b"], "b": ["c"], "c": ["a"]}, [["a", "b", "c", "a"]]),
])
def test_cycles_finds_a_longer_cycle_and_none_in_a_chain(edges, expected):
    graph = defaultdict(lambda: defaultdict(list), {a: {b: ["x:1"] for b in bs} for a, bs in edges.items()})
    assert cycles(graph) == expected
