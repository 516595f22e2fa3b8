"""Embedders from outside simgen: `MODULE:FACTORY[:ARG]` specs and the `simgen.embedders`
entry-point group (docs/embedders.md).

A spec `pkg.module:Factory` imports pkg.module from sys.path (the current folder is searched
last, as `python -m` would) and calls `Factory`, a class or any callable returning an embedder;
`pkg.module:Factory:ARG` passes ARG (a string) as its first argument, as `dator:CKPT` passes
CKPT. An installed package may instead declare an entry point, `NAME = "pkg.module:Factory"` in
the group simgen.embedders: then NAME (or NAME:ARG) is the spec. The seed of the run is passed
as `seed=` only to a factory whose signature has a `seed` parameter.

This module knows nothing of simgen_eval.embedders' registry: simgen_eval.embedders asks it for the specs
the registry does not hold. Every failure is a one-line UserError naming the spec.
"""

from __future__ import annotations

import hashlib
import importlib
import importlib.metadata
import inspect
import os
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from simgen.errors import UserError

ENTRY_POINT_GROUP = "simgen.embedders"
SPEC_FORM = "MODULE:FACTORY[:ARG]"


@dataclass(frozen=True)
class PluginSpec:
    """A spec naming a factory outside the registry. spec: as written; module, attr: where the
    factory is (attr may be dotted, Class.method); argument: the :ARG part or None;
    entry_point: the entry point's name when the spec is one."""

    spec: str
    module: str
    attr: str
    argument: str | None
    entry_point: str | None = None

    @property
    def target(self) -> str:
        return f"{self.module}:{self.attr}"


def _one_line(text: object) -> str:
    return " ".join(str(text).split())


def entry_point_embedders() -> dict[str, importlib.metadata.EntryPoint]:
    """The simgen.embedders entry points of the installed distributions (read from sys.path now),
    by name, sorted; where two share a name the first found wins."""
    found: dict[str, importlib.metadata.EntryPoint] = {}
    for entry in importlib.metadata.entry_points(group=ENTRY_POINT_GROUP):
        if ":" not in entry.name:
            found.setdefault(entry.name, entry)
    return dict(sorted(found.items()))


def _dotted(text: str) -> bool:
    return bool(text) and all(part.isidentifier() for part in text.split("."))


def parse_plugin_spec(spec: str, entry_points: dict[str, importlib.metadata.EntryPoint]
                      ) -> PluginSpec | None:
    """The PluginSpec of an entry-point name (NAME[:ARG]) or of MODULE:FACTORY[:ARG]; None for
    anything else (an unknown plain name)."""
    name, sep, rest = spec.partition(":")
    if name in entry_points:
        entry = entry_points[name]
        if not (_dotted(entry.module) and _dotted(entry.attr or "")):
            raise UserError(f"embedder {spec!r}: entry point {name} = {entry.value!r} is not "
                            "MODULE:FACTORY")
        return PluginSpec(spec, entry.module, entry.attr, _argument(spec, rest, sep), name)
    if not sep:
        return None
    attr, sep, argument = rest.partition(":")
    if not (_dotted(name) and _dotted(attr)):
        return None
    return PluginSpec(spec, name, attr, _argument(spec, argument, sep))


def _argument(spec: str, text: str, sep: str) -> str | None:
    if sep and not text:
        raise UserError(f"embedder {spec!r}: nothing after the last ':' (written {SPEC_FORM})")
    return text if sep else None


def _import(plugin: PluginSpec):
    """The factory's module; the current folder is searched after sys.path."""
    cwd = os.getcwd()
    if cwd not in sys.path and "" not in sys.path:
        sys.path.append(cwd)
    try:
        return importlib.import_module(plugin.module)
    except ModuleNotFoundError as exc:
        missing = exc.name or ""
        if plugin.module == missing or plugin.module.startswith(missing + "."):
            raise UserError(f"embedder {plugin.spec!r}: no module named {missing!r} on the "
                            "Python path (the current folder, PYTHONPATH, installed "
                            "packages)") from None
        raise UserError(f"embedder {plugin.spec!r}: importing {plugin.module} failed: "
                        f"{_one_line(exc)}") from None
    except Exception as exc:  # a user's module may raise anything on import
        raise UserError(f"embedder {plugin.spec!r}: importing {plugin.module} failed: "
                        f"{type(exc).__name__}: {_one_line(exc)}") from None


def load_factory(plugin: PluginSpec) -> Callable:
    """The class or callable a plugin spec names (its module imported)."""
    factory = _import(plugin)
    for part in plugin.attr.split("."):
        if not hasattr(factory, part):
            raise UserError(f"embedder {plugin.spec!r}: module {plugin.module} has no attribute "
                            f"{plugin.attr!r}")
        factory = getattr(factory, part)
    if not callable(factory):
        raise UserError(f"embedder {plugin.spec!r}: {plugin.target} is a "
                        f"{type(factory).__name__}, not a class or callable")
    return factory


def takes_keyword(factory: Callable, name: str) -> bool:
    """Whether calling `factory` accepts the keyword `name` (a named parameter, not **kwargs)."""
    try:
        parameters = inspect.signature(factory).parameters
    except (TypeError, ValueError):  # some builtins have no signature
        return False
    parameter = parameters.get(name)
    return parameter is not None and parameter.kind in (inspect.Parameter.POSITIONAL_OR_KEYWORD,
                                                        inspect.Parameter.KEYWORD_ONLY)


def takes_seed(factory: Callable) -> bool:
    """Whether calling `factory` accepts a `seed=` keyword."""
    return takes_keyword(factory, "seed")


def construct(factory: Callable, argument: str | None, seed: int, device: str | None = None):
    """factory(argument, seed=seed, device=device): the argument only when given, the seed and
    the device (when asked for) only when the factory takes them."""
    args = () if argument is None else (argument,)
    keywords = {"seed": seed} if takes_seed(factory) else {}
    if device is not None and takes_keyword(factory, "device"):
        keywords["device"] = device
    return factory(*args, **keywords)


def build_plugin(plugin: PluginSpec, make: Callable[[], object]) -> object:
    """make() (the factory's call), any exception of it a one-line UserError naming the spec;
    the result must have a callable embed(objects)."""
    try:
        embedder = make()
    except UserError as exc:
        raise UserError(f"embedder {plugin.spec!r}: {_one_line(exc)}") from None
    except Exception as exc:  # the factory is the user's code
        raise UserError(f"embedder {plugin.spec!r}: {plugin.target} raised "
                        f"{type(exc).__name__}: {_one_line(exc)}") from None
    if not callable(getattr(embedder, "embed", None)):
        raise UserError(f"embedder {plugin.spec!r}: {plugin.target} returned a "
                        f"{type(embedder).__name__}, which has no embed(objects) method")
    return embedder


def _source_files(module_name: str) -> set[tuple[str, Path]]:
    """(name relative to the package's parent folder, path) of the .py files of the module's
    top-level package folder, or of the module's own file."""
    top = sys.modules.get(module_name.split(".")[0])
    if top is None:
        return set()
    folders = [Path(p) for p in getattr(top, "__path__", [])]
    if folders:
        return {(f.relative_to(folder.parent).as_posix(), f) for folder in folders
                for f in folder.rglob("*.py")}
    file = getattr(top, "__file__", None)
    return {(Path(file).name, Path(file))} if file else set()


def code_identity(plugin: PluginSpec, factory: Callable) -> dict:
    """What a cached result of this embedder depends on: the spec and the factory, and the
    factory's `version` attribute where it declares one, else a digest of the source files of
    the package (or module) defining it."""
    identity = {"spec": plugin.spec, "factory": plugin.target}
    version = getattr(factory, "version", None)
    if version is not None:
        return {**identity, "version": str(version)}
    digest = hashlib.sha256()
    modules = sorted({plugin.module, getattr(factory, "__module__", None) or plugin.module})
    for name, path in sorted(set().union(*(_source_files(m) for m in modules))):
        digest.update(name.encode())
        digest.update(path.read_bytes())
    return {**identity, "code": digest.hexdigest()[:16]}
