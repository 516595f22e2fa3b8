"""simgen.io.torch_datasets: FrameDataset over a built scene and a corpus, ReIDDataset over a ReID
set; items are what the readers give, the same every time, and collate in a torch DataLoader."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from simgen.errors import UserError
from simgen.export.reid_format import list_split, read_meta
from simgen.io.dataset import open_scene
from simgen.io.png import read_uint16
from simgen.io.torch_datasets import FrameDataset, ReIDDataset

TINY = ["--rooms", "1", "--frames", "3", "--size", "64x48"]


def simgen_cli(*args: str) -> None:
    env = {**os.environ, "PYOPENGL_PLATFORM": "egl"}
    subprocess.run([sys.executable, "-m", "simgen.cli", *args, "--quiet"], check=True, env=env,
                   capture_output=True, timeout=600)


@pytest.fixture(scope="module")
def built(tmp_path_factory) -> dict[str, Path]:
    """A tiny scene with the normals stream, a tiny corpus of 2 scenes, and its ReID set."""
    root = tmp_path_factory.mktemp("torch_datasets")
    simgen_cli("build", *TINY, "--streams", "normals", "--out", str(root / "scene"))
    simgen_cli("build", *TINY, "--scenes", "2", "--out", str(root / "corpus"))
    simgen_cli("reid", str(root / "corpus"), "--out", str(root / "reid"), "--min-pixels", "20",
               "--frame-step", "1")
    return {"scene": root / "scene", "corpus": root / "corpus", "reid": root / "reid"}


def test_importing_the_datasets_does_not_import_torch():
    code = "import sys, simgen.io.torch_datasets; assert 'torch' not in sys.modules"
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)


def test_frame_items_are_what_the_readers_give(built):
    dataset = FrameDataset(built["scene"])
    assert repr(dataset) == "FrameDataset(scene 'scene', 2 sequences, 6 frames)"
    assert len(dataset) == 6 and dataset.streams == ("normals",)
    seq = open_scene(built["scene"]).sequence("seq_01")
    item = dataset[4]  # seq_01's frame 1
    assert (item["scene"], item["sequence"], item["frame"], item["index"]) == ("scene", "seq_01", 1, 4)
    np.testing.assert_array_equal(item["rgb"], seq.rgb(1))
    assert item["rgb"].dtype == np.uint8 and item["rgb"].shape == (48, 64, 3)
    np.testing.assert_array_equal(item["depth"], seq.depth(1))
    assert item["depth"].dtype == np.float32 and item["depth"].max() > 0.1
    np.testing.assert_array_equal(item["instance"], seq.instance(1).astype(np.int32))
    assert item["instance"].max() > 0
    np.testing.assert_allclose(item["pose"], seq.poses[1], atol=1e-6)
    np.testing.assert_allclose(item["K"], seq.camera.k, atol=1e-6)
    assert item["timestamp"] == pytest.approx(seq.timestamps[1])
    np.testing.assert_array_equal(item["normals"], seq.stream("normals", 1))
    again = dataset[4]
    assert all(np.array_equal(item[k], again[k]) for k in item)
    assert dataset[-1]["index"] == 5 and dataset[-1]["frame"] == 2


def test_float_rgb_is_channels_first_in_0_1(built):
    uint8 = FrameDataset(built["scene"])[0]["rgb"]
    floats = FrameDataset(built["scene"], rgb="float")[0]["rgb"]
    assert floats.dtype == np.float32 and floats.shape == (3, 48, 64)
    np.testing.assert_allclose(floats, uint8.transpose(2, 0, 1) / 255.0, atol=1e-6)


def test_sequences_streams_and_transform_options(built):
    only = FrameDataset(built["scene"], sequences=["seq_00"], streams=(),
                        transform=lambda item: {**item, "seen": True})
    assert len(only) == 3 and {only[i]["sequence"] for i in range(3)} == {"seq_00"}
    assert "normals" not in only[0] and only[0]["seen"]
    with pytest.raises(UserError, match="no sequence 'seq_07'"):
        FrameDataset(built["scene"], sequences=["seq_07"])
    with pytest.raises(UserError, match="streams: 'normals' missing in"):
        FrameDataset(built["corpus"], streams=["normals"])
    with pytest.raises(UserError, match="rgb: 'bgr' is not one of uint8, float"):
        FrameDataset(built["scene"], rgb="bgr")
    with pytest.raises(UserError, match="not a simgen scene"):
        FrameDataset(built["scene"] / "seq_00")
    with pytest.raises(IndexError, match="outside 0..5"):
        FrameDataset(built["scene"])[6]


def test_a_corpus_is_its_scenes_in_order_through_a_dataloader(built):
    dataset = FrameDataset(built["corpus"])
    assert repr(dataset) == "FrameDataset(corpus 'corpus', 2 scenes, 4 sequences, 12 frames)"
    assert dataset.streams == ()
    assert [dataset[i]["scene"] for i in (0, 5, 6, 11)] == ["scene_0000"] * 2 + ["scene_0001"] * 2
    serial = list(dataset.loader(batch_size=5))
    parallel = list(dataset.loader(batch_size=5, num_workers=2))
    assert [len(b["index"]) for b in serial] == [5, 5, 2]
    assert serial[0]["rgb"].shape == (5, 48, 64, 3) and serial[0]["pose"].shape == (5, 4, 4)
    for a, b in zip(serial, parallel, strict=True):
        assert a["sequence"] == b["sequence"]
        for key in ("rgb", "depth", "instance", "pose", "K", "index"):
            assert bool((a[key] == b[key]).all()), key
    assert sorted(i for b in serial for i in b["index"].tolist()) == list(range(12))


def test_reid_items_match_the_crop_files(built):
    root = built["reid"]
    records = list_split(root, "bounding_box_train")
    dataset = ReIDDataset(root, "train")
    pids = len({r.key.pid for r in records})
    assert repr(dataset) == f"ReIDDataset('reid' train, {len(records)} crops, {pids} identities)"
    item, record = dataset[3], records[3]
    assert (item["pid"], item["camera"], item["sequence"], item["scene"], item["frame"]) == (
        record.key.pid, record.key.cam, record.key.seq, record.key.scene, record.key.frame)
    scale = read_meta(root)["depth_scale"]
    np.testing.assert_allclose(item["depth"], read_uint16(record.depth_path, "d") / scale, rtol=1e-6)
    assert item["rgb"].shape == item["depth"].shape + (3,) and item["mask"].dtype == bool
    assert item["mask"].any()
    assert len(ReIDDataset(root, "gallery")) == len(list_split(root, "bounding_box_test"))
    with pytest.raises(UserError, match="split: 'test' is not one of train, query, gallery"):
        ReIDDataset(root, "test")


def test_reid_crops_resized_collate(built):
    dataset = ReIDDataset(built["reid"], "train", size=(32, 64), rgb="float")
    batch = next(iter(dataset.loader(batch_size=4)))
    assert tuple(batch["rgb"].shape) == (4, 3, 64, 32)
    assert tuple(batch["depth"].shape) == (4, 64, 32) and tuple(batch["mask"].shape) == (4, 64, 32)
    # nearest-neighbour depth: every value is one of the crop's own readings
    item, raw = dataset[0], dataset.records[0]
    readings = set((read_uint16(raw.depth_path, "d") / dataset.depth_scale).astype(np.float32).ravel())
    assert set(item["depth"].ravel()) <= readings
    with pytest.raises(UserError, match="size: expected \\(width, height\\)"):
        ReIDDataset(built["reid"], "train", size=(0, 64))


def test_reid_query_split_of_a_toy_set(tmp_path):
    from simgen_dator.toyset import make_toy_reid_set

    root = make_toy_reid_set(tmp_path / "toy")
    query = ReIDDataset(root, "query")
    assert len(query) == len(list_split(root, "query")) > 0
    assert {query[i]["camera"] for i in range(len(query))} == {2}  # seq_01 queries


def test_ragged_streams_are_left_out_unless_asked_for(tmp_path):
    """amodal masks are stacked per instance in view, so their shape changes from frame to frame:
    the default items leave them out (they collate), an explicit request gets them."""
    simgen_cli("build", *TINY, "--streams", "normals", "amodal", "--out", str(tmp_path / "s"))
    default = FrameDataset(tmp_path / "s")
    assert "normals" in default.streams and "amodal" not in default.streams
    asked = FrameDataset(tmp_path / "s", streams=["amodal"])
    shapes = {asked[i]["amodal"].shape[1:] for i in range(len(asked))}
    assert shapes == {(48, 64)}
