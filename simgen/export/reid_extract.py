"""Cutting the crops: every kept view of every sampled frame as a colour, a depth and a mask
crop (and the Market-1501 copy), written into the export's staging folder, then moved to the
folder of its split."""

from __future__ import annotations

import os
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from simgen.errors import UserError
from simgen.export.reid_config import ReidExportConfig
from simgen.export.reid_crops import Box, border_cut_fraction, mask_boxes, padded_box, projected_aabb
from simgen.export.reid_format import MARKET_DIR, CropKey
from simgen.export.reid_sources import FrameRef, SceneSource, SequenceSource
from simgen.io.png import write_image_file

JPEG_QUALITY = 95


@dataclass(frozen=True)
class Crop:
    key: CropKey
    instance_id: int
    sequence: str
    box: Box
    pixels: int
    border_cut: float
    lighting: object


def read_image(path: Path, flags: int, dtype: type) -> np.ndarray:
    import cv2

    image = cv2.imread(str(path), flags)
    if image is None:
        raise UserError(f"corrupt frame image (cannot decode): {path}")
    if image.dtype != dtype:
        raise UserError(f"frame image has {image.dtype} pixels, expected {np.dtype(dtype)}: {path}")
    return image


def frame_crops(mask: np.ndarray, frame: FrameRef, seq: SequenceSource, pids: dict[int, int],
                aabbs: dict[int, tuple[np.ndarray, np.ndarray]], config: ReidExportConfig,
                dropped: Counter) -> list[Crop]:
    """The crops one frame gives, after the min-pixel and border rules (counted in `dropped`)."""
    crops = []
    for found in mask_boxes(mask):
        if found.instance_id not in pids:
            raise UserError(f"instance mask has id {found.instance_id}, which scene.json does "
                            f"not list: {frame.instance}")
        if found.pixels < config.min_pixels:
            dropped["min_pixels"] += 1
            continue
        extent = projected_aabb(*aabbs[found.instance_id], frame.pose, seq.k)
        cut = border_cut_fraction(extent, seq.width, seq.height)
        if cut > config.max_border_cut:
            dropped["border_cut"] += 1
            continue
        # One crop per instance and frame, so k is always 0 (the name field exists for exports
        # that take several crops of one view).
        key = CropKey(pid=pids[found.instance_id], seq=seq.number, scene=seq.scene,
                      frame=frame.index, k=0)
        crops.append(Crop(key, found.instance_id, seq.name,
                          padded_box(found.box, config.margin, seq.width, seq.height),
                          found.pixels, round(cut, 4), frame.lighting))
    return crops


def write_crop_images(folder: Path, crop: Crop, rgb_bgr: np.ndarray, depth_raw: np.ndarray,
                      mask: np.ndarray, config: ReidExportConfig) -> None:
    import cv2

    b = crop.box
    inside = mask[b.y0:b.y1, b.x0:b.x1] == crop.instance_id
    depth = depth_raw[b.y0:b.y1, b.x0:b.x1]
    if config.mask_depth:
        depth = np.where(inside, depth, 0).astype(np.uint16)
    images = [(crop.key.rgb_name(), rgb_bgr[b.y0:b.y1, b.x0:b.x1]),
              (crop.key.depth_name(), depth)]
    if config.write_masks:
        images.append((mask_name(crop.key), inside.astype(np.uint8) * 255))
    if config.market:
        images.append((crop.key.market_name(), rgb_bgr[b.y0:b.y1, b.x0:b.x1]))
    for name, image in images:
        # Full-resolution chroma (4:4:4): small crops with sharp colour edges lose too much
        # to the default 4:2:0 subsampling.
        params = ([cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY, cv2.IMWRITE_JPEG_SAMPLING_FACTOR,
                   cv2.IMWRITE_JPEG_SAMPLING_FACTOR_444] if name.endswith(".jpg")
                  else [cv2.IMWRITE_PNG_COMPRESSION, 1])
        write_image_file(folder / name, np.ascontiguousarray(image), params)


def mask_name(key: CropKey) -> str:
    return key.stem() + "_mask.png"


def extract_crops(sources: list[SceneSource], staging: Path, config: ReidExportConfig,
                  progress: bool) -> tuple[list[Crop], Counter]:
    """Cut every kept crop of every sampled frame into `staging`; returns them in source order."""
    import cv2

    from simgen.io.progress import progress_bar

    crops: list[Crop] = []
    dropped: Counter = Counter()
    for src in sources:
        pids = {ident.instance_id: ident.pid for ident in src.identities}
        for seq in src.sequences:
            label = f"reid {src.dataset.folder.name}/{seq.name}"
            for frame in progress_bar(seq.frames, desc=label, unit="frame", disable=not progress):
                mask = read_image(frame.instance, cv2.IMREAD_UNCHANGED, np.uint16)
                kept = frame_crops(mask, frame, seq, pids, src.aabbs, config, dropped)
                if not kept:
                    continue
                rgb = read_image(frame.rgb, cv2.IMREAD_COLOR, np.uint8)
                depth = read_image(frame.depth, cv2.IMREAD_UNCHANGED, np.uint16)
                for crop in kept:
                    write_crop_images(staging, crop, rgb, depth, mask, config)
                crops.extend(kept)
    return crops, dropped


def move_crops(staging: Path, tmp: Path, split_crops: dict[str, list[Crop]],
               config: ReidExportConfig) -> None:
    """Move every crop's files from `staging` to its split folder (and the Market copy)."""
    for split, split_list in split_crops.items():
        (tmp / split).mkdir()
        if config.market:
            (tmp / MARKET_DIR / split).mkdir(parents=True)
        for crop in split_list:
            names = [crop.key.rgb_name(), crop.key.depth_name()]
            names += [mask_name(crop.key)] if config.write_masks else []
            for name in names:
                os.replace(staging / name, tmp / split / name)
            if config.market:
                name = crop.key.market_name()
                os.replace(staging / name, tmp / MARKET_DIR / split / name)

