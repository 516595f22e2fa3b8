"""Localization benchmark on the default scene: per-query latency (median, p95) and success
rate for every embedder, same-sequence and cross-sequence protocols; optionally beside the
same benchmark run by earlier revisions of the code.

    python bench/localize.py [--scene out/bench_default] [--preset default] [--seed 0]
                             [--dator CKPT] [--name localize] [--embedders E ...]
                             [--before REV ...]

Builds the `simgen build --rooms 4 --preset P --seed S` scene when missing, runs `simgen localize`
with every registered embedder that needs no checkpoint (and --dator's) and writes
bench/results/NAME.md (the table) and bench/results/NAME.json (its results.json).

--before REV (repeatable): also run `simgen localize` of git revision REV (its tree exported with
`git archive` into a temporary folder) on the same scene, embedder by embedder in turn with this
tree's run (so the machine's load hits them alike), and write bench/results/NAME_compare.md:
median and p95 latency, success rate and right pairs per embedder and protocol for each
revision and this tree, with the load average; the per-step time split of this tree's queries
(results.json's time_split_s) as medians. NAME.md and NAME.json are this tree's, the revisions'
results.json go to OUT/before_N/.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tarfile
import tempfile
from pathlib import Path

import numpy as np

RESULTS = Path(__file__).resolve().parent / "results"
REPO = Path(__file__).resolve().parents[1]
STEPS = ("perception", "embedding", "candidates", "fpfh", "ransac", "icp")


def export_revision(rev: str, into: Path) -> Path:
    """The tree of git revision `rev` (of this repository, or $GIT_DIR) extracted under `into`."""
    from simgen.errors import UserError

    into.mkdir(parents=True, exist_ok=True)
    archive = into / "tree.tar"
    with open(archive, "wb") as f:
        done = subprocess.run(["git", "archive", rev], cwd=REPO, stdout=f,
                              stderr=subprocess.PIPE, text=False)
    if done.returncode != 0:
        raise UserError(f"--before {rev}: git archive failed: "
                        f"{done.stderr.decode(errors='replace').strip().splitlines()[-1]}")
    tree = into / "tree"
    with tarfile.open(archive) as tar:
        tar.extractall(tree, filter="data")
    return tree


def localize(tree: Path, scene: Path, embedders: list[str], out: Path) -> dict:
    """`simgen localize` of the code in `tree` (cwd, so its packages are imported first)."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    subprocess.run([sys.executable, "-m", "simgen.cli", "localize", str(scene.resolve()),
                    "--embedder", *embedders, "--protocol", "both", "--out", str(out.resolve()),
                    "--overwrite", "--quiet"], check=True, cwd=tree, env=env)
    return json.loads((out / "results.json").read_text())


def _load() -> str:
    return " ".join(f"{x:.1f}" for x in os.getloadavg())


def _pairs(queries: list[dict]) -> str:
    """Right pairs / pairs of the chosen assignments, over the successful queries."""
    ok = [q for q in queries if q["success"] and q.get("assignment")]
    right = sum(sum(a["detection_id"] == a["memory_id"] for a in q["assignment"]) for q in ok)
    return f"{right}/{sum(len(q['assignment']) for q in ok)}"


def _row(label: str, doc: dict, embedder: str, proto: str) -> str:
    queries = [q for q in doc["queries"] if q["embedder"] == embedder and q["protocol"] == proto]
    times = np.array([q["time_s"] for q in queries])
    cpu = np.array([q["cpu_s"] for q in queries])
    success = 100.0 * sum(q["success"] for q in queries) / max(1, len(queries))
    return (f"| {embedder} | {proto} | {label} | {np.median(times):.3f} | "
            f"{np.percentile(times, 95):.3f} | {np.median(cpu):.3f} | "
            f"{np.percentile(cpu, 95):.3f} | {success:.0f} | {_pairs(queries)} |")


def compare_table(runs: list[tuple[str, dict, str]], embedders: list[str]) -> str:
    """Latency (wall), CPU seconds of embedding + localization (all threads: on a busy machine
    the steadier figure), success and right pairs, per embedder, protocol and code."""
    lines = ["| embedder | protocol | code | median latency (s) | p95 latency (s) | median CPU "
             "(s) | p95 CPU (s) | success (%) | right pairs of successes |",
             "|---|---|---|---:|---:|---:|---:|---:|---:|"]
    for embedder in embedders:
        for proto in ("same", "cross"):
            lines += [_row(label, doc, embedder, proto) for label, doc, _ in runs]
    lines += ["", "Load average (1, 5, 15 min) when each run ended: " + "; ".join(
        f"{label}: {load}" for label, _, load in runs) + "."]
    now = runs[-1][1]["queries"]
    split = [q["time_split_s"] for q in now if "time_split_s" in q]
    if split:
        lines += ["", "Time split of this tree's queries (wall s per query, all embedders, "
                  "median / mean): " + ", ".join(
                      f"{s} {np.median([q[s] for q in split]):.3f} / "
                      f"{np.mean([q[s] for q in split]):.3f}" for s in STEPS) + "."]
    return "\n".join(lines) + "\n"


def _merge(docs: list[dict], embedders: list[str]) -> dict:
    """One results document from runs of one embedder each."""
    config = dict(docs[0]["config"], embedders=list(embedders))
    return {"config": config, "summaries": [s for d in docs for s in d["summaries"]],
            "queries": [q for d in docs for q in d["queries"]]}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", type=Path, default=Path("out/bench_default"))
    ap.add_argument("--out", type=Path, default=Path("out/bench_localize"))
    ap.add_argument("--preset", default="default", help="preset of a scene built here")
    ap.add_argument("--seed", type=int, default=0, help="seed of a scene built here")
    ap.add_argument("--dator", type=Path, default=None, help="a DATOR checkpoint to include")
    ap.add_argument("--name", default="localize", help="results file stem in bench/results/")
    ap.add_argument("--embedders", nargs="+", default=None, metavar="E",
                    help="these embedders only (default: every one that needs no checkpoint, "
                         "and --dator's)")
    ap.add_argument("--before", action="append", default=[], metavar="REV",
                    help="also run git revision REV's localizer, side by side (repeatable)")
    args = ap.parse_args(argv)
    simgen = [sys.executable, "-m", "simgen.cli"]
    if not args.scene.exists():
        subprocess.run([*simgen, "build", "--rooms", "4", "--preset", args.preset, "--seed",
                        str(args.seed), "--out", str(args.scene), "--quiet"], check=True)
    from eval.embedders import registered_embedders

    embedders = [e.name for e in registered_embedders() if e.argument is None]
    if args.embedders is not None:
        embedders = list(args.embedders)
    if args.dator is not None:
        embedders.append(f"dator:{args.dator}")
    RESULTS.mkdir(exist_ok=True)
    if not args.before:
        subprocess.run([*simgen, "localize", str(args.scene), "--embedder", *embedders,
                        "--protocol", "both", "--out", str(args.out), "--overwrite", "--quiet"],
                       check=True)
        shutil.copy(args.out / "table.md", RESULTS / f"{args.name}.md")
        shutil.copy(args.out / "results.json", RESULTS / f"{args.name}.json")
        print((RESULTS / f"{args.name}.md").read_text())
        return 0
    with tempfile.TemporaryDirectory(prefix="bench_localize_") as scratch:
        trees = [(rev, export_revision(rev, Path(scratch) / f"rev{i}"))
                 for i, rev in enumerate(args.before)]
        trees.append(("this tree", REPO))
        docs: dict[str, list[dict]] = {label: [] for label, _ in trees}
        loads: dict[str, str] = {}
        for embedder in embedders:  # in turn, so that the load hits every tree alike
            for i, (label, tree) in enumerate(trees):
                out = args.out / (f"before_{i}" if tree != REPO else "now") / embedder.replace(
                    ":", "_").replace("/", "_")
                docs[label].append(localize(tree, args.scene, [embedder], out))
                loads[label] = _load()
        runs = [(label, _merge(docs[label], embedders), loads[label]) for label, _ in trees]
    from eval.localize_cmd import markdown_table

    now = runs[-1][1]
    (RESULTS / f"{args.name}.md").write_text(markdown_table(now["summaries"]))
    (RESULTS / f"{args.name}.json").write_text(json.dumps(now, indent=1) + "\n")
    text = (f"## Localization on {args.scene.name}: {', '.join(args.before)} and this tree\n\n"
            + compare_table(runs, embedders))
    (RESULTS / f"{args.name}_compare.md").write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
