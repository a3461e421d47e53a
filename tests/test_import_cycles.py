"""No module in rt/ imports another that imports it back: every import among rt's modules,
at module level or inside a function (read from the source, not run; those only under
``if TYPE_CHECKING:`` are not imports at run time), forms no cycle."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGE = "hilrt.rt"
"""rt/'s package name (pyproject's package-dir)."""


def _module_name(root: Path, path: Path, package: str) -> str:
    parts = path.relative_to(root).with_suffix("").parts
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join((package, *parts))


def _run_time_imports(tree: ast.AST):
    """The Import and ImportFrom nodes of ``tree``, but those under ``if TYPE_CHECKING:``."""
    todo = [tree]
    while todo:
        node = todo.pop()
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            yield node
        elif isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            todo.extend(node.orelse)
            continue
        todo.extend(ast.iter_child_nodes(node))


def import_graph(root: Path, package: str = PACKAGE) -> dict[str, set[str]]:
    """Module -> the modules of ``package`` (the folder ``root``) it imports anywhere in its
    source; ``from a import b`` names the module ``a.b`` when there is one, else ``a``."""
    files = {_module_name(root, p, package): p for p in sorted(root.rglob("*.py"))}
    graph: dict[str, set[str]] = {name: set() for name in files}
    for name, path in files.items():
        is_package = path.name == "__init__.py"
        for node in _run_time_imports(ast.parse(path.read_text(encoding="utf-8"), str(path))):
            targets: list[str] = []
            if isinstance(node, ast.Import):
                targets = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:  # relative: from the importing module's package
                    anchor = name.split(".")[: len(name.split(".")) - node.level + is_package]
                    base = ".".join([*anchor, *([base] if base else [])])
                targets = [
                    f"{base}.{alias.name}" if f"{base}.{alias.name}" in files else base
                    for alias in node.names
                ]
            graph[name].update(t for t in targets if t in files and t != name)
    return graph


def find_cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """One cycle (its modules in import order, the first repeated at the end) per strongly
    connected group of modules (Tarjan's algorithm)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    groups: list[set[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            group = set()
            while True:
                w = stack.pop()
                on_stack.discard(w)
                group.add(w)
                if w == v:
                    break
            if len(group) > 1:
                groups.append(group)

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return sorted(_cycle_in(graph, group) for group in groups)


def _cycle_in(graph: dict[str, set[str]], group: set[str]) -> list[str]:
    """A cycle through the group's first module (a shortest path back to it)."""
    start = min(group)
    paths = {start: [start]}
    frontier = [start]
    while frontier:
        nxt = []
        for v in frontier:
            for w in sorted(graph[v] & group):
                if w == start:
                    return [*paths[v], start]
                if w not in paths:
                    paths[w] = [*paths[v], w]
                    nxt.append(w)
        frontier = nxt
    raise AssertionError(f"no cycle through {start}")  # a strongly connected group has one


def test_no_module_in_rt_imports_one_that_imports_it_back():
    graph = import_graph(ROOT / "rt")
    assert "hilrt.rt.core.batch" in graph["hilrt.rt.core.loop"]  # the tree was read
    cycles = find_cycles(graph)
    assert not cycles, "import cycles in rt/: " + "; ".join(" -> ".join(c) for c in cycles)


def test_a_cycle_through_a_function_level_import_is_found_and_named(tmp_path):
    pkg = tmp_path / "rt"
    (pkg / "core").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "core" / "__init__.py").write_text("")
    (pkg / "core" / "loop.py").write_text("from hilrt.rt.core import batch\n")
    (pkg / "core" / "batch.py").write_text(
        "def run():\n    from hilrt.rt.core.loop import Loop\n    return Loop\n"
    )
    (pkg / "core" / "other.py").write_text("from . import loop\nimport hilrt.rt.core.batch\n")
    (pkg / "a.py").write_text("import json\nfrom hilrt.rt import b\n")
    (pkg / "c.py").write_text(
        "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    import hilrt.rt.d\n"
    )
    (pkg / "d.py").write_text("import hilrt.rt.c\n")
    (pkg / "b.py").write_text("from .core import other\nfrom hilrt.rt.a import x\n")
    graph = import_graph(pkg)
    assert graph["hilrt.rt.core.other"] == {"hilrt.rt.core.loop", "hilrt.rt.core.batch"}
    assert find_cycles(graph) == [
        ["hilrt.rt.a", "hilrt.rt.b", "hilrt.rt.a"],
        ["hilrt.rt.core.batch", "hilrt.rt.core.loop", "hilrt.rt.core.batch"],
    ]
