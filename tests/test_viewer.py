"""`simgen view`: the rerun recording, read back with rerun's own reader."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from test_reid_export import INSTANCES, make_scene

from simgen.errors import UserError
from simgen.export.viewer import backproject, voxel_down, write_recording
from simgen.io.dataset import open_scene

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def scene(tmp_path_factory) -> Path:
    return make_scene(tmp_path_factory.mktemp("view") / "scene")


def read_back(path: Path) -> dict[str, list]:
    """entity path -> the record batches rerun's reader gives for it."""
    from rerun.chunk import RrdReader

    chunks: dict[str, list] = {}
    for chunk in RrdReader(path).stream().collect().stream():
        chunks.setdefault(chunk.entity_path, []).append(chunk.to_record_batch())
    return chunks


def column(batches: list, name: str) -> list:
    """The component `name` of every row (the first instance of each), in frame order."""
    rows = []
    for batch in batches:
        if name in batch.schema.names:
            order = np.argsort(batch.column("frame").to_pylist()) if "frame" in batch.schema.names \
                else range(batch.num_rows)
            values = batch.column(name).to_pylist()
            rows += [values[i][0] for i in order]
    return rows


def test_backproject_and_voxels():
    k = np.array([[100.0, 0, 49.5], [0, 100.0, 39.5], [0, 0, 1]])
    pose = np.eye(4)
    pose[:3, 3] = [1.0, 2.0, 3.0]
    mask = np.zeros((80, 100), bool)
    mask[39, 49] = mask[0, 0] = True
    depth = np.full((80, 100), 2.0)
    depth[0, 0] = 0.0  # no reading: no point
    assert np.allclose(backproject(mask, depth, k, pose), [[1.0 - 0.01, 2.0 - 0.01, 5.0]])
    pts = np.array([[0.001, 0, 0], [0.002, 0, 0], [0.5, 0, 0]])
    assert np.array_equal(voxel_down(pts, 0.02), pts[[0, 2]])


def test_recording_holds_every_frame(scene, tmp_path):
    pytest.importorskip("rerun")
    out = tmp_path / "scene.rrd"
    summary = write_recording(scene, out, with_map=True, map_every=5, progress=False)
    assert summary["frames"] == {"seq_00": 10, "seq_01": 10}
    chunks = read_back(out)
    dataset = open_scene(scene)
    for name in ("seq_00", "seq_01"):
        seq = dataset.sequence(name)
        cam = chunks[f"/world/{name}/camera"]
        translations = column(cam, "Transform3D:translation")
        rotations = column(cam, "Transform3D:mat3x3")
        assert len(translations) == len(seq) == 10
        for i in range(len(seq)):
            assert np.allclose(translations[i], seq.poses[i][:3, 3], atol=1e-6)
            assert np.allclose(np.reshape(rotations[i], (3, 3), order="F"), seq.poses[i][:3, :3])
        depth = column(chunks[f"/world/{name}/camera/depth"], "EncodedDepthImage:blob")
        assert bytes(depth[3]) == (scene / name / "depth" / "000003.png").read_bytes()
        rgb = column(chunks[f"/world/{name}/camera/rgb"], "EncodedImage:blob")
        assert bytes(rgb[7]) == (scene / name / "rgb" / "000007.png").read_bytes()
        seg = column(chunks[f"/world/{name}/camera/instance"], "SegmentationImage:buffer")
        ids = cv2.imread(str(scene / name / "instance" / "000005.png"), cv2.IMREAD_UNCHANGED)
        assert np.array_equal(np.array(seg[5], np.uint8).reshape(ids.shape), ids)
        strip = column(chunks[f"/world/{name}/trajectory"], "LineStrips3D:strips")[0]
        assert np.allclose(strip, seq.poses[:, :3, 3], atol=1e-6)
        frames = sorted(v for b in cam if "frame" in b.schema.names
                        for v in b.column("frame").to_pylist())
        times = sorted(v.total_seconds() for b in cam if "sensor_time" in b.schema.names
                       for v in b.column("sensor_time").to_pylist())
        assert frames == list(range(10)) and np.allclose(times, seq.timestamps)
    boxes = chunks["/world/objects"][0].column("Boxes3D:centers").to_pylist()[0]
    assert len(boxes) == len(INSTANCES)


def test_object_map_points_lie_on_their_objects(scene, tmp_path):
    pytest.importorskip("rerun")
    out = tmp_path / "map.rrd"
    summary = write_recording(scene, out, every=5, with_map=True, map_every=5, progress=False)
    chunks = read_back(out)
    aabbs = {i["id"]: np.array(i["aabb"]) for i in json.loads((scene / "scene.json").read_text())[
        "instances"]}
    objects = sorted(p for p in chunks if p.startswith("/world/map/object_"))
    assert len(objects) == summary["map_objects"] >= 10
    for path in objects:
        iid = int(path.rsplit("_", 1)[1])
        points = np.array(chunks[path][0].column("Points3D:positions").to_pylist()[0])
        lo, hi = aabbs[iid]
        assert len(points) > 10
        assert np.all(points >= lo - 1e-3) and np.all(points <= hi + 1e-3), iid


def test_bad_input(scene, tmp_path):
    pytest.importorskip("rerun")
    with pytest.raises(UserError, match=r"--out: .* must end in \.rrd"):
        write_recording(scene, tmp_path / "x.txt", progress=False)
    (tmp_path / "old.rrd").write_bytes(b"keep")
    with pytest.raises(UserError, match="output exists"):
        write_recording(scene, tmp_path / "old.rrd", progress=False)
    with pytest.raises(UserError, match="--every: 0 is outside"):
        write_recording(scene, tmp_path / "y.rrd", every=0, progress=False)
    with pytest.raises(UserError, match="--map-sequence: no 'seq_09'"):
        write_recording(scene, tmp_path / "y.rrd", with_map=True, map_sequence="seq_09",
                        progress=False)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["old.rrd"]
    assert (tmp_path / "old.rrd").read_bytes() == b"keep"


def test_without_the_extra_one_line_naming_it(scene, tmp_path):
    code = ("import sys; sys.modules['rerun'] = None; from simgen.cli import main; "
            f"sys.exit(main(['view', {str(scene)!r}, '--out', {str(tmp_path / 'x.rrd')!r}]))")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    assert result.returncode == 2
    assert result.stderr.strip().splitlines() == [
        "simgen view: error: simgen view needs the rerun SDK, an optional extra: "
        "pip install -e .[viz]"]
    assert not any(tmp_path.iterdir())


# --- frames that are not what they should be: one line naming the file, no recording ------------


def view_cli(scene: Path, out: Path) -> subprocess.CompletedProcess:
    """`simgen view` in a child process whose memory is capped (a frame linked to /dev/zero must
    not be read whole) and whose wait is bounded (a FIFO must not block it)."""
    code = ("import resource, sys; resource.setrlimit(resource.RLIMIT_AS, (8 << 30, 8 << 30)); "
            "from simgen.cli import main; "
            f"sys.exit(main(['view', {str(scene)!r}, '--out', {str(out)!r}, '--quiet']))")
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT,
                          timeout=120)


def broken_frame(scene: Path, tmp_path: Path, kind: str = "rgb", frame: int = 3) -> tuple[Path, Path]:
    copy = tmp_path / "scene"
    shutil.copytree(scene, copy)
    path = copy / "seq_01" / kind / f"{frame:06d}.png"
    return copy, path


def expect_one_line(result: subprocess.CompletedProcess, path: Path, match: str, out: Path) -> None:
    lines = result.stderr.strip().splitlines()
    assert result.returncode == 2, result.stderr
    assert len(lines) == 1 and lines[0].startswith("simgen view: error: "), result.stderr
    assert match in lines[0] and lines[0].endswith(str(path)), lines[0]
    assert not out.exists() and not list(out.parent.glob(".*.rrd"))


@pytest.mark.parametrize("kind, damage, match", [
    ("rgb", lambda data: b"", "not a PNG"),
    ("rgb", lambda data: data[:len(data) // 2], "truncated PNG"),
    ("depth", lambda data: data[:-1], "truncated PNG"),
    ("instance", lambda data: data[:40], "truncated PNG"),
])
def test_zero_byte_or_truncated_frames_are_refused(scene, tmp_path, kind, damage, match):
    pytest.importorskip("rerun")
    copy, path = broken_frame(scene, tmp_path, kind)
    path.write_bytes(damage(path.read_bytes()))
    out = tmp_path / "x.rrd"
    expect_one_line(view_cli(copy, out), path, match, out)


@pytest.mark.parametrize("kind, image, match", [
    ("depth", np.zeros((120, 160), np.uint8), "it decodes to 120x160 uint8"),
    ("rgb", np.zeros((120, 160), np.uint8), "it decodes to 120x160 uint8"),
    ("instance", np.zeros((60, 160), np.uint16), "it is 160x60"),
    ("rgb", np.zeros((120, 160, 3), np.uint16), "it decodes to 120x160x3 uint16"),
])
def test_frames_of_the_wrong_shape_or_dtype_are_refused(scene, tmp_path, kind, image, match):
    pytest.importorskip("rerun")
    copy, path = broken_frame(scene, tmp_path, kind)
    assert cv2.imwrite(str(path), image)
    out = tmp_path / "x.rrd"
    with pytest.raises(UserError, match=match) as info:
        write_recording(copy, out, with_map=kind == "instance", map_every=1, progress=False)
    assert "\n" not in str(info.value) and str(info.value).endswith(str(path))
    assert not out.exists()


def test_a_frame_linked_to_dev_zero_is_refused_unread(scene, tmp_path):
    pytest.importorskip("rerun")
    copy, path = broken_frame(scene, tmp_path, "depth")
    path.unlink()
    path.symlink_to("/dev/zero")
    out = tmp_path / "x.rrd"
    expect_one_line(view_cli(copy, out), path, "links outside the dataset", out)


def test_a_fifo_as_a_frame_does_not_block(scene, tmp_path):
    pytest.importorskip("rerun")
    copy, path = broken_frame(scene, tmp_path, "rgb", frame=0)
    path.unlink()
    os.mkfifo(path)
    out = tmp_path / "x.rrd"
    expect_one_line(view_cli(copy, out), path, "not a regular file", out)


def test_a_frame_larger_than_any_frame_is_refused_unread(scene, tmp_path):
    pytest.importorskip("rerun")
    copy, path = broken_frame(scene, tmp_path, "instance")
    with open(path, "r+b") as f:
        f.truncate(24 << 30)  # sparse: 24 GB on paper, nothing on disk
    out = tmp_path / "x.rrd"
    expect_one_line(view_cli(copy, out), path, "more than a frame of this camera can be", out)


def test_a_link_between_frames_inside_the_dataset_is_read(scene, tmp_path):
    pytest.importorskip("rerun")
    copy, path = broken_frame(scene, tmp_path, "rgb")
    path.unlink()
    path.symlink_to(copy / "seq_01" / "rgb" / "000004.png")
    summary = write_recording(copy, tmp_path / "x.rrd", progress=False)
    assert summary["frames"] == {"seq_00": 10, "seq_01": 10}
