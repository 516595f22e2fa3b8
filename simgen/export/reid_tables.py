"""The set's tables: crops.csv, triplets.csv and the content of meta.json."""

from __future__ import annotations

import csv
import json
from collections import Counter
from dataclasses import asdict
from pathlib import Path

import numpy as np

from simgen.export.reid_config import ReidExportConfig
from simgen.export.reid_extract import Crop
from simgen.export.reid_format import MARKET_DIR, SPLITS
from simgen.export.reid_sources import Identity, SceneSource, SequenceSource
from simgen.export.reid_splits import NEGATIVE_TIERS, Triplet

TRAIN, QUERY, GALLERY = SPLITS
FORMAT_VERSION = 2  # 2: 1-based camera numbers in the names (c1 = seq_00)


def lighting_profile(lighting: object) -> str:
    """The named lighting profile of a frame's lighting state, '' when it has none."""
    if isinstance(lighting, str):
        return lighting
    if isinstance(lighting, dict):
        for key in ("profile", "name", "preset"):
            if isinstance(lighting.get(key), str):
                return lighting[key]
    return ""


def rel_path(split: str, crop: Crop) -> str:
    return f"{split}/{crop.key.rgb_name()}"


def write_crops_csv(path: Path, split_crops: dict[str, list[Crop]],
                    identities: dict[int, Identity]) -> None:
    with open(path, "w", newline="") as f:
        writer = csv.writer(f, lineterminator="\n")
        writer.writerow(["file", "split", "pid", "scene", "seq", "frame", "k", "instance_id",
                         "class", "model", "material", "x0", "y0", "x1", "y1", "pixels",
                         "border_cut", "lighting_profile", "lighting"])
        for split in SPLITS:
            for crop in split_crops[split]:
                ident, k, b = identities[crop.key.pid], crop.key, crop.box
                writer.writerow([
                    rel_path(split, crop), split, k.pid, k.scene, crop.sequence, k.frame, k.k,
                    crop.instance_id, ident.object_class, ident.model, ident.material,
                    b.x0, b.y0, b.x1, b.y1, crop.pixels, crop.border_cut,
                    lighting_profile(crop.lighting),
                    json.dumps(crop.lighting, sort_keys=True, separators=(",", ":"))])


def write_triplets_csv(path: Path, triplets: list[Triplet]) -> None:
    with open(path, "w", newline="") as f:
        writer = csv.writer(f, lineterminator="\n")
        writer.writerow(["anchor", "positive", "negative"])
        for t in triplets:
            writer.writerow([rel_path(TRAIN, t.anchor), rel_path(TRAIN, t.positive),
                             rel_path(TRAIN, t.negative)])


def split_counts(split_crops: dict[str, list[Crop]], identities: dict[int, Identity]) -> dict:
    counts: dict = {split: {"identities": len({c.key.pid for c in crops}), "crops": len(crops)}
                    for split, crops in split_crops.items()}
    per_class: dict = {}
    for split, crops in split_crops.items():
        for crop in crops:
            entry = per_class.setdefault(identities[crop.key.pid].object_class, {
                s: {"identities": set(), "crops": 0} for s in SPLITS})
            entry[split]["identities"].add(crop.key.pid)
            entry[split]["crops"] += 1
    for entry in per_class.values():
        for split in SPLITS:
            entry[split]["identities"] = len(entry[split]["identities"])
    return {"splits": counts, "per_class": dict(sorted(per_class.items()))}


def camera_entry(seq: SequenceSource) -> dict:
    """The pinhole intrinsics a crop's pixels need to be back-projected (OpenCV K, pixels)."""
    k = np.asarray(seq.k, dtype=np.float64)
    return {"fx": float(k[0, 0]), "fy": float(k[1, 1]), "cx": float(k[0, 2]),
            "cy": float(k[1, 2]), "width": seq.width, "height": seq.height}


def build_meta(sources: list[SceneSource], config: ReidExportConfig, seed: int,
               split_crops: dict[str, list[Crop]], identities: dict[int, Identity],
               distractors: list[int], dropped: Counter, triplets: list[Triplet]) -> dict:
    from simgen import __version__

    split_of = {c.key.pid: split for split in (TRAIN, GALLERY) for c in split_crops[split]}
    lighting = {split: dict(sorted(Counter(lighting_profile(c.lighting) for c in crops).items()))
                for split, crops in split_crops.items()}
    return {
        "format": "simgen-reid",
        "format_version": FORMAT_VERSION,
        "simgen_version": __version__,
        "config": asdict(config),
        "seed": seed,
        "sources": [{"scene": src.index, "path": str(src.dataset.folder),
                     "scene_seed": src.dataset.scene.get("seed"),
                     "sequences": [seq.name for seq in src.sequences],
                     "cameras": {seq.name: camera_entry(seq) for seq in src.sequences}}
                    for src in sources],
        "depth_scale": sources[0].sequences[0].depth_scale,
        "counts": split_counts(split_crops, identities),
        "identities": {TRAIN: sorted({c.key.pid for c in split_crops[TRAIN]}),
                       QUERY: sorted({c.key.pid for c in split_crops[QUERY]}),
                       GALLERY: sorted({c.key.pid for c in split_crops[GALLERY]}),
                       "distractors": sorted(distractors)},
        "pids": {str(pid): {"scene": identities[pid].scene,
                            "instance_id": identities[pid].instance_id,
                            "class": identities[pid].object_class,
                            "model": identities[pid].model,
                            "material": identities[pid].material,
                            "split": "train" if split_of[pid] == TRAIN else "test"}
                 for pid in sorted(split_of)},
        "dropped": {"min_pixels": dropped["min_pixels"], "border_cut": dropped["border_cut"]},
        "lighting_profiles": lighting,
        "triplets": {"file": "triplets.csv", "count": len(triplets),
                     "negative_tiers": {tier: sum(t.tier == tier for t in triplets)
                                        for tier in NEGATIVE_TIERS}},
        "crops_file": "crops.csv",
        "masks": config.write_masks,
        "market": ({"folder": MARKET_DIR.as_posix(),
                    "images": {split: len(crops) for split, crops in split_crops.items()}}
                   if config.market else None),
    }

