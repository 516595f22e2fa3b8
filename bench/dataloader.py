"""Frames per second of simgen.io.torch_datasets.FrameDataset through a torch DataLoader, with
0 and 2 worker processes (--workers), over a build made with `simgen build` into a temporary
folder (its flags as given, simgen build's defaults otherwise) or over --scene. Every pass reads
every frame (colour, depth, instance ids, pose, K) once per worker count, the counts interleaved
so that load from other processes hits all of them alike; the median pass is reported. Writes
OUT/NAME.{json,md} (--out, default out/bench_results; --out bench/results for the tracked
figures).

    python -m bench.dataloader [--rooms N] [--frames N] [--size WxH] [--workers 0,2]
                               [--batch-size 8] [--passes 3] [--scene DIR] [--name dataloader]
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

from bench import common
from bench.frame_bytes import check_build_flags
from simgen.cli.common import OneLineParser, bounded_int
from simgen.errors import UserError
from simgen.io.torch_datasets import FrameDataset

MAX_WORKERS = 64


def worker_counts(text: str) -> list[int]:
    """--workers: a comma-separated list of worker counts in 0..MAX_WORKERS."""
    try:
        counts = [int(part) for part in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a comma-separated list of "
                                         "integers") from None
    for count in counts:
        if not 0 <= count <= MAX_WORKERS:
            raise argparse.ArgumentTypeError(f"{count} is outside 0..{MAX_WORKERS}")
    return counts


def build_flags(args: argparse.Namespace) -> list[str]:
    """The `simgen build` flags of the measured build: those given."""
    flags = []
    for name in ("rooms", "frames", "size"):
        value = getattr(args, name)
        if value is not None:
            flags += [f"--{name}", str(value)]
    return flags


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    ap = OneLineParser(prog="bench/dataloader.py", description=__doc__.splitlines()[0])
    ap.add_argument("--rooms", help="simgen build --rooms (default: the preset's)")
    ap.add_argument("--frames", help="simgen build --frames (default: the whole tour)")
    ap.add_argument("--size", help="simgen build --size (default: simgen build's)")
    ap.add_argument("--scene", type=Path, help="a built scene or corpus to read (no build)")
    ap.add_argument("--workers", type=worker_counts, default=[0, 2],
                    help="DataLoader worker processes to measure, comma-separated (default 0,2)")
    ap.add_argument("--batch-size", type=bounded_int(1, 4096), default=8,
                    help="frames per batch, 1..4096 (default 8)")
    ap.add_argument("--passes", type=bounded_int(1, 100), default=3,
                    help="passes over the frames per worker count, 1..100 (default 3)")
    ap.add_argument("--name", default="dataloader", help="results file stem (default dataloader)")
    common.results_flag(ap)
    return ap.parse_args(argv)


def time_pass(dataset: FrameDataset, workers: int, batch_size: int) -> float:
    """Seconds to read every frame once through a fresh DataLoader (its workers' start
    included)."""
    start = time.perf_counter()
    for _ in dataset.loader(batch_size=batch_size, num_workers=workers):
        pass
    return time.perf_counter() - start


def time_loaders(dataset: FrameDataset, counts: list[int], batch_size: int, passes: int
                 ) -> dict[int, list[float]]:
    """Seconds of every pass per worker count, the counts interleaved pass by pass."""
    seconds: dict[int, list[float]] = {count: [] for count in counts}
    for _ in range(passes):
        for count in counts:
            seconds[count].append(time_pass(dataset, count, batch_size))
    return seconds


def measure(args: argparse.Namespace) -> int:
    common.check_stem("--name", args.name)
    flags = build_flags(args)
    if args.scene is not None and flags:
        raise UserError("--scene reads a built folder: leave out --rooms, --frames and --size")
    check_build_flags(flags)
    import torch.utils.data  # noqa: F401 (imported before the clock starts, not in the first pass)

    load_start = common.load_1min()
    with tempfile.TemporaryDirectory() as tmp:
        folder = args.scene
        build_seconds = None
        if folder is None:
            folder = Path(tmp) / "scene"
            build_seconds = common.run_build(folder, *flags).seconds
        dataset = FrameDataset(folder)
        height, width = dataset[0]["depth"].shape
        seconds = time_loaders(dataset, args.workers, args.batch_size, args.passes)
    frames = len(dataset)
    results = {
        "command": common.command_line("dataloader", argv_of(args)), "commit": common.commit(),
        "date": common.utc_now(),
        "machine": common.machine(load_average_1min_start=load_start,
                                  load_average_1min_end=common.load_1min()),
        "dataset": repr(dataset), "frames": frames, "size": [int(width), int(height)],
        "build_flags": flags if args.scene is None else None, "build_seconds": build_seconds,
        "batch_size": args.batch_size, "passes": args.passes,
        "loaders": {str(count): {"seconds": ts, "median_seconds": statistics.median(ts),
                                 "frames_per_s": frames / statistics.median(ts)}
                    for count, ts in seconds.items()},
    }
    common.write_report(args.out, args.name, results, report_lines(results))
    return 0


def argv_of(args: argparse.Namespace) -> list[str] | None:
    """The arguments main() was given (None: this process's own)."""
    return getattr(args, "argv", None)


def report_lines(r: dict) -> list[str]:
    """The Markdown report of `r` (measure's results)."""
    m = r["machine"]
    lines = ["# FrameDataset through a torch DataLoader", "",
             f"`{r['command']}` at {r['commit']}, {r['date']}; {m['cpus']} CPUs, load "
             f"{m['load_average_1min_start']:.1f} at the start, "
             f"{m['load_average_1min_end']:.1f} at the end.", "",
             f"{r['dataset']}, {r['size'][0]}x{r['size'][1]}, batches of {r['batch_size']}; the "
             f"median of {r['passes']} pass(es) over every frame (a fresh DataLoader each, its "
             "workers' start included).", "",
             "| workers | frames/s | seconds per pass |", "|---:|---:|---:|"]
    lines += [f"| {count} | {row['frames_per_s']:.1f} | {row['median_seconds']:.2f} |"
              for count, row in r["loaders"].items()]
    return lines


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    args.argv = argv
    return common.run_main("bench/dataloader.py", lambda: measure(args))


if __name__ == "__main__":
    raise SystemExit(main())
