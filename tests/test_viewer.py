"""`simgen view`: the rerun recording, read back with rerun's own reader."""

from __future__ import annotations

import json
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
