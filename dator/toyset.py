"""A tiny synthetic ReID set in the simgen layout, for tests and smoke runs.

Each identity is a distinct coloured stripe pattern over a distinct depth shape; crops vary in
size, brightness (a stand-in for lighting) and position, with sensor-like noise and holes.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np

from simgen.export.reid_format import CropKey

DEPTH_UNITS_PER_M = 5000.0
TOY_FOCAL_PX = 300.0  # the focal length meta.json records for every toy sequence


def _identity_crop(pid: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """(h, w, 3) uint8 RGB and (h, w) uint16 depth of one view of identity `pid`."""
    height = int(rng.integers(48, 112))
    width = int(rng.integers(24, 64))
    ident = np.random.default_rng([pid, 0x1D])  # fixed per identity: its look and shape
    base = ident.integers(40, 255, size=(2, 3)).astype(np.float32)
    period = float(ident.uniform(6, 20))
    angle = float(ident.uniform(0, np.pi))
    ys, xs = np.mgrid[0:height, 0:width].astype(np.float32)
    u, v = xs / width - 0.5, ys / height - 0.5
    phase = (xs * np.cos(angle) + ys * np.sin(angle)) / period * 2 * np.pi
    stripes = (np.sin(phase)[..., None] > 0).astype(np.float32)
    rgb = base[0] * stripes + base[1] * (1 - stripes)
    rgb = rgb * rng.uniform(0.6, 1.3) + rng.normal(0, 6, size=rgb.shape)

    distance = rng.uniform(1.0, 3.0)
    shape = pid % 3
    if shape == 0:  # dome
        relief = 0.3 * np.clip(1 - 4 * (u**2 + v**2), 0, None)
    elif shape == 1:  # ramp
        relief = 0.3 * (v + 0.5) * float(ident.uniform(0.5, 1.5))
    else:  # ridge
        relief = 0.2 * np.abs(np.sin(u * ident.uniform(3, 8)))
    depth_m = distance - relief + rng.normal(0, 0.003, size=relief.shape)
    holes = rng.random(depth_m.shape) < 0.02
    depth_m[holes] = 0.0
    depth = np.round(depth_m * DEPTH_UNITS_PER_M).clip(0, 65535).astype(np.uint16)
    return np.clip(rgb, 0, 255).astype(np.uint8), depth


def _write_crop(folder: Path, key: CropKey, rng: np.random.Generator) -> None:
    rgb, depth = _identity_crop(key.pid, rng)
    cv2.imwrite(str(folder / key.rgb_name()), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    cv2.imwrite(str(folder / key.depth_name()), depth)


def make_toy_reid_set(
    root: Path,
    *,
    train_ids: int = 8,
    test_ids: int = 4,
    crops_per_id: int = 6,
    seed: int = 0,
) -> Path:
    """Write a ReID set: train ids 1..train_ids, test ids after them; queries from sequence 1,
    gallery from sequences 2 and 3."""
    root = Path(root)
    rng = np.random.default_rng(seed)
    folders = {name: root / name for name in ("bounding_box_train", "query", "bounding_box_test")}
    for folder in folders.values():
        folder.mkdir(parents=True, exist_ok=True)
    for pid in range(1, train_ids + 1):
        for k in range(crops_per_id):
            key = CropKey(pid, seq=1 + k % 2, scene=0, frame=k, k=0)
            _write_crop(folders["bounding_box_train"], key, rng)
    for pid in range(train_ids + 1, train_ids + test_ids + 1):
        _write_crop(folders["query"], CropKey(pid, seq=1, scene=0, frame=0, k=0), rng)
        for k in range(max(1, crops_per_id - 1)):
            key = CropKey(pid, seq=2 + k % 2, scene=0, frame=k + 1, k=0)
            _write_crop(folders["bounding_box_test"], key, rng)
    cameras = {f"seq_{seq:02d}": {"fx": TOY_FOCAL_PX, "fy": TOY_FOCAL_PX} for seq in (1, 2, 3)}
    meta = {"format": "simgen-reid", "format_version": 1, "toy": True, "seed": seed,
            "sources": [{"scene": 0, "cameras": cameras}]}
    (root / "meta.json").write_text(json.dumps(meta) + "\n")
    (root / "triplets.csv").write_text("anchor,positive,negative\n")
    return root


def toy_config():
    """A very small DATOR config for tests on the toy set (seconds per epoch on one core)."""
    from simgen_dator.config import TINY

    return TINY.replace(
        name="toy",
        model={"patch_size": 8, "embed_dim": 32, "depth": 2, "num_heads": 2, "lora_rank": 2,
               "lora_alpha": 4.0, "deform_heads": 2, "weighing_hidden": 8},
        data={"height": 32, "width": 16, "pad": 2},
        train={"ids_per_batch": 4, "views_per_id": 2, "epochs": 4, "warmup_epochs": 0.5,
               "lr": 3e-3},
    )
