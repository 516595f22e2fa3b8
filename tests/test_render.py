"""The renderer against hand-computed geometry: a camera facing a known wall, the floor plane, the
projection of known points, frustum and portal culling."""

import numpy as np
import pytest

from simgen.geometry import camera_pose_look
from simgen.io.dataset import CameraModel
from simgen.render.renderer import (
    boxes_in_view,
    frustum_planes,
    instance_pixel_counts,
    projection_matrix,
    visible_rooms,
    world_to_camera,
)
from simgen.scene import Door, FloorPlan, Rect, Room

LIGHTING = {"profile": "bright", "ambient": 0.4, "colour": [1, 1, 1], "lights": {0: 5.0}}


def two_room_plan():
    from simgen.pipeline.layout import make_walls

    rooms = [Room(0, "office", Rect(0, 0, 5, 4), 2.8), Room(1, "office", Rect(5, 0, 9, 4), 2.8)]
    doors = [Door(0, (0, 1), (5.0, 2.0), "x", 1.0, 2.1)]
    return FloorPlan(tuple(rooms), tuple(doors), tuple(make_walls(rooms, doors, 0.1)), 0.1)


@pytest.fixture(scope="module")
def renderer():
    from simgen.pipeline.light import CeilingLight
    from simgen.render.renderer import SceneRenderer

    plan = two_room_plan()
    colours = {"office": ((0.5, 0.5, 0.5), (0.8, 0.8, 0.8))}
    lights = [CeilingLight(0, 0, (2.5, 2.0, 2.65))]
    cam = CameraModel.from_fov(160, 120, 60.0)
    r = SceneRenderer(plan, [], colours, lights, cam)
    yield r
    r.close()


def test_camera_facing_a_wall_reads_its_distance(renderer):
    # Room 0's west wall face is at x = 0.05 (half of the 0.1 m wall inside the room).
    pose = camera_pose_look(np.array([3.0, 2.0, 1.4]), yaw=np.pi, pitch=0.0)
    frame = renderer.render(pose, LIGHTING)
    h, w = frame.depth.shape
    centre_row = frame.depth[h // 2 - 10: h // 2 + 10, :]
    np.testing.assert_allclose(centre_row, 3.0 - 0.05, atol=1e-3)
    assert (frame.instance == 0).all()
    assert frame.rgb.mean() > 20  # lit


def test_floor_depth_matches_the_ray_plane_intersection(renderer):
    pose = camera_pose_look(np.array([2.5, 2.0, 1.2]), yaw=0.0, pitch=-0.5)
    frame = renderer.render(pose, LIGHTING)
    cam = renderer.camera
    v = cam.height - 5
    u = cam.width // 2
    ray_cam = np.array([(u - cam.cx) / cam.fx, (v - cam.cy) / cam.fy, 1.0])
    ray_world = pose[:3, :3] @ ray_cam
    t = -pose[2, 3] / ray_world[2]  # hits z = 0, in units where the camera z of the ray is 1
    assert frame.depth[v, u] == pytest.approx(t, abs=2e-3)


def test_projection_puts_points_on_their_pixels():
    """A camera-frame point lands on the pixel K gives it, with image row 0 at window row 0
    (what glReadPixels returns first), and its clip w is its depth."""
    cam = CameraModel(fx=200.0, fy=180.0, cx=79.5, cy=59.5, width=160, height=120)
    p = projection_matrix(cam, 0.05, 60.0)
    for x, y, z in [(0.0, 0.0, 2.0), (0.3, -0.2, 1.5), (-1.1, 0.7, 4.0)]:
        clip = p @ np.array([x, y, z, 1.0])
        ndc = clip[:3] / clip[3]
        window = (ndc[:2] + 1) / 2 * [cam.width, cam.height]  # pixel centres at k + 0.5
        u, v = cam.fx * x / z + cam.cx, cam.fy * y / z + cam.cy
        np.testing.assert_allclose(window - 0.5, [u, v], atol=1e-9)
        assert clip[3] == pytest.approx(z)
    for z, expected in ((0.05, -1.0), (60.0, 1.0)):
        clip = p @ np.array([0.0, 0.0, z, 1.0])
        assert clip[2] / clip[3] == pytest.approx(expected)


def test_frustum_keeps_boxes_in_view_and_drops_the_others():
    cam = CameraModel.from_fov(160, 120, 60.0)
    pose = camera_pose_look(np.array([0.0, 0.0, 1.0]), yaw=0.0, pitch=0.0)  # looking along +x
    np.testing.assert_allclose(world_to_camera(pose) @ pose, np.eye(4), atol=1e-12)
    planes = frustum_planes(projection_matrix(cam) @ world_to_camera(pose))
    lo = np.array([[2.0, -0.2, 0.8],    # ahead
                   [-3.0, -0.2, 0.8],   # behind
                   [1.0, 5.0, 0.8],     # far to the left, outside the 60 degree view
                   [1.0, 0.2, 0.8],     # straddles the view's left edge (y = x tan 30 deg)
                   [70.0, -0.2, 0.8],   # beyond the far plane
                   [0.5, -0.1, 6.0]])   # above the view
    hi = lo + [0.5, 0.5, 0.4]
    assert boxes_in_view(planes, lo, hi).tolist() == [True, False, False, True, False, False]


def test_portal_culling():
    plan = two_room_plan()
    # Looking at the door from room 0: room 1 is visible through it.
    assert visible_rooms(plan, np.array([2.0, 2.0]), 0.0, np.radians(40)) == {0, 1}
    # Looking away from the door: room 1 is hidden.
    assert visible_rooms(plan, np.array([2.0, 2.0]), np.pi, np.radians(40)) == {0}
    # Facing the wall beside the door, the door outside the view wedge.
    assert visible_rooms(plan, np.array([4.0, 0.5]), -np.pi / 2, np.radians(30)) == {0}


def test_one_pass_outputs_agree(renderer):
    """Colour, ids and depth come from the same fragments: background (nothing drawn) is black
    with depth 0 and id 0 everywhere, and every drawn pixel has a depth inside the room."""
    pose = camera_pose_look(np.array([2.0, 1.5, 1.2]), yaw=0.3, pitch=-0.3)
    frame = renderer.render(pose, LIGHTING)
    assert frame.rgb.shape == (120, 160, 3) and frame.depth.dtype == np.float32
    assert frame.instance.dtype == np.uint16 and (frame.instance == 0).all()
    assert (frame.depth > 0).all() and frame.depth.max() < np.hypot(9.0, 4.0)
    outside = camera_pose_look(np.array([2.0, 20.0, 1.2]), yaw=np.pi / 2, pitch=0.0)
    empty = renderer.render(outside, LIGHTING)  # outside the building, looking away from it
    assert empty.pieces_drawn == 0 and not empty.rgb.any() and not empty.depth.any()


def test_instance_pixel_counts_match_a_plain_count():
    """Pixels per id (background left out) equal numpy's exact count, the largest id included;
    an id absent from the frame is absent from the counts."""
    rng = np.random.default_rng(3)
    ids = rng.choice(np.array([0, 1, 7, 158, 65535], dtype=np.uint16), size=(480, 640),
                     p=[0.5, 0.2, 0.2, 0.09, 0.01])
    counts = instance_pixel_counts(ids, 65535)
    assert counts == {k: int((ids == k).sum()) for k in (1, 7, 158, 65535)}
    assert all(type(v) is int for v in counts.values())
    assert instance_pixel_counts(ids[ids < 100].reshape(-1, 1), 158) == {
        k: int((ids == k).sum()) for k in (1, 7)}
    assert instance_pixel_counts(np.zeros((48, 64), np.uint16), 0) == {}
    one = np.full((48, 64), 5, np.uint16)
    assert instance_pixel_counts(one, 5) == {5: 48 * 64}
