import numpy as np
import pytest

from simgen.geometry import (
    backproject,
    camera_pose_look,
    matrix_from_quat,
    quat_from_matrix,
    rot_z,
)


def random_rotation(rng):
    q = rng.normal(size=4)
    return matrix_from_quat(q / np.linalg.norm(q))


@pytest.mark.parametrize("seed", range(20))
def test_quaternion_round_trip(seed):
    r = random_rotation(np.random.default_rng(seed))
    q = quat_from_matrix(r)
    assert np.isclose(np.linalg.norm(q), 1.0)
    assert q[3] >= 0
    np.testing.assert_allclose(matrix_from_quat(q), r, atol=1e-12)


def test_quaternion_of_half_turn_about_z_is_scalar_last():
    np.testing.assert_allclose(np.abs(quat_from_matrix(rot_z(np.pi))), [0, 0, 1, 0], atol=1e-12)


def test_camera_looks_along_yaw_with_opencv_axes():
    pose = camera_pose_look(np.array([1.0, 2.0, 1.5]), yaw=np.pi / 2, pitch=0.0)
    r = pose[:3, :3]
    np.testing.assert_allclose(r @ [0, 0, 1], [0, 1, 0], atol=1e-12)  # z forward -> +y world
    np.testing.assert_allclose(r @ [0, 1, 0], [0, 0, -1], atol=1e-12)  # y down -> -z world
    np.testing.assert_allclose(r @ [1, 0, 0], [1, 0, 0], atol=1e-12)  # x right
    assert np.isclose(np.linalg.det(r), 1.0)


def test_backproject_plane_at_known_distance():
    k = np.array([[100.0, 0, 31.5], [0, 100.0, 23.5], [0, 0, 1]])
    depth = np.full((48, 64), 2.0, dtype=np.float32)
    pose = camera_pose_look(np.array([0.0, 0.0, 1.0]), yaw=0.0, pitch=0.0)
    pts = backproject(depth, np.ones_like(depth, bool), k, pose)
    np.testing.assert_allclose(pts[:, 0], 2.0, atol=1e-9)  # camera looks along +x
    centre = pts[np.argmin(np.abs(pts[:, 1]) + np.abs(pts[:, 2] - 1.0))]
    np.testing.assert_allclose(centre, [2.0, 0.0, 1.0], atol=0.02)
