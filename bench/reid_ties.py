"""Ties in colour-histogram ReID distances, and how much they move mAP with gallery order.

    python -m bench.reid_ties R [--smooth 0 1] [--orders 50] [--seed 0] [--out FILE.md]

For each smoothing width (in histogram bins; 0 = the hard histogram) of simgen_eval.embedders'
ColorHistEmbedder: the query x gallery cosine distances of R's query/ vs bounding_box_test/,
how many are exactly 1.0 (no shared bin) and how many tie with another distance of the same
query, and the Market-1501 mAP (simgen_dator.metrics, whose stable sort resolves ties by gallery
order) over --orders random permutations of the gallery: min, max and spread.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from bench import common
from bench.reid_baselines import load_split
from simgen.export.reid_format import read_meta
from simgen.io.dataset import DEPTH_SCALE


def tie_counts(dist: np.ndarray) -> tuple[int, int]:
    """(entries exactly 1.0, entries equal to another entry of their row)."""
    tied = 0
    for row in dist:
        _, inverse, counts = np.unique(row, return_inverse=True, return_counts=True)
        tied += int((counts[inverse] > 1).sum())
    return int((dist == 1.0).sum()), tied


def map_over_orders(dist: np.ndarray, q_pids, g_pids, q_cams, g_cams, orders: int,
                    seed: int) -> list[float]:
    """mAP with the gallery as given, then under `orders` seeded random permutations of it."""
    from simgen_dator.metrics import evaluate

    rng = np.random.default_rng(seed)
    perms = [np.arange(dist.shape[1])] + [rng.permutation(dist.shape[1]) for _ in range(orders)]
    return [float(evaluate(dist[:, p], q_pids, g_pids[p], q_cams, g_cams[p])["mAP"])
            for p in perms]


def measure(root: Path, smooth: float, orders: int, seed: int) -> dict:
    from simgen_dator.metrics import pairwise_distance
    from simgen_eval.embedders import ColorHistEmbedder

    scale = float(read_meta(root).get("depth_scale", DEPTH_SCALE))
    query, gallery = load_split(root, "query", scale), load_split(root, "bounding_box_test", scale)
    embedder = ColorHistEmbedder(smooth=smooth)
    dist = pairwise_distance(embedder.embed(query.observations),
                             embedder.embed(gallery.observations), "cosine")
    ones, tied = tie_counts(dist)
    maps = map_over_orders(dist, query.pids, gallery.pids, query.camids, gallery.camids,
                           orders, seed)
    return {"smooth": smooth, "pairs": dist.size, "ones": ones, "tied": tied,
            "map_given": maps[0], "map_min": min(maps), "map_max": max(maps)}


def markdown(root: Path, rows: list[dict], orders: int, seed: int) -> str:
    lines = [f"# Colour-histogram distance ties on `{root}`", "",
             f"mAP over the given gallery order and {orders} random orders (seed {seed}).", "",
             "| smooth (bins) | distances | exactly 1.0 | tied in their row | mAP (given order) "
             "| mAP min | mAP max | spread |", "|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        lines.append(f"| {r['smooth']:g} | {r['pairs']} | {r['ones']} | {r['tied']} | "
                     f"{r['map_given']:.2f} | {r['map_min']:.2f} | {r['map_max']:.2f} | "
                     f"{r['map_max'] - r['map_min']:.2f} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("reid_set", type=Path, help="a ReID set written by `simgen reid`")
    parser.add_argument("--smooth", type=float, nargs="+", default=[0.0, 1.0],
                        help="smoothing widths in bins (default 0 1)")
    parser.add_argument("--orders", type=int, default=50, help="random gallery orders")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=None, help="also write the table here")
    args = parser.parse_args(argv)

    def run() -> int:
        rows = [measure(args.reid_set, s, args.orders, args.seed) for s in args.smooth]
        text = markdown(args.reid_set, rows, args.orders, args.seed)
        if args.out is not None:
            common.write_text(args.out, text)
        print(text, end="")
        return 0

    return common.run_main("bench/reid_ties.py", run)


if __name__ == "__main__":
    sys.exit(main())
