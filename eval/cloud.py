"""Small point-cloud helpers shared by memory and registration (open3d imported lazily)."""

from __future__ import annotations

import numpy as np


def to_o3d(points: np.ndarray, colors: np.ndarray | None = None):
    import open3d as o3d

    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, np.float64)))
    if colors is not None:
        pcd.colors = o3d.utility.Vector3dVector(np.asarray(colors, np.float64))
    return pcd


def voxel_down(points: np.ndarray, colors: np.ndarray, voxel: float
               ) -> tuple[np.ndarray, np.ndarray]:
    """Voxel-grid downsampling (mean point and colour per occupied voxel)."""
    if len(points) == 0 or voxel <= 0:
        return np.asarray(points, np.float64), np.asarray(colors, np.float32)
    pcd = to_o3d(points, colors).voxel_down_sample(voxel)
    return np.asarray(pcd.points), np.asarray(pcd.colors, dtype=np.float32)


def aabb(points: np.ndarray) -> np.ndarray:
    """(2, 3) [min, max] corners."""
    return np.stack([points.min(axis=0), points.max(axis=0)])


def aabb_iou_matrix(boxes: np.ndarray) -> np.ndarray:
    """(n, n) IoU of axis-aligned 3-D boxes given as (n, 2, 3)."""
    lo = np.maximum(boxes[:, None, 0], boxes[None, :, 0])
    hi = np.minimum(boxes[:, None, 1], boxes[None, :, 1])
    inter = np.prod(np.clip(hi - lo, 0.0, None), axis=-1)
    vol = np.prod(boxes[:, 1] - boxes[:, 0], axis=-1)
    union = vol[:, None] + vol[None, :] - inter
    return np.where(union > 0, inter / np.maximum(union, 1e-18), 0.0)
