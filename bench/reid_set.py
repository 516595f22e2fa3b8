"""The ReID benchmark set, end to end: build several scenes from scenes/reid.toml, export them
with `simgen reid`, and evaluate the simple baselines (colour histogram, random ViT) on it.

    python -m bench.reid_set [--scenes 3] [--frames 300] [--size 640x480] [--work out/reid_bench]
                             [--out out/bench_results/reid_baselines.md] [--dator-table] [--quiet]

Writes WORK/scene_XX/ (built scenes, reused when present), WORK/reid/ (the ReID set) and the
baselines' table to --out (bench/results/reid_baselines.md for the tracked figures). `simgen train
WORK/reid --config tiny` trains DATOR on it; --dator-table also trains `tiny` there and writes the
paper's Table 3 (simgen_eval.reid_table) to dator_table.md beside --out, checkpoints in WORK/dator_tiny/.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from bench import common
from simgen.errors import UserError
from simgen_eval.entry import run_step


def check_args(args: argparse.Namespace) -> None:
    """Every flag in range before any build (UserError naming the flag)."""
    from simgen.config import parse_size
    from simgen.limits import BUILD_LIMITS
    from simgen.pipeline.corpus import MAX_SCENES

    if not 1 <= args.scenes <= MAX_SCENES:
        raise UserError(f"--scenes: {args.scenes} is outside 1..{MAX_SCENES}")
    lo, hi = BUILD_LIMITS["frames"]
    if not lo <= args.frames <= hi:
        raise UserError(f"--frames: {args.frames} is outside {lo}..{hi}")
    parse_size(args.size)
    if args.work.exists() and not args.work.is_dir():
        raise UserError(f"--work: {args.work} is a file, not a folder")
    if args.out.is_dir():
        raise UserError(f"--out: {args.out} is a folder, not a Markdown file")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", type=int, default=3, help="scenes (seeds 0..N-1), default 3")
    ap.add_argument("--frames", type=int, default=300, help="frames per sequence (default 300)")
    ap.add_argument("--size", default="640x480")
    ap.add_argument("--work", type=Path, default=Path("out/reid_bench"))
    ap.add_argument("--out", type=Path, default=common.results_file("reid_baselines.md"),
                    help="the baselines' Markdown table (default %(default)s)")
    ap.add_argument("--dator-table", action="store_true",
                    help="also train DATOR tiny and write dator_table.md beside --out")
    ap.add_argument("--quiet", action="store_true",
                    help="do not echo the commands or the baselines' progress")
    args = ap.parse_args(argv)
    return common.run_main("bench/reid_set.py", lambda: make_set(args))


def make_set(args: argparse.Namespace) -> int:
    check_args(args)
    simgen = [sys.executable, "-m", "simgen.cli"]
    t0 = time.perf_counter()
    scenes = []
    for seed in range(args.scenes):
        out = args.work / f"scene_{seed:02d}"
        if not out.exists():
            run_step(common.build_command(out, "--preset", "reid", "--seed", str(seed), "--frames",
                                   str(args.frames), "--size", args.size), args.quiet)
        scenes.append(str(out))
    t_build = time.perf_counter() - t0
    reid = args.work / "reid"
    run_step([*simgen, "reid", *scenes, "--out", str(reid), "--overwrite", "--quiet"], args.quiet)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    run_step([sys.executable, "-m", "bench.reid_baselines", str(reid), "--out", str(args.out),
              *(["--quiet"] if args.quiet else [])], args.quiet)
    if args.dator_table:
        run_step([sys.executable, "-m", "simgen_eval.reid_table", str(reid), "--config", "tiny", "--out",
                  str(args.out.with_name("dator_table.md")), "--ckpt-dir",
                  str(args.work / "dator_tiny")], args.quiet)
    print(f"scenes built in {t_build:.0f} s, total {time.perf_counter() - t0:.0f} s; "
          f"table in {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
