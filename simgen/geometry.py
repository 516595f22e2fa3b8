"""Small pure helpers for rigid transforms, quaternions and camera projection.

Conventions: poses are 4x4 camera-to-world matrices; camera frame is OpenCV (x right, y down,
z forward); quaternions are scalar-last (x, y, z, w) as in TUM groundtruth files.
"""

from __future__ import annotations

import numpy as np

# OpenCV camera frame -> OpenGL camera frame (x right, y up, z backward).
CV_TO_GL = np.diag([1.0, -1.0, -1.0, 1.0])


def rot_z(theta: float) -> np.ndarray:
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def make_pose(rotation: np.ndarray, translation: np.ndarray) -> np.ndarray:
    pose = np.eye(4)
    pose[:3, :3] = rotation
    pose[:3, 3] = translation
    return pose


def pose_from_xy_yaw(x: float, y: float, z: float, yaw: float) -> np.ndarray:
    """Object pose on the floor: rotation about world z, then translation."""
    return make_pose(rot_z(yaw), np.array([x, y, z]))


def camera_pose_look(position: np.ndarray, yaw, pitch) -> np.ndarray:
    """Camera-to-world pose (OpenCV camera frame) at `position`, heading `yaw` about world z
    (0 = looking along +x), pitched by `pitch` (positive looks up). Broadcasts: positions
    (N, 3) with N yaws and pitches give (N, 4, 4) poses, each the same bits as one at a time."""
    yaw, pitch = np.asarray(yaw, dtype=float), np.asarray(pitch, dtype=float)
    forward = np.stack([np.cos(yaw) * np.cos(pitch), np.sin(yaw) * np.cos(pitch), np.sin(pitch)],
                       axis=-1)
    right = np.stack([np.sin(yaw), -np.cos(yaw), np.zeros_like(yaw)], axis=-1)
    pose = np.zeros(yaw.shape + (4, 4))
    pose[..., :3, 0] = right
    pose[..., :3, 1] = np.cross(forward, right)  # down
    pose[..., :3, 2] = forward
    pose[..., :3, 3] = position
    pose[..., 3, 3] = 1.0
    return pose


def quat_from_matrix(rotation: np.ndarray) -> np.ndarray:
    """Unit quaternion (x, y, z, w) with w >= 0 from a rotation matrix, or (N, 4) from (N, 3, 3).

    The sign rule makes the quaternion of a rotation unique (q and -q are the same rotation)."""
    from scipy.spatial.transform import Rotation

    q = Rotation.from_matrix(np.asarray(rotation, dtype=float)).as_quat()
    return np.where(q[..., 3:4] < 0, -q, q)


def matrix_from_quat(q: np.ndarray) -> np.ndarray:
    """Rotation matrix of a quaternion (x, y, z, w), normalised first; (N, 4) gives (N, 3, 3)."""
    from scipy.spatial.transform import Rotation

    return Rotation.from_quat(np.asarray(q, dtype=float)).as_matrix()


def intrinsics_matrix(fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def backproject(depth_m: np.ndarray, mask: np.ndarray, k: np.ndarray, pose: np.ndarray
                ) -> np.ndarray:
    """World points (N, 3) of the pixels in `mask` with a depth reading (> 0)."""
    valid = mask & (depth_m > 0)
    v, u = np.nonzero(valid)
    return backproject_pixels(v, u, depth_m[v, u], k, pose)


def backproject_pixels(v: np.ndarray, u: np.ndarray, z: np.ndarray, k: np.ndarray,
                       pose: np.ndarray) -> np.ndarray:
    """World points (N, 3) of the pixels at rows `v` and columns `u` with depths `z` (metres)."""
    x = (u - k[0, 2]) * z / k[0, 0]
    y = (v - k[1, 2]) * z / k[1, 1]
    cam = np.stack([x, y, z], axis=1)
    return cam @ pose[:3, :3].T + pose[:3, 3]


def transform_points(transform: np.ndarray, points: np.ndarray) -> np.ndarray:
    return points @ transform[:3, :3].T + transform[:3, 3]
