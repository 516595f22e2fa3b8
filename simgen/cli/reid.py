"""`simgen reid DATASET... --out R`: its flags, the ReidExportConfig they make, and the run
(simgen.export.reid does the export; docs/reid.md)."""

from __future__ import annotations

import argparse
from dataclasses import fields
from pathlib import Path

from simgen.cli.common import bounded_int
from simgen.cli.registry import Command
from simgen.export.reid import (
    FORMATS,
    MAX_QUERY_SEQUENCES,
    SEED_RANGE,
    ReidExportConfig,
    export_reid,
    format_summary,
)
from simgen.options import load_options


def _bounds(name: str) -> str:
    lo, hi = next(f.metadata["range"] for f in fields(ReidExportConfig) if f.name == name)
    return f"{lo} to {hi}"


def add_reid_arguments(parser: argparse.ArgumentParser) -> None:
    """Every flag of `simgen reid`; the defaults and bounds are ReidExportConfig's."""
    d = {f.name: f.default for f in fields(ReidExportConfig)}
    parser.add_argument("datasets", nargs="+", type=Path, metavar="DATASET",
                        help="built scene folders (simgen build) or corpora (simgen build "
                             "--scenes: all their scenes, in order); pids follow this order")
    parser.add_argument("--out", type=Path, required=True, help="ReID set folder to write")
    parser.add_argument("--margin", type=float, default=d["margin"],
                        help="box padding per side, fraction of the mask box, "
                             f"{_bounds('margin')} (default %(default)s)")
    parser.add_argument("--min-pixels", type=int, default=d["min_pixels"],
                        help="skip views with fewer visible pixels, "
                             f"{_bounds('min_pixels')} (default %(default)s)")
    parser.add_argument("--max-border-cut", type=float, default=d["max_border_cut"],
                        help="skip views whose projected 3-D box is more than this fraction "
                             f"outside the image, {_bounds('max_border_cut')} "
                             "(default %(default)s)")
    parser.add_argument("--frame-step", type=int, default=d["frame_step"],
                        help=f"use every n-th frame, {_bounds('frame_step')} "
                             "(default %(default)s)")
    parser.add_argument("--test-fraction", type=float, default=d["test_fraction"],
                        help="share of each class's instances used as test identities, 0 to "
                             "1: 1 makes an evaluation set (no training crops), 0 a training "
                             "set (no query or gallery) (default %(default)s)")
    parser.add_argument("--query-seq", action="append", dest="query_sequences", metavar="SEQ",
                        help="sequence whose test crops are queries; repeatable, at most "
                             f"{MAX_QUERY_SEQUENCES} (default {' '.join(d['query_sequences'])})")
    parser.add_argument("--mask-depth", action="store_true",
                        help="zero depth outside the instance mask (default: keep)")
    parser.add_argument("--no-masks", action="store_true", help="do not write _mask.png crops")
    parser.add_argument("--triplets-per-anchor", type=int, default=d["triplets_per_anchor"],
                        help=f"triplets per train crop, {_bounds('triplets_per_anchor')} "
                             "(default %(default)s)")
    parser.add_argument("--seed", type=bounded_int(*SEED_RANGE, name="seed"), default=0,
                        help=f"split and triplet seed, {SEED_RANGE[0]} to {SEED_RANGE[1]} "
                             "(default 0)")
    parser.add_argument("--format", choices=FORMATS, default="simgen",
                        help="'market' also writes the colour crops as .jpg in Market-1501's own "
                             "layout (R/market1501/Market-1501-v15.09.15/) for torchreid and "
                             "fast-reid; needs pids <= 1501 and sequences seq_00..seq_05 "
                             "(default %(default)s)")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing ReID set")
    parser.add_argument("--quiet", action="store_true", help="no progress bars")
    parser.add_argument("--no-progress", action="store_true", dest="quiet", help=argparse.SUPPRESS)


def config_from_args(args: argparse.Namespace) -> ReidExportConfig:
    """ReidExportConfig from parsed flags; a bad value is a one-line error naming its flag."""
    values = {"margin": args.margin, "min_pixels": args.min_pixels,
              "max_border_cut": args.max_border_cut, "frame_step": args.frame_step,
              "test_fraction": args.test_fraction, "mask_depth": args.mask_depth,
              "write_masks": not args.no_masks, "triplets_per_anchor": args.triplets_per_anchor,
              "market": args.format == "market"}
    if args.query_sequences:
        values["query_sequences"] = list(args.query_sequences)
    return load_options(ReidExportConfig, values, flags=True)


def run_reid(args: argparse.Namespace) -> int:
    """`simgen reid`: raises UserError on bad input (the CLI prints it and exits 2)."""
    summary = export_reid(args.datasets, args.out, config_from_args(args), seed=args.seed,
                          overwrite=args.overwrite, progress=not args.quiet)
    print(format_summary(summary))
    return 0


COMMAND = Command(help="export a ReID set (Market-1501 layout) from built scenes",
                  add_arguments=add_reid_arguments, run=run_reid)
