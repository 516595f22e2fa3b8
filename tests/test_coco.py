"""`simgen export coco`: RLE masks equal to the instance PNGs, read by pycocotools' own loader."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from test_reid_export import all_files, make_scene

from simgen.errors import UserError
from simgen.export.coco import (
    compress_runs,
    decode_mask,
    decompress_runs,
    encode_mask,
    export_coco,
    mask_runs,
)

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def scene(tmp_path_factory) -> Path:
    return make_scene(tmp_path_factory.mktemp("coco") / "scene")


@pytest.fixture(scope="module")
def exported(scene) -> Path:
    export_coco(scene, progress=False)
    return scene / "coco"


def masks(seed: int) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    out = [np.zeros((5, 7), bool), np.ones((5, 7), bool), np.eye(6, dtype=bool)]
    for _ in range(30):
        h, w = rng.integers(1, 40, 2)
        out.append(rng.random((h, w)) < rng.uniform(0.05, 0.95))
    return out


def test_rle_round_trip():
    for m in masks(0):
        rle = encode_mask(m)
        assert rle["size"] == list(m.shape)
        assert np.array_equal(decode_mask(rle), m.astype(np.uint8))
        runs = mask_runs(m)
        assert decompress_runs(compress_runs(runs)) == runs and sum(runs) == m.size
    assert mask_runs(np.array([[1, 1], [0, 1]], bool)) == [0, 1, 1, 2]  # column-major
    assert compress_runs([0, 1, 1, 2]) == "0111"  # from the 4th on: minus the count 2 before


def test_rle_matches_pycocotools():
    mask_utils = pytest.importorskip("pycocotools.mask")
    for m in masks(1):
        ours = encode_mask(m)
        theirs = mask_utils.encode(np.asfortranarray(m.astype(np.uint8)))
        assert ours["counts"] == theirs["counts"].decode() and ours["size"] == theirs["size"]
        assert mask_utils.area(theirs) == m.sum()


def test_files_and_fields(scene, exported):
    assert sorted(p.name for p in exported.iterdir()) == ["seq_00.json", "seq_01.json"]
    data = json.loads((exported / "seq_00.json").read_text())
    assert [c["id"] for c in data["categories"]] == list(range(1, len(data["categories"]) + 1))
    names = [c["name"] for c in data["categories"]]
    assert {"chair", "desk", "monitor", "cup", "box"} <= set(names)
    image = data["images"][3]
    assert image["file_name"] == "rgb/000003.png" and (scene / "seq_00" / image["file_name"]).is_file()
    assert (image["width"], image["height"]) == (160, 120)


def test_pycocotools_reads_it_and_masks_equal_the_pngs(scene, exported):
    coco_api = pytest.importorskip("pycocotools.coco")
    for seq in ("seq_00", "seq_01"):
        coco = coco_api.COCO(str(exported / f"{seq}.json"))
        frames = [json.loads(line) for line in (scene / seq / "frames.jsonl").read_text().splitlines()]
        assert len(coco.getImgIds()) == len(frames)
        scene_json = json.loads((scene / "scene.json").read_text())
        classes = {i["id"]: i["class"] for i in scene_json["instances"]}
        for image_id in coco.getImgIds():
            info = coco.loadImgs(image_id)[0]
            ids = cv2.imread(str(scene / seq / "instance" / Path(info["file_name"]).name),
                             cv2.IMREAD_UNCHANGED)
            anns = coco.loadAnns(coco.getAnnIds(imgIds=image_id))
            visible = frames[info["frame"]]["visible"]
            assert {str(a["instance_id"]): a["area"] for a in anns} == visible
            for ann in anns:
                assert np.array_equal(coco.annToMask(ann), (ids == ann["instance_id"]).astype(np.uint8))
                assert coco.loadCats(ann["category_id"])[0]["name"] == classes[ann["instance_id"]]
                ys, xs = np.nonzero(ids == ann["instance_id"])
                assert ann["bbox"] == [xs.min(), ys.min(), xs.max() - xs.min() + 1,
                                       ys.max() - ys.min() + 1]


def test_cli_refuses_existing_and_bad_input(scene, exported, tmp_path):
    env_cmd = [sys.executable, "-m", "simgen.cli", "export", "coco"]
    before = all_files(exported)
    result = subprocess.run([*env_cmd, str(scene)], capture_output=True, text=True, cwd=ROOT)
    assert result.returncode == 2 and "output exists" in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1
    assert all_files(exported) == before
    result = subprocess.run([*env_cmd, str(scene), "--out", str(tmp_path / "c"), "--quiet"],
                            capture_output=True, text=True, cwd=ROOT)
    assert result.returncode == 0, result.stderr
    assert all_files(tmp_path / "c") == before  # deterministic
    result = subprocess.run([*env_cmd, str(tmp_path / "nothing")], capture_output=True,
                            text=True, cwd=ROOT)
    assert result.returncode == 2 and "does not exist" in result.stderr


def test_mask_and_frames_jsonl_disagree(scene, tmp_path):
    import shutil

    broken = tmp_path / "broken"
    shutil.copytree(scene, broken, ignore=shutil.ignore_patterns("coco"))
    path = broken / "seq_01" / "instance" / "000004.png"
    ids = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    ids[ids == 3] = 0
    cv2.imwrite(str(path), ids)
    with pytest.raises(UserError, match=r"disagrees with the instance mask of frame 4"):
        export_coco(broken, progress=False)
    assert not (broken / "coco").exists()


def test_files_have_the_umasks_mode(exported):
    """Written through simgen.io.atomic: readable like any other file simgen writes (a
    temporary file's 0600 is not carried over)."""
    import os
    import stat

    umask = os.umask(0)
    os.umask(umask)
    modes = {stat.S_IMODE(p.stat().st_mode) for p in exported.iterdir()}
    assert modes == {0o666 & ~umask}
    assert not [p for p in exported.iterdir() if p.name.startswith(".")]
