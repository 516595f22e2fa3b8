"""Crop geometry shared by the ReID export, DATOR's data loading and the localizer's perception:
pixel boxes, mask boxes, the context margin, projection of world boxes, and the sequence number
that names a crop's Market-1501 "camera". Pure functions of arrays; a leaf every layer may use."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from simgen.errors import UserError

# Corners closer than this to the camera plane (metres) cannot be projected: the instance's box
# reaches behind the camera, so the view necessarily cuts it.
NEAR_PLANE_M = 1e-3


# Context around an object's mask box in a crop, per side as a fraction of the box's size: the
# ReID export's default, and what the localizer's perception crops with, so a model sees objects
# framed the same way in training and in localization.
CROP_MARGIN = 0.1


def sequence_number(name: str) -> int:
    """'seq_01' -> 1: the Market-1501 "camera" of the crops from that sequence."""
    prefix, _, digits = name.partition("_")
    if prefix != "seq" or not digits.isdigit() or int(digits) > 99:
        raise UserError(f"sequence name must be seq_00 ... seq_99, got {name!r}")
    return int(digits)


@dataclass(frozen=True)
class Box:
    """Pixel box, half-open: columns x0 .. x1-1, rows y0 .. y1-1."""

    x0: int
    y0: int
    x1: int
    y1: int

    @property
    def width(self) -> int:
        return self.x1 - self.x0

    @property
    def height(self) -> int:
        return self.y1 - self.y0


@dataclass(frozen=True)
class MaskBox:
    instance_id: int
    box: Box
    pixels: int


def mask_boxes(instance_mask: np.ndarray) -> list[MaskBox]:
    """Bounding box and pixel count of every non-zero id in an instance mask, by id."""
    ys, xs = np.nonzero(instance_mask)
    if len(ys) == 0:
        return []
    labels = instance_mask[ys, xs]
    order = np.argsort(labels, kind="stable")
    labels, ys, xs = labels[order], ys[order], xs[order]
    ids, starts, counts = np.unique(labels, return_index=True, return_counts=True)
    x0, x1 = np.minimum.reduceat(xs, starts), np.maximum.reduceat(xs, starts) + 1
    y0, y1 = np.minimum.reduceat(ys, starts), np.maximum.reduceat(ys, starts) + 1
    return [MaskBox(int(i), Box(int(a), int(b), int(c), int(d)), int(n))
            for i, a, b, c, d, n in zip(ids, x0, y0, x1, y1, counts, strict=True)]


def padded_box(box: Box, margin: float, width: int, height: int) -> Box:
    """The box grown by `margin` x its size on each side (rounded half up), clipped to the image."""
    pad_x, pad_y = int(margin * box.width + 0.5), int(margin * box.height + 0.5)
    return Box(max(0, box.x0 - pad_x), max(0, box.y0 - pad_y),
               min(width, box.x1 + pad_x), min(height, box.y1 + pad_y))


def projected_aabb(aabb_min: np.ndarray, aabb_max: np.ndarray, pose: np.ndarray,
                   k: np.ndarray) -> tuple[float, float, float, float] | None:
    """Image extent (u0, v0, u1, v1) of a world AABB seen from a camera-to-world pose (OpenCV
    frame; pixel centres at integer coordinates), or None when the box reaches behind the camera."""
    corners = np.array([[x, y, z] for x in (aabb_min[0], aabb_max[0])
                        for y in (aabb_min[1], aabb_max[1]) for z in (aabb_min[2], aabb_max[2])])
    cam = (corners - pose[:3, 3]) @ pose[:3, :3]
    if np.any(cam[:, 2] < NEAR_PLANE_M):
        return None
    u = k[0, 0] * cam[:, 0] / cam[:, 2] + k[0, 2]
    v = k[1, 1] * cam[:, 1] / cam[:, 2] + k[1, 2]
    return float(u.min()), float(v.min()), float(u.max()), float(v.max())


def border_cut_fraction(extent: tuple[float, float, float, float] | None, width: int,
                        height: int) -> float:
    """Share of a projected extent outside the image ([-0.5, W-0.5] x [-0.5, H-0.5])."""
    if extent is None:
        return 1.0
    u0, v0, u1, v1 = extent
    area = max(u1 - u0, 1e-9) * max(v1 - v0, 1e-9)
    inside_u = max(0.0, min(u1, width - 0.5) - max(u0, -0.5))
    inside_v = max(0.0, min(v1, height - 0.5) - max(v0, -0.5))
    return float(np.clip(1.0 - inside_u * inside_v / area, 0.0, 1.0))
