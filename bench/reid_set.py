"""The ReID benchmark set, end to end: build several scenes from scenes/reid.toml, export them
with `simgen reid`, and evaluate the simple baselines (colour histogram, random ViT) on it.

    python bench/reid_set.py [--scenes 3] [--frames 300] [--size 640x480] [--work out/reid_bench]
                             [--dator-table] [--quiet]

Writes WORK/scene_XX/ (built scenes, reused when present), WORK/reid/ (the ReID set) and
bench/results/reid_baselines.md. `simgen train WORK/reid --config tiny` trains DATOR on it;
--dator-table also trains `tiny` there and writes the paper's Table 3 (eval.reid_table) to
bench/results/dator_table.md, checkpoints in WORK/dator_tiny/.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from eval.entry import StepFailed, run_step
from simgen.errors import UserError

RESULTS = Path(__file__).resolve().parent / "results"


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
    ap.add_argument("--out", type=Path, default=RESULTS / "reid_baselines.md")
    ap.add_argument("--dator-table", action="store_true",
                    help="also train DATOR tiny and write bench/results/dator_table.md")
    ap.add_argument("--quiet", action="store_true",
                    help="do not echo the commands or the baselines' progress")
    args = ap.parse_args(argv)
    from eval.entry import report_user_errors

    def quiet_failure() -> int:
        try:
            return make_set(args)
        except StepFailed as exc:
            return exc.exit_code

    return report_user_errors("bench/reid_set.py", quiet_failure)


def make_set(args: argparse.Namespace) -> int:
    check_args(args)
    simgen = [sys.executable, "-m", "simgen.cli"]
    t0 = time.perf_counter()
    scenes = []
    for seed in range(args.scenes):
        out = args.work / f"scene_{seed:02d}"
        if not out.exists():
            run_step([*simgen, "build", "--preset", "reid", "--seed", str(seed), "--frames",
                 str(args.frames), "--size", args.size, "--out", str(out), "--quiet"], args.quiet)
        scenes.append(str(out))
    t_build = time.perf_counter() - t0
    reid = args.work / "reid"
    run_step([*simgen, "reid", *scenes, "--out", str(reid), "--overwrite", "--quiet"], args.quiet)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    run_step([sys.executable, str(Path(__file__).with_name("reid_baselines.py")), str(reid),
         "--out", str(args.out), *(["--quiet"] if args.quiet else [])], args.quiet)
    if args.dator_table:
        run_step([sys.executable, "-m", "eval.reid_table", str(reid), "--config", "tiny", "--out",
             str(RESULTS / "dator_table.md"), "--ckpt-dir", str(args.work / "dator_tiny")],
            args.quiet)
    print(f"scenes built in {t_build:.0f} s, total {time.perf_counter() - t0:.0f} s; "
          f"table in {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
