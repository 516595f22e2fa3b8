"""What more data buys: the paper's Table 3 (DATOR tiny RGB-D / colour-only / depth-only, and the
colour histogram) with DATOR trained on corpora of 3, 10 and 30 `reid`-preset scenes, always
tested on the same held-out scenes.

    python -m bench.data_scaling [--sizes 3 10 30] [--test-scenes 3] [--frames 300]
                                 [--size 640x480] [--steps 1500 | --epochs E]
                                 [--work out/data_scaling]
                                 [--out out/bench_results/data_scaling.md] [--quiet]

1. Builds the training corpus (`simgen build --preset reid --scenes MAX(sizes) --seed 0`) and the
   test corpus (`--scenes T --seed 1000`), resuming either when it is there (a finished one of
   the same seeds, --frames and --size is kept as it is).
2. Exports both with one `simgen reid TEST TRAIN`, so identities are numbered once (the test
   scenes first); an export of the same scenes already in WORK is reused.
3. Per size n, a view of that export (symbolic links): bounding_box_train holds every crop of the
   first n training scenes; query and bounding_box_test hold the test scenes' crops, split by
   sequence as `simgen reid` does (seq_01 the queries, the rest the gallery; an identity seen on
   one side only goes to the gallery whole). No test scene is ever trained on.
4. Trains `tiny` on each view for about --steps optimiser steps: its epochs are --steps over the
   view's PK steps per epoch, so every size gets the same training compute (more data means fewer
   passes over it), with the warm-up the same share of the schedule as in `tiny`; --epochs E
   trains every size E epochs instead (the same passes: more data, more compute). The table
   takes the last checkpoint. The colour histogram learns nothing; it is evaluated once, and so
   are the ceilings (simgen_eval.oracles: class-oracle, model-oracle, appearance-oracle, ground truth,
   no pixels), which say what the test scenes' labels allow without instance cues. Each view
   carries the export's crops.csv rows of its crops (their labels), filed under the view's splits.

Writes OUT (Markdown: the curve's table, the ceilings and the wall time of every step), OUT with
.json, and OUT with .png (mAP against training scenes, a dotted line per ceiling); --out
bench/results/data_scaling.md for the tracked figures.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path

from bench import common, reid_val_split
from simgen.errors import UserError
from simgen_eval.entry import run_step

TEST_SEED = 1000
MAX_SIZES = 8
CEILINGS = ("class-oracle", "model-oracle", "appearance-oracle")  # simgen_eval.oracles, coarsest first


@dataclass(frozen=True)
class SizeResult:
    scenes: int
    train_crops: int
    train_ids: int
    epochs: int
    steps: int
    train_seconds: float
    eval_seconds: float
    images_per_s: float
    map_pct: dict[str, float]  # by DATOR inference mode: full, rgb, depth
    rank1_pct: dict[str, float]


def check_args(args: argparse.Namespace) -> None:
    """Every flag in range before any build (UserError naming the flag)."""
    from simgen.config import parse_size
    from simgen.limits import BUILD_LIMITS
    from simgen.pipeline.corpus import MAX_SCENES

    if not 1 <= len(args.sizes) <= MAX_SIZES:
        raise UserError(f"--sizes: give 1 to {MAX_SIZES} corpus sizes")
    if any(n < 1 for n in args.sizes) or max(args.sizes) + args.test_scenes > MAX_SCENES:
        raise UserError(f"--sizes: every size must be >= 1 and the largest plus --test-scenes "
                        f"at most {MAX_SCENES}")
    if not 1 <= args.test_scenes <= 100:
        raise UserError(f"--test-scenes: {args.test_scenes} is outside 1..100")
    if max(args.sizes) > TEST_SEED:
        raise UserError(f"--sizes: at most {TEST_SEED} training scenes (seeds 0..{TEST_SEED - 1}; "
                        f"the test scenes start at seed {TEST_SEED})")
    lo, hi = BUILD_LIMITS["frames"]
    if not lo <= args.frames <= hi:
        raise UserError(f"--frames: {args.frames} is outside {lo}..{hi}")
    if not 1 <= args.steps <= 1_000_000:
        raise UserError(f"--steps: {args.steps} is outside 1..1000000")
    if args.epochs is not None and not 1 <= args.epochs <= 100_000:
        raise UserError(f"--epochs: {args.epochs} is outside 1..100000")
    parse_size(args.size)
    if args.work.exists() and not args.work.is_dir():
        raise UserError(f"--work: {args.work} is a file, not a folder")
    if args.out.is_dir() or args.out.suffix != ".md":
        raise UserError(f"--out: {args.out} must be a Markdown (.md) file")


def plural(n: int, noun: str) -> str:
    return f"{n} {noun}" + ("" if n == 1 else "s")


def corpus_finished(out: Path, scenes: int, seed: int, args: argparse.Namespace) -> bool:
    """True when `out` is a finished corpus of these seeds, the reid preset, --frames and --size
    (an earlier run's, reused even when simgen has changed since: its scenes are what they are)."""
    from simgen.config import parse_size
    from simgen.pipeline.corpus import CORPUS_FILE, MANIFEST, read_manifest

    if not (out / CORPUS_FILE).is_file() or not (out / MANIFEST).is_file():
        return False
    request = json.loads((out / CORPUS_FILE).read_text())
    options = request.get("config", {}).get("options", {})
    width, height = parse_size(args.size)
    entries = read_manifest(out / MANIFEST)
    return (request.get("scenes") == scenes and request.get("first_seed") == seed
            and request["config"].get("preset", {}).get("name") == "reid"
            and options.get("frames") == args.frames
            and (options.get("width"), options.get("height")) == (width, height)
            and [e.get("seed") for e in entries] == list(range(seed, seed + scenes))
            and all(e.get("status") == "complete" for e in entries))


def build_corpus(out: Path, scenes: int, seed: int, args: argparse.Namespace) -> float | None:
    """`simgen build --preset reid --scenes N`, resumed when the corpus is already there; its
    seconds, or None for a finished one, kept as it is."""
    if corpus_finished(out, scenes, seed, args):
        return None
    flags = ["--preset", "reid", "--scenes", str(scenes), "--seed", str(seed), "--frames",
             str(args.frames), "--size", args.size, *(["--resume"] if out.exists() else [])]
    return run_step(common.build_command(out, *flags), args.quiet)


def scene_indices(meta: dict, corpus: Path) -> list[int]:
    """The export's scene indices whose source lies in `corpus`, in order."""
    root = corpus.resolve()
    return [src["scene"] for src in meta["sources"] if root in Path(src["path"]).resolve().parents]


def make_view(export: Path, out: Path, train_scenes: set[int], test_scenes: set[int]) -> dict:
    """The ReID set for one corpus size (see the module docstring); its split counts."""
    from simgen.export.reid_crops import sequence_number
    from simgen.export.reid_format import list_split, read_meta

    meta = read_meta(export)
    records = [r for name in ("bounding_box_train", "query", "bounding_box_test")
               for r in list_split(export, name)]
    records = [r for r in records if r.key.scene in train_scenes | test_scenes]
    test_pids = {r.key.pid for r in records if r.key.scene in test_scenes}
    query_seqs = {sequence_number(name) for name in meta["config"]["query_sequences"]}
    splits = reid_val_split.split_validation(records, test_pids, query_seqs)
    for name, crops in splits.items():
        if not crops:
            raise UserError(f"the {name} split of {out.name} has no crops: too few frames "
                            "(--frames) or test scenes (--test-scenes)")
    if out.exists():
        shutil.rmtree(out)
    reid_val_split.link_crops(out, splits)
    header, rows = view_crop_rows(export, splits)
    if header:
        write_crop_rows(out / "crops.csv", header, rows)
    counts = {name: len(crops) for name, crops in splits.items()}
    doc = dict(meta, view_of=str(export.resolve()),
               data_scaling={"train_scenes": sorted(train_scenes),
                             "test_scenes": sorted(test_scenes), "counts": counts})
    (out / "meta.json").write_text(json.dumps(doc, indent=2) + "\n")
    return counts


def view_crop_rows(export: Path, splits: dict[str, list]) -> tuple[list[str], list[dict]]:
    """The view's crops.csv: the export's row of every crop of `splits`, its file and split the
    view's; ([], []) when the export has no crops.csv."""
    import csv

    path = export / "crops.csv"
    if not path.is_file():
        return [], []
    with open(path, newline="", encoding="utf-8") as f:
        reader = csv.DictReader(f)
        by_file = {row["file"]: row for row in reader}
        header = list(reader.fieldnames or ())
    rows = []
    for split, crops in splits.items():
        for record in crops:
            row = by_file.get(f"{record.rgb_path.parent.name}/{record.rgb_path.name}")
            if row is not None:
                rows.append({**row, "file": f"{split}/{record.rgb_path.name}",
                             **({"split": split} if "split" in row else {})})
    return header, rows


def write_crop_rows(path: Path, header: list[str], rows: list[dict]) -> None:
    import csv

    with open(path, "w", newline="", encoding="utf-8") as f:
        writer = csv.DictWriter(f, fieldnames=header)
        writer.writeheader()
        writer.writerows(rows)


def ceiling_figures(view: Path) -> dict[str, dict[str, float | None]]:
    """mAP and rank-1 of each ceiling (CEILINGS) on the view's test split; None where the view
    has no labels (an export without crops.csv)."""
    from simgen_eval.reid_table import embedder_rows

    rows = embedder_rows(view, list(CEILINGS))
    return {name: {"mAP": row.map_pct, "rank1": row.rank1_pct}
            for name, row in zip(CEILINGS, rows, strict=True)}


def ceilings_line(ceilings: dict[str, dict[str, float | None]]) -> str:
    def figure(value: float | None) -> str:
        return "-" if value is None else f"{value:.1f}"

    return "Ceilings (ground truth) on the same test scenes: " + "; ".join(
        f"{name} mAP {figure(v['mAP'])}, rank-1 {figure(v['rank1'])}"
        for name, v in ceilings.items()) + "."


def budget_config(view: Path, steps: int, epochs: int | None = None):
    """`tiny` with the epochs that give about `steps` PK steps on `view` (or `epochs`), and its
    warm-up the same share of the schedule as in `tiny`."""
    import numpy as np

    from simgen.export.reid_format import list_split
    from simgen_dator.config import get_config
    from simgen_dator.train import nominal_steps_per_epoch

    tiny = get_config("tiny")
    t = tiny.train
    pids = np.array([r.key.pid for r in list_split(view, "bounding_box_train")])
    per_epoch = nominal_steps_per_epoch(pids, t.ids_per_batch, t.views_per_id)
    epochs = epochs or max(1, round(steps / per_epoch))
    train = replace(t, epochs=epochs, warmup_epochs=t.warmup_epochs / t.epochs * epochs)
    return tiny.replace(name=f"tiny[{epochs} epochs]", train=train), len(np.unique(pids))


def train_and_test(view: Path, scenes: int, steps: int, epochs: int | None, ckpt: Path,
                   quiet: bool) -> SizeResult:
    from simgen.export.reid_format import list_split
    from simgen_dator.checkpoint import LAST
    from simgen_dator.train import train
    from simgen_eval.reid_table import DATOR_ROWS, dator_rows

    config, train_ids = budget_config(view, steps, epochs)
    start = time.perf_counter()
    result = train(view, config, ckpt, eval_every=0, overwrite=True, seed=0, progress=not quiet)
    train_seconds = time.perf_counter() - start
    start = time.perf_counter()
    rows, _ = dator_rows(view, ckpt / LAST)
    eval_seconds = time.perf_counter() - start
    modes = list(DATOR_ROWS)
    return SizeResult(
        scenes=scenes, train_crops=len(list_split(view, "bounding_box_train")),
        train_ids=train_ids, epochs=config.train.epochs, steps=int(result["global_step"]),
        train_seconds=train_seconds, eval_seconds=eval_seconds,
        images_per_s=float(result["images_per_s"]),
        map_pct={m: row.map_pct for m, row in zip(modes, rows, strict=True)},
        rank1_pct={m: row.rank1_pct for m, row in zip(modes, rows, strict=True)})


def format_report(results: list[SizeResult], colorhist: tuple[float, float],
                  ceilings: dict[str, dict[str, float | None]], timings: dict, setup: dict) -> str:
    lines = [
        f"# What more data buys: DATOR tiny trained on {setup['sizes']} scenes",
        "",
        f"Measured {setup['date']} on {setup['machine']} (load average {setup['load']} at the "
        f"start), `{setup['command']}`.",
        "",
        f"Training scenes: `reid` preset, seeds 0.. ({setup['frames']} frames per sequence, "
        f"{setup['size']}); test scenes: the same preset, seeds {TEST_SEED}.."
        f"{TEST_SEED + setup['test_scenes'] - 1}, "
        f"never trained on: query {setup['query']} crops, gallery {setup['gallery']}. Every size "
        f"trains `tiny` {setup['budget']}, in batches of {setup['batch']} crops, seed 0, and is "
        "tested with its last checkpoint.",
        "",
        "| training scenes | identities | crops | epochs | steps | RGB-D mAP | colour-only mAP "
        "| depth-only mAP | RGB-D rank-1 | train (s) | test (s) |",
        "| ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for r in results:
        lines.append(
            f"| {r.scenes} | {r.train_ids} | {r.train_crops} | {r.epochs} | {r.steps} | "
            f"{r.map_pct['full']:.1f} | {r.map_pct['rgb']:.1f} | {r.map_pct['depth']:.1f} | "
            f"{r.rank1_pct['full']:.1f} | {r.train_seconds:.0f} | {r.eval_seconds:.0f} |")
    lines += [
        "",
        f"Colour histogram (no training) on the same test scenes: mAP {colorhist[0]:.1f}, "
        f"rank-1 {colorhist[1]:.1f}.",
        "",
        ceilings_line(ceilings),
        "",
        "Wall time per step:",
        "",
        "| step | seconds |",
        "| --- | ---: |",
        *[f"| {name} | " + ("kept from an earlier run" if seconds is None else f"{seconds:.0f}")
          + " |" for name, seconds in timings.items()],
        "",
    ]
    return "\n".join(lines)


def plot_curve(path: Path, results: list[SizeResult], colorhist: float,
               ceilings: dict[str, float | None]) -> None:
    """mAP against training scenes per DATOR mode, a dashed line for the colour histogram and
    a dotted one per ceiling (name -> mAP; None: not drawn)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.5, 3.8), dpi=120)
    xs = [r.scenes for r in results]
    for mode, label in (("full", "DATOR RGB-D"), ("rgb", "colour-only"), ("depth", "depth-only")):
        ax.plot(xs, [r.map_pct[mode] for r in results], marker="o", label=label)
    ax.axhline(colorhist, color="grey", linestyle="--", label="colour histogram")
    for (name, value), color in zip(ceilings.items(), ("tab:olive", "tab:cyan", "tab:purple"),
                                    strict=False):
        if value is not None:
            ax.axhline(value, color=color, linestyle=":", label=f"{name} (ground truth)")
    ax.set_xscale("log")
    ax.set_xticks(xs, [str(x) for x in xs])
    ax.set_xlabel("training scenes")
    ax.set_ylabel("mAP on held-out scenes (%)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def measure(args: argparse.Namespace) -> int:
    import os
    import platform
    import warnings

    import torch

    from simgen_dator.config import get_config
    from simgen_eval.reid_table import baseline_rows

    check_args(args)
    # numpy's float limits warn once an extension has set flush-to-zero; harmless here
    warnings.filterwarnings("ignore", message="The value of the smallest subnormal")
    torch.set_num_threads(1)
    load = f"{os.getloadavg()[0]:.1f}"
    args.work.mkdir(parents=True, exist_ok=True)
    train_corpus, test_corpus = args.work / "train", args.work / "test"
    timings = {
        f"build {plural(max(args.sizes), 'training scene')}": build_corpus(train_corpus, max(args.sizes), 0,
                                                                 args),
        f"build {plural(args.test_scenes, 'test scene')}": build_corpus(test_corpus, args.test_scenes,
                                                              TEST_SEED, args),
    }
    from simgen.export.reid_format import read_meta
    from simgen.pipeline.corpus import expand_corpora

    export = args.work / "reid_all"
    sources = [str(p) for p in expand_corpora([test_corpus, train_corpus])]
    if not (export / "meta.json").is_file() or \
            [src["path"] for src in read_meta(export)["sources"]] != sources:
        timings["export the ReID crops (simgen reid)"] = run_step(
            [sys.executable, "-m", "simgen.cli", "reid", str(test_corpus), str(train_corpus),
             "--out", str(export), "--overwrite", "--quiet"], args.quiet)

    meta = read_meta(export)
    test_scenes, train_scenes = scene_indices(meta, test_corpus), scene_indices(meta, train_corpus)
    results, counts = [], {}
    for n in sorted(set(args.sizes)):
        view = args.work / f"view_{n:03d}"
        counts = make_view(export, view, set(train_scenes[:n]), set(test_scenes))
        result = train_and_test(view, n, args.steps, args.epochs, args.work / f"dator_{n:03d}",
                                args.quiet)
        timings[f"train on {plural(n, 'scene')} ({result.steps} steps)"] = result.train_seconds
        timings[f"test the {n}-scene model"] = result.eval_seconds
        results.append(result)
        print(f"{plural(n, 'scene')}: RGB-D mAP {result.map_pct['full']:.1f}, colour-only "
              f"{result.map_pct['rgb']:.1f}, depth-only {result.map_pct['depth']:.1f} "
              f"({result.train_seconds:.0f} s training)", flush=True)
    start = time.perf_counter()
    (hist,) = baseline_rows(view, ["colorhist"])
    timings["colour histogram on the test scenes"] = time.perf_counter() - start
    start = time.perf_counter()
    ceilings = ceiling_figures(view)
    timings["ceilings on the test scenes"] = time.perf_counter() - start
    setup = {
        "date": time.strftime("%Y-%m-%d"), "load": load,
        "sizes": ", ".join(map(str, sorted(set(args.sizes)))),
        "machine": f"{os.cpu_count()} CPU cores ({platform.processor() or platform.machine()})",
        "command": common.command_line("data_scaling", args.argv),
        "frames": args.frames, "size": args.size, "test_scenes": args.test_scenes,
        "query": counts["query"], "gallery": counts["bounding_box_test"], "steps": args.steps,
        "epochs": args.epochs,
        "budget": (f"for {args.epochs} epochs (the same passes: more scenes, more compute)"
                   if args.epochs else f"for about {args.steps} steps (the same compute: more "
                   "scenes, fewer passes)"),
        "batch": get_config("tiny").train.batch_size,
    }
    common.write_text(args.out, format_report(results, (hist.map_pct, hist.rank1_pct), ceilings,
                                              timings, setup))
    args.out.with_suffix(".json").write_text(json.dumps({
        "setup": setup, "timings_s": timings,
        "colorhist": {"mAP": hist.map_pct, "rank1": hist.rank1_pct}, "ceilings": ceilings,
        "sizes": [vars(r) for r in results]}, indent=2) + "\n")
    plot_curve(args.out.with_suffix(".png"), results, hist.map_pct,
               {name: v["mAP"] for name, v in ceilings.items()})
    print(f"wrote {args.out}, {args.out.with_suffix('.json')}, {args.out.with_suffix('.png')}")
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[3, 10, 30],
                    help="training-corpus sizes in scenes (default 3 10 30)")
    ap.add_argument("--test-scenes", type=int, default=3, help="held-out scenes (default 3)")
    ap.add_argument("--frames", type=int, default=300, help="frames per sequence (default 300)")
    ap.add_argument("--size", default="640x480")
    budget = ap.add_mutually_exclusive_group()
    budget.add_argument("--steps", type=int, default=1500,
                        help="training steps per size, about (default 1500)")
    budget.add_argument("--epochs", type=int, default=None,
                        help="train every size this many epochs instead")
    ap.add_argument("--work", type=Path, default=Path("out/data_scaling"))
    ap.add_argument("--out", type=Path, default=common.results_file("data_scaling.md"),
                    help="the Markdown report, its .json and .png beside it (default %(default)s)")
    ap.add_argument("--quiet", action="store_true", help="no commands echoed, no progress bars")
    args = ap.parse_args(argv)
    args.argv = argv
    return common.run_main("bench/data_scaling.py", lambda: measure(args))


if __name__ == "__main__":
    sys.exit(main())
