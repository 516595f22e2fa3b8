"""Context crops: DATOR tiny on ReID sets exported with a wider margin around each object
(`simgen reid --margin`), to see whether what surrounds a crop tells twins apart.

    python -m bench.reid_context report --runs-root ROOT [--out bench/results] [--name NAME]

ROOT holds one runs folder per margin, runs_mM/ (M as given to --margin), each made by
bench.reid_twins on that margin's sets: `train R_mM_val --variant baseline --seed S --runs
ROOT/runs_mM` on the validation split of a set exported with `--margin M`, and `heldout H_mM
--runs ROOT/runs_mM` on held-out scenes exported with the same margin. `report` sets the
margins side by side (the smallest is the reference of the paired differences) into
OUT/NAME.md and .json.

    python -m bench.reid_context fuse --runs-root ROOT --sets-root SETS --context-margins M [M ...]

`fuse` asks whether a model of a wider margin knows something the object model does not: the
similarity of an object-margin model (seed a) and a wider-margin model (seed b) summed with
weights w and 1 - w, against the control of two object models of seeds a and b (an ensemble
alone gains). Seeds are paired a with the next (the last with the first). The sets are
SETS/R_mM_val (validation; it chooses w) and SETS/H_mM (held-out), one per margin, holding the
same crops. Ceilings (ground truth) beside each.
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
FUSE_WEIGHTS = (0.3, 0.5, 0.7)  # the object model's share of a fused similarity
FUSE_SETS = {"validation": "R_m{}_val", "held-out": "H_m{}"}
# Added to the distance of every gallery crop of another class than the query's (cosine distances
# are at most 2): the ranking within the query's class, as if a tagger named it (the paper's
# pipeline captions every object; here the class is the ground truth).
CLASS_GATE = 10.0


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


# --- fusion of an object model and a context model ---------------------------------------------

def seed_pairs(seeds: list[int]) -> list[tuple[int, int]]:
    """Each seed with the next, the last with the first: two different seeds in every pair."""
    seeds = sorted(seeds)
    if len(seeds) < 2:
        raise UserError(f"fusion needs runs of at least two seeds, found {len(seeds)}")
    return [(seeds[i], seeds[(i + 1) % len(seeds)]) for i in range(len(seeds))]


def margin_checkpoints(runs_root: Path, margin: str) -> dict[int, Path]:
    """seed -> baseline checkpoint in ROOT/runs_mM."""
    folder = runs_root / f"{RUNS_PREFIX}{margin}"
    found = {int(p.stem.rpartition("_s")[2]): p for p in folder.glob("baseline_s*.pt")
             if p.stem.rpartition("_s")[2].isdigit()}
    if not found:
        raise UserError(f"no baseline_sS.pt checkpoints in {folder}")
    return found


def fusion_sets(sets_root: Path, margin: str) -> dict[str, Path]:
    sets = {kind: sets_root / name.format(margin) for kind, name in FUSE_SETS.items()}
    for root in sets.values():
        if not root.is_dir():
            raise UserError(f"no ReID set at {root}")
    return sets


def check_same_crops(reference: Path, other: Path) -> None:
    """Both sets hold the same query and gallery crops by name (one export per margin)."""
    from simgen.export.reid_format import list_split

    for split in ("query", "bounding_box_test"):
        names = [[r.rgb_path.name for r in list_split(root, split)] for root in (reference, other)]
        if names[0] != names[1]:
            raise UserError(f"{other} does not hold the crops of {reference} in {split}/")


def fused_distance(parts: list[tuple[float, np.ndarray, np.ndarray]]) -> np.ndarray:
    """1 - sum of w * (q @ g.T) over (w, query, gallery) L2-normalised embeddings."""
    return 1.0 - sum(w * (q @ g.T) for w, q, g in parts)


def fusion_variants(object_margin: str, context_margins: list[str]
                    ) -> dict[str, tuple[str | None, bool]]:
    """variant -> (the margin of its second model, None for the object model alone; whether the
    query's class is given)."""
    plain = {"object": None, "object + object": object_margin,
             **{f"object + context {m}": m for m in context_margins}}
    return {**{v: (m, False) for v, m in plain.items()},
            **{f"{v}, class given": (m, True) for v, m in plain.items()}}


def class_gate(labels) -> np.ndarray:
    """CLASS_GATE where a gallery crop's class is not the query's, else 0 (split_labels' labels;
    column 0 is the class)."""
    q_attr, g_attr, _ = labels
    return CLASS_GATE * (q_attr[:, None, 0] != g_attr[None, :, 0])


def mean_row(results: list[dict]) -> dict:
    return {key: float(np.mean([r[key] for r in results])) for key in ("mAP", "rank1", "twin")}


def fusion_study(embeddings, splits, pairs, object_margin: str, variants, weights) -> dict:
    """results[set kind][variant][weight] = per-pair mAP, rank-1, twin-first; embeddings[(margin,
    seed, kind)] = (query, gallery); splits[kind] = (query, gallery, labels)."""
    out: dict = {}
    for kind, (query, gallery, labels) in splits.items():
        out[kind] = {}
        gate = class_gate(labels)
        for variant, (second, gated) in variants.items():
            out[kind][variant] = {}
            for w in ([1.0] if second is None else weights):
                rows = []
                for a, b in pairs:
                    qa, ga = embeddings[(object_margin, a, kind)]
                    parts = [(w, qa, ga)]
                    if second is not None:
                        parts.append((1.0 - w, *embeddings[(second, b, kind)]))
                    dist = fused_distance(parts) + (gate if gated else 0.0)
                    m = reid_twins.distance_metrics(dist, query, gallery, labels)
                    rows.append({"pair": f"{a}+{b}", "mAP": m["mAP"], "rank1": m["rank1"],
                                 "twin": reid_twins.twin_rate(m["confusions"])})
                out[kind][variant][f"{w:g}"] = rows
    return out


def chosen_weights(results: dict) -> dict[str, str]:
    """Per variant, the weight of the highest mean validation mAP."""
    return {variant: max(by_weight, key=lambda w: mean_row(by_weight[w])["mAP"])
            for variant, by_weight in results["validation"].items()}


def fusion_table(by_variant: dict, weights: dict[str, list[str]]) -> list[str]:
    pairs = [r["pair"] for r in next(iter(by_variant.values()))[weights["object"][0]]]
    lines = ["| variant | object weight | " + " | ".join(f"mAP {p}" for p in pairs)
             + " | mean mAP | mean rank-1 | twin first (%) |",
             "| --- | ---: |" + " ---: |" * (len(pairs) + 3)]
    for variant, shown in weights.items():
        for w in shown:
            rows = by_variant[variant][w]
            mean = mean_row(rows)
            lines.append(f"| {variant} | {w} | " + " | ".join(f"{r['mAP']:.1f}" for r in rows)
                         + f" | **{mean['mAP']:.1f}** | {mean['rank1']:.1f} | "
                         f"{mean['twin']:.1f} |")
    return lines


def fusion_lines(doc: dict) -> list[str]:
    from bench.data_scaling import ceilings_line

    results, chosen = doc["results"], doc["chosen"]
    every = {v: list(by_weight) for v, by_weight in results["validation"].items()}
    return ["# DATOR: an object model fused with a context model", "",
            f"Runs from {doc['started']} to {doc['date']}, {doc['cpus']} CPU cores, one torch "
            f"thread. Load average at the start {doc['load_start']}, at the end "
            f"{doc['load_end']}.", "",
            f"Checkpoints: DATOR tiny, bench.reid_twins baseline runs of seeds "
            f"{', '.join(map(str, doc['seeds']))} per margin (ROOT/runs_mM), object margin "
            f"{doc['object_margin']}, context margins {', '.join(doc['context_margins'])}. "
            "A fused similarity is w x the object model's (seed a) + (1 - w) x the second "
            "model's (seed b), RGB-D embeddings; `object + object` is the control of two object "
            "models. Paired differences and the weight are taken on the validation split. "
            "`class given`: every gallery crop of another class than the query's ranked after "
            "those of its class, the class being the ground truth (where a tagger's caption "
            "would give it in the paper's pipeline); the class-oracle is that gate alone.", "",
            "## Validation split (chooses the weight)", "",
            ceilings_line(doc["ceilings"]["validation"]), "",
            *fusion_table(results["validation"], every), "",
            "## Held-out scenes, at the weight chosen on validation (a look only)", "",
            ceilings_line(doc["ceilings"]["held-out"]), "",
            *fusion_table(results["held-out"], {v: [w] for v, w in chosen.items()}), "",
            "## Command", "", "```", doc["command"], "```"]


def run_fusion(runs_root: Path, sets_root: Path, object_margin: str,
               context_margins: list[str], weights: list[float]) -> dict:
    from bench.data_scaling import ceiling_figures
    from simgen_dator.data import load_split
    from simgen_dator.embed import embed_crop_set, load

    for w in weights:
        if not 0.0 < w < 1.0:
            raise UserError(f"--weights: {w} is outside (0, 1)")
    started, load_start = common.utc_now(), common.load_averages()
    margins = [object_margin, *context_margins]
    sets = {m: fusion_sets(sets_root, m) for m in margins}
    for m in context_margins:
        for kind in FUSE_SETS:
            check_same_crops(sets[object_margin][kind], sets[m][kind])
    ckpts = {m: margin_checkpoints(runs_root, m) for m in margins}
    seeds = sorted(set.intersection(*(set(c) for c in ckpts.values())))
    pairs = seed_pairs(seeds)
    embeddings, splits, loaded = {}, {}, {}
    for m in margins:
        for seed in seeds:
            embedder = load(ckpts[m][seed])
            data = embedder.config.data
            for kind, root in sets[m].items():
                if (root, data) not in loaded:  # each seed's checkpoint reads the set alike
                    loaded[(root, data)] = (load_split(root, "query", data),
                                            load_split(root, "bounding_box_test", data))
                query, gallery = loaded[(root, data)]
                embeddings[(m, seed, kind)] = tuple(
                    embed_crop_set(embedder.model, crops, data, "full", embedder.device)
                    for crops in (query, gallery))
                if m == object_margin and kind not in splits:
                    splits[kind] = (query, gallery, reid_twins.split_labels(root, query, gallery))
    variants = fusion_variants(object_margin, context_margins)
    results = fusion_study(embeddings, splits, pairs, object_margin, variants, weights)
    return {"object_margin": object_margin, "context_margins": context_margins,
            "weights": weights, "seeds": seeds, "pairs": [f"{a}+{b}" for a, b in pairs],
            "results": results, "chosen": chosen_weights(results),
            "ceilings": {kind: ceiling_figures(root)
                         for kind, root in sets[object_margin].items()},
            "started": started, "date": common.utc_now(), "load_start": load_start,
            "load_end": common.load_averages(), "machine": common.machine(),
            "commit": common.commit(), "cpus": os.cpu_count()}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="command", required=True)
    rep = sub.add_parser("report", help="the margins' runs side by side")
    rep.add_argument("--runs-root", type=Path, required=True)
    rep.add_argument("--name", default="reid_context")
    rep.add_argument("--notes", type=Path, default=None,
                     help="markdown to add before the commands")
    common.results_flag(rep)
    fuse = sub.add_parser("fuse", help="an object model fused with a wider margin's model")
    fuse.add_argument("--runs-root", type=Path, required=True)
    fuse.add_argument("--sets-root", type=Path, required=True)
    fuse.add_argument("--object-margin", default="0.1")
    fuse.add_argument("--context-margins", nargs="+", required=True)
    fuse.add_argument("--weights", nargs="+", type=float, default=list(FUSE_WEIGHTS))
    fuse.add_argument("--name", default="reid_context_fusion")
    common.results_flag(fuse)
    args = ap.parse_args(argv)

    def run() -> int:
        common.check_stem("--name", args.name)
        if args.command == "fuse":
            import torch

            torch.set_num_threads(1)
            doc = run_fusion(args.runs_root, args.sets_root, args.object_margin,
                             args.context_margins, args.weights)
            doc["command"] = common.command_line("reid_context", argv)
            common.write_report(args.out, args.name, doc, fusion_lines(doc))
            return 0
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
