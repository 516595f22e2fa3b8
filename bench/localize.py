"""Localization benchmark on the default scene: per-query latency (median, p95) and success
rate for every embedder, same-sequence and cross-sequence protocols.

    python bench/localize.py [--scene out/bench_default] [--preset default] [--seed 0]
                             [--dator CKPT] [--name localize]

Builds the `simgen build --rooms 4 --preset P --seed S` scene when missing, runs `simgen localize`
with every registered embedder that needs no checkpoint (and --dator's) and writes
bench/results/NAME.md (the table) and bench/results/NAME.json (its results.json).
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
from pathlib import Path

RESULTS = Path(__file__).resolve().parent / "results"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", type=Path, default=Path("out/bench_default"))
    ap.add_argument("--out", type=Path, default=Path("out/bench_localize"))
    ap.add_argument("--preset", default="default", help="preset of a scene built here")
    ap.add_argument("--seed", type=int, default=0, help="seed of a scene built here")
    ap.add_argument("--dator", type=Path, default=None, help="a DATOR checkpoint to include")
    ap.add_argument("--name", default="localize", help="results file stem in bench/results/")
    args = ap.parse_args(argv)
    simgen = [sys.executable, "-m", "simgen.cli"]
    if not args.scene.exists():
        subprocess.run([*simgen, "build", "--rooms", "4", "--preset", args.preset, "--seed",
                        str(args.seed), "--out", str(args.scene), "--quiet"], check=True)
    from eval.embedders import registered_embedders

    embedders = [e.name for e in registered_embedders() if e.argument is None]
    if args.dator is not None:
        embedders.append(f"dator:{args.dator}")
    subprocess.run([*simgen, "localize", str(args.scene), "--embedder", *embedders,
                    "--protocol", "both", "--out", str(args.out), "--overwrite", "--quiet"],
                   check=True)
    RESULTS.mkdir(exist_ok=True)
    shutil.copy(args.out / "table.md", RESULTS / f"{args.name}.md")
    shutil.copy(args.out / "results.json", RESULTS / f"{args.name}.json")
    print((RESULTS / f"{args.name}.md").read_text())
    return 0


if __name__ == "__main__":
    sys.exit(main())
