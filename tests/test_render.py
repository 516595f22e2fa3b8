"""The renderer against hand-computed geometry: a camera facing a known wall, portal culling."""

import numpy as np
import pytest

from simgen.dataset import CameraModel
from simgen.geometry import camera_pose_look
from simgen.render import colour_to_id, id_to_colour, visible_rooms
from simgen.scene import Door, FloorPlan, Rect, Room

LIGHTING = {"profile": "bright", "ambient": 0.4, "colour": [1, 1, 1], "lights": {0: 5.0}}


def two_room_plan():
    from simgen.layout import make_walls

    rooms = [Room(0, "office", Rect(0, 0, 5, 4), 2.8), Room(1, "office", Rect(5, 0, 9, 4), 2.8)]
    doors = [Door(0, (0, 1), (5.0, 2.0), "x", 1.0, 2.1)]
    return FloorPlan(tuple(rooms), tuple(doors), tuple(make_walls(rooms, doors, 0.1)), 0.1)


@pytest.fixture(scope="module")
def renderer():
    from simgen.light import CeilingLight
    from simgen.render import SceneRenderer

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


def test_seg_ids_round_trip():
    ids = np.array([0, 1, 255, 256, 4097, 65535])
    colours = np.stack([id_to_colour(int(i)) for i in ids])
    assert colour_to_id(colours[None]).ravel().tolist() == ids.tolist()
    with pytest.raises(ValueError, match="above 65535"):
        colour_to_id(id_to_colour(70000)[None, None])


def test_portal_culling():
    plan = two_room_plan()
    # Looking at the door from room 0: room 1 is visible through it.
    assert visible_rooms(plan, np.array([2.0, 2.0]), 0.0, np.radians(40)) == {0, 1}
    # Looking away from the door: room 1 is hidden.
    assert visible_rooms(plan, np.array([2.0, 2.0]), np.pi, np.radians(40)) == {0}
    # Facing the wall beside the door, the door outside the view wedge.
    assert visible_rooms(plan, np.array([4.0, 0.5]), -np.pi / 2, np.radians(30)) == {0}


def test_read_back_matches_pyrenders_own(renderer):
    """simgen reads depth only in the mask pass; its values must equal pyrender's read-back."""
    import types

    import pyrender

    pose = camera_pose_look(np.array([2.0, 1.5, 1.2]), yaw=0.3, pitch=-0.3)
    ours = renderer.render(pose, LIGHTING)
    inner = renderer.renderer._renderer
    replaced = inner._read_main_framebuffer
    inner._read_main_framebuffer = types.MethodType(pyrender.renderer.Renderer._read_main_framebuffer,
                                                    inner)
    try:
        theirs = renderer.render(pose, LIGHTING)
    finally:
        inner._read_main_framebuffer = replaced
    assert np.array_equal(ours.rgb, theirs.rgb)
    assert np.array_equal(ours.instance, theirs.instance)
    np.testing.assert_array_equal(ours.depth, theirs.depth)
