"""The package layers point one way: simgen <- dator <- eval <- bench (scripts on top).

Every import is read from the source with `ast`, including the ones inside functions (a lazy
import is still a dependency), so an upward or circular import fails here and not in review.
So is every string naming a project module where it is imported (importlib.import_module,
__import__, importlib.util.find_spec) or registered (in a constant table, such as a command
table): such a string is an import too. The commands of the layers above simgen register
themselves in pyproject.toml's entry-point group simgen.commands, each from its own layer."""

from __future__ import annotations

import ast
import importlib
import re
import tomllib
from importlib.metadata import entry_points
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LAYERS = {"simgen": 0, "simgen_dator": 1, "simgen_eval": 2, "bench": 3}  # import names
FOLDERS = {"simgen": "simgen", "simgen_dator": "dator", "simgen_eval": "eval", "bench": "bench"}


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    parts[0] = {folder: name for name, folder in FOLDERS.items()}[parts[0]]
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def project_modules() -> dict[str, Path]:
    return {module_name(p): p for top in FOLDERS.values() for p in sorted((ROOT / top).rglob("*.py"))}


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


# A string shaped like a module name: dotted, or "module:attribute".
MODULE_STRING = re.compile(r"^[A-Za-z_]\w*(?:\.\w+)*(?::[\w.]+)?$")
IMPORT_CALLS = {"import_module", "__import__", "find_spec"}
CONSTANT_NAME = re.compile(r"^_?[A-Z][A-Z0-9_]*$")


def named_module(text: str, known: set[str]) -> str | None:
    """The project module a string names: "pkg.mod", "pkg.mod:attr", "pkg:attr" or
    "pkg.mod.attr" (an attribute of a module inside a package); None for any other string."""
    if not MODULE_STRING.match(text) or ("." not in text and ":" not in text):
        return None
    module, colon, _ = text.partition(":")
    if module in known:
        return module
    parent = module.rpartition(".")[0]
    return parent if not colon and "." in parent and parent in known else None


def _docstrings(tree: ast.AST) -> set[int]:
    """ids of the docstring nodes of a module and its classes and functions."""
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Module | ast.ClassDef | ast.FunctionDef | ast.AsyncFunctionDef):
            first = node.body[0] if node.body else None
            if isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant):
                found.add(id(first.value))
    return found


def _strings(node: ast.AST) -> list[ast.Constant]:
    return [n for n in ast.walk(node) if isinstance(n, ast.Constant) and isinstance(n.value, str)]


def _call_name(call: ast.Call) -> str:
    func = call.func
    return func.attr if isinstance(func, ast.Attribute) else getattr(func, "id", "")


def string_imports(tree: ast.AST, known: set[str]) -> set[str]:
    """Project modules named by a string that is imported (the first argument of an import
    call) or registered (anywhere in the value of an UPPER_CASE constant: a table)."""
    found: list[ast.Constant] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Call) and _call_name(node) in IMPORT_CALLS and node.args:
            found += _strings(node.args[0])
        elif isinstance(node, ast.Assign | ast.AnnAssign) and node.value is not None:
            targets = node.targets if isinstance(node, ast.Assign) else [node.target]
            if any(isinstance(t, ast.Name) and CONSTANT_NAME.match(t.id) for t in targets):
                found += _strings(node.value)
    return {m for m in (named_module(s.value, known) for s in found) if m is not None}


def named_modules(tree: ast.AST, known: set[str]) -> set[str]:
    """Project modules named by any string of the code, docstrings aside."""
    skip = _docstrings(tree)
    names = (named_module(s.value, known) for s in _strings(tree) if id(s) not in skip)
    return {m for m in names if m is not None}


def parsed(path: Path) -> ast.AST:
    return ast.parse(path.read_text(), filename=str(path))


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


def test_no_string_import_runs_up_the_layers():
    modules = project_modules()
    known = set(modules)
    upward = [f"{m} names {d} (a string import)" for m, path in sorted(modules.items())
              for d in sorted(string_imports(parsed(path), known)) if layer(d) > layer(m)]
    assert upward == []


def test_no_string_names_a_module_above_its_layer():
    """Not even outside an import or a table: a layer knows nothing of the ones above it."""
    modules = project_modules()
    known = set(modules)
    upward = [f"{m} names {d}" for m, path in sorted(modules.items())
              for d in sorted(named_modules(parsed(path), known)) if layer(d) > layer(m)]
    assert upward == []


@pytest.mark.parametrize("source, expected", [
    ("import importlib\nimportlib.import_module('simgen_eval.localize_cmd')\n", {"simgen_eval.localize_cmd"}),
    ("def f():\n    return __import__('simgen_dator.cli')\n", {"simgen_dator.cli"}),
    ("import importlib.util\nimportlib.util.find_spec('simgen_eval.regression.cli')\n",
     {"simgen_eval.regression.cli"}),
    ("COMMANDS = (('train', 'train DATOR', 'simgen_dator.cli', 'add', 'run'),)\n", {"simgen_dator.cli"}),
    ("COMMANDS = {'bench': 'simgen_eval.regression.cli:COMMAND'}\n", {"simgen_eval.regression.cli"}),
    ("_LOADERS: list = ['simgen_dator.cli.run_train', 'simgen_eval:LAYER']\n",
     {"simgen_dator.cli", "simgen_eval"}),
    ("NOTE = 'see simgen_eval.localize_cmd for the flags'\n", set()),  # a sentence, not a name
    ("FILES = ('eval.json', 'bench.md')\n", set()),  # file names
    ("x = 'simgen_eval.localize_cmd'\n", set()),  # named, but neither imported nor registered
])
def test_string_imports_up_the_layers_are_caught(source, expected):
    found = string_imports(ast.parse(source), set(project_modules()))
    assert found == expected
    assert all(layer(d) > layer("simgen.cli") for d in found)


def test_any_string_naming_a_module_is_found_but_not_a_docstring():
    tree = ast.parse('"""Module: simgen_dator.cli"""\nLABEL = "x"\n'
                     'def f():\n    """simgen_eval.localize_cmd"""\n    return "simgen_eval.commands"\n')
    assert named_modules(tree, set(project_modules())) == {"simgen_eval.commands"}


def pyproject_commands() -> dict[str, str]:
    with open(ROOT / "pyproject.toml", "rb") as f:
        return tomllib.load(f)["project"]["entry-points"]["simgen.commands"]


def test_registered_commands_come_from_the_layer_that_owns_them():
    """Every entry point of simgen.commands names a Command in an existing module above simgen
    (simgen lists its own in simgen.cli.registry.OWN_COMMANDS) whose functions are that module's
    layer's: each layer registers its own commands, none another's."""
    from simgen.cli.registry import OWN_COMMANDS, Command

    modules = project_modules()
    for name, value in pyproject_commands().items():
        module, _, attribute = value.partition(":")
        assert module in modules, f"{name}: no module {module}"
        assert name not in OWN_COMMANDS and layer(module) > layer("simgen"), value
        command = getattr(importlib.import_module(module), attribute)
        assert isinstance(command, Command), value
        owners = {layer(f.__module__) for f in (command.add_arguments, command.run)}
        assert owners == {layer(module)}, f"{name}: {value} registers another layer's command"
    for value in OWN_COMMANDS.values():
        assert value.startswith("simgen.") and value.partition(":")[0] in modules, value


def test_the_installed_metadata_has_pyprojects_commands():
    """simgen reads the group from the installed metadata: after editing pyproject.toml's entry
    points, `pip install --no-deps -e .` brings it up to date."""
    installed = {p.name: p.value for p in entry_points(group="simgen.commands")}
    assert installed == pyproject_commands()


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
    ("import simgen_dator.model\n", {"simgen_dator.model"}),
    ("from simgen_eval.memory import Memory\n", {"simgen_eval.memory"}),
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
