"""`simgen stats OUT...`: its flags and the run (simgen.io.stats computes the statistics)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from simgen.cli.common import at_least
from simgen.cli.registry import Command
from simgen.io.stats import MIN_OBJECTS, MIN_PIXELS, dataset_stats, format_table, stats_document


def add_stats_arguments(p: argparse.ArgumentParser) -> None:
    """Every flag of `simgen stats`."""
    p.add_argument("out", nargs="+", type=Path, metavar="OUT",
                   help="a built scene folder or a corpus folder (several: one row each)")
    p.add_argument("--json", action="store_true", help="JSON on stdout instead of a table")
    p.add_argument("--min-pixels", type=at_least(1), default=MIN_PIXELS,
                   help=f"pixels an instance needs to count as shown (default {MIN_PIXELS})")
    p.add_argument("--min-objects", type=at_least(1), default=MIN_OBJECTS,
                   help=f"objects a frame needs for the frames column (default {MIN_OBJECTS})")


def run_stats(args: argparse.Namespace) -> int:
    """`simgen stats`: a table (or JSON) of the datasets' statistics on stdout."""
    rows, total = dataset_stats(args.out, args.min_pixels, args.min_objects)
    if args.json:
        json.dump(stats_document(rows, total, args.min_pixels, args.min_objects), sys.stdout,
                  indent=1)
        sys.stdout.write("\n")
    else:
        print(format_table(rows + ([total] if total else []), args.min_objects, args.min_pixels))
    return 0


COMMAND = Command(help="dataset statistics of built scenes or corpora (Table 1)",
                  add_arguments=add_stats_arguments, run=run_stats)
