"""The paper's Table 3 on one of our ReID sets: DATOR full / colour-only / depth-only inference.

    python -m eval.reid_table R --config tiny --out table.md [--epochs N] [--checkpoint CKPT]

Trains the config on R (or takes --checkpoint), evaluates query vs bounding_box_test with the
Market-1501 protocol, and writes a markdown table of mAP and rank-1. Baseline rows come from
the embedder registry (eval/embedders.py): by default those marked as table baselines (colour
histogram, random ViT); --baselines names others, or none. Training evaluates nothing on the way
and the table takes the last checkpoint: no epoch is chosen on the test split.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dator.config import DEFAULT_CONFIG, DEFAULT_SEED, DatorConfig
from eval.embedders import embedder_info, registered_embedders
from simgen.errors import UserError
from simgen.io.atomic import write_text_atomic

# Default baseline rows, label by embedder name, from the registry.
BASELINES = {info.name: info.label for info in registered_embedders() if info.table_baseline}
DATOR_ROWS = {"full": "DATOR, RGB-D", "rgb": "DATOR, colour-only inference",
              "depth": "DATOR, depth-only inference"}


@dataclass(frozen=True)
class Row:
    method: str
    map_pct: float | None
    rank1_pct: float | None
    note: str = ""


def _read_raw_crops(root: Path, split: str):
    """Crops at their own size for the baselines: rgb uint8 RGB, depth metres, mask bool, keys."""
    import cv2

    from dator.data import depth_units_per_metre
    from simgen.export.reid_format import list_split, read_meta

    units = depth_units_per_metre(read_meta(root))
    records = list_split(root, split)
    crops = []
    for record in records:
        rgb = cv2.cvtColor(cv2.imread(str(record.rgb_path), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
        depth = cv2.imread(str(record.depth_path), cv2.IMREAD_UNCHANGED).astype(np.float32) / units
        mask_path = record.rgb_path.with_name(record.key.stem() + "_mask.png")
        mask = cv2.imread(str(mask_path), cv2.IMREAD_GRAYSCALE) if mask_path.is_file() else None
        mask = np.ones(depth.shape, bool) if mask is None else mask > 0
        crops.append((record.key, rgb, depth, mask))
    return crops


def _observations(crops):
    from eval.perception import ObjectObservation

    observations = []
    for key, rgb, depth, mask in crops:
        height, width = depth.shape
        observations.append(ObjectObservation(
            instance_id=key.pid, frame=key.frame, sequence=f"seq_{key.seq:02d}",
            bbox=(0, 0, width, height), rgb=rgb, depth=depth, mask=mask,
            points=np.zeros((0, 3)), colors=np.zeros((0, 3), np.float32),
            pixel_count=int(mask.sum()),
        ))
    return observations


def _metrics(query_emb, gallery_emb, query_keys, gallery_keys) -> tuple[float, float]:
    from dator.metrics import evaluate

    q_pids = np.array([k.pid for k in query_keys])
    g_pids = np.array([k.pid for k in gallery_keys])
    q_seqs = np.array([k.seq for k in query_keys])
    g_seqs = np.array([k.seq for k in gallery_keys])
    result = evaluate(1.0 - query_emb @ gallery_emb.T, q_pids, g_pids, q_seqs, g_seqs)
    return float(result["mAP"]), float(result["rank1"])


def check_baselines(names: list[str]) -> None:
    """Each name a registered embedder that needs no argument and no ground truth; a miss
    lists the valid names."""
    valid = [info.name for info in registered_embedders()
             if info.argument is None and not info.ground_truth]
    for name in names:
        if name not in valid:
            raise UserError(f"--baselines: {name!r} is not a baseline embedder "
                            f"(valid: {', '.join(valid)}, or none)")


def baseline_rows(root: Path, names: list[str], progress: bool = False) -> list[Row]:
    """Rows for eval's baseline embedders; an embedder that cannot run gives a noted row."""
    check_baselines(names)
    if not names:
        return []
    from eval.embedders import make_embedder

    query, gallery = _read_raw_crops(root, "query"), _read_raw_crops(root, "bounding_box_test")
    q_obs, g_obs = _observations(query), _observations(gallery)
    rows = []
    for name in names:
        label = embedder_info(name).label
        try:
            embedder = make_embedder(name)
            if progress:
                print(f"embedding with baseline {name} ...", file=sys.stderr)
            q_emb, g_emb = embedder.embed(q_obs), embedder.embed(g_obs)
        except (ImportError, UserError) as exc:
            rows.append(Row(label, None, None, f"unavailable: {exc}"))
            continue
        rows.append(Row(label, *_metrics(q_emb, g_emb, [c[0] for c in query],
                                         [c[0] for c in gallery])))
    return rows


def dator_rows(root: Path, checkpoint: Path) -> tuple[list[Row], float]:
    """The three inference modes' rows, and the full mode's embedding rate (crops per second)."""
    from dator.data import load_split
    from dator.embed import embed_crop_set, load
    from simgen.export.reid_format import list_split

    embedder = load(checkpoint)
    data = embedder.config.data
    query, gallery = load_split(root, "query", data), load_split(root, "bounding_box_test", data)
    q_keys = [r.key for r in list_split(root, "query")]
    g_keys = [r.key for r in list_split(root, "bounding_box_test")]
    rows, full_rate = [], 0.0
    for mode, label in DATOR_ROWS.items():
        start = time.perf_counter()
        q_emb = embed_crop_set(embedder.model, query, data, mode, embedder.device)
        g_emb = embed_crop_set(embedder.model, gallery, data, mode, embedder.device)
        if mode == "full":
            full_rate = (len(query) + len(gallery)) / (time.perf_counter() - start)
        rows.append(Row(label, *_metrics(q_emb, g_emb, q_keys, g_keys)))
    return rows, full_rate


def format_table(rows: list[Row], title: str, notes: list[str] = ()) -> str:
    lines = [f"## {title}", "", "| method | mAP (%) | rank-1 (%) | note |",
             "| --- | ---: | ---: | --- |"]
    for row in rows:
        m = "-" if row.map_pct is None else f"{row.map_pct:.1f}"
        r1 = "-" if row.rank1_pct is None else f"{row.rank1_pct:.1f}"
        lines.append(f"| {row.method} | {m} | {r1} | {row.note} |")
    if notes:
        lines += [""] + list(notes)
    return "\n".join(lines) + "\n"


def make_table(
    reid_root: Path,
    config: str | DatorConfig = DEFAULT_CONFIG,
    out: Path | None = None,
    *,
    epochs: int | None = None,
    checkpoint: Path | None = None,
    ckpt_dir: Path | None = None,
    baselines: list[str] | None = None,
    seed: int = DEFAULT_SEED,
    progress: bool = True,
) -> str:
    """Markdown table for `reid_root`; trains `config` unless `checkpoint` is given."""
    import torch

    from dator.checkpoint import LAST

    reid_root = Path(reid_root)
    baselines = list(BASELINES) if baselines is None else baselines
    check_baselines(baselines)
    notes = []
    with tempfile.TemporaryDirectory(prefix="dator_table_") as scratch:
        if checkpoint is None:
            from dator.train import train

            train_dir = Path(ckpt_dir) if ckpt_dir is not None else Path(scratch)
            # eval_every=0 and last.pt: no checkpoint selection on the query / gallery split
            # (picking the epoch with the best test mAP would tune on the test set).
            start = time.perf_counter()
            result = train(reid_root, config, train_dir, epochs=epochs, seed=seed,
                           eval_every=0, overwrite=True, progress=progress)
            seconds = time.perf_counter() - start
            checkpoint = train_dir / LAST
            name = config if isinstance(config, str) else config.name
            detail = f"config {name}, {result['epochs_done']} epochs, seed {seed}"
            notes.append(f"Training: {result['global_step']} steps in {seconds / 60:.1f} min "
                         f"({result['images_per_s']:.0f} images/s in the last epoch).")
        else:
            detail = f"checkpoint {checkpoint}"
        rows = baseline_rows(reid_root, baselines, progress)
        model_rows, rate = dator_rows(reid_root, checkpoint)
        notes.append(f"Inference (RGB-D, batch 64): {rate:.0f} crop pairs/s. "
                     f"{torch.get_num_threads()} torch thread(s).")
        rows += model_rows
    text = format_table(rows, f"Object ReID on {reid_root.name} ({detail})", notes)
    if out is not None:
        write_text_atomic(Path(out), text)
    return text


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m eval.reid_table", description=__doc__.split("\n")[0]
    )
    parser.add_argument("reid_root", type=Path, metavar="R")
    parser.add_argument("--config", default=DEFAULT_CONFIG)
    parser.add_argument("--out", type=Path, required=True, metavar="FILE")
    parser.add_argument("--epochs", type=int, default=None)
    parser.add_argument("--checkpoint", type=Path, default=None, help="evaluate this, no training")
    parser.add_argument("--ckpt-dir", type=Path, default=None, help="keep the trained checkpoints")
    known = ",".join(BASELINES)
    parser.add_argument("--baselines", default=known,
                        help=f"comma list of eval embedders, or none (default {known})")
    parser.add_argument("--seed", type=int, default=DEFAULT_SEED)
    args = parser.parse_args(argv)
    names = [] if args.baselines == "none" else [n for n in args.baselines.split(",") if n]

    def run() -> int:
        print(make_table(args.reid_root, args.config, args.out, epochs=args.epochs,
                         checkpoint=args.checkpoint, ckpt_dir=args.ckpt_dir, baselines=names,
                         seed=args.seed))
        return 0

    from eval.entry import report_user_errors

    return report_user_errors("python -m eval.reid_table", run)


if __name__ == "__main__":
    sys.exit(main())
