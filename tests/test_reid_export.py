"""The ReID exporter on a tiny synthetic scene: rectangles with known ids, depth and lighting."""

from __future__ import annotations

import argparse
import csv
import dataclasses
import importlib.util
import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from simgen.cli.reid import add_reid_arguments, config_from_args, run_reid
from simgen.errors import UserError
from simgen.export.reid import (
    Crop,
    Identity,
    ReidExportConfig,
    assign_test_views,
    export_reid,
    make_triplets,
    split_identities,
)
from simgen.export.reid_crops import Box, border_cut_fraction, mask_boxes, padded_box, projected_aabb
from simgen.export.reid_format import SPLITS, CropKey, list_split, parse_crop_name, read_meta
from simgen.io.dataset import CameraModel, SequenceWriter
from simgen.options import check_options

ROOT = Path(__file__).resolve().parents[1]
WIDTH, HEIGHT, F = 160, 120, 100.0
CAMERA = CameraModel(fx=F, fy=F, cx=(WIDTH - 1) / 2, cy=(HEIGHT - 1) / 2, width=WIDTH,
                     height=HEIGHT)
FRAMES = 10
TEST_CONFIG = ReidExportConfig(min_pixels=50, frame_step=2)
LIGHTING = {"seq_00": {"profile": "day", "intensity": 1.0},
            "seq_01": {"profile": "evening", "intensity": 0.6}}

# id: (class, model, material, pixel rect x0, y0, x1, y1 (inclusive) seen from the origin, depth m)
INSTANCES = {
    1: ("chair", "chair/ladder_back", "oak", 10, 8, 29, 32, 2.0),
    2: ("chair", "chair/ladder_back", "oak", 45, 8, 64, 32, 2.0),
    3: ("chair", "chair/ladder_back", "walnut", 80, 8, 99, 32, 2.0),
    4: ("chair", "chair/ladder_back", "walnut", 115, 8, 134, 32, 2.0),
    5: ("chair", "chair/stool", "black", 10, 46, 29, 70, 2.5),
    6: ("chair", "chair/stool", "black", 45, 46, 64, 70, 2.5),
    7: ("table", "table/round", "oak", 80, 46, 99, 70, 2.5),
    8: ("table", "table/round", "oak", 115, 46, 134, 70, 2.5),
    9: ("table", "table/round", "white", 10, 84, 29, 108, 3.0),
    10: ("lamp", "lamp/floor", "brass", 45, 84, 64, 108, 3.0),
    11: ("lamp", "lamp/floor", "brass", 80, 84, 99, 108, 3.0),
    12: ("lamp", "lamp/desk", "brass", 115, 84, 134, 108, 3.0),
    13: ("cup", "cup/mug", "white", 140, 2, 143, 5, 1.5),  # 16 pixels: below min_pixels
    14: ("box", "box/crate", "pine", 150, 76, 169, 100, 1.8),  # half outside the image
}
SMALL_ID, EDGE_ID = 13, 14


def world_aabb(x0: int, y0: int, x1: int, y1: int, z: float) -> list[list[float]]:
    """The thin world box whose front face covers pixels x0..x1, y0..y1 from the origin."""
    def to_world(u: float, c: float) -> float:
        return (u - c) * z / F
    return [[to_world(x0 - 0.5, CAMERA.cx), to_world(y0 - 0.5, CAMERA.cy), z],
            [to_world(x1 + 0.5, CAMERA.cx), to_world(y1 + 0.5, CAMERA.cy), z + 1e-3]]


def camera_pose(seq: int, i: int) -> np.ndarray:
    pose = np.eye(4)
    pose[:3, 3] = [0.004 * i + 0.03 * seq, 0.02 * seq, 0.0]
    return pose


def render(pose: np.ndarray, gain: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Painter's algorithm over the thin boxes: (rgb, depth m, instance ids)."""
    rgb = np.full((HEIGHT, WIDTH, 3), 30, np.uint8)
    depth = np.full((HEIGHT, WIDTH), 5.0, np.float32)
    ids = np.zeros((HEIGHT, WIDTH), np.uint16)
    for iid, (*_, x0, y0, x1, y1, z) in sorted(INSTANCES.items(), key=lambda kv: -kv[1][-1]):
        lo, hi = (np.array(v) for v in world_aabb(x0, y0, x1, y1, z))
        u0, v0, u1, v1 = projected_aabb(lo, hi, pose, CAMERA.k)
        cols = slice(max(0, int(np.ceil(u0))), max(0, int(np.ceil(u1))))
        rows = slice(max(0, int(np.ceil(v0))), max(0, int(np.ceil(v1))))
        colour = np.array([(37 * iid) % 200 + 40, (91 * iid) % 200 + 40, (53 * iid) % 200 + 40])
        rgb[rows, cols] = np.clip(colour * gain, 0, 255).astype(np.uint8)
        depth[rows, cols] = z
        ids[rows, cols] = iid
    return rgb, depth, ids


def make_scene(folder: Path, seed: int = 0) -> Path:
    folder.mkdir(parents=True)
    instances = [{"id": iid, "class": c, "model": m, "material": mat, "variation": {},
                  "room": 0, "pose": np.eye(4).tolist(), "aabb": world_aabb(x0, y0, x1, y1, z)}
                 for iid, (c, m, mat, x0, y0, x1, y1, z) in INSTANCES.items()]
    (folder / "scene.json").write_text(json.dumps(
        {"seed": seed, "config": {}, "instances": instances}))
    for seq in (0, 1):
        name = f"seq_{seq:02d}"
        writer = SequenceWriter(folder / name, CAMERA)
        for i in range(FRAMES):
            pose = camera_pose(seq, i)
            rgb, depth, ids = render(pose, LIGHTING[name]["intensity"])
            counts = np.bincount(ids.ravel())
            visible = {str(k): int(n) for k, n in enumerate(counts) if k and n}
            writer.write_frame(i, i / 30.0, rgb, depth, ids, pose,
                               {"lighting": LIGHTING[name], "visible": visible})
        writer.finish()
    return folder


@pytest.fixture(scope="module")
def scene(tmp_path_factory) -> Path:
    return make_scene(tmp_path_factory.mktemp("data") / "scene_a")


@pytest.fixture(scope="module")
def exported(scene, tmp_path_factory) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("reid") / "R"
    summary = export_reid([scene], out, TEST_CONFIG, seed=0, progress=False)
    return out, summary


def read_csv(path: Path) -> list[dict]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def all_files(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*"))
            if p.is_file()}


# --- pure functions ------------------------------------------------------------------------


def test_mask_boxes_and_padding():
    mask = np.zeros((20, 30), np.uint16)
    mask[2:7, 3:13] = 4  # 10 wide, 5 high
    mask[15:20, 25:30] = 9
    found = mask_boxes(mask)
    assert [(m.instance_id, m.box, m.pixels) for m in found] == [
        (4, Box(3, 2, 13, 7), 50), (9, Box(25, 15, 30, 20), 25)]
    assert padded_box(found[0].box, 0.2, 30, 20) == Box(1, 1, 15, 8)
    assert padded_box(found[1].box, 0.5, 30, 20) == Box(22, 12, 30, 20)  # clipped
    assert mask_boxes(np.zeros((4, 4), np.uint16)) == []


def test_border_cut_fraction():
    assert border_cut_fraction((-0.5, -0.5, 9.5, 9.5), 10, 10) == 0.0
    assert border_cut_fraction((4.5, 0.0, 14.5, 5.0), 10, 10) == pytest.approx(0.5)
    assert border_cut_fraction((20.0, 0.0, 30.0, 5.0), 10, 10) == 1.0
    assert border_cut_fraction(None, 10, 10) == 1.0  # reaches behind the camera


def test_projected_aabb_behind_camera():
    lo, hi = np.array([-1.0, -1.0, -0.5]), np.array([1.0, 1.0, 2.0])
    assert projected_aabb(lo, hi, np.eye(4), CAMERA.k) is None


def test_assign_test_views_distractor():
    def crop(seq: str, frame: int) -> Crop:
        return Crop(CropKey(1, int(seq[-2:]), 0, frame, 0), 1, seq, Box(0, 0, 1, 1), 1, 0.0, None)
    both = [crop("seq_00", 0), crop("seq_01", 0), crop("seq_01", 5)]
    query, gallery = assign_test_views(both, ("seq_01",))
    assert {c.sequence for c in query} == {"seq_01"} and {c.sequence for c in gallery} == {"seq_00"}
    only_query_side = [crop("seq_01", 0), crop("seq_01", 5)]
    assert assign_test_views(only_query_side, ("seq_01",)) == ([], only_query_side)


def test_split_is_stratified_and_seeded():
    idents = [Identity(pid, 0, pid, cls, f"{cls}/m", "") for pid, cls in
              enumerate(["chair"] * 5 + ["table"] * 2 + ["lamp"] * 3, start=1)]
    test = split_identities(idents, 0.5, np.random.default_rng(3))
    assert test == split_identities(idents, 0.5, np.random.default_rng(3))
    for cls, n_test in (("chair", 3), ("table", 1), ("lamp", 2)):
        assert sum(i.pid in test for i in idents if i.object_class == cls) == n_test
    assert split_identities(idents, 0.01, np.random.default_rng(0)) != frozenset()


def test_test_fraction_one_tests_every_identity_and_zero_trains_every_one(scene, tmp_path):
    idents = [Identity(pid, 0, pid, cls, f"{cls}/m", "") for pid, cls in
              enumerate(["chair"] * 5 + ["table"] * 2 + ["lamp"], start=1)]
    assert split_identities(idents, 1.0, np.random.default_rng(3)) == {i.pid for i in idents}
    assert split_identities(idents, 0.0, np.random.default_rng(3)) == frozenset()
    counts = {}
    for fraction in (0.0, 1.0):
        out = tmp_path / f"R{fraction}"
        export_reid([scene], out, dataclasses.replace(TEST_CONFIG, test_fraction=fraction),
                    seed=0, progress=False)
        counts[fraction] = {split: len(list_split(out, split))
                            for split in ("bounding_box_train", "query", "bounding_box_test")}
    crops = counts[0.0]["bounding_box_train"]
    assert crops > 0 and counts[0.0]["query"] == counts[0.0]["bounding_box_test"] == 0
    assert counts[1.0]["bounding_box_train"] == 0
    assert counts[1.0]["query"] + counts[1.0]["bounding_box_test"] == crops  # every crop tested
    from simgen_dator.train import train

    with pytest.raises(UserError, match=r"no crops in query/ to evaluate on: .* --eval-every 0"):
        train(tmp_path / "R0.0", "tiny", tmp_path / "ckpt", max_steps=1, eval_every=1,
              progress=False)
    assert not (tmp_path / "ckpt" / "last.pt").exists()


def test_make_triplets_prefers_twins():
    idents = {1: Identity(1, 0, 1, "chair", "chair/a", "oak"),
              2: Identity(2, 0, 2, "chair", "chair/a", "oak"),  # 1's twin
              3: Identity(3, 0, 3, "chair", "chair/a", "walnut"),
              4: Identity(4, 0, 4, "chair", "chair/b", "oak"),
              5: Identity(5, 0, 5, "table", "table/a", "oak")}
    crops = [Crop(CropKey(pid, 0, 0, frame, 0), pid, "seq_00", Box(0, 0, 1, 1), 1, 0.0, None)
             for pid in idents for frame in (0, 5, 10)]
    triplets = make_triplets(crops, idents, 2, np.random.default_rng(0))
    assert len(triplets) == 2 * len(crops)
    expected = {1: ({2}, "model+material"), 2: ({1}, "model+material"), 3: ({1, 2}, "model"),
                4: ({1, 2, 3}, "class"), 5: ({1, 2, 3, 4}, "any")}
    for t in triplets:
        negatives, tier = expected[t.anchor.key.pid]
        assert t.negative.key.pid in negatives and t.tier == tier
        assert t.positive.key.pid == t.anchor.key.pid and t.positive != t.anchor


def test_config_rejects_out_of_range():
    with pytest.raises(UserError, match=r"^margin: -0.1 is outside \[0.0, 2.0\]$"):
        check_options(ReidExportConfig(margin=-0.1))
    with pytest.raises(UserError, match=r"^test_fraction: 1.5 is outside \[0.0, 1.0\]$"):
        check_options(ReidExportConfig(test_fraction=1.5))
    with pytest.raises(UserError, match=r"^--frame-step: 0 is outside \[1, 100000\]$"):
        check_options(ReidExportConfig(frame_step=0), flags=True)
    assert check_options(ReidExportConfig(query_sequences=["seq_02"])).query_sequences == (
        "seq_02",)


# --- the exported set ----------------------------------------------------------------------


def test_names_parse_and_depth_pairs(exported):
    out, _ = exported
    for split in SPLITS:
        for path in (out / split).iterdir():
            stem = path.name.rsplit("_", 1)[0]
            assert parse_crop_name(stem + "_rgb.png") is not None, path.name
        for record in list_split(out, split):
            rgb = cv2.imread(str(record.rgb_path), cv2.IMREAD_UNCHANGED)
            depth = cv2.imread(str(record.depth_path), cv2.IMREAD_UNCHANGED)
            assert rgb.dtype == np.uint8 and rgb.ndim == 3
            assert depth.dtype == np.uint16 and depth.shape == rgb.shape[:2]


def test_crop_box_is_mask_box_plus_margin(exported, scene):
    out, _ = exported
    meta = read_meta(out)
    pid = next(int(p) for p, v in meta["pids"].items() if v["instance_id"] == 1)
    key = CropKey(pid=pid, seq=0, scene=0, frame=0, k=0)
    split = "bounding_box_train" if meta["pids"][str(pid)]["split"] == "train" else \
        "bounding_box_test"
    rgb = cv2.imread(str(out / split / key.rgb_name()), cv2.IMREAD_COLOR)
    # Instance 1 covers columns 10..29 (20) and rows 8..32 (25) in frame 0 of seq_00; margin 0.1
    # pads 2.0 -> 2 columns and 2.5 -> 3 rows per side.
    assert rgb.shape[:2] == (25 + 6, 20 + 4)
    row = next(r for r in read_csv(out / "crops.csv") if r["file"].endswith(key.rgb_name()))
    assert (int(row["x0"]), int(row["y0"]), int(row["x1"]), int(row["y1"])) == (8, 5, 32, 36)
    assert int(row["pixels"]) == 20 * 25
    source = cv2.imread(str(scene / "seq_00" / "depth" / "000000.png"), cv2.IMREAD_UNCHANGED)
    depth = cv2.imread(str(out / split / key.depth_name()), cv2.IMREAD_UNCHANGED)
    assert np.array_equal(depth, source[5:36, 8:32])  # same 16-bit scale, background kept


def test_train_test_disjoint_and_query_gallery_sequences(exported):
    out, _ = exported
    keys = {split: [r.key for r in list_split(out, split)] for split in SPLITS}
    train = {k.pid for k in keys["bounding_box_train"]}
    test = {k.pid for k in keys["query"]} | {k.pid for k in keys["bounding_box_test"]}
    assert train and test and not train & test
    assert {k.seq for k in keys["query"]} == {1}
    for pid in {k.pid for k in keys["query"]}:
        assert {k.seq for k in keys["bounding_box_test"] if k.pid == pid} == {0}
    meta = read_meta(out)
    classes = {v["class"] for v in meta["pids"].values()}
    for side in ("train", "test"):
        assert {v["class"] for v in meta["pids"].values() if v["split"] == side} == classes


def test_min_pixel_and_border_rules(exported, scene, tmp_path):
    out, _ = exported
    meta = read_meta(out)
    instance_ids = {v["instance_id"] for v in meta["pids"].values()}
    assert instance_ids == set(INSTANCES) - {SMALL_ID, EDGE_ID}
    sampled_views = 2 * len(range(0, FRAMES, TEST_CONFIG.frame_step))
    assert meta["dropped"] == {"min_pixels": sampled_views, "border_cut": sampled_views}
    assert meta["config"]["min_pixels"] == 50 and meta["config"]["max_border_cut"] == 0.25

    lenient = ReidExportConfig(min_pixels=10, max_border_cut=0.6, frame_step=2)
    export_reid([scene], tmp_path / "R2", lenient, progress=False)
    meta2 = read_meta(tmp_path / "R2")
    assert {v["instance_id"] for v in meta2["pids"].values()} == set(INSTANCES)
    assert meta2["dropped"] == {"min_pixels": 0, "border_cut": 0}


def test_triplets_hard_negatives(exported):
    out, _ = exported
    meta = read_meta(out)
    train = {int(p): v for p, v in meta["pids"].items() if v["split"] == "train"}
    rows = read_csv(out / "triplets.csv")
    assert rows and list(rows[0]) == ["anchor", "positive", "negative"]
    for row in rows:
        a, p, n = (parse_crop_name(Path(row[c]).name) for c in ("anchor", "positive", "negative"))
        assert all((out / row[c]).is_file() and row[c].startswith("bounding_box_train/")
                   for c in row)
        assert a.pid == p.pid != n.pid and a != p
        anchor, negative = train[a.pid], train[n.pid]
        twins = [q for q, v in train.items() if q != a.pid and v["model"] == anchor["model"]
                 and v["material"] == anchor["material"]]
        same_model = [q for q, v in train.items() if q != a.pid and v["model"] == anchor["model"]]
        if twins:
            assert n.pid in twins
        elif same_model:
            assert n.pid in same_model
        elif any(v["class"] == anchor["class"] for q, v in train.items() if q != a.pid):
            assert negative["class"] == anchor["class"]
    assert meta["triplets"]["count"] == len(rows)


def test_meta_counts_match_files(exported):
    out, summary = exported
    meta = read_meta(out)
    rows = read_csv(out / "crops.csv")
    for split in SPLITS:
        rgb = sorted((out / split).glob("*_rgb.png"))
        counts = meta["counts"]["splits"][split]
        assert counts["crops"] == len(rgb) == len(list((out / split).glob("*_depth.png")))
        assert counts["crops"] == len(list((out / split).glob("*_mask.png")))
        assert counts["identities"] == len({parse_crop_name(p.name).pid for p in rgb})
        assert meta["identities"][split] == sorted({parse_crop_name(p.name).pid for p in rgb})
        assert sum(c[split]["crops"] for c in meta["counts"]["per_class"].values()) == len(rgb)
        assert sorted(r["file"] for r in rows if r["split"] == split) == \
            [f"{split}/{p.name}" for p in rgb]
        assert summary["splits"][split] == counts
    cameras = meta["sources"][0]["cameras"]
    assert sorted(cameras) == meta["sources"][0]["sequences"]
    for camera in cameras.values():  # what a crop's pixels need to be back-projected
        assert camera == {"fx": F, "fy": F, "cx": CAMERA.cx, "cy": CAMERA.cy, "width": WIDTH,
                          "height": HEIGHT}
    profiles = {r["lighting_profile"] for r in rows if r["split"] == "query"}
    assert profiles == {"evening"}
    assert json.loads(rows[0]["lighting"])["profile"] in ("day", "evening")


def test_deterministic(scene, exported, tmp_path):
    out, _ = exported
    export_reid([scene], tmp_path / "again", TEST_CONFIG, seed=0, progress=False)
    assert all_files(tmp_path / "again") == all_files(out)
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temp left


def test_mask_depth_zeroes_background(scene, tmp_path):
    out = tmp_path / "R"
    export_reid([scene], out, ReidExportConfig(min_pixels=50, frame_step=5, mask_depth=True),
                progress=False)
    record = list_split(out, "bounding_box_train")[0]
    depth = cv2.imread(str(record.depth_path), cv2.IMREAD_UNCHANGED)
    mask = cv2.imread(str(record.rgb_path).replace("_rgb.png", "_mask.png"), cv2.IMREAD_UNCHANGED)
    assert np.all(depth[mask == 0] == 0) and np.all(depth[mask == 255] > 0)


def test_two_scenes_global_pids(scene, tmp_path):
    other = make_scene(tmp_path / "scene_b", seed=1)
    out = tmp_path / "R"
    export_reid([scene, other], out, ReidExportConfig(min_pixels=50, frame_step=5),
                progress=False)
    meta = read_meta(out)
    by_scene = {(v["scene"], v["instance_id"]): int(p) for p, v in meta["pids"].items()}
    assert by_scene[(0, 1)] == 1 and by_scene[(1, 1)] == len(INSTANCES) + 1
    assert {k.scene for s in SPLITS for k in (r.key for r in list_split(out, s))} == {0, 1}


def test_cli_glue(scene, tmp_path, capsys):
    parser = argparse.ArgumentParser()
    add_reid_arguments(parser)
    args = parser.parse_args([str(scene), "--out", str(tmp_path / "R"), "--margin", "0.2",
                              "--min-pixels", "50", "--frame-step", "5", "--query-seq",
                              "seq_00", "--no-progress"])
    config = config_from_args(args)
    assert config.margin == 0.2 and config.query_sequences == ("seq_00",)
    assert run_reid(args) == 0
    assert "ReID set" in capsys.readouterr().out
    assert {k.seq for k in (r.key for r in list_split(tmp_path / "R", "query"))} == {0}


def test_bench_colorhist(exported, tmp_path, monkeypatch):
    pytest.importorskip("simgen_eval.embedders")
    bench = importlib.import_module("bench.reid_baselines")
    out, _ = exported
    report = tmp_path / "baselines.md"
    assert bench.main([str(out), "--out", str(report), "--embedders", "colorhist"]) == 0
    row = next(line for line in report.read_text().splitlines() if line.startswith("| colorhist"))
    assert 0.0 < float(row.split("|")[2]) <= 100.0  # mAP


def test_validation_split_holds_out_training_identities(exported, tmp_path, capsys):
    split_script = importlib.import_module("bench.reid_val_split")
    out, _ = exported
    val = tmp_path / "val"
    assert split_script.main([str(out), "--out", str(val), "--fraction", "0.5"]) == 0
    train_keys = {r.key for r in list_split(out, "bounding_box_train")}
    parts = {split: {r.key for r in list_split(val, split)} for split in SPLITS}
    assert set().union(*parts.values()) == train_keys  # every training crop, nothing else
    val_train = {k.pid for k in parts["bounding_box_train"]}
    held = {k.pid for k in parts["query"] | parts["bounding_box_test"]}
    assert held and val_train and not held & val_train
    assert {k.seq for k in parts["query"]} <= {1}  # seq_01 is the query sequence
    assert read_meta(val)["validation"]["held_out_pids"] == sorted(held)
    # crops.csv follows each crop to its new split, with R's labels
    source = {row["file"]: row for row in csv.DictReader((out / "crops.csv").open())}
    rows = list(csv.DictReader((val / "crops.csv").open()))
    assert sorted(row["file"] for row in rows) == sorted(
        f"{split}/{k.stem()}_rgb.png" for split, keys in parts.items() for k in keys)
    for row in rows:
        split, name = row["file"].split("/")
        assert row["split"] == split
        assert {**source[f"bounding_box_train/{name}"], "file": row["file"], "split": split} == row
    assert split_script.main([str(out), "--out", str(val)]) == 2  # never overwrites
    assert "output exists" in capsys.readouterr().err


# --- bad input -----------------------------------------------------------------------------


def broken_copy(scene: Path, tmp_path: Path) -> Path:
    copy = tmp_path / "broken"
    shutil.copytree(scene, copy)
    return copy


def existing_output(tmp_path: Path) -> tuple[Path, dict[str, bytes]]:
    out = tmp_path / "R"
    out.mkdir()
    (out / "meta.json").write_text('{"format": "simgen-reid", "format_version": 2}')
    (out / "keep.txt").write_text("old set")
    return out, all_files(out)


def expect_user_error(datasets, out: Path, match: str, before: dict[str, bytes]) -> None:
    with pytest.raises(UserError, match=match) as info:
        export_reid(datasets, out, TEST_CONFIG, overwrite=True, progress=False)
    assert "\n" not in str(info.value)
    assert all_files(out) == before  # nothing lost
    assert not [p for p in out.parent.iterdir() if p.name.startswith(f".{out.name}.")]


def test_not_a_dataset(tmp_path):
    out, before = existing_output(tmp_path)
    (tmp_path / "empty").mkdir()
    expect_user_error([tmp_path / "empty"], out, "not a simgen dataset", before)
    expect_user_error([tmp_path / "missing"], out, "does not exist", before)


def test_truncated_png(scene, tmp_path):
    broken = broken_copy(scene, tmp_path)
    path = broken / "seq_00" / "depth" / "000002.png"
    path.write_bytes(path.read_bytes()[:200])
    out, before = existing_output(tmp_path)
    expect_user_error([broken], out, r"truncated PNG.*seq_00/depth/000002\.png", before)


def test_undecodable_png(scene, tmp_path):
    broken = broken_copy(scene, tmp_path)
    path = broken / "seq_01" / "rgb" / "000004.png"
    data = bytearray(path.read_bytes())
    data[60:-20] = bytes(len(data) - 80)  # IDAT zeroed, header and IEND intact
    path.write_bytes(bytes(data))
    out, before = existing_output(tmp_path)
    expect_user_error([broken], out, r"cannot decode.*seq_01/rgb/000004\.png", before)


def test_wrong_bit_depth_and_missing_frame(scene, tmp_path):
    broken = broken_copy(scene, tmp_path)
    eight_bit = np.zeros((HEIGHT, WIDTH), np.uint8)
    cv2.imwrite(str(broken / "seq_01" / "depth" / "000000.png"), eight_bit)
    out, before = existing_output(tmp_path)
    expect_user_error([broken], out, r"depth image is not 16-bit.*000000\.png", before)
    (broken / "seq_01" / "depth" / "000000.png").unlink()
    expect_user_error([broken], out, r"missing frame image: .*seq_01/depth/000000\.png", before)


def test_existing_output(scene, tmp_path):
    out, before = existing_output(tmp_path)
    with pytest.raises(UserError, match=r"output exists: .*R \(use --overwrite"):
        export_reid([scene], out, TEST_CONFIG, progress=False)
    assert all_files(out) == before
    export_reid([scene], out, TEST_CONFIG, overwrite=True, progress=False)
    assert not (out / "keep.txt").exists() and read_meta(out)["format"] == "simgen-reid"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["R"]


def test_bad_scene_json(scene, tmp_path):
    broken = broken_copy(scene, tmp_path)
    data = json.loads((broken / "scene.json").read_text())
    data["instances"][2]["aabb"] = [[0, 0, 0], [0, 0, 0]]
    (broken / "scene.json").write_text(json.dumps(data))
    out, before = existing_output(tmp_path)
    expect_user_error([broken], out, r"instance #2 \(id 3\) has an empty 'aabb'", before)
    del data["instances"][2]["model"]
    (broken / "scene.json").write_text(json.dumps(data))
    expect_user_error([broken], out, r"instance #2 \(id 3\) has no 'model' string", before)


def test_refuses_to_overwrite_other_folders(scene, tmp_path):
    other = tmp_path / "not_reid"
    other.mkdir()
    (other / "precious.txt").write_text("x")
    with pytest.raises(UserError, match="not a ReID set"):
        export_reid([scene], other, TEST_CONFIG, overwrite=True, progress=False)
    with pytest.raises(UserError, match="would contain or replace the input dataset"):
        export_reid([scene], scene.parent, TEST_CONFIG, overwrite=True, progress=False)
    assert (other / "precious.txt").read_text() == "x"


# --- Market-1501 names and layout ----------------------------------------------------------


def test_names_have_one_based_cameras(exported):
    out, _ = exported
    names = {p.name for split in SPLITS for p in (out / split).glob("*_rgb.png")}
    assert names and all("_c1s" in n or "_c2s" in n for n in names)  # seq_00 -> c1, seq_01 -> c2
    query = {p.name for p in (out / "query").glob("*_rgb.png")}
    assert all("_c2s0000_" in n for n in query)  # the query sequence seq_01 is camera 2
    key = CropKey(pid=7, seq=0, scene=3, frame=12, k=0)
    assert key.rgb_name() == "00007_c1s0003_000012_00_rgb.png"
    assert parse_crop_name(key.rgb_name()) == key
    assert parse_crop_name("00007_c10s0003_000012_00_rgb.png").seq == 9
    assert parse_crop_name("00007_c01s0003_000012_00_rgb.png") is None  # format 1 names
    assert parse_crop_name("00007_c0s0003_000012_00_rgb.png") is None
    assert read_meta(out)["format_version"] == 2


def test_old_names_are_refused_not_misread(exported, tmp_path):
    out, _ = exported
    old = tmp_path / "old"
    shutil.copytree(out, old)
    path = next((old / "query").glob("*_rgb.png"))
    path.rename(path.with_name(path.name.replace("_c2s", "_c01s")))
    with pytest.raises(UserError, match="older simgen"):
        list_split(old, "query")


def torchreid_market1501():
    """torchreid 0.2.5's own Market1501 class, executed from its source file. The package
    imports torchvision at import time, so the class is run with a minimal base that has the
    three methods Market1501 calls (their torchreid versions need torch/torchvision)."""
    import ast
    import glob
    import os.path as osp
    import re
    import warnings

    spec = importlib.util.find_spec("torchreid")
    if spec is None:
        pytest.skip("torchreid is not installed (pip install --no-deps torchreid==0.2.5)")
    source = Path(spec.submodule_search_locations[0]) / "reid/data/datasets/image/market1501.py"
    tree = ast.parse(source.read_text())
    cls = next(n for n in tree.body if isinstance(n, ast.ClassDef) and n.name == "Market1501")

    class ImageDataset:
        def __init__(self, train, query, gallery, **kwargs):
            self.train, self.query, self.gallery = train, query, gallery

        def download_dataset(self, dataset_dir, dataset_url):
            assert osp.exists(dataset_dir), "torchreid would download Market-1501"

        def check_before_run(self, required_files):
            for path in required_files:
                if not osp.exists(path):
                    raise RuntimeError(f'"{path}" is not found')

    namespace = {"ImageDataset": ImageDataset, "re": re, "glob": glob, "osp": osp,
                 "warnings": warnings}
    exec(compile(ast.Module([cls], []), str(source), "exec"), namespace)
    return namespace["Market1501"]


def test_market_format_reads_with_torchreid(scene, tmp_path):
    market1501 = torchreid_market1501()
    out = tmp_path / "R"
    config = ReidExportConfig(min_pixels=50, frame_step=2, market=True)
    export_reid([scene], out, config, progress=False)
    dataset = market1501(root=str(out))
    meta = read_meta(out)
    assert meta["market"]["folder"] == "market1501/Market-1501-v15.09.15"
    for split, items in (("bounding_box_train", dataset.train), ("query", dataset.query),
                         ("bounding_box_test", dataset.gallery)):
        records = list_split(out, split)
        assert len(items) == len(records) == meta["market"]["images"][split] > 0
        if split != "bounding_box_train":  # torchreid relabels training pids 0..n-1
            got = sorted((pid, camid, Path(p).name) for p, pid, camid in items)
            want = sorted((r.key.pid, r.key.seq, r.key.market_name()) for r in records)
            assert got == want  # torchreid's camid is 0-based: our sequence number
        for path, *_ in items:
            record = next(r for r in records if r.key.market_name() == Path(path).name)
            jpg = cv2.imread(path, cv2.IMREAD_COLOR)
            png = cv2.imread(str(record.rgb_path), cv2.IMREAD_COLOR)
            assert jpg.shape == png.shape
            assert np.abs(jpg.astype(int) - png.astype(int)).mean() < 4  # JPEG quality 95
    train_pids = {r.key.pid for r in list_split(out, "bounding_box_train")}
    assert sorted({pid for _, pid, _ in dataset.train}) == list(range(len(train_pids)))


def test_market_format_limits(scene, tmp_path):
    many = tmp_path / "many"
    shutil.copytree(scene, many)
    shutil.copytree(many / "seq_01", many / "seq_06")
    config = ReidExportConfig(min_pixels=50, frame_step=2, market=True)
    with pytest.raises(UserError, match=r"--format market: seq_06 .* camera c7, but Market-1501 "
                                        r"has cameras c1\.\.c6") as info:
        export_reid([many], tmp_path / "R", config, progress=False)
    assert "\n" not in str(info.value)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["many"]
    export_reid([many], tmp_path / "R", ReidExportConfig(min_pixels=50, frame_step=2),
                progress=False)  # the own layout has no such limit
    assert {r.key.cam for r in list_split(tmp_path / "R", "bounding_box_test")} >= {7}
