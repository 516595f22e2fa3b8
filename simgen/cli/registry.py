"""The commands of `simgen`, found without importing them: simgen's own (OWN_COMMANDS) and those
that other packages register in the entry-point group `simgen.commands`.

A command is a `Command` object (its help text, a function adding its arguments to an argparse
parser, and the function that runs it) named by "module:attribute". Only the command that runs is
imported; `simgen --help` imports them all. A registered command whose package is not installed
is left out.
"""

from __future__ import annotations

import argparse
import importlib
from collections.abc import Callable
from dataclasses import dataclass
from importlib.metadata import entry_points

from simgen.errors import UserError

GROUP = "simgen.commands"

# simgen's own commands, in the order of the pipeline: name -> "module:attribute" of its Command.
OWN_COMMANDS = {
    "build": "simgen.cli.build:COMMAND",
    "reid": "simgen.cli.reid:COMMAND",
    "export": "simgen.cli.export:COMMAND",
    "view": "simgen.cli.view:COMMAND",
    "stats": "simgen.cli.stats:COMMAND",
}


@dataclass(frozen=True)
class Command:
    """One `simgen` subcommand. `run` returns the exit code (None: 0) and raises UserError on bad
    input; `description` is the text of the command's own --help (default: `help`)."""

    help: str
    add_arguments: Callable[[argparse.ArgumentParser], None]
    run: Callable[[argparse.Namespace], int | None]
    description: str | None = None


def command_sources() -> dict[str, str]:
    """Every command's name -> "module:attribute" of its Command: simgen's own, then the
    registered ones by name. Nothing is imported."""
    sources = dict(OWN_COMMANDS)
    for point in sorted(entry_points(group=GROUP), key=lambda p: p.name):
        known = sources.setdefault(point.name, point.value)
        if known != point.value:
            raise UserError(f"command {point.name!r} is registered twice: {known} and "
                            f"{point.value} (entry-point group {GROUP})")
    return sources


def _is_missing(exc: ModuleNotFoundError, module: str) -> bool:
    """Whether `exc` says that `module` itself (or a package above it) is not installed, rather
    than that something it imports is missing (a bug to report, not a command to leave out)."""
    return exc.name is not None and (module == exc.name or module.startswith(exc.name + "."))


def load_command(source: str) -> Command | None:
    """The Command that `source` ("module:attribute") names; None when its module is not
    installed."""
    from simgen.pipeline.child_processes import sigint_deferred

    module_name, _, attribute = source.partition(":")
    try:
        # a Ctrl-C while numpy's C extension imports becomes numpy's ImportError: raise it after
        with sigint_deferred():
            module = importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        if not _is_missing(exc, module_name):
            raise
        return None
    command = getattr(module, attribute or "COMMAND", None)
    if not isinstance(command, Command):
        raise UserError(f"{source} is not a simgen.cli.registry.Command")
    return command
