"""Ground truth of the optional streams beside the images (docs/formats.md): semantic class ids,
optical flow from exact depth and two poses (KITTI's flow PNG), in-frustum instances' 3D boxes in
the camera frame and the amodal statistics (BOP's visib_fract, truncation). Pure numpy on a
simgen.render.streams.FrameData; the amodal masks themselves come from simgen.render.amodal."""

from __future__ import annotations

import numpy as np

FLOW_OFFSET = 2 ** 15  # KITTI: u, v = (value - 2^15) / 64
FLOW_SCALE = 64.0
FLOW_LIMIT = (65535 - FLOW_OFFSET) / FLOW_SCALE  # the largest flow a value holds, pixels
MIN_NEXT_DEPTH = 1e-3  # metres: a point nearer the next camera (or behind it) has no flow


def semantic_ids(frame) -> np.ndarray:
    """(H, W) uint16 class ids (simgen.scene.class_ids) of a frame with surface ids."""
    from simgen.render.meshes import SURFACE_IDS
    from simgen.scene import class_ids

    if frame.surface is None:
        raise ValueError("the semantic stream needs a renderer with surface ids")
    ids = class_ids(frame.scene)
    lut = np.zeros(65536, dtype=np.uint16)
    for inst in frame.scene["instances"]:
        lut[inst["id"]] = ids[inst["class"]]
    for kind, surface_id in SURFACE_IDS.items():
        lut[surface_id] = ids[kind]
    return lut[frame.surface]


def pixel_rays(k: np.ndarray, height: int, width: int) -> np.ndarray:
    """(H, W, 3) camera-frame rays (x, y, 1) of the pixel centres."""
    v, u = np.mgrid[0:height, 0:width].astype(np.float64)
    return np.stack([(u - k[0, 2]) / k[0, 0], (v - k[1, 2]) / k[1, 1], np.ones_like(u)], axis=-1)


def optical_flow(depth_m: np.ndarray, k: np.ndarray, pose: np.ndarray,
                 next_pose: np.ndarray | None) -> np.ndarray:
    """(H, W, 3) float32 forward flow to the next frame: u, v in pixels and a valid flag (1: a
    depth reading that lands in front of the next camera within FLOW_LIMIT). The scene is
    static: each pixel's surface point, from its exact depth, is projected into the next pose.
    Occlusion is not marked (compare the next frame's depth). No next pose: all invalid."""
    h, w = depth_m.shape
    out = np.zeros((h, w, 3), dtype=np.float32)
    if next_pose is None:
        return out
    z = np.asarray(depth_m, dtype=np.float64)
    points = pixel_rays(k, h, w) * z[..., None]
    relative = np.linalg.inv(next_pose) @ pose  # this camera's frame -> the next camera's
    moved = points @ relative[:3, :3].T + relative[:3, 3]
    z1 = moved[..., 2]
    ahead = (z > 0) & (z1 > MIN_NEXT_DEPTH)
    safe = np.where(ahead, z1, 1.0)
    u1 = k[0, 0] * moved[..., 0] / safe + k[0, 2]
    v1 = k[1, 1] * moved[..., 1] / safe + k[1, 2]
    v0, u0 = np.mgrid[0:h, 0:w]
    du, dv = u1 - u0, v1 - v0
    valid = ahead & (np.abs(du) < FLOW_LIMIT) & (np.abs(dv) < FLOW_LIMIT)
    out[..., 0] = np.where(valid, du, 0.0)
    out[..., 1] = np.where(valid, dv, 0.0)
    out[..., 2] = valid
    return out


def flow_pixels(flow: np.ndarray, camera) -> np.ndarray:
    """KITTI's flow PNG: uint16 RGB, R, G = u, v * 64 + 2^15, B = valid; 0, 0, 0 where invalid."""
    valid = flow[..., 2] > 0
    out = np.zeros(flow.shape, dtype=np.uint16)
    for c in (0, 1):
        out[..., c] = np.where(valid, np.clip(np.rint(flow[..., c] * FLOW_SCALE + FLOW_OFFSET),
                                              0, 65535), 0)
    out[..., 2] = valid
    return out


def read_flow(path, camera) -> np.ndarray:
    """A flow PNG back to (H, W, 3) float32 u, v (pixels) and the valid flag."""
    import cv2

    from simgen.errors import UserError
    from simgen.io.png import read_image

    raw = read_image(path, cv2.IMREAD_UNCHANGED)
    if raw.dtype != np.uint16 or raw.ndim != 3:
        raise UserError(f"flow image is not 16-bit RGB: {path}")
    rgb = raw[..., ::-1].astype(np.float32)
    out = np.empty_like(rgb)
    out[..., :2] = (rgb[..., :2] - FLOW_OFFSET) / FLOW_SCALE
    out[..., 2] = rgb[..., 2] > 0
    out[out[..., 2] == 0, :2] = 0.0
    return out


def in_frustum_instances(scene: dict, pose: np.ndarray, camera) -> list[dict]:
    """scene.json's instances whose world box ("aabb") intersects the frame's view frustum."""
    from simgen.render.view import boxes_in_view, frustum_planes, projection_matrix, world_to_camera

    instances = scene["instances"]
    if not instances:
        return []
    lo = np.array([i["aabb"][0] for i in instances], dtype=float)
    hi = np.array([i["aabb"][1] for i in instances], dtype=float)
    planes = frustum_planes(projection_matrix(camera) @ world_to_camera(pose))
    return [inst for inst, keep in zip(instances, boxes_in_view(planes, lo, hi), strict=True)
            if keep]


def camera_boxes(frame) -> dict:
    """frames.jsonl's "boxes": id -> the in-frustum instance's oriented box in the OpenCV camera
    frame: "centre" (metres), "size" (its model's extent along its own axes) and "rotation"
    (3x3 rows, the box axes' directions in the camera frame: camera-from-object). The box is the
    instance mesh's bounds in its own frame (`frame.object_boxes`) placed by its scene.json pose."""
    from simgen.render.view import world_to_camera

    view = world_to_camera(frame.pose)
    out = {}
    for inst in in_frustum_instances(frame.scene, frame.pose, frame.camera):
        lo, hi = frame.object_boxes[inst["id"]]
        placed = view @ np.asarray(inst["pose"], dtype=float)
        centre = placed[:3, :3] @ ((np.asarray(lo) + hi) / 2) + placed[:3, 3]
        out[str(inst["id"])] = {"centre": _rounded(centre), "size": _rounded(np.asarray(hi) - lo),
                                "rotation": [_rounded(row) for row in placed[:3, :3]]}
    return {"boxes": out}


def box_corners(box: dict) -> np.ndarray:
    """(8, 3) corners, camera frame, of a "boxes" entry."""
    half = np.asarray(box["size"]) / 2
    signs = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=float)
    return (signs * half) @ np.asarray(box["rotation"]).T + np.asarray(box["centre"])


def amodal_record(frame) -> dict:
    """frames.jsonl's "amodal" (pixels of the instance drawn alone, in the image), "visib_fract"
    (visible / amodal) and "truncation" (the footprint's fraction outside the image), per id."""
    visible = np.bincount(frame.instance.ravel(), minlength=65536) if frame.amodal else None
    amodal, fraction, truncation = {}, {}, {}
    for inst_id, got in sorted(frame.amodal.items()):
        key = str(inst_id)
        amodal[key] = got.pixels
        fraction[key] = round(float(visible[inst_id]) / got.pixels, 6) if got.pixels else 0.0
        truncation[key] = round(got.truncation, 6)
    return {"amodal": amodal, "visib_fract": fraction, "truncation": truncation}


def amodal_stack(frame) -> np.ndarray:
    """(K, H, W) bool amodal masks in ascending id order (the record's "amodal" keys)."""
    masks = [got.mask for _, got in sorted(frame.amodal.items())]
    h, w = frame.instance.shape
    return np.stack(masks) if masks else np.zeros((0, h, w), dtype=bool)


def amodal_pixels(stack: np.ndarray, camera) -> np.ndarray:
    """The masks one below the other, 8-bit grey (255 inside): (K H, W); no mask: one of zeros."""
    if not len(stack):
        return np.zeros((camera.height, camera.width), dtype=np.uint8)
    return (stack.reshape(-1, stack.shape[2]) * np.uint8(255)).astype(np.uint8)


def read_amodal(path, camera) -> np.ndarray:
    """An amodal file back to (K, H, W) bool (an all-zero file: K = 0)."""
    import cv2

    from simgen.io.png import read_image

    grey = read_image(path, cv2.IMREAD_GRAYSCALE) > 0
    if not grey.any():
        return np.zeros((0, camera.height, camera.width), dtype=bool)
    return grey.reshape(-1, camera.height, camera.width)


def _rounded(values) -> list[float]:
    return [round(float(v), 6) for v in values]
