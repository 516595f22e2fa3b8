"""`simgen view OUT --out X.rrd`: its flags and the run (simgen.export.viewer writes the
recording; it needs the optional extra `pip install -e .[viz]`)."""

from __future__ import annotations

import argparse
from pathlib import Path

from simgen.cli.common import integer
from simgen.cli.registry import Command
from simgen.export.viewer import MAP_EVERY, write_recording


def add_view_arguments(parser: argparse.ArgumentParser) -> None:
    """Every flag of `simgen view`."""
    parser.add_argument("dataset", type=Path, metavar="OUT", help="a built scene (simgen build)")
    parser.add_argument("--out", type=Path, required=True, metavar="X.rrd",
                        help="recording to write")
    parser.add_argument("--map", action="store_true",
                        help="also log the object map the localizer forms from a sequence")
    parser.add_argument("--map-sequence", default=None, metavar="SEQ",
                        help="sequence the map is formed from (default: the first)")
    parser.add_argument("--map-every", type=integer, default=MAP_EVERY, metavar="N",
                        help="map frame stride, 1 to 100000 (default %(default)s)")
    parser.add_argument("--every", type=integer, default=1, metavar="N",
                        help="log every n-th frame, 1 to 100000 (default 1)")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing .rrd")
    parser.add_argument("--quiet", action="store_true", help="no progress bars")


def run_view(args: argparse.Namespace) -> int:
    """`simgen view`: write the recording and say where it is."""
    summary = write_recording(args.dataset, args.out, every=args.every, with_map=args.map,
                              map_sequence=args.map_sequence, map_every=args.map_every,
                              overwrite=args.overwrite, progress=not args.quiet)
    frames = ", ".join(f"{name} {n} frames" for name, n in summary["frames"].items())
    extra = (f"; object map of {summary['map_sequence']}: {summary['map_objects']} objects"
             if summary["map_objects"] is not None else "")
    print(f"recording {summary['out']}: {frames}{extra}; {summary['bytes'] / 1e6:.1f} MB "
          f"(open it with: rerun {summary['out']})")
    return 0


COMMAND = Command(help="write a rerun recording (.rrd) of a built scene",
                  add_arguments=add_view_arguments, run=run_view)
