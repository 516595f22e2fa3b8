"""Cost of materials: simgen's renderer on the same scene and poses with flat colours, with
procedural textures, and with textures and shadows from the ceiling lights, interleaved frame by
frame so that load from other processes hits all three alike; optionally the end-to-end time of
`simgen build --rooms 4` with and without textures (the 60 s budget of the default build), in
wall-clock and CPU seconds (CPU time depends little on what else runs on the machine).
Writes OUT/textures.{json,md} (--out, default out/bench_results; --out bench/results for the
tracked figures).

    python -m bench.textures [--frames 40] [--size 640x480] [--rooms 4] [--builds] [--out DIR]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

from bench import common
from simgen import api
from simgen.config import parse_size
from simgen.pipeline.build import lights_from_dict
from simgen.pipeline.light import frame_lighting
from simgen.render.renderer import SceneRenderer
from simgen.scene import instances_from_dict, plan_from_dict

VARIANTS = {
    "flat": {},
    "textures": {"textured": True, "wear": 0.5},
    "textures_shadows": {"textured": True, "wear": 0.5, "shadows": True},
}
LABELS = {"flat": "flat colours", "textures": "procedural textures",
          "textures_shadows": "textures + shadows"}


def load() -> str:
    """The 1-, 5- and 15-minute load averages, as the table gives them."""
    return common.load_averages(sep=" / ")


def time_interleaved(renderers: dict, poses, lighting) -> dict[str, dict]:
    for render in renderers.values():
        render(poses[0], lighting[0])  # warm-up: shader compilation, uploads
    spent = dict.fromkeys(renderers, 0.0)
    for pose, light in zip(poses, lighting, strict=True):
        for name, render in renderers.items():
            t = time.perf_counter()
            render(pose, light)
            spent[name] += time.perf_counter() - t
    return {name: {"fps": len(poses) / s, "seconds": s} for name, s in spent.items()}


def time_build(rooms: int, flag: str) -> dict:
    """`simgen build --rooms ROOMS FLAG` in a fresh process: its wall and CPU seconds."""
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "out"
        run = common.run_build(out, "--rooms", str(rooms), flag)
        frames = common.written_frames(out, json.loads((out / "scene.json").read_text()))
        return {"seconds": run.seconds, "cpu_seconds": run.cpu_seconds, "frames": frames,
                "load_after": load()}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--size", default="640x480")
    ap.add_argument("--rooms", type=int, default=4)
    ap.add_argument("--builds", action="store_true",
                    help="also time `simgen build --rooms 4` with --textures and --no-textures")
    common.results_flag(ap)
    args = ap.parse_args(argv)
    return common.run_main("bench/textures.py", lambda: measure(args, argv))


def measure(args: argparse.Namespace, argv: list[str] | None = None) -> int:
    """The comparison; bad flags are a UserError before any work."""
    width, height = parse_size(args.size)
    generated = api.generate_scene("default", rooms=args.rooms, seed=0, sequences=1,
                                   frames=args.frames, size=(width, height))
    gen = generated.generated
    scene, camera, poses = generated.data, generated.camera, gen.poses[0]
    profile = gen.sequences[0]["_profile"]
    lighting = [frame_lighting(profile, gen.lights, i, len(poses)) for i in range(len(poses))]
    colours = {t: (tuple(fc), tuple(wc)) for t, (fc, wc) in scene["room_colours"].items()}
    renderers, setup = {}, {}
    for name, kwargs in VARIANTS.items():
        t = time.perf_counter()
        r = SceneRenderer(plan_from_dict(scene), instances_from_dict(scene), colours,
                          lights_from_dict(scene), camera, **kwargs)
        setup[name] = time.perf_counter() - t
        renderers[name] = r
    load_before = load()
    timings = time_interleaved({n: r.render for n, r in renderers.items()}, poses, lighting)
    # No close(): pyrender's EGL platform terminates the display shared by every context of the
    # process when one renderer is deleted, so the others could not be closed after it.
    results = {"machine": common.machine(),
               "load_average_before": load_before, "load_average_after": load(),
               "frames": len(poses), "size": [width, height], "rooms": args.rooms,
               "instances": len(gen.instances), "renderers": timings,
               "setup_seconds": setup}
    if args.builds:
        results["build_rooms_4"] = {flag: time_build(4, flag)
                                    for flag in ("--no-textures", "--textures")}
    flat = timings["flat"]["fps"]
    lines = ["| colour pass | fps | relative to flat | renderer set-up, s |",
             "|---|---:|---:|---:|"]
    for name, t in timings.items():
        lines.append(f"| {LABELS[name]} | {t['fps']:.1f} | {t['fps'] / flat:.2f} | "
                     f"{setup[name]:.2f} |")
    lines.append(f"\n{len(poses)} frames at {width}x{height}, default preset, {args.rooms} rooms, "
                 f"seed 0 ({len(gen.instances)} instances), the same poses and lighting, "
                 f"interleaved frame by frame; each frame is colour + instance ids + depth. "
                 f"Load average (1/5/15 min) {load_before} before, {results['load_average_after']} "
                 f"after, on {results['machine']['cpus']} CPUs.")
    if args.builds:
        for flag, b in results["build_rooms_4"].items():
            lines.append(f"\n`simgen build --rooms 4 {flag}`: {b['seconds']:.1f} s for "
                         f"{b['frames']} frames, {b['cpu_seconds']:.1f} CPU-seconds (user + "
                         f"system, the build and its workers; load after: {b['load_after']})")
    lines.append(f"\nCommand: `{common.command_line('textures', argv)}`")
    common.write_report(args.out, "textures", results, lines)
    return 0


if __name__ == "__main__":
    sys.exit(main())
