"""Clutter targets on the default scene: instances, classes, repeated models, the share of frames
that show at least three instances of at least 400 px (read from frames.jsonl), and the build's
wall time beside the same build without clutter (the default preset with its clutter rules
removed), in one run.

    python -m bench.clutter                    # seeds 0-3, full default build
    python -m bench.clutter --seeds 0 --frames 60 --size 320x240 --out /tmp/c

Builds under --out (default /tmp/bench_clutter); writes RESULTS/clutter.{json,md} (--results,
default out/bench_results; --results bench/results for the tracked figures).
"""

from __future__ import annotations

import argparse
import json
import os
import time
from collections import Counter
from dataclasses import replace
from pathlib import Path

from bench import common
from simgen.config import BuildOptions, load_preset, parse_size
from simgen.errors import UserError

MIN_PIXELS = 400
MIN_OBJECTS = 3


def scene_figures(folder: Path) -> dict:
    """Counts from scene.json and the per-frame visibility in every sequence's frames.jsonl."""
    scene = json.loads((folder / "scene.json").read_text())
    insts = scene["instances"]
    per_model = Counter((i["class"], i["model"]) for i in insts)
    frames = shown = 0
    for seq in sorted(folder.glob("seq_*")):
        for line in (seq / "frames.jsonl").read_text().splitlines():
            if not line.strip():
                continue
            visible = json.loads(line)["visible"]
            frames += 1
            shown += sum(1 for n in visible.values() if n >= MIN_PIXELS) >= MIN_OBJECTS
    return {
        "instances": len(insts),
        "classes": len({i["class"] for i in insts}),
        "classes_with_4_of_one_model": len({c for (c, _), n in per_model.items() if n >= 4}),
        "frames": frames,
        "share_3_objects_400px": shown / frames if frames else 0.0,
    }


def timed_build(preset, options: BuildOptions, out: Path) -> float:
    from simgen.pipeline.build import build

    start = time.perf_counter()
    build(preset, options, out, overwrite=True, progress=False, log=lambda s: None)
    return time.perf_counter() - start


def without_clutter(preset):
    return replace(preset, room_programs=tuple(replace(rp, clutter=())
                                               for rp in preset.room_programs))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="0,1,2,3")
    ap.add_argument("--rooms", type=int, default=4)
    ap.add_argument("--frames", type=int, default=None, help="default: the build's default")
    ap.add_argument("--size", default="640x480")
    ap.add_argument("--out", type=Path, default=Path("/tmp/bench_clutter"))
    common.results_flag(ap, "--results")
    args = ap.parse_args(argv)
    return common.run_main("bench/clutter.py", lambda: measure(args, argv))


def seed_list(text: str) -> list[int]:
    """--seeds: comma-separated scene seeds."""
    try:
        return [int(s) for s in text.split(",")]
    except ValueError:
        raise UserError(f"--seeds: {text!r} is not a comma-separated list of integers") from None


def measure(args: argparse.Namespace, argv: list[str] | None) -> int:
    """The builds with clutter, one per seed, and the first seed's without."""
    seeds = seed_list(args.seeds)
    width, height = parse_size(args.size)
    preset = load_preset("default")
    base = BuildOptions(rooms=args.rooms, seed=seeds[0], width=width, height=height,
                        workers=min(2, os.cpu_count() or 1))
    if args.frames is not None:
        base = replace(base, frames=args.frames)
    rows = []
    for seed in seeds:
        out = args.out / f"seed_{seed}"
        load = common.load_1min()
        seconds = timed_build(preset, replace(base, seed=seed), out)
        rows.append({"seed": seed, "seconds": seconds, "load_1min": load, **scene_figures(out)})
        print(json.dumps(rows[-1]), flush=True)
    load = common.load_1min()
    bare = args.out / "no_clutter"
    bare_seconds = timed_build(without_clutter(preset), replace(base, seed=seeds[0]), bare)
    bare_row = {"seed": seeds[0], "seconds": bare_seconds, "load_1min": load,
                **scene_figures(bare)}
    report = {"commit": common.commit(), "command": common.command_line("clutter", argv),
              "options": {"rooms": args.rooms, "frames": base.frames, "size": args.size,
                          "workers": base.workers},
              "clutter": rows, "no_clutter": bare_row}
    text = markdown(report)
    common.write_result_files(args.results, "clutter", report, text)
    print(text)
    return 0


def markdown(r: dict) -> str:
    head = ("| build | seed | instances | classes | classes with >= 4 of one model | frames | "
            ">= 3 objects of >= 400 px | build s | load (1 min) |\n|---|---|---|---|---|---|---|---|---|\n")

    def row(name: str, x: dict) -> str:
        return (f"| {name} | {x['seed']} | {x['instances']} | {x['classes']} | "
                f"{x['classes_with_4_of_one_model']} | {x['frames']} | "
                f"{100 * x['share_3_objects_400px']:.1f}% | {x['seconds']:.1f} | "
                f"{x['load_1min']:.1f} |\n")

    o = r["options"]
    frames = ("the whole camera path of each sequence" if o["frames"] is None
              else f"at most {o['frames']} frames a sequence")
    body = "".join(row("default", x) for x in r["clutter"]) + row("no clutter", r["no_clutter"])
    return (f"# Clutter on the default scene\n\n`{r['command']}` at commit {r['commit']}: "
            f"`simgen build` of the default preset, {o['rooms']} rooms, "
            f"{frames}, {o['size']}, "
            f"{o['workers']} render workers, on a shared 2-core machine (its 1-minute load "
            "average before each build beside it). 'no clutter' is the same preset with every "
            "clutter rule removed, built in the same run.\n\n" + head + body)


if __name__ == "__main__":
    raise SystemExit(main())
