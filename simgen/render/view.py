"""View geometry of a frame: which rooms the camera can see through doors (2-D portal culling),
the projection with the image's top row at window row 0, and frustum culling of bounding boxes."""

from __future__ import annotations

import numpy as np

from simgen.scene import FloorPlan

ZNEAR, ZFAR = 0.05, 60.0


def heading(v: np.ndarray) -> float:
    """The angle of 2-D vector v from the x axis, in radians."""
    return float(np.arctan2(v[1], v[0]))


def _wrap(a: float) -> float:
    return (a + np.pi) % (2 * np.pi) - np.pi


def visible_rooms(plan: FloorPlan, xy: np.ndarray, yaw: float, half_fov: float,
                  max_depth: int = 6) -> set[int]:
    """Rooms the camera can see: its own, and those seen through doors inside the view wedge,
    narrowing the wedge at every door (portal culling in the floor plane; conservative)."""
    here = [r.id for r in plan.rooms if r.rect.contains(*xy)]
    seen = set(here)
    stack = [(rid, -half_fov, half_fov, 0, ()) for rid in here]
    while stack:
        rid, lo, hi, depth, through = stack.pop()
        if depth >= max_depth:
            continue
        for door in plan.doors_of(rid):
            if door.id in through:
                continue
            other = door.rooms[1] if door.rooms[0] == rid else door.rooms[0]
            a, b = (np.asarray(p) - xy for p in door.segment())
            if min(np.linalg.norm(a), np.linalg.norm(b)) < 0.3 or _point_seg_dist(a, b) < 0.3:
                dlo, dhi = -np.pi, np.pi  # standing in the doorway: it does not narrow the view
            else:
                aa, ab = _wrap(heading(a) - yaw), _wrap(heading(b) - yaw)
                dlo, dhi = min(aa, ab), max(aa, ab)
                if dhi - dlo > np.pi:  # the segment straddles the backward direction
                    continue
            nlo, nhi = max(lo, dlo), min(hi, dhi)
            if nlo < nhi:
                seen.add(other)
                stack.append((other, nlo, nhi, depth + 1, through + (door.id,)))
    return seen


def _point_seg_dist(a: np.ndarray, b: np.ndarray) -> float:
    """Distance from the origin to segment ab."""
    ab = b - a
    t = np.clip(-a @ ab / max(ab @ ab, 1e-12), 0.0, 1.0)
    return float(np.linalg.norm(a + t * ab))


def projection_matrix(camera, znear: float = ZNEAR, zfar: float = ZFAR) -> np.ndarray:
    """Clip coordinates from the OpenCV camera frame (x right, y down, z forward) of a
    simgen.io.dataset.CameraModel (fx, fy, cx, cy, width, height; not imported here, so that
    the streams, which the dataset module reads, may use this module).

    Pixel (u, v) of the image, centre at integer coordinates as in K, lands on the centre of
    window pixel (u, v): window row 0 is the image's top row, so glReadPixels returns the image
    top row first. Clip w is the camera z; z in [near, far] maps to NDC [-1, 1].
    """
    w, h = camera.width, camera.height
    p = np.zeros((4, 4))
    p[0, 0] = 2.0 * camera.fx / w
    p[0, 2] = 2.0 * (camera.cx + 0.5) / w - 1.0
    p[1, 1] = 2.0 * camera.fy / h
    p[1, 2] = 2.0 * (camera.cy + 0.5) / h - 1.0
    p[2, 2] = (zfar + znear) / (zfar - znear)
    p[2, 3] = -2.0 * zfar * znear / (zfar - znear)
    p[3, 2] = 1.0
    return p


def world_to_camera(pose: np.ndarray) -> np.ndarray:
    """The inverse of a rigid camera-to-world pose."""
    v = np.eye(4)
    r = pose[:3, :3]
    v[:3, :3] = r.T
    v[:3, 3] = -r.T @ pose[:3, 3]
    return v


def frustum_planes(clip: np.ndarray) -> np.ndarray:
    """(6, 4) planes (n, d) of the view frustum of a world-to-clip matrix: a world point p is
    inside when n . p + d >= 0 for every row (Gribb and Hartmann)."""
    r = clip
    return np.stack([r[3] + r[0], r[3] - r[0], r[3] + r[1], r[3] - r[1], r[3] + r[2],
                     r[3] - r[2]])


def boxes_in_view(planes: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """(N,) True for the axis-aligned boxes (lo, hi: (N, 3)) not entirely outside one plane of
    the frustum (conservative: a box near a frustum corner may be kept)."""
    n, d = planes[:, :3], planes[:, 3]
    corner = np.where(n[None] > 0, hi[:, None], lo[:, None])  # (N, 6, 3), farthest along n
    return ((corner * n[None]).sum(-1) + d[None] >= 0).all(axis=1)
