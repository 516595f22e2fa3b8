"""A tiny ray-cast scene of coloured boxes, for tests and for trying the localizer without the
renderer: exact depth, instance masks and poses, written in the simgen dataset layout.

Boxes may be yawed about world z; a floor plane at z = 0 is structure (instance 0). Colours carry
a stripe texture in box coordinates so coloured ICP has something to lock on to.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from simgen.geometry import camera_pose_look, pose_from_xy_yaw
from simgen.io.dataset import CameraModel, SequenceWriter


@dataclass(frozen=True)
class Box:
    instance_id: int
    center: tuple[float, float, float]
    size: tuple[float, float, float]
    yaw: float
    color: tuple[float, float, float]  # 0..1

    @property
    def pose(self) -> np.ndarray:
        return pose_from_xy_yaw(*self.center, self.yaw)


def render_boxes(boxes: list[Box], camera: CameraModel, pose: np.ndarray, floor: bool = True
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(rgb uint8, depth float32 metres, instance uint16) seen from camera-to-world `pose`."""
    h, w = camera.height, camera.width
    v, u = np.mgrid[0:h, 0:w]
    dirs_cam = np.stack([(u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy,
                         np.ones_like(u, dtype=float)], axis=-1).reshape(-1, 3)
    origin = pose[:3, 3]
    dirs = dirs_cam @ pose[:3, :3].T  # world directions; depth = t (z_cam = 1 per unit t)
    best_t = np.full(len(dirs), np.inf)
    inst = np.zeros(len(dirs), dtype=np.uint16)
    rgb = np.zeros((len(dirs), 3))
    if floor:
        with np.errstate(divide="ignore", invalid="ignore"):
            t = -origin[2] / dirs[:, 2]
        hit = np.isfinite(t) & (t > 0)
        best_t[hit] = t[hit]
        p = origin + t[hit, None] * dirs[hit]
        checker = (np.floor(p[:, 0] * 2) + np.floor(p[:, 1] * 2)) % 2
        rgb[hit] = (0.45 + 0.1 * checker)[:, None]
    for b in boxes:
        bp = b.pose
        r = bp[:3, :3]
        o_local = r.T @ (origin - bp[:3, 3])
        d_local = dirs @ r  # r.T @ d for each row
        half = np.asarray(b.size) / 2
        with np.errstate(divide="ignore", invalid="ignore"):
            t1 = (-half - o_local) / d_local
            t2 = (half - o_local) / d_local
        tmin = np.nanmax(np.minimum(t1, t2), axis=1)
        tmax = np.nanmin(np.maximum(t1, t2), axis=1)
        hit = (tmax >= tmin) & (tmin > 1e-6) & (tmin < best_t)
        if not hit.any():
            continue
        best_t[hit] = tmin[hit]
        inst[hit] = b.instance_id
        p = o_local + tmin[hit, None] * d_local[hit]
        stripes = 0.75 + 0.25 * np.sign(np.sin(p @ np.array([9.0, 13.0, 7.0])))
        rgb[hit] = np.asarray(b.color)[None, :] * stripes[:, None]
    depth = np.where(np.isfinite(best_t), best_t, 0.0).reshape(h, w).astype(np.float32)
    depth[depth > 10.0] = 0.0
    rgb8 = np.clip(rgb * 255, 0, 255).round().astype(np.uint8).reshape(h, w, 3)
    return rgb8, depth, inst.reshape(h, w)


def default_boxes(identical_pair: bool = True) -> list[Box]:
    """Six boxes of different sizes and colours around the origin; with identical_pair, box 7 is
    a copy of box 1 (same size and colour) elsewhere, the repeated-furniture case."""
    boxes = [
        Box(1, (1.5, 0.0, 0.40), (0.5, 0.6, 0.8), 0.3, (0.8, 0.2, 0.2)),
        Box(2, (0.2, 1.6, 0.25), (0.9, 0.4, 0.5), -0.4, (0.2, 0.7, 0.2)),
        Box(3, (-1.4, 0.3, 0.55), (0.4, 0.4, 1.1), 0.9, (0.2, 0.3, 0.8)),
        Box(4, (0.3, -1.5, 0.35), (0.7, 0.7, 0.7), 0.1, (0.8, 0.7, 0.1)),
        Box(5, (-0.9, -1.1, 0.20), (0.6, 0.3, 0.4), 1.2, (0.6, 0.2, 0.7)),
        Box(6, (1.2, 1.3, 0.60), (0.3, 0.5, 1.2), -1.0, (0.1, 0.7, 0.7)),
    ]
    if identical_pair:
        boxes.append(Box(7, (-1.3, 1.5, 0.40), (0.5, 0.6, 0.8), 0.3, (0.8, 0.2, 0.2)))
    return boxes


def orbit_poses(n: int, radius: float = 4.0, height: float = 1.4, pitch: float = -0.3,
                phase: float = 0.0) -> np.ndarray:
    """n cameras on a circle around the origin, each looking at the centre."""
    poses = []
    for i in range(n):
        a = phase + 2 * np.pi * i / n
        pos = np.array([radius * np.cos(a), radius * np.sin(a), height])
        poses.append(camera_pose_look(pos, a + np.pi, pitch))
    return np.stack(poses)


def write_box_dataset(folder: Path, boxes: list[Box] | None = None, frames: int = 60,
                      camera: CameraModel | None = None, sequences: int = 2,
                      streams: tuple[str, ...] = ()) -> Path:
    """A simgen-layout dataset: scene.json and seq_00.. orbits (each with its own phase). Its
    frames go through simgen.render.streams like a build's: rgb, depth and instance, and the
    optional streams named in `streams`."""
    folder = Path(folder)
    boxes = default_boxes() if boxes is None else boxes
    camera = camera or CameraModel.from_fov(160, 120, 70.0)
    folder.mkdir(parents=True, exist_ok=True)
    instances = []
    for b in boxes:
        corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
        world = (corners * np.asarray(b.size) / 2) @ b.pose[:3, :3].T + b.pose[:3, 3]
        instances.append({"id": b.instance_id, "class": "box", "model": f"box{b.size}",
                          "material": "paint", "variation": {}, "room": 0,
                          "pose": b.pose.tolist(),
                          "aabb": [world.min(0).tolist(), world.max(0).tolist()]})
    scene = {"instances": instances}
    (folder / "scene.json").write_text(json.dumps(scene) + "\n")
    for s in range(sequences):
        writer = SequenceWriter(folder / f"seq_{s:02d}", camera, streams=streams, scene=scene)
        poses = orbit_poses(frames, radius=4.0 + 0.3 * s, phase=0.37 * s)
        for i, pose in enumerate(poses):
            rgb, depth, inst = render_boxes(boxes, camera, pose)
            ids, counts = np.unique(inst[inst > 0], return_counts=True)
            writer.write_frame(i, i / 30.0, rgb, depth, inst, pose,
                               {"visible": {str(int(a)): int(c) for a, c in zip(ids, counts,
                                                                                 strict=True)}})
        writer.finish()
    return folder
