"""Context crops: DATOR tiny on ReID sets exported with a wider margin around each object
(`simgen reid --margin`), to see whether what surrounds a crop tells twins apart.

    python -m bench.reid_context report --runs-root ROOT [--out bench/results] [--name NAME]

ROOT holds one runs folder per margin, runs_mM/ (M as given to --margin), each made by
bench.reid_twins on that margin's sets: `train R_mM_val --variant baseline --seed S --runs
ROOT/runs_mM` on the validation split of a set exported with `--margin M`, and `heldout H_mM
--runs ROOT/runs_mM` on held-out scenes exported with the same margin. `report` sets the
margins side by side (the smallest is the reference of the paired differences) into
OUT/NAME.md and .json.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

import numpy as np

from bench import common, reid_twins
from simgen.errors import UserError

RUNS_PREFIX = "runs_m"


def margin_runs(root: Path) -> list[tuple[float, list[dict]]]:
    """(margin, its run documents by seed) for every ROOT/runs_mM folder, by margin; each
    document notes its folder as "runs"."""
    found = []
    for folder in root.glob(f"{RUNS_PREFIX}*"):
        try:
            margin = float(folder.name[len(RUNS_PREFIX):])
        except ValueError:
            continue
        docs = [{**json.loads(p.read_text()), "runs": folder.name}
                for p in sorted(folder.glob("*_s*.json"))]
        if docs:
            found.append((margin, sorted(docs, key=lambda d: d["seed"])))
    if not found:
        raise UserError(f"no {RUNS_PREFIX}M folder with runs in {root}")
    return sorted(found)


def heldout_metrics(doc: dict) -> dict | None:
    """A run's metrics on its margin's held-out set (the one held-out set it was evaluated on)."""
    held = doc.get("heldout", {})
    if len(held) > 1:
        raise UserError(f"{doc['variant']} seed {doc['seed']}: evaluated on several held-out "
                        f"sets ({', '.join(sorted(held))}), expected one")
    return next(iter(held.values()), None)


def paired_differences(groups: list[tuple[float, list[dict]]], pick) -> list[str]:
    """Per margin past the first: RGB-D mAP minus the reference margin's, seed by seed."""
    reference = {d["seed"]: pick(d)["full"]["mAP"] for d in groups[0][1]}
    lines = []
    for margin, docs in groups[1:]:
        deltas = [pick(d)["full"]["mAP"] - reference[d["seed"]] for d in docs
                  if d["seed"] in reference]
        if deltas:
            shown = ", ".join(f"{x:+.1f}" for x in deltas)
            lines.append(f"- margin {margin:g} against {groups[0][0]:g}: {shown} "
                         f"(mean {np.mean(deltas):+.1f})")
    return lines


def report_lines(groups: list[tuple[float, list[dict]]], root: Path, notes: str) -> list[str]:
    docs = [d for _, runs in groups for d in runs]
    first, last = min(docs, key=lambda d: d["date"]), max(docs, key=lambda d: d["date"])
    labelled = [(f"margin {m:g}", runs) for m, runs in groups]
    lines = ["# DATOR: context crops (`simgen reid --margin`)", "",
             f"Runs from {first.get('started', first['date'])} to {last['date']}, "
             f"{os.cpu_count()} CPU cores, one torch thread, serial encoder paths. Load average "
             f"at the first run's start {first['load_start']}, at the last run's end "
             f"{last['load_end']}.", "",
             f"Schedule: config tiny as it is, {', '.join(sorted({str(d['steps']) for d in docs}))} "
             "optimiser steps per run (bench.reid_twins), seeds "
             f"{', '.join(sorted({str(d['seed']) for d in docs}))}. Each margin's sets are "
             "exported from the same scenes; only the box around each object grows.", "",
             "## Validation split (what a margin would be chosen by)", "",
             *reid_twins.metric_rows(labelled, lambda d: d["metrics"]), "",
             "Paired by seed, RGB-D mAP:", "",
             *paired_differences(groups, lambda d: d["metrics"]), ""]
    held = [(label, [d for d in runs if heldout_metrics(d)]) for label, runs in labelled]
    if any(runs for _, runs in held):
        lines += ["## Held-out scenes, exported with the same margin (a look only)", "",
                  *reid_twins.metric_rows([(x, r) for x, r in held if r], heldout_metrics), ""]
    if notes:
        lines += [notes.rstrip(), ""]
    lines += ["## Commands", "", "```",
              *(f"python -m bench.reid_twins train R_{d['runs'][len('runs_'):]}_val --variant "
                f"{d['variant']} --seed {d['seed']} --steps {d['steps']} --runs {root}/{d['runs']}"
                for _, runs in groups for d in runs),
              f"python -m bench.reid_context report --runs-root {root}", "```"]
    return lines


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="command", required=True)
    rep = sub.add_parser("report", help="the margins' runs side by side")
    rep.add_argument("--runs-root", type=Path, required=True)
    rep.add_argument("--name", default="reid_context")
    rep.add_argument("--notes", type=Path, default=None,
                     help="markdown to add before the commands")
    common.results_flag(rep)
    args = ap.parse_args(argv)

    def run() -> int:
        common.check_stem("--name", args.name)
        groups = margin_runs(args.runs_root)
        notes = "" if args.notes is None else args.notes.read_text()
        doc = {"margins": {f"{m:g}": runs for m, runs in groups}, "machine": common.machine(),
               "commit": common.commit(), "cpus": os.cpu_count()}
        common.write_report(args.out, args.name, doc, report_lines(groups, args.runs_root,
                                                                   notes))
        return 0

    return common.run_main("bench/reid_context.py", run)


if __name__ == "__main__":
    sys.exit(main())
