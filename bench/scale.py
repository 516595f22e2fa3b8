"""Generation cost against building size: `simgen build --rooms R --frames 60 --sequences 1
--workers 1` for R = 1, 2, 4, 8, 16, 32, one process per build. Per build: generation seconds
(everything before the first rendered frame: layout, furnishing, settling, lights, trajectories,
scene.glb), render frames per second, peak memory (the process's maximum resident set), instances.
Writes OUT/NAME.{json,md} (--out, default out/bench_results; --out bench/results for the tracked
figures).

    python -m bench.scale [--rooms 1,2,4,8,16,32] [--current REV] [--baseline REV] [--name scale]
                          [--out DIR] [--quiet]

The builds use the work tree's code, or with --current REV the code of git revision REV;
--baseline REV runs the same builds with the code of revision REV too (revisions are extracted
with `git archive` into a temporary folder: nothing in the work tree changes), interleaved room
count by room count, so that load from other processes hits both alike: the table puts the two side by
side. The issue's target: generation at 32 rooms <= 8x that at 4 rooms (same seed), and the
32-room build under 45 s.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from pathlib import Path

from bench import common
from simgen.errors import UserError

DEFAULT_ROOMS = (1, 2, 4, 8, 16, 32)

# Runs `simgen build` in this process and prints its summary with the peak memory. The build's
# summary is taken from simgen.pipeline.build.build's return value (the CLI prints only a line).
PROBE = """
import json, resource, sys
import simgen.pipeline.build as b
summary = {}
def recorded(*args, **kwargs):
    summary.update(real(*args, **kwargs))
    return summary
real, b.build = b.build, recorded
from simgen.cli import main
code = main(sys.argv[1:])
peak = max(resource.getrusage(r).ru_maxrss for r in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN))
print(json.dumps({"code": code, "summary": summary, "peak_kib": peak}))
"""


def run_build(code_root: Path, rooms: int, args: argparse.Namespace, out: Path) -> dict:
    env = dict(os.environ, PYTHONPATH=str(code_root), PYOPENGL_PLATFORM="egl")
    cmd = [sys.executable, "-c", PROBE, "build", "--rooms", str(rooms), "--seed", str(args.seed),
           "--frames", str(args.frames), "--sequences", "1", "--workers", "1", "--size", args.size,
           "--preset", args.preset, "--out", str(out), "--quiet"]
    what = f"build --rooms {rooms} in {code_root}"
    load_before = common.load_1min()
    run = common.run_timed(cmd, what, cwd=code_root, env=env)
    lines = run.stdout.strip().splitlines()
    if not lines:
        raise UserError(f"{what} failed: it printed no summary")
    result = json.loads(lines[-1])
    s = result["summary"]
    return {"rooms": rooms, "instances": s["instances"], "generate_s": s["seconds_generate"],
            "render_fps": round(s["frames_rendered"] / s["seconds_render"], 2)
            if s["seconds_render"] > 0 else None,
            "frames": s["frames_rendered"], "total_s": round(run.seconds, 2),
            "peak_mib": round(result["peak_kib"] / 1024, 1),
            "load_1min": [round(load_before, 2), round(common.load_1min(), 2)]}


def ratio(rows: list[dict], hi: int, lo: int) -> float | None:
    by = {r["rooms"]: r["generate_s"] for r in rows}
    return round(by[hi] / by[lo], 2) if hi in by and lo in by and by[lo] > 0 else None


def markdown(report: dict) -> str:
    current, baseline = report["current"], report.get("baseline")
    head = "| rooms | instances | generation s | frames | render fps | peak MiB | build s |"
    rule = "|---:|---:|---:|---:|---:|---:|---:|"
    if baseline:
        head += " baseline: generation s | frames | render fps | build s |"
        rule += "---:|---:|---:|---:|"
    lines = [head, rule]
    base = {r["rooms"]: r for r in baseline or []}
    for r in current:
        row = (f"| {r['rooms']} | {r['instances']} | {r['generate_s']:.2f} | {r['frames']} | "
               f"{r['render_fps']} | {r['peak_mib']:.0f} | {r['total_s']:.1f} |")
        if baseline:
            b = base.get(r["rooms"])
            row += (f" {b['generate_s']:.2f} | {b['frames']} | {b['render_fps']} | "
                    f"{b['total_s']:.1f} |" if b else " - | - | - | - |")
        lines.append(row)
    m = report["meta"]
    code = f"Code of {m['current_rev']}" if m.get("current_rev") else "The work tree's code"
    if baseline:
        code += f", baseline: code of {report['baseline_rev']}"
    lines += ["", f"{code}; `simgen build --rooms R --seed {m['seed']} --frames {m['frames']} --sequences 1 "
              f"--workers 1 --size {m['size']} --preset {m['preset']}`, one process per build, "
              f"rooms in the order {', '.join(map(str, m['rooms']))}"
              + (", each room count built by both codes one after the other" if baseline else "")
              + f"; Python {m['python']}, {m['cpus']} CPUs. 1-min load average "
              f"{m['load_start']} at the start, {m['load_end']} at the end (the machine is shared:"
              " figures under load are upper bounds).",
              "",
              "frames: frames rendered (--frames caps the sequence; a tour shorter than that "
              "saves fewer). build s: the whole build process, start to exit.",
              "",
              f"Generation at 32 rooms / at 4 rooms: {report['ratio_32_4']} "
              "(target <= 8)"
              + (f"; {report['baseline_rev']}: {report['baseline_ratio_32_4']}" if baseline else "")
              + "."]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rooms", default=",".join(map(str, DEFAULT_ROOMS)),
                    help="room counts, comma-separated (default 1,2,4,8,16,32)")
    ap.add_argument("--frames", type=int, default=60, help="frames of the one sequence (60)")
    ap.add_argument("--size", default="640x480", help="image size (640x480)")
    ap.add_argument("--seed", type=int, default=0, help="scene seed (0)")
    ap.add_argument("--preset", default="default", help="preset (default)")
    ap.add_argument("--current", metavar="REV", help="build with this git revision's code "
                    "(default: the work tree)")
    ap.add_argument("--baseline", metavar="REV", help="also build with the code of this git revision")
    ap.add_argument("--name", default="scale", help="results file stem (default scale)")
    common.results_flag(ap)
    ap.add_argument("--quiet", action="store_true",
                    help="no line per build while it runs (only the final table)")
    args = ap.parse_args(argv)
    return common.run_main("bench/scale.py", lambda: measure(args))


def room_counts(text: str) -> list[int]:
    """--rooms: comma-separated room counts, each within simgen build's bounds."""
    from simgen.limits import BUILD_LIMITS

    try:
        rooms = [int(r) for r in text.split(",")]
    except ValueError:
        raise UserError(f"--rooms: {text!r} is not a comma-separated list of integers") from None
    lo, hi = BUILD_LIMITS["rooms"]
    for r in rooms:
        if not lo <= r <= hi:
            raise UserError(f"--rooms: {r} is outside {lo}..{hi}")
    return rooms


def check_args(args: argparse.Namespace) -> list[int]:
    """Every flag in range before any build (UserError naming the flag); the room counts."""
    from simgen.config import parse_size
    from simgen.limits import BUILD_LIMITS

    for name in ("frames", "seed"):
        lo, hi = BUILD_LIMITS[name]
        if not lo <= getattr(args, name) <= hi:
            raise UserError(f"--{name}: {getattr(args, name)} is outside {lo}..{hi}")
    parse_size(args.size)
    common.check_stem("--name", args.name)
    return room_counts(args.rooms)


def measure(args: argparse.Namespace) -> int:
    rooms = check_args(args)
    here = common.machine()
    report = {"meta": {"rooms": rooms, "frames": args.frames, "size": args.size, "seed": args.seed,
                       "preset": args.preset, "python": here["python"], "cpus": here["cpus"],
                       "load_start": round(common.load_1min(), 2)},
              "current": []}
    with tempfile.TemporaryDirectory(prefix="simgen-scale-") as tmp:
        tmp = Path(tmp)
        code_root, base_root = common.ROOT, None
        if args.current:
            code_root = common.revision_tree(args.current, tmp / "current", "--current")
            report["meta"]["current_rev"] = common.describe_revision(args.current)
        if args.baseline:
            base_root = common.revision_tree(args.baseline, tmp / "baseline", "--baseline")
            report["baseline_rev"], report["baseline"] = common.describe_revision(args.baseline), []
        for r in rooms:
            row = run_build(code_root, r, args, tmp / f"current_{r}")
            report["current"].append(row)
            if not args.quiet:
                print(json.dumps({"code": "current", **row}), flush=True)
            if base_root is not None:
                row = run_build(base_root, r, args, tmp / f"baseline_{r}")
                report["baseline"].append(row)
                if not args.quiet:
                    print(json.dumps({"code": report["baseline_rev"], **row}), flush=True)
    report["meta"]["load_end"] = round(common.load_1min(), 2)
    report["ratio_32_4"] = ratio(report["current"], 32, 4)
    if args.baseline:
        report["baseline_ratio_32_4"] = ratio(report["baseline"], 32, 4)
    text = markdown(report)
    common.write_result_files(args.out, args.name, report, text, indent=1)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
