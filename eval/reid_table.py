"""The paper's Table 3 on one of our ReID sets: DATOR full / colour-only / depth-only inference.

    python -m simgen_eval.reid_table R --config tiny --out table.md [--epochs N] [--checkpoint CKPT]

Trains the config on R (or takes --checkpoint), evaluates query vs bounding_box_test with the
Market-1501 protocol, and writes a markdown table of mAP and rank-1. Baseline rows come from
the embedder registry (eval/embedders.py): by default those marked as table baselines (colour
histogram, random ViT); --baselines names others, or none. After the DATOR rows come the ceilings,
the ground-truth embedders (simgen_eval.oracles: class, model, model + material, instance), marked as
ground truth; --ceilings names some, or none. Ties are broken by simgen_dator.metrics' seeded random
gallery order (TIE_SEED; no figure without ties depends on it). Training evaluates nothing on the
way and the table takes the last checkpoint: no epoch is chosen on the test split.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from simgen.errors import UserError
from simgen.io.atomic import write_text_atomic
from simgen_dator.config import DEFAULT_CONFIG, DEFAULT_SEED, DatorConfig
from simgen_eval.embedders import embedder_info, registered_embedders

# Default baseline rows, label by embedder name, from the registry.
BASELINES = {info.name: info.label for info in registered_embedders() if info.table_baseline}
# The ceilings: every ground-truth embedder, coarsest label first, the instance oracle last.
CEILINGS = tuple(sorted((info.name for info in registered_embedders() if info.ground_truth),
                        key=lambda name: name == "oracle"))
GROUND_TRUTH_NOTE = "ground truth (a ceiling, not a method)"
DATOR_ROWS = {"full": "DATOR, RGB-D", "rgb": "DATOR, colour-only inference",
              "depth": "DATOR, depth-only inference"}


@dataclass(frozen=True)
class Row:
    method: str
    map_pct: float | None
    rank1_pct: float | None
    note: str = ""


@dataclass(frozen=True)
class SplitCrops:
    """One split of a ReID set as the embedders see it: the crops at their own size (with their
    labels from crops.csv, when the set has it) and what the metrics need of each."""

    keys: list  # CropKey per crop, in list_split's order
    observations: list  # simgen_eval.perception.ObjectObservation per crop, labels from crops.csv
    profiles: list[str]  # lighting profile per crop ('' when unknown)

    @property
    def pids(self) -> np.ndarray:
        return np.array([k.pid for k in self.keys], dtype=np.int64)

    @property
    def cameras(self) -> np.ndarray:
        return np.array([k.seq for k in self.keys], dtype=np.int64)


def read_crop_table(root: Path) -> dict[str, tuple]:
    """crops.csv of a ReID set: file (relative to R) -> (CropLabels, lighting profile); empty
    when the set has no crops.csv (simgen_dator.toyset's)."""
    import csv
    import io

    from simgen.io.dataset_paths import TABLE_FILE_LIMIT, read_regular_text
    from simgen_eval.perception import CropLabels

    path = Path(root) / "crops.csv"
    if not os.path.lexists(path):  # anything else in its place: the reader says what it is
        return {}
    text = read_regular_text(path, TABLE_FILE_LIMIT, "crops.csv")
    try:
        reader = csv.DictReader(io.StringIO(text, newline=""))
        rows = list(reader)
    except csv.Error as exc:
        raise UserError(f"corrupt crops.csv ({exc}): {path}") from None
    if reader.fieldnames is None:
        raise UserError(f"crops.csv is empty (no header line): {path}")
    missing = {"file", "class", "model", "material", "lighting_profile"} - set(reader.fieldnames)
    if missing:
        raise UserError(f"crops.csv lacks the column(s) {', '.join(sorted(missing))}: {path}")
    return {row["file"]: (CropLabels(row["class"], row["model"], row["material"]),
                          row["lighting_profile"]) for row in rows}


def _decode(path: Path, flags: int, digest) -> np.ndarray:
    from simgen.export.reid_format import read_crop_image

    image, data = read_crop_image(path, flags)
    if digest is not None:
        digest.update(path.name.encode() + b"\0" + data)
    return image


def read_split(root: Path, split: str, digest=None) -> SplitCrops:
    """The crops of one split (rgb uint8 RGB, depth metres, mask bool, focal length and labels
    where the set records them); `digest` (a hashlib object) takes every file read."""
    import cv2

    from simgen.export.reid_format import list_split, read_meta
    from simgen_dator.data import depth_units_per_metre, focal_lengths
    from simgen_eval.perception import ObjectObservation

    meta = read_meta(root)
    units, focals = depth_units_per_metre(meta), focal_lengths(meta)
    table = read_crop_table(root)
    keys, observations, profiles = [], [], []
    for record in list_split(root, split):
        key = record.key
        rgb = cv2.cvtColor(_decode(record.rgb_path, cv2.IMREAD_COLOR, digest), cv2.COLOR_BGR2RGB)
        depth = _decode(record.depth_path, cv2.IMREAD_UNCHANGED, digest).astype(np.float32) / units
        mask_path = record.rgb_path.with_name(key.stem() + "_mask.png")
        mask = (_decode(mask_path, cv2.IMREAD_GRAYSCALE, digest) > 0
                if os.path.lexists(mask_path) else np.ones(depth.shape, bool))
        name = f"{split}/{record.rgb_path.name}"
        if table and name not in table:
            raise UserError(f"crops.csv has no row for {name}: {root / 'crops.csv'}")
        labels, profile = table.get(name, (None, ""))
        height, width = depth.shape
        observations.append(ObjectObservation(
            instance_id=key.pid, frame=key.frame, sequence=f"seq_{key.seq:02d}",
            bbox=(0, 0, width, height), rgb=rgb, depth=depth, mask=mask,
            points=np.zeros((0, 3)), colors=np.zeros((0, 3), np.float32),
            pixel_count=int(mask.sum()), focal_px=focals.get((key.scene, key.seq)),
            labels=labels))
        keys.append(key)
        profiles.append(profile)
    return SplitCrops(keys, observations, profiles)


def _metrics(query_emb, gallery_emb, query_keys, gallery_keys) -> tuple[float, float]:
    from simgen_dator.metrics import TIE_SEED, evaluate

    q_pids = np.array([k.pid for k in query_keys])
    g_pids = np.array([k.pid for k in gallery_keys])
    q_seqs = np.array([k.seq for k in query_keys])
    g_seqs = np.array([k.seq for k in gallery_keys])
    result = evaluate(1.0 - query_emb @ gallery_emb.T, q_pids, g_pids, q_seqs, g_seqs,
                      tie_seed=TIE_SEED)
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


def check_ceilings(names: list[str]) -> None:
    """Each name a ground-truth embedder (CEILINGS); a miss lists the valid names."""
    for name in names:
        if name not in CEILINGS:
            raise UserError(f"--ceilings: {name!r} is not a ground-truth embedder "
                            f"(valid: {', '.join(CEILINGS)}, or none)")


def embedder_rows(root: Path, names: list[str], progress: bool = False) -> list[Row]:
    """Rows of registered embedders that need no argument, baselines and ceilings alike (a
    ceiling's row is marked ground truth); an embedder that cannot run gives a noted row."""
    if not names:
        return []
    from simgen_eval.embedders import make_embedder

    query, gallery = read_split(root, "query"), read_split(root, "bounding_box_test")
    rows = []
    for name in names:
        info = embedder_info(name)
        note = GROUND_TRUTH_NOTE if info.ground_truth else ""
        try:
            embedder = make_embedder(name)
            if progress:
                print(f"embedding with {name} ...", file=sys.stderr)
            q_emb = embedder.embed(query.observations)
            g_emb = embedder.embed(gallery.observations)
        except (ImportError, UserError) as exc:
            rows.append(Row(info.label, None, None, f"unavailable: {exc}"))
            continue
        rows.append(Row(info.label, *_metrics(q_emb, g_emb, query.keys, gallery.keys), note))
    return rows


def baseline_rows(root: Path, names: list[str], progress: bool = False) -> list[Row]:
    """Rows for eval's baseline embedders; an embedder that cannot run gives a noted row."""
    check_baselines(names)
    return embedder_rows(root, names, progress)


def dator_rows(root: Path, checkpoint: Path) -> tuple[list[Row], float]:
    """The three inference modes' rows, and the full mode's embedding rate (crops per second)."""
    from simgen.export.reid_format import list_split
    from simgen_dator.data import load_split
    from simgen_dator.embed import embed_crop_set, load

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
    ceilings: list[str] | None = None,
    seed: int = DEFAULT_SEED,
    progress: bool = True,
) -> str:
    """Markdown table for `reid_root`; trains `config` unless `checkpoint` is given."""
    import torch

    from simgen_dator.checkpoint import LAST

    reid_root = Path(reid_root)
    baselines = list(BASELINES) if baselines is None else baselines
    ceilings = list(CEILINGS) if ceilings is None else ceilings
    check_baselines(baselines)
    check_ceilings(ceilings)
    notes = []
    with tempfile.TemporaryDirectory(prefix="dator_table_") as scratch:
        if checkpoint is None:
            from simgen_dator.train import train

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
        rows += model_rows + embedder_rows(reid_root, ceilings, progress)
    text = format_table(rows, f"Object ReID on {reid_root.name} ({detail})", notes)
    if out is not None:
        write_text_atomic(Path(out), text)
    return text


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m simgen_eval.reid_table", description=__doc__.split("\n")[0]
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
    ceilings = ",".join(CEILINGS)
    parser.add_argument("--ceilings", default=ceilings,
                        help=f"comma list of ground-truth embedders, or none (default {ceilings})")
    parser.add_argument("--seed", type=int, default=DEFAULT_SEED)
    args = parser.parse_args(argv)
    names = [] if args.baselines == "none" else [n for n in args.baselines.split(",") if n]
    gt_names = [] if args.ceilings == "none" else [n for n in args.ceilings.split(",") if n]

    def run() -> int:
        print(make_table(args.reid_root, args.config, args.out, epochs=args.epochs,
                         checkpoint=args.checkpoint, ckpt_dir=args.ckpt_dir, baselines=names,
                         ceilings=gt_names,
                         seed=args.seed))
        return 0

    from simgen_eval.entry import report_user_errors

    return report_user_errors("python -m simgen_eval.reid_table", run)


if __name__ == "__main__":
    sys.exit(main())
