"""The shape of the code a newcomer reads: the packages stay split by concern.

simgen/'s top level holds at most ten modules beside its subpackages; no module of simgen/,
dator/ or eval/ passes 600 lines and no function or method passes 80 (docstring included):
past that a module is two concerns and a function two steps."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("simgen", "dator", "eval")
MAX_MODULE_LINES = 600
MAX_FUNCTION_LINES = 80
MAX_TOP_LEVEL_MODULES = 10


def sources() -> list[Path]:
    return sorted(p for top in PACKAGES for p in (ROOT / top).rglob("*.py"))


def shown(path: Path) -> str:
    return str(path.relative_to(ROOT)) if path.is_relative_to(ROOT) else path.name


def long_functions(path: Path, limit: int) -> list[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
            start = node.decorator_list[0].lineno if node.decorator_list else node.lineno
            length = node.end_lineno - start + 1
            if length > limit:
                found.append(f"{shown(path)}:{node.lineno} {node.name} ({length} lines)")
    return found


def test_simgen_top_level_is_small():
    modules = sorted(p.name for p in (ROOT / "simgen").glob("*.py") if p.name != "__init__.py")
    assert len(modules) <= MAX_TOP_LEVEL_MODULES, modules


def test_no_module_is_two_concerns():
    long = [f"{shown(p)} ({n} lines)" for p in sources()
            if (n := len(p.read_text().splitlines())) > MAX_MODULE_LINES]
    assert long == []


def test_no_function_is_two_steps():
    assert [f for p in sources() for f in long_functions(p, MAX_FUNCTION_LINES)] == []


def test_the_function_check_counts_decorators_and_bodies(tmp_path):
    body = "\n".join(f"    x{i} = {i}" for i in range(80))
    path = tmp_path / "m.py"
    path.write_text(f"import functools\n\n\n@functools.cache\ndef f():\n{body}\n\n\ndef g():\n    pass\n")
    assert [line.split()[1] for line in long_functions(path, 80)] == ["f"]
    assert long_functions(path, 82) == []
