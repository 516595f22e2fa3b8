"""Simple ReID baselines on an exported ReID set, Market-1501 protocol, as a Markdown table.

    python -m bench.reid_baselines R --out FILE.md [--embedders colorhist random-vit] [--seed 0]
                                   [--threads 2] [--quiet]

Queries are R/query/, the gallery R/bounding_box_test/; camid = the crop's sequence, so a gallery
view of the query's own identity from the query's own sequence is not counted (simgen_dator.metrics).
colorhist uses the instance mask crops (_mask.png) when the set has them, else the whole crop.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from bench import common
from simgen.errors import UserError
from simgen.export.reid_format import CropRecord, list_split, read_meta
from simgen.io.dataset import DEPTH_SCALE
from simgen.limits import SEED_MAX as MAX_SEED

MAX_THREADS = 256


def default_embedders() -> list[str]:
    """The ReID table's baselines, from the embedder registry."""
    from simgen_eval.embedders import registered_embedders

    return [e.name for e in registered_embedders() if e.table_baseline]


@dataclass(frozen=True)
class SplitViews:
    observations: list  # simgen_eval.perception.ObjectObservation, one per crop
    pids: np.ndarray
    camids: np.ndarray
    masked: bool  # every crop came with its mask


def load_observation(record: CropRecord, depth_scale: float):
    import cv2

    from simgen_eval.perception import ObjectObservation

    bgr = cv2.imread(str(record.rgb_path), cv2.IMREAD_COLOR)
    depth = cv2.imread(str(record.depth_path), cv2.IMREAD_UNCHANGED)
    if bgr is None or depth is None or depth.dtype != np.uint16:
        raise UserError(f"unreadable crop (or its depth crop): {record.rgb_path}")
    mask_path = record.rgb_path.with_name(record.key.stem() + "_mask.png")
    mask = cv2.imread(str(mask_path), cv2.IMREAD_UNCHANGED) if mask_path.is_file() else None
    has_mask = mask is not None
    mask = mask > 0 if has_mask else np.ones(depth.shape, bool)
    h, w = depth.shape
    obs = ObjectObservation(
        instance_id=record.key.pid, frame=record.key.frame, sequence=f"seq_{record.key.seq:02d}",
        bbox=(0, 0, w, h), rgb=np.ascontiguousarray(bgr[..., ::-1]),
        depth=depth.astype(np.float32) / depth_scale, mask=mask,
        points=np.zeros((0, 3)), colors=np.zeros((0, 3), np.float32),
        pixel_count=int(mask.sum()))
    return obs, has_mask


def load_split(root: Path, split: str, depth_scale: float) -> SplitViews:
    records = list_split(root, split)
    if not records:
        raise UserError(f"ReID set has no crops in {split}/: {root}")
    loaded = [load_observation(r, depth_scale) for r in records]
    return SplitViews(observations=[obs for obs, _ in loaded],
                      pids=np.array([r.key.pid for r in records]),
                      camids=np.array([r.key.seq for r in records]),
                      masked=all(has_mask for _, has_mask in loaded))


def evaluate_embedder(name: str, query: SplitViews, gallery: SplitViews, seed: int) -> dict:
    from simgen_dator.metrics import evaluate_embeddings
    from simgen_eval.embedders import make_embedder

    started = time.perf_counter()
    embedder = make_embedder(name, seed=seed)
    q_feats = embedder.embed(query.observations)
    g_feats = embedder.embed(gallery.observations)
    result = evaluate_embeddings(q_feats, g_feats, query.pids, gallery.pids, query.camids,
                                 gallery.camids, metric="cosine")
    return {**result, "seconds": time.perf_counter() - started}


def markdown_report(root: Path, meta: dict, query: SplitViews, gallery: SplitViews,
                    results: dict[str, dict], seed: int) -> str:
    identities = meta.get("identities", {})
    lines = [
        f"# ReID baselines on `{root}`",
        "",
        f"Market-1501 protocol (simgen_dator.metrics): {len(query.pids)} queries of "
        f"{len(set(query.pids.tolist()))} identities against a gallery of {len(gallery.pids)} "
        f"crops of {len(set(gallery.pids.tolist()))} identities "
        f"({len(identities.get('distractors', []))} distractor identities); "
        "same identity in the query's own sequence excluded; cosine distance; seed "
        f"{seed}. colorhist on {'masked' if query.masked and gallery.masked else 'whole'} crops.",
        "",
        "| embedder | mAP | rank-1 | rank-5 | mINP | valid queries | seconds |",
        "|---|---:|---:|---:|---:|---:|---:|",
    ]
    for name, r in results.items():
        lines.append(f"| {name} | {r['mAP']:.2f} | {r['rank1']:.2f} | {r['rank5']:.2f} | "
                     f"{r['mINP']:.2f} | {r['num_valid_queries']} | {r['seconds']:.1f} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("reid_set", type=Path, help="a ReID set written by `simgen reid`")
    parser.add_argument("--out", type=Path, required=True, help="Markdown file to write")
    parser.add_argument("--embedders", nargs="+", default=default_embedders(),
                        help="embedder names (simgen_eval.embedders; default: %(default)s)")
    parser.add_argument("--seed", type=int, default=0,
                        help=f"embedder seed, 0 to {MAX_SEED} (default 0)")
    parser.add_argument("--threads", type=int, default=2,
                        help=f"torch CPU threads, 1 to {MAX_THREADS} (default 2)")
    parser.add_argument("--quiet", action="store_true",
                        help="no line per embedder while it runs (only the table)")
    args = parser.parse_args(argv)

    def run() -> int:
        if not 0 <= args.seed <= MAX_SEED:
            raise UserError(f"--seed: {args.seed} is outside 0..{MAX_SEED}")
        if not 1 <= args.threads <= MAX_THREADS:
            raise UserError(f"--threads: {args.threads} is outside 1..{MAX_THREADS}")
        meta = read_meta(args.reid_set)
        scale = float(meta.get("depth_scale", DEPTH_SCALE))
        query = load_split(args.reid_set, "query", scale)
        gallery = load_split(args.reid_set, "bounding_box_test", scale)
        if any(name != "colorhist" for name in args.embedders):
            import torch

            torch.set_num_threads(args.threads)
        results = {}
        for name in args.embedders:
            results[name] = evaluate_embedder(name, query, gallery, args.seed)
            if not args.quiet:
                print(f"{name}: mAP {results[name]['mAP']:.2f} rank-1 "
                      f"{results[name]['rank1']:.2f} ({results[name]['seconds']:.1f} s)",
                      file=sys.stderr)
        report = markdown_report(args.reid_set, meta, query, gallery, results, args.seed)
        common.write_text(args.out, report)
        print(report, end="")
        return 0

    return common.run_main("bench/reid_baselines.py", run)


if __name__ == "__main__":
    raise SystemExit(main())
