"""The `simgen` command's parser and main(): simgen.cli re-exports them (loaded on first use, so
that a Ctrl-C while they import is simgen.cli.run's one line)."""

from __future__ import annotations

import sys

from simgen.cli.common import OneLineParser, check_utf8_arguments, report_errors
from simgen.cli.registry import command_sources, load_command
from simgen.errors import UserError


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
