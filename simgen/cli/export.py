"""`simgen export FORMAT OUT`: one subcommand per registered export format (simgen.export's
registry; each format's module writes it)."""

from __future__ import annotations

import argparse
from pathlib import Path

from simgen.cli.registry import Command
from simgen.export import export_formats, write_export


def add_export_arguments(parser: argparse.ArgumentParser) -> None:
    """A FORMAT choice per registered format, each with the flags every format takes."""
    formats = export_formats()
    parser.description = (f"{parser.description}. Formats: {', '.join(formats)}; "
                          "`simgen export FORMAT --help` tells what each writes.")
    sub = parser.add_subparsers(dest="format", metavar="FORMAT", required=True)
    for name, fmt in formats.items():
        p = sub.add_parser(name, help=fmt.help, description=fmt.help)
        p.add_argument("dataset", type=Path, metavar="OUT", help="a built scene (simgen build)")
        p.add_argument("--out", type=Path, default=None, metavar="DIR", help=fmt.out_help)
        p.add_argument("--overwrite", action="store_true", help="replace existing files")
        p.add_argument("--quiet", action="store_true", help="no progress bars")


def run_export(args: argparse.Namespace) -> int:
    """`simgen export FORMAT`: write it and print the format's summary line."""
    print(write_export(args.format, args.dataset, args.out, overwrite=args.overwrite,
                       progress=not args.quiet))
    return 0


COMMAND = Command(help="export a built scene to other tools' formats",
                  add_arguments=add_export_arguments, run=run_export)
