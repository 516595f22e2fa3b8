import json

import numpy as np
import pytest

from simgen.errors import UserError
from simgen.geometry import camera_pose_look
from simgen.io.dataset import CameraModel, SequenceWriter, encode_depth, open_sequence


def write_sequence(folder, n=4, size=(32, 24)):
    cam = CameraModel.from_fov(*size, 60.0)
    w = SequenceWriter(folder, cam)
    rng = np.random.default_rng(0)
    poses = []
    for i in range(n):
        pose = camera_pose_look(rng.normal(size=3), float(rng.uniform(-3, 3)), 0.1)
        poses.append(pose)
        rgb = rng.integers(0, 255, (size[1], size[0], 3), dtype=np.uint8)
        depth = rng.uniform(0.5, 5.0, (size[1], size[0])).astype(np.float32)
        inst = rng.integers(0, 5, (size[1], size[0])).astype(np.uint16)
        w.write_frame(i, i / 30, rgb, depth, inst, pose, {"lighting": {"profile": "dim"}})
    w.finish()
    return cam, poses


def test_round_trip(tmp_path):
    cam, poses = write_sequence(tmp_path / "seq_00")
    seq = open_sequence(tmp_path / "seq_00")
    assert seq.camera == cam
    assert len(seq) == 4
    np.testing.assert_allclose(seq.poses, np.stack(poses), atol=1e-8)
    assert np.all(np.diff(seq.timestamps) > 0)
    assert seq.depth(0).dtype == np.float32 and seq.instance(0).dtype == np.uint16
    assert seq.frames[2]["lighting"]["profile"] == "dim"


def test_groundtruth_parses_with_a_plain_reader(tmp_path):
    write_sequence(tmp_path / "s")
    rows = [line.split() for line in (tmp_path / "s/groundtruth.txt").read_text().splitlines()
            if not line.startswith("#")]
    assert len(rows) == 4 and all(len(r) == 8 for r in rows)
    q = np.array([[float(v) for v in r[4:]] for r in rows])
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-8)


def test_depth_encoding_is_tum():
    raw = encode_depth(np.array([[0.0, 1.0, 2.5, 20.0]]))
    assert raw.tolist() == [[0, 5000, 12500, 0]]  # beyond 13.1 m -> no reading


def test_completed_frames_drops_torn_tail(tmp_path):
    cam, _ = write_sequence(tmp_path / "s", n=3)
    (tmp_path / "s/rgb/000002.png").unlink()
    with open(tmp_path / "s/frames.jsonl", "a") as f:
        f.write('{"index": 3, "trunc')
    kept = SequenceWriter(tmp_path / "s", cam).completed_frames()
    assert [r["index"] for r in kept] == [0, 1]


def test_corrupt_inputs_name_the_problem(tmp_path):
    with pytest.raises(UserError, match="does not exist"):
        open_sequence(tmp_path / "nope")
    write_sequence(tmp_path / "s")
    (tmp_path / "s/depth/000001.png").write_bytes(b"not a png")
    seq = open_sequence(tmp_path / "s")
    with pytest.raises(UserError, match="missing or corrupt image"):
        seq.depth(1)
    (tmp_path / "s/camera.json").write_text(json.dumps({"fx": 1}))
    with pytest.raises(UserError, match="camera.json: missing field .fy."):
        open_sequence(tmp_path / "s")


def test_open3d_reads_camera_json(tmp_path):
    import open3d as o3d

    cam = CameraModel(fx=525.0, fy=524.0, cx=319.5, cy=239.5, width=640, height=480)
    SequenceWriter(tmp_path / "s", cam)
    intrinsic = o3d.io.read_pinhole_camera_intrinsic(str(tmp_path / "s" / "camera.json"))
    assert (intrinsic.width, intrinsic.height) == (640, 480)
    assert intrinsic.get_focal_length() == (525.0, 524.0)
    assert intrinsic.get_principal_point() == (319.5, 239.5)
    np.testing.assert_array_equal(intrinsic.intrinsic_matrix, cam.k)
    assert CameraModel.from_dict(json.loads((tmp_path / "s/camera.json").read_text())) == cam


def test_completed_frames_cuts_duplicates_and_frames_past_the_end(tmp_path):
    cam, _ = write_sequence(tmp_path / "s", n=4)
    path = tmp_path / "s/frames.jsonl"
    lines = path.read_text().splitlines(keepends=True)
    path.write_text("".join(lines[:2] + lines[:1] + lines[2:]))  # a second writer's record 0
    assert [r["index"] for r in SequenceWriter(tmp_path / "s", cam).completed_frames()] == [0, 1]
    assert path.read_text() == "".join(lines[:2])
    path.write_text("".join(lines))
    assert len(SequenceWriter(tmp_path / "s", cam).completed_frames(limit=3)) == 3
    assert path.read_text() == "".join(lines[:3])
