"""Twin-aware PK sampling and auxiliary label heads against DATOR tiny as it is, on a validation
split (bench.reid_val_split), never on a test split.

    python -m bench.reid_twins train R_val --variant twins --seed 0 [--steps 500] [--runs DIR]
    python -m bench.reid_twins heldout H [--runs DIR]
    python -m bench.reid_twins report [--runs DIR] [--out bench/results] [--name reid_twins]

`train` runs one training (one torch thread, serial paths) and writes RUNS/VARIANT_sSEED.json:
its RGB-D / colour-only / depth-only mAP and rank-1 on R_val's query vs gallery, and what each
query ranks first (its own identity, a twin: another instance of the same model and material,
...), and keeps its last.pt as RUNS/VARIANT_sSEED.pt. Every variant trains exactly --steps
optimiser steps; its LR schedule spans the fewest whole epochs that reach them (twin sampling
changes how many batches an epoch yields).
`heldout` evaluates every kept checkpoint on the ReID set H too (an evaluation set of scenes no
run trained on: a look at generalisation, not what the variants are chosen by). `report`
collects RUNS/*.json into OUT/NAME.md and .json. One training per process, so that the runs can
be made one at a time beside other work.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from bench import common
from simgen.errors import UserError

VARIANTS = {
    "baseline": {},
    "twins": {"twin_groups": 0.5},
    "labels": {"label_loss_weight": 0.5},
    "both": {"twin_groups": 0.5, "label_loss_weight": 0.5},
    "labels1": {"label_loss_weight": 1.0},
    "labels2": {"label_loss_weight": 2.0},
    # Other classes pushed behind a crop's own instance (tiny's instance margin is 0.3).
    "class_margin0.6": {"class_margin": 0.6},
    "class_margin1": {"class_margin": 1.0},
    # A key "data.FIELD" or "model.FIELD" is that section's, a bare one train's. Augmentations:
    # each of tiny's off or stronger, and the scale / resolution jitter tiny does not use.
    "no_light": {"data.brightness": 0.0, "data.contrast": 0.0, "data.saturation": 0.0,
                 "data.channel_gain": 0.0, "data.gamma": 0.0},
    "light_strong": {"data.brightness": 0.6, "data.channel_gain": 0.3, "data.gamma": 0.6},
    "no_erase": {"data.erase_p": 0.0},
    "erase_strong": {"data.erase_p": 0.8, "data.erase_area": (0.05, 0.45)},
    "no_depth_noise": {"data.depth_noise_m": 0.0, "data.depth_holes_p": 0.0},
    "scale": {"data.scale": 0.25, "data.resolution": 3.0},
    # Capacity: 1.5 x wider, 1.5 x deeper.
    "wide": {"model.embed_dim": 192, "model.num_heads": 6},
    "deep": {"model.depth": 6},
}
MODES = ("full", "rgb", "depth")
DEFAULT_RUNS = Path("/tmp/reid_twins_runs")
TITLE = "DATOR: twin-aware PK sampling and auxiliary label heads"
TIE_SEED = 0


def variant_config(variant: str):
    from simgen_dator.config import get_config

    if variant not in VARIANTS:
        raise UserError(f"unknown variant {variant!r} (one of {', '.join(VARIANTS)})")
    sections: dict[str, dict] = {"train": {}, "data": {}, "model": {}}
    for key, value in VARIANTS[variant].items():
        section, field = override_field(key)
        sections[section][field] = value
    return get_config("tiny").replace(name=f"tiny[{variant}]", **sections)


def override_field(key: str) -> tuple[str, str]:
    """A VARIANTS key as (section, field): "data.FIELD", "model.FIELD", or a bare train field."""
    return tuple(key.split(".", 1)) if "." in key else ("train", key)


def override_text(overrides: dict) -> str:
    return ", ".join(".".join(override_field(k)) + f"={x}" for k, x in overrides.items()) \
        or "tiny as it is"


def epochs_for(pids: np.ndarray, groups: np.ndarray | None, config, seed: int,
               steps: int) -> int:
    """The fewest epochs whose PK batches reach `steps` (the sampler's real counts)."""
    from simgen_dator.data import pk_epoch_batches

    t, total = config.train, 0
    ids = min(t.ids_per_batch, len(np.unique(pids)))
    for epoch in range(t.epochs * 100):
        total += len(pk_epoch_batches(pids, ids, t.views_per_id, seed, epoch, t.twin_groups,
                                      groups))
        if total >= steps:
            return epoch + 1
    raise UserError(f"{steps} steps need more than {t.epochs * 100} epochs")


def confusion_counts(first: np.ndarray, valid: np.ndarray, q_pids, g_pids, q_attr, g_attr
                     ) -> dict:
    """simgen_eval.evaluate_tables.CONFUSIONS of each valid query's rank-1 gallery crop, from the
    class / model / appearance indices (simgen_dator.data.identity_attributes)."""
    from simgen_eval.evaluate_tables import CONFUSIONS

    counts = dict.fromkeys(CONFUSIONS, 0)
    for i, j in zip(valid, first, strict=True):
        same = q_attr[i] == g_attr[j]
        if q_pids[i] == g_pids[j]:
            kind = "right"
        elif not same[0]:
            kind = "other class"
        elif not same[1]:
            kind = "same class"
        else:
            kind = "twin" if same[2] else "same model"
        counts[kind] += 1
    return {**counts, "queries": int(len(valid))}


def split_labels(root: Path, query, gallery) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Query and gallery attributes (class, model, appearance) from root's meta.json, and the
    queries that have a valid match."""
    from simgen.export.reid_format import read_meta
    from simgen_dator.data import identity_attributes
    from simgen_eval.evaluate_tables import has_valid_match

    both = identity_attributes(read_meta(root), np.concatenate([query.pids, gallery.pids]))
    valid = np.flatnonzero(has_valid_match(query.pids, query.seqs, gallery.pids, gallery.seqs))
    return both[: len(query)], both[len(query):], valid


def distance_metrics(dist: np.ndarray, query, gallery, labels) -> dict:
    """mAP, rank-1 (percent) and the rank-1 confusions of a query x gallery distance matrix;
    labels as split_labels gives them."""
    from simgen_dator.metrics import evaluate
    from simgen_eval.evaluate_tables import rank1_items

    q_attr, g_attr, valid = labels
    metrics = evaluate(dist, query.pids, gallery.pids, query.seqs, gallery.seqs,
                       tie_seed=TIE_SEED)
    first = rank1_items(dist[valid], query.pids[valid], gallery.pids, query.seqs[valid],
                        gallery.seqs, TIE_SEED)
    return {"mAP": float(metrics["mAP"]), "rank1": float(metrics["rank1"]),
            "confusions": confusion_counts(first, valid, query.pids, gallery.pids, q_attr,
                                           g_attr)}


def evaluate_checkpoint(root: Path, checkpoint: Path) -> dict:
    """Per mode: mAP, rank-1 (percent) and the rank-1 confusions on root's query vs gallery."""
    from simgen_dator.data import load_split
    from simgen_dator.embed import embed_crop_set, load

    embedder = load(checkpoint)
    data = embedder.config.data
    query, gallery = load_split(root, "query", data), load_split(root, "bounding_box_test", data)
    labels = split_labels(root, query, gallery)
    out = {}
    for mode in MODES:
        q = embed_crop_set(embedder.model, query, data, mode, embedder.device)
        g = embed_crop_set(embedder.model, gallery, data, mode, embedder.device)
        out[mode] = distance_metrics(1.0 - q @ g.T, query, gallery, labels)
    return out


def train_one(root: Path, variant: str, seed: int, steps: int, runs: Path,
              backbone_weights: Path | None = None) -> dict:
    from simgen_dator.data import load_attributes, load_split
    from simgen_dator.train import train

    config = variant_config(variant)
    pids = load_split(root, "bounding_box_train", config.data).pids
    groups = load_attributes(root, pids)[:, 2] if config.train.twin_groups > 0 else None
    epochs = epochs_for(pids, groups, config, seed, steps)
    started, load_start = common.utc_now(), common.load_averages()
    with tempfile.TemporaryDirectory(prefix="reid_twins_") as scratch:
        start = time.perf_counter()
        result = train(root, config, Path(scratch), epochs=epochs, max_steps=steps, seed=seed,
                       eval_every=0, overwrite=True, progress=False, threads=1, path_threads=1,
                       backbone_weights=backbone_weights)
        seconds = time.perf_counter() - start
        metrics = evaluate_checkpoint(root, Path(scratch) / "last.pt")
        runs.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(Path(scratch) / "last.pt", runs / f"{variant}_s{seed}.pt")
    doc = {"variant": variant, "overrides": VARIANTS[variant], "seed": seed, "steps": steps,
           "epochs": epochs, "global_step": result["global_step"], "train_seconds": seconds,
           "started": started, "date": common.utc_now(), "load_start": load_start,
           "load_end": common.load_averages(),
           "backbone_weights": None if backbone_weights is None else str(backbone_weights),
           "metrics": metrics}
    runs.mkdir(parents=True, exist_ok=True)
    (runs / f"{variant}_s{seed}.json").write_text(json.dumps(doc, indent=2) + "\n")
    return doc


def evaluate_heldout(root: Path, runs: Path) -> list[str]:
    """Each kept checkpoint's metrics on `root`, into its run file's "heldout"."""
    done = []
    for checkpoint in sorted(runs.glob("*_s*.pt")):
        path = checkpoint.with_suffix(".json")
        doc = json.loads(path.read_text())
        doc.setdefault("heldout", {})[root.name] = evaluate_checkpoint(root, checkpoint)
        path.write_text(json.dumps(doc, indent=2) + "\n")
        done.append(checkpoint.stem)
    return done


def twin_rate(confusions: dict) -> float:
    return 100 * confusions["twin"] / max(1, confusions["queries"])


def _by_variant(docs: list[dict]) -> list[tuple[str, list[dict]]]:
    groups: dict[str, list[dict]] = {}
    for doc in docs:
        groups.setdefault(doc["variant"], []).append(doc)
    return [(v, sorted(groups[v], key=lambda d: d["seed"])) for v in VARIANTS if v in groups]


def metric_rows(groups: list[tuple[str, list[dict]]], pick) -> list[str]:
    """A table's rows, per run and each variant's mean; pick(doc) is a run's per-mode metrics."""
    lines = ["| variant | seed | RGB-D mAP | colour-only mAP | depth-only mAP | RGB-D rank-1 | "
             "RGB-D twin first (%) | steps (epochs) | train min |",
             "| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
    for variant, runs in groups:
        for doc in runs:
            m = pick(doc)
            lines.append(
                f"| {variant} | {doc['seed']} | {m['full']['mAP']:.1f} | {m['rgb']['mAP']:.1f} | "
                f"{m['depth']['mAP']:.1f} | {m['full']['rank1']:.1f} | "
                f"{twin_rate(m['full']['confusions']):.1f} | {doc['global_step']} "
                f"({doc['epochs']}) | {doc['train_seconds'] / 60:.1f} |")
        mean = {mode: np.mean([pick(d)[mode]["mAP"] for d in runs]) for mode in MODES}
        r1 = np.mean([pick(d)["full"]["rank1"] for d in runs])
        twins = np.mean([twin_rate(pick(d)["full"]["confusions"]) for d in runs])
        lines.append(f"| **{variant}** | mean | **{mean['full']:.1f}** | {mean['rgb']:.1f} | "
                     f"{mean['depth']:.1f} | {r1:.1f} | {twins:.1f} | | |")
    return lines


def report_lines(docs: list[dict], runs: Path, notes: str = "", title: str = TITLE,
                 report_command: str | None = None) -> list[str]:
    groups = _by_variant(docs)
    first = min(docs, key=lambda d: d["date"])
    last = max(docs, key=lambda d: d["date"])
    steps = sorted({d["steps"] for d in docs})
    seeds = sorted({d["seed"] for d in docs})
    overrides = "; ".join(f"{v}: {override_text(runs[0]['overrides'])}" for v, runs in groups)
    lines = [f"# {title}", "",
             f"Runs from {first.get('started', first['date'])} to {last['date']}, "
             f"{os.cpu_count()} CPU cores, one torch "
             f"thread, serial encoder paths. Load average at the first run's start "
             f"{first['load_start']}, at the last run's end {last['load_end']}.", "",
             f"Schedule: config tiny, {', '.join(map(str, steps))} optimiser steps per run, its "
             "LR schedule over the fewest whole epochs that reach them (the epochs column), "
             f"seeds {', '.join(map(str, seeds))}. Variants: {overrides}.", "",
             "## Validation split (what the variants are chosen by)", "",
             *metric_rows(groups, lambda d: d["metrics"]), ""]
    heldout = sorted({name for d in docs for name in d.get("heldout", {})})
    for name in heldout:
        held = [(v, [d for d in r if name in d.get("heldout", {})]) for v, r in groups]
        lines += [f"## Held-out scenes: {name} (a look only)", "",
                  *metric_rows([(v, r) for v, r in held if r], lambda d, n=name: d["heldout"][n]), ""]
    if notes:
        lines += [notes.rstrip(), ""]
    lines += ["## Commands", "", "```",
              *(f"python -m bench.reid_twins train R_val --variant {d['variant']} --seed "
                f"{d['seed']} --steps {d['steps']} --runs {runs}" for _, r in groups for d in r),
              *(f"python -m bench.reid_twins heldout {name} --runs {runs}" for name in heldout),
              report_command or f"python -m bench.reid_twins report --runs {runs}", "```"]
    return lines


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="command", required=True)
    one = sub.add_parser("train", help="one training and its evaluation")
    one.add_argument("reid_root", type=Path, metavar="R_val")
    one.add_argument("--variant", choices=tuple(VARIANTS), required=True)
    one.add_argument("--seed", type=int, default=0)
    one.add_argument("--steps", type=int, default=500)
    one.add_argument("--runs", type=Path, default=DEFAULT_RUNS)
    one.add_argument("--backbone-weights", type=Path, default=None,
                     help="start both backbones from this file (simgen pretrain's, or timm's)")
    held = sub.add_parser("heldout", help="the kept checkpoints on an evaluation set")
    held.add_argument("heldout_root", type=Path, metavar="H")
    held.add_argument("--runs", type=Path, default=DEFAULT_RUNS)
    rep = sub.add_parser("report", help="the table of RUNS/*.json")
    rep.add_argument("--runs", type=Path, default=DEFAULT_RUNS)
    rep.add_argument("--name", default="reid_twins")
    rep.add_argument("--title", default=TITLE, help="the report's heading")
    rep.add_argument("--notes", type=Path, default=None, help="markdown to add before the "
                                                               "commands")
    common.results_flag(rep)
    args = ap.parse_args(argv)
    import torch

    torch.set_num_threads(1)

    def run() -> int:
        if args.command == "train":
            doc = train_one(args.reid_root, args.variant, args.seed, args.steps, args.runs,
                            args.backbone_weights)
            print(json.dumps({k: doc[k] for k in ("variant", "seed", "global_step",
                                                  "train_seconds")}),
                  {m: round(doc["metrics"][m]["mAP"], 1) for m in MODES})
            return 0
        if args.command == "heldout":
            print(" ".join(evaluate_heldout(args.heldout_root, args.runs)))
            return 0
        docs = [json.loads(p.read_text()) for p in sorted(args.runs.glob("*_s*.json"))]
        if not docs:
            raise UserError(f"no runs in {args.runs}")
        doc = {"runs": docs, "variants": {v: VARIANTS[v] for v, _ in _by_variant(docs)},
               "machine": common.machine(),
               "commit": common.commit(), "cpus": os.cpu_count()}
        notes = "" if args.notes is None else args.notes.read_text()
        lines = report_lines(docs, args.runs, notes, args.title,
                             common.command_line("reid_twins", argv))
        common.write_report(args.out, args.name, doc, lines)
        return 0

    return common.run_main("bench/reid_twins.py", run)


if __name__ == "__main__":
    sys.exit(main())
