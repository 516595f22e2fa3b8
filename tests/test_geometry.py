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


H = np.sqrt(0.5)
ROT_X_90 = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])  # y -> z
ROT_Y_90 = np.array([[0.0, 0, 1], [0, 1, 0], [-1, 0, 0]])  # z -> x


@pytest.mark.parametrize("matrix, quat", [
    (np.eye(3), [0, 0, 0, 1]),
    (rot_z(np.pi / 2), [0, 0, H, H]),
    (rot_z(-np.pi / 2), [0, 0, -H, H]),
    (ROT_X_90, [H, 0, 0, H]),
    (ROT_Y_90, [0, H, 0, H]),
    (np.diag([1.0, -1, -1]), [1, 0, 0, 0]),  # half turn about x: w = 0
    (rot_z(3 * np.pi / 2), [0, 0, -H, H]),  # 270 deg left = 90 deg right: w >= 0 picks this one
])
def test_quaternions_of_hand_made_rotations(matrix, quat):
    np.testing.assert_allclose(quat_from_matrix(matrix), quat, atol=1e-12)
    np.testing.assert_allclose(matrix_from_quat(np.array(quat, dtype=float)), matrix, atol=1e-12)


def test_the_sign_rule_gives_w_non_negative_for_both_signs_of_a_quaternion():
    q = np.array([0.1, -0.7, 0.3, -0.6])
    q /= np.linalg.norm(q)
    for signed in (q, -q):
        np.testing.assert_allclose(quat_from_matrix(matrix_from_quat(signed)), -q, atol=1e-12)


def test_matrix_from_quat_normalises_and_matches_the_textbook_formula():
    np.testing.assert_allclose(matrix_from_quat(np.array([0.0, 0, 0, 2.0])), np.eye(3), atol=1e-15)
    x, y, z, w = q = np.array([0.2, 0.4, -0.1, 0.8]) / np.linalg.norm([0.2, 0.4, -0.1, 0.8])
    textbook = np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])
    np.testing.assert_allclose(matrix_from_quat(3 * q), textbook, atol=1e-15)


def test_batches_convert_like_single_rotations():
    rng = np.random.default_rng(4)
    mats = np.stack([random_rotation(rng) for _ in range(50)])
    quats = quat_from_matrix(mats)
    assert quats.shape == (50, 4) and np.all(quats[:, 3] >= 0)
    for m, q in zip(mats, quats, strict=True):
        np.testing.assert_array_equal(quat_from_matrix(m), q)
    np.testing.assert_allclose(matrix_from_quat(quats), mats, atol=1e-12)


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


def test_camera_poses_at_once_are_the_bits_of_one_at_a_time():
    """A trajectory's poses are made in one call: each must equal its own scalar call exactly,
    so that frames do not depend on how many poses were asked for together."""
    rng = np.random.default_rng(3)
    xyz = rng.uniform(-20, 20, (500, 3))
    yaw, pitch = rng.uniform(-7, 7, 500), rng.uniform(-0.6, 0.6, 500)
    together = camera_pose_look(xyz, yaw, pitch)
    assert together.shape == (500, 4, 4)
    for k in range(500):
        one = camera_pose_look(xyz[k], float(yaw[k]), float(pitch[k]))
        assert np.array_equal(together[k], one)
    assert np.allclose(together[:, :3, :3] @ together[:, :3, :3].transpose(0, 2, 1), np.eye(3))
    assert np.allclose(np.linalg.det(together[:, :3, :3]), 1.0)
