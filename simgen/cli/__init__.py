"""The `simgen` command: one subcommand per module.

    simgen/cli/build.py    simgen build    generate and render a scene (or a corpus)
    simgen/cli/reid.py     simgen reid     a ReID set from built scenes
    simgen/cli/export.py   simgen export   a built scene in other tools' formats (simgen.export)
    simgen/cli/view.py     simgen view     a rerun recording of a built scene
    simgen/cli/stats.py    simgen stats    dataset statistics

and the commands of the layers above, which register themselves: `simgen train` (dator),
`simgen localize` and `simgen bench` (eval).

Each module defines its flags and its run function, and a `COMMAND` (simgen.cli.registry.Command)
joining them; the work itself is in the stage modules (simgen.pipeline, simgen.export, ...).
simgen.cli.common holds what every command line shares (the one-line parser, bounded integer
flags, the exit codes). Running a command imports that command's module only, so heavy modules
(GL, pybullet, torch, open3d) load only for the command that needs them and `simgen --help` works
without a GL stack.

simgen names only its own commands (simgen.cli.registry.OWN_COMMANDS). The layers above it, and
any package of yours, add commands through the entry-point group `simgen.commands` in their
pyproject.toml, each naming its Command object:

    [project.entry-points."simgen.commands"]
    mycommand = "mypackage.cli:COMMAND"

    # mypackage/cli.py
    from simgen.cli.registry import Command
    COMMAND = Command(help="what it does", add_arguments=add_my_arguments, run=run_my_command)

Once the package is installed, `simgen mycommand ...` runs it and `simgen --help` lists it.

Exit codes: 0 done, 1 a regression (`simgen bench`) or an internal error, 2 bad input or a disk
problem (one line on stderr naming the flag, file or path), 130 interrupted.
"""

from __future__ import annotations

import sys

from simgen.cli.common import (
    OneLineParser,
    check_utf8_arguments,
    describe_os_error,
    exit_now,
    report_errors,
)
from simgen.cli.registry import command_sources, load_command
from simgen.errors import UserError

__all__ = ["OneLineParser", "describe_os_error", "exit_now", "main", "make_parser", "run"]

# `simgen build`'s functions, which scripts and tests import from here (loaded on first use).
_BUILD_NAMES = ("add_build_arguments", "build_request", "default_workers", "run_build")


def __getattr__(name: str):
    if name in _BUILD_NAMES:
        from simgen.cli import build

        return getattr(build, name)
    raise AttributeError(f"module 'simgen.cli' has no attribute {name!r}")


def make_parser(command: str | None = None) -> OneLineParser:
    """The parser of every command, or, given the name of a `command` to run, of that one only
    (the other commands' modules are not imported)."""
    from simgen import __version__

    sources = command_sources()
    chosen = [command] if command in sources else list(sources)
    parser = OneLineParser(prog="simgen")
    parser.add_argument("--version", action="version", version=f"simgen {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=OneLineParser)
    for name in chosen:
        loaded = load_command(sources[name])
        if loaded is None:  # registered, but its package is not installed
            continue
        p = sub.add_parser(name, help=loaded.help, description=loaded.description or loaded.help)
        loaded.add_arguments(p)
        p.set_defaults(func=loaded.run)
    # The first line lists every command registered above, so a new one cannot be left out.
    parser.description = f"The `simgen` command: {', '.join(sub.choices)}."
    return parser


def main(argv: list[str] | None = None) -> int:
    """Parse `argv` (default: sys.argv[1:]) and run its command; returns the exit code."""
    argv = sys.argv[1:] if argv is None else list(argv)
    try:
        check_utf8_arguments(argv)
        parser = make_parser(argv[0] if argv else None)
    except UserError as exc:  # an undecodable argument, a command registered twice
        print(f"simgen: error: {exc}", file=sys.stderr)
        return exc.exit_code
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    return report_errors(f"simgen {args.command}", lambda: args.func(args))


def run() -> None:
    """The `simgen` command: main(), then exit_now with its code. A Ctrl-C before a command's
    own handling starts (while its modules import) is the same one line and exit code 130."""
    try:
        code = main()
    except KeyboardInterrupt:
        print("simgen: interrupted", file=sys.stderr)
        code = 130
    exit_now(code)
