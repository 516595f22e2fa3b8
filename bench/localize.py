"""Localization benchmark on the default scene: per-query latency (median, p95) and success
rate for every embedder, same-sequence and cross-sequence protocols; optionally beside the
same benchmark run by earlier revisions of the code.

    python -m bench.localize [--scene out/bench_default] [--preset default] [--seed 0]
                             [--dator CKPT] [--name localize] [--embedders E ...]
                             [--before REV ...] [--out out/bench_localize] [--results DIR]

Builds the `simgen build --rooms 4 --preset P --seed S` scene when missing, runs `simgen localize`
with every registered embedder that needs no checkpoint (and --dator's) into --out and writes
RESULTS/NAME.md (the table) and RESULTS/NAME.json (its results.json); RESULTS is --results,
default out/bench_results (--results bench/results for the tracked figures). The embedders
include the ground-truth ceilings (simgen_eval.oracles: class-oracle, model-oracle, appearance-oracle,
labelled from the scene's scene.json, beside the instance oracle), so that every figure stands
beside what the labels alone allow the localizer; they cost no more than the oracle. A
detection's label-mates in the map tie at distance 0, and the localizer keeps the first top_m of
them in map order (simgen_eval.localizer's stable sort), not a random draw; slots left over go to other
labels in the order of their random codes. So, unlike in the ReID table, class <= model <=
appearance <= oracle is not guaranteed there: the random codes, not only the labels, set the rest.

--before REV (repeatable): also run `simgen localize` of git revision REV (its tree exported with
`git archive` into a temporary folder) on the same scene, embedder by embedder in turn with this
tree's run (so the machine's load hits them alike), and write RESULTS/NAME_compare.md:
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
import tempfile
from pathlib import Path

import numpy as np

from bench import common
from simgen_eval.entry import StepFailed, run_step

STEPS = ("perception", "embedding", "candidates", "fpfh", "ransac", "icp")


def localize_command(scene: Path, embedders: list[str], out: Path) -> list[str]:
    return [sys.executable, "-m", "simgen.cli", "localize", str(scene), "--embedder", *embedders,
            "--protocol", "both", "--out", str(out), "--overwrite", "--quiet"]


def localize(tree: Path, scene: Path, embedders: list[str], out: Path) -> dict:
    """`simgen localize` of the code in `tree` (cwd, so its packages are imported first)."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    cmd = localize_command(scene.resolve(), embedders, out.resolve())
    code = subprocess.run(cmd, cwd=tree, env=env).returncode
    if code != 0:
        raise StepFailed(code)  # it printed its error
    return json.loads((out / "results.json").read_text())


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
    ap.add_argument("--out", type=Path, default=Path("out/bench_localize"),
                    help="folder of the `simgen localize` runs (default out/bench_localize)")
    ap.add_argument("--preset", default="default", help="preset of a scene built here")
    ap.add_argument("--seed", type=int, default=0, help="seed of a scene built here")
    ap.add_argument("--dator", type=Path, default=None, help="a DATOR checkpoint to include")
    ap.add_argument("--name", default="localize", help="results file stem (default localize)")
    ap.add_argument("--embedders", nargs="+", default=None, metavar="E",
                    help="these embedders only (default: every one that needs no checkpoint, "
                         "and --dator's)")
    ap.add_argument("--before", action="append", default=[], metavar="REV",
                    help="also run git revision REV's localizer, side by side (repeatable)")
    common.results_flag(ap, "--results")
    args = ap.parse_args(argv)
    return common.run_main("bench/localize.py", lambda: measure(args))


def measure(args: argparse.Namespace) -> int:
    """This tree's localizer on the scene (built when missing), or beside --before's."""
    from simgen_eval.embedders import registered_embedders

    common.check_stem("--name", args.name)
    if not args.scene.exists():
        common.run_build(args.scene, "--rooms", "4", "--preset", args.preset, "--seed", str(args.seed))
    embedders = [e.name for e in registered_embedders() if e.argument is None]  # ceilings too
    if args.embedders is not None:
        embedders = list(args.embedders)
    if args.dator is not None:
        embedders.append(f"dator:{args.dator}")
    if args.before:
        return compare_revisions(args, embedders)
    run_step(localize_command(args.scene, embedders, args.out), quiet=True)
    args.results.mkdir(parents=True, exist_ok=True)
    shutil.copy(args.out / "table.md", args.results / f"{args.name}.md")
    shutil.copy(args.out / "results.json", args.results / f"{args.name}.json")
    print((args.results / f"{args.name}.md").read_text())
    return 0


def compare_revisions(args: argparse.Namespace, embedders: list[str]) -> int:
    """Each --before revision's localizer and this tree's, embedder by embedder in turn."""
    from simgen_eval.localize_cmd import markdown_table

    with tempfile.TemporaryDirectory(prefix="bench_localize_") as scratch:
        trees = [(rev, common.revision_tree(rev, Path(scratch) / f"rev{i}", "--before"))
                 for i, rev in enumerate(args.before)]
        trees.append(("this tree", common.ROOT))
        docs: dict[str, list[dict]] = {label: [] for label, _ in trees}
        loads: dict[str, str] = {}
        for embedder in embedders:  # in turn, so that the load hits every tree alike
            for i, (label, tree) in enumerate(trees):
                out = args.out / (f"before_{i}" if tree != common.ROOT else "now") / embedder.replace(
                    ":", "_").replace("/", "_")
                docs[label].append(localize(tree, args.scene, [embedder], out))
                loads[label] = common.load_averages(digits=1)
        runs = [(label, _merge(docs[label], embedders), loads[label]) for label, _ in trees]
    now = runs[-1][1]
    common.write_result_files(args.results, args.name, now, markdown_table(now["summaries"]), indent=1)
    text = (f"## Localization on {args.scene.name}: {', '.join(args.before)} and this tree\n\n"
            + compare_table(runs, embedders))
    common.write_text(args.results / f"{args.name}_compare.md", text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
