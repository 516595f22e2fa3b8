"""The package layers point one way: simgen <- dator <- eval <- bench (scripts on top).

Every import is read from the source with `ast`, including the ones inside functions (a lazy
import is still a dependency), so an upward or circular import fails here and not in review."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LAYERS = {"simgen": 0, "dator": 1, "eval": 2, "bench": 3}


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def project_modules() -> dict[str, Path]:
    return {module_name(p): p for top in LAYERS for p in sorted((ROOT / top).rglob("*.py"))}


def imported_modules(path: Path, known: set[str]) -> set[str]:
    """Project modules that `path` imports, resolved to the longest known module name."""
    tree = ast.parse(path.read_text(), filename=str(path))
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
            names.update(f"{node.module}.{alias.name}" for alias in node.names)
    resolved = set()
    for name in names:
        parts = name.split(".")
        for n in range(len(parts), 0, -1):
            candidate = ".".join(parts[:n])
            if candidate in known:
                resolved.add(candidate)
                break
    return resolved


def import_graph() -> dict[str, set[str]]:
    modules = project_modules()
    known = set(modules)
    # A package's own __init__ is not a dependency of its submodules' importers beyond itself.
    return {name: imported_modules(path, known) - {name} for name, path in modules.items()}


def layer(module: str) -> int:
    return LAYERS[module.split(".")[0]]


def test_no_import_runs_up_the_layers():
    upward = [f"{m} imports {d}" for m, deps in sorted(import_graph().items()) for d in sorted(deps)
              if layer(d) > layer(m)]
    assert upward == []


def strongly_connected(graph: dict[str, set[str]]) -> list[list[str]]:
    """Tarjan's algorithm; components of more than one module are import cycles."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_no_circular_imports():
    # A package's __init__ re-exporting its submodules is the one allowed back-edge.
    graph = {m: {d for d in deps if not (m.startswith(d + ".") or d.startswith(m + "."))}
             for m, deps in import_graph().items()}
    cycles = [c for c in strongly_connected(graph) if len(c) > 1]
    assert cycles == []


@pytest.mark.parametrize("source, expected", [
    ("import dator.model\n", {"dator.model"}),
    ("from eval.memory import Memory\n", {"eval.memory"}),
    ("def f():\n    from simgen.export import reid_crops\n", {"simgen.export", "simgen.export.reid_crops"}),
    ("import numpy\n", set()),
])
def test_imports_are_read_inside_functions_too(tmp_path, source, expected):
    path = tmp_path / "m.py"
    path.write_text(source)
    assert imported_modules(path, set(project_modules())) == expected


def test_strongly_connected_finds_a_cycle():
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}
    assert sorted(c for c in strongly_connected(graph) if len(c) > 1) == [["a", "b", "c"]]
