"""The Python API: scenes generated and loaded render what `simgen build` writes."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

import simgen
from simgen.errors import UserError
from simgen.geometry import camera_pose_look
from simgen.io.dataset import encode_depth

ROOT = Path(__file__).resolve().parents[1]
KW = {"seed": 3, "rooms": 1, "sequences": 1, "frames": 3, "size": (96, 72)}


@pytest.fixture(scope="module")
def scene():
    return simgen.generate_scene("default", **KW)


@pytest.fixture(scope="module")
def built(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("api") / "out"
    simgen.build_dataset("default", out, **KW)
    return out


def read(path: Path) -> np.ndarray:
    return cv2.imread(str(path), cv2.IMREAD_UNCHANGED)


def assert_frame_equals_files(frame, seq: Path, i: int) -> None:
    name = f"{i:06d}.png"
    assert np.array_equal(frame.rgb, read(seq / "rgb" / name)[..., ::-1])
    assert np.array_equal(encode_depth(frame.depth), read(seq / "depth" / name))
    assert np.array_equal(frame.instance, read(seq / "instance" / name))


def test_import_is_light():
    code = ("import sys, simgen; heavy = {'pyrender', 'OpenGL', 'pybullet', 'torch', 'cv2', "
            "'trimesh', 'numpy'} & set(sys.modules); print(sorted(heavy))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         cwd=ROOT, check=True).stdout
    assert out.strip() == "[]"
    assert callable(simgen.generate_scene) and simgen.Scene.__name__ == "Scene"


def test_generated_scene_renders_the_build_frames_byte_for_byte(scene, built):
    assert scene.data["instances"] == simgen.open_dataset(built).scene["instances"]
    poses = scene.poses("seq_00")
    with scene.renderer() as renderer:
        for i in range(len(poses)):
            frame = renderer.render(poses[i], scene.lighting("seq_00", i))
            assert_frame_equals_files(frame, built / "seq_00", i)


def test_loaded_scene_renders_its_own_frames(built):
    loaded = simgen.load_scene(built)
    assert loaded.sequence_names == ["seq_00"]
    for i in range(3):
        frame = loaded.render(loaded.poses(0)[i], loaded.lighting(0, i))
        assert_frame_equals_files(frame, built / "seq_00", i)


def test_files_hold_the_poses_exactly_as_rendered(scene, built):
    """frames.jsonl and scene.json keep every bit of the camera and instance poses (rounding
    them had moved a pixel by one level when the scene was rendered again from the files);
    groundtruth.txt holds the same poses to 9 decimals."""
    loaded = simgen.load_scene(built)
    np.testing.assert_array_equal(loaded.poses(0), scene.poses(0))
    by_id = {i["id"]: np.array(i["pose"]) for i in loaded.data["instances"]}
    for inst in scene.generated.instances:
        np.testing.assert_array_equal(by_id[inst.id], inst.pose)
    from simgen.io.dataset import read_groundtruth

    tum = np.stack([p for _, p in read_groundtruth(built / "seq_00" / "groundtruth.txt")])
    assert np.abs(tum - scene.poses(0)).max() < 1e-8


def test_depth_of_a_wall_at_a_known_distance(scene):
    """Looking along +x from under the ceiling, the depth of every pixel on the wall ahead is
    its distance from the camera (depth is along the optical axis, not along the ray)."""
    room = scene.data["rooms"][0]
    xs = [p[0] for p in room["polygon"]]
    ys = [p[1] for p in room["polygon"]]
    cam = np.array([(min(xs) + max(xs)) / 2, (min(ys) + max(ys)) / 2, room["height"] - 0.25])
    ahead = [w for w in scene.data["walls"] if w["min"][0] > cam[0]
             and w["min"][1] <= cam[1] <= w["max"][1] and w["min"][2] <= cam[2] <= w["max"][2]]
    expected = min(w["min"][0] for w in ahead) - cam[0]
    frame = scene.render(camera_pose_look(cam, 0.0, 0.0), scene.uniform_lighting())
    h, w = frame.depth.shape
    centre = frame.depth[h // 2 - 2:h // 2 + 3, w // 2 - 2:w // 2 + 3]
    assert np.allclose(centre, expected, atol=2e-3), (centre, expected)
    assert np.all(frame.instance[h // 2 - 2:h // 2 + 3, w // 2 - 2:w // 2 + 3] == 0)  # structure
    assert frame.rgb.shape == (72, 96, 3) and frame.rgb.dtype == np.uint8


def test_lighting_changes_colour_not_geometry(scene):
    pose = scene.poses(0)[0]
    with scene.renderer() as r:
        bright = r.render(pose, scene.uniform_lighting(level=2.0, ambient=0.5))
        dark = r.render(pose, scene.uniform_lighting(level=0.0, ambient=0.0))
    assert bright.rgb.mean() > dark.rgb.mean() + 20
    assert np.array_equal(bright.depth, dark.depth)
    assert np.array_equal(bright.instance, dark.instance)


def test_write_is_simgen_build(scene, built, tmp_path):
    scene.write(tmp_path / "again")
    for name in ("scene.json", "seq_00/rgb.txt", "seq_00/groundtruth.txt", "seq_00/rgb/000002.png"):
        assert (tmp_path / "again" / name).read_bytes() == (built / name).read_bytes()


@pytest.mark.parametrize(("call", "match"), [
    (lambda s: s.render(np.eye(3), s.uniform_lighting()), "pose: expected a 4x4"),
    (lambda s: s.render(np.full((4, 4), np.nan), s.uniform_lighting()), "pose: has non-finite"),
    (lambda s: s.render(np.diag([2.0, 1, 1, 1]), s.uniform_lighting()), "not a rigid transform"),
    (lambda s: s.render(np.eye(4), {"ambient": 0.3}), "lighting: missing 'colour'"),
    (lambda s: s.uniform_lighting(level=float("inf")), r"level: inf is outside \[0, 100\]"),
    (lambda s: s.lighting("seq_00", 99), r"frame: 99 is outside 0..2"),
    (lambda s: s.poses("seq_07"), "no sequence 'seq_07'"),
])
def test_bad_input_is_one_line(scene, call, match):
    with pytest.raises(UserError, match=match) as info:
        call(scene)
    assert "\n" not in str(info.value)


def test_stride_keeps_every_kth_pose_of_the_same_motion(scene):
    """stride 3 over 5 frames saves sensor frames 0, 3, ..., 12; the fixture's preset stride 6
    over 3 frames saves 0, 6, 12: the same poses, the same scene."""
    assert scene.data["sequences"][0]["stride"] == 6
    finer = simgen.generate_scene("default", **{**KW, "frames": 5, "stride": 3})
    assert finer.data["sequences"][0]["stride"] == 3 and finer.data["sequences"][0]["fps"] == 30
    assert finer.data["instances"] == scene.data["instances"]
    assert np.array_equal(finer.poses(0)[::2], scene.poses(0))


def test_bad_options(tmp_path):
    with pytest.raises(UserError, match=r"--frames: 1 is outside 2\.\."):
        simgen.generate_scene("default", frames=1)
    with pytest.raises(UserError, match="--rooms"):
        simgen.build_dataset("default", tmp_path / "x", rooms=0)
    with pytest.raises(UserError, match=r"--fps: 0 is outside 1\.\.240"):
        simgen.build_dataset("default", tmp_path / "x", fps=0)
    with pytest.raises(UserError, match=r"--stride: 1001 is outside 1\.\.1000"):
        simgen.generate_scene("default", stride=1001)
    assert not any(tmp_path.iterdir())
