"""Same seed, same bytes: `simgen build --rooms N` run again and again in fresh interpreters, with
the frame writer's deflaters (libdeflate for colour and depth, zlib-ng for instance ids) and,
interleaved with them, with ISA-L's level 1 for every stream (the frame writer before; only where
the isal package is installed). Per encoder: each build's wall time and total bytes, and the
files whose bytes differ from its first build, with how many of them decode to other pixels.
Writes OUT/frame_bytes.{json,md} (--out, default out/bench_results; --out bench/results for the
tracked figures).

    python -m bench.frame_bytes [--builds 4] [--rooms 4] [--out DIR] [-- EXTRA BUILD FLAGS]
"""

from __future__ import annotations

import argparse
import hashlib
import importlib.util
import os
import shutil
import sys
import tempfile
from pathlib import Path

from bench import common
from bench.render import BUILD_SCRIPT as TIMED_BUILD_SCRIPT
from simgen.errors import UserError

# bench.render's timed build (the command line's parser and defaults, the summary printed),
# with every stream's deflater swapped for ISA-L's level 1 first when ENCODER=isal_1.
BUILD_SCRIPT = """
import os
import simgen.io.dataset as dataset
if os.environ["ENCODER"] == "isal_1":
    from isal import isal_zlib
    for stream in dataset.STREAM_DEFLATE:
        dataset.STREAM_DEFLATE[stream] = lambda raw: isal_zlib.compress(raw, 1)
""" + TIMED_BUILD_SCRIPT


def check_build_flags(flags: list[str]) -> None:
    """UserError unless `simgen build` takes these flags (parsed and range-checked here)."""
    import contextlib
    import io

    from simgen.cli import build_request, make_parser

    err = io.StringIO()
    try:
        with contextlib.redirect_stderr(err):
            args = make_parser("build").parse_args(["build", "--out", "unused", *flags])
    except SystemExit:
        raise UserError(err.getvalue().strip().splitlines()[-1]) from None
    build_request(args)


def encoders() -> list[str]:
    return ["simgen"] + (["isal_1"] if importlib.util.find_spec("isal") else [])


def file_digests(root: Path) -> dict[str, str]:
    return {p.relative_to(root).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


def same_pixels(a: Path, b: Path) -> bool:
    import cv2
    import numpy as np

    return np.array_equal(cv2.imread(str(a), cv2.IMREAD_UNCHANGED),
                          cv2.imread(str(b), cv2.IMREAD_UNCHANGED))


def run_build(encoder: str, out: Path, flags: list[str]) -> dict:
    run = common.run_timed([sys.executable, "-c", BUILD_SCRIPT, str(out), *flags],
                    f"build with {encoder}", env={**os.environ, "ENCODER": encoder})
    return {"seconds": run.seconds, "bytes": sum(p.stat().st_size for p in out.rglob("*")
                                                 if p.is_file())}


def compare(first: Path, other: Path, first_digests: dict[str, str]) -> dict:
    digests = file_digests(other)
    if set(digests) != set(first_digests):
        raise UserError(f"builds list other files: {sorted(set(digests) ^ set(first_digests))[:3]}")
    differ = sorted(k for k, v in digests.items() if v != first_digests[k])
    pngs = [k for k in differ if k.endswith(".png")]
    return {"files": len(digests), "differ": differ[:20], "num_differ": len(differ),
            "num_other_pixels": sum(not same_pixels(first / k, other / k) for k in pngs)}


def measure(builds: int, flags: list[str], workdir: Path) -> dict:
    names = encoders()
    runs: dict[str, list[dict]] = {name: [] for name in names}
    firsts: dict[str, tuple[Path, dict[str, str]]] = {}
    for i in range(builds):
        for name in names if i % 2 == 0 else names[::-1]:
            out = workdir / f"{name}_{i}"
            run = run_build(name, out, flags)
            if name not in firsts:
                firsts[name] = (out, file_digests(out))
                run.update(files=len(firsts[name][1]), differ=[], num_differ=0,
                           num_other_pixels=0)
            else:
                run.update(compare(firsts[name][0], out, firsts[name][1]))
                shutil.rmtree(out)
            runs[name].append(run)
            print(f"{name} build {i + 1}/{builds}: {run['seconds']:.1f} s, "
                  f"{run['num_differ']} files differ", file=sys.stderr, flush=True)
    return runs


def report(results: dict) -> list[str]:
    command = common.command_line("frame_bytes", ["--builds", str(results["builds"]),
                                           "--rooms", str(results["rooms"])]
                           + (["--", *results["extra_flags"]] if results["extra_flags"] else []))
    lines = [f"Run: `{command}` at {results['commit']} ({results['date']}).", "",
             "| encoder | builds | build seconds | total MB per build | builds with other bytes "
             "than the first | files with other bytes (of each build's) | of them other pixels |",
             "|---|---:|---|---|---:|---:|---:|"]
    labels = {"simgen": "simgen: libdeflate level 1 (colour, depth), zlib-ng level 2 (instance)",
              "isal_1": "before: ISA-L level 1"}
    for name, runs in results["encoders"].items():
        seconds = ", ".join(f"{r['seconds']:.1f}" for r in runs)
        megabytes = ", ".join(f"{r['bytes'] / 1e6:.3f}" for r in runs)
        differ = ", ".join(str(r["num_differ"]) for r in runs[1:])
        lines.append(f"| {labels[name]} | {len(runs)} | {seconds} | {megabytes} | "
                     f"{sum(r['num_differ'] > 0 for r in runs[1:])} of {len(runs) - 1} | "
                     f"{differ} (of {runs[0]['files']}) | "
                     f"{sum(r['num_other_pixels'] for r in runs)} |")
    for name, runs in results["encoders"].items():
        for k, r in enumerate(runs[1:], start=2):
            if r["differ"]:
                lines.append(f"\n{labels[name]}, build {k}: {', '.join(r['differ'][:8])}"
                             + (" ..." if r["num_differ"] > 8 else ""))
    m = results["machine"]
    flags = " ".join(results["build_flags"])
    lines.append(f"\nEach build is `simgen build {flags}` with the other "
                 "options at their defaults, in a fresh interpreter, the encoders "
                 f"interleaved; {m['cpus']} CPUs, 1-min load average "
                 f"{m['load_average_1min_before']:.1f} before and "
                 f"{m['load_average_1min_after']:.1f} after."
                 + ("" if "isal_1" in results["encoders"] else " ISA-L's row is missing: the "
                    "isal package is not installed."))
    return lines


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--builds", type=int, default=4)
    ap.add_argument("--rooms", type=int, default=4)
    common.results_flag(ap)
    ap.add_argument("extra", nargs="*", help="more `simgen build` flags, after --")
    args = ap.parse_args(argv)
    return common.run_main("bench/frame_bytes.py", lambda: run(args))


def run(args: argparse.Namespace) -> int:
    """The comparison; bad flags are a UserError before any work."""
    if not 2 <= args.builds <= 100:
        raise UserError(f"--builds: {args.builds} is outside 2..100")
    if not 1 <= args.rooms <= 32:
        raise UserError(f"--rooms: {args.rooms} is outside 1..32")
    check_build_flags(["--rooms", str(args.rooms), *args.extra])
    results = {"machine": common.machine(load_average_1min_before=common.load_1min()),
               "builds": args.builds, "rooms": args.rooms, "extra_flags": args.extra,
               "build_flags": ["--rooms", str(args.rooms), *args.extra],
               "commit": common.commit(), "date": common.utc_now()}
    with tempfile.TemporaryDirectory() as tmp:
        results["encoders"] = measure(args.builds, results["build_flags"], Path(tmp))
    results["machine"]["load_average_1min_after"] = common.load_1min()
    common.write_report(args.out, "frame_bytes", results, report(results))
    return 0


if __name__ == "__main__":
    sys.exit(main())
