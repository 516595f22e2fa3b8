"""`simgen export bop`: a tiny build exported and read back, checked against its geometry (the
models projected into their masks, the depth on the models' surfaces, the poses) and against
BOP's documented schema (bop_toolkit is not installed here; its loaders are plain JSON and PLY
readers of the same fields)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from test_reid_export import all_files

from simgen.errors import UserError
from simgen.export.bop import export_bop, gt_info, mask_box
from simgen.export.bop_models import diameter, read_ply
from simgen.io.dataset import open_scene, read_groundtruth

ROOT = Path(__file__).resolve().parents[1]
WIDTH, HEIGHT = 160, 120


def tiny_build(out: Path, streams: tuple[str, ...], sequences: int = 2, frames: int = 4) -> Path:
    from simgen.config import BuildOptions, load_preset
    from simgen.pipeline.build import build

    options = BuildOptions(rooms=2, seed=3, sequences=sequences, frames=frames, width=WIDTH,
                           height=HEIGHT, workers=1)
    build(load_preset("default"), options, out, progress=False, log=lambda *a: None,
          second_process=False, streams=streams)
    return out


@pytest.fixture(scope="module")
def built(tmp_path_factory) -> Path:
    return tiny_build(tmp_path_factory.mktemp("bop") / "scene", ("amodal",))


@pytest.fixture(scope="module")
def bop(built, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("bop_out") / "B"
    export_bop(built, out, progress=False)
    return out


def load(path: Path):
    return json.loads(path.read_text())


def read_mask(path: Path) -> np.ndarray:
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    assert image.dtype == np.uint8 and image.ndim == 2 and set(np.unique(image)) <= {0, 255}
    return image > 0


def annotations(bop: Path):
    """(scene folder, im_id, gt_id, scene_gt entry, scene_gt_info entry, scene_camera entry)."""
    for scene_dir in sorted((bop / "train").iterdir()):
        gts, infos = load(scene_dir / "scene_gt.json"), load(scene_dir / "scene_gt_info.json")
        cams = load(scene_dir / "scene_camera.json")
        for im, entries in gts.items():
            for gt_id, gt in enumerate(entries):
                yield scene_dir, int(im), gt_id, gt, infos[im][gt_id], cams[im]


def matrices(gt: dict, cam: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return (np.array(cam["cam_K"]).reshape(3, 3), np.array(gt["cam_R_m2c"]).reshape(3, 3),
            np.array(gt["cam_t_m2c"]))


def model(bop: Path, obj_id: int) -> dict:
    return read_ply((bop / "models" / f"obj_{obj_id:06d}.ply").read_bytes())


def is_floats(values, n: int) -> bool:
    return isinstance(values, list) and len(values) == n and all(type(v) is float for v in values)


def test_layout_and_schema(built, bop):
    assert sorted(p.name for p in bop.iterdir()) == [".simgen-bop", "camera.json", "models",
                                                     "simgen_ids.json", "train"]
    assert (bop / ".simgen-bop").read_text() == "simgen-bop-export/1\n"
    camera = load(bop / "camera.json")
    assert camera == {"cx": (WIDTH - 1) / 2, "cy": (HEIGHT - 1) / 2, "depth_scale": 0.2,
                      "fx": camera["fx"], "fy": camera["fy"], "height": HEIGHT, "width": WIDTH}
    assert [p.name for p in sorted((bop / "train").iterdir())] == ["000000", "000001"]
    for scene_dir in (bop / "train").iterdir():
        assert {p.name for p in scene_dir.iterdir()} == {
            "rgb", "depth", "mask", "mask_visib", "scene_camera.json", "scene_gt.json",
            "scene_gt_info.json"}
        cams = load(scene_dir / "scene_camera.json")
        assert list(cams) == [str(i) for i in range(4)]
        for im, cam in cams.items():
            assert set(cam) == {"cam_K", "depth_scale", "cam_R_w2c", "cam_t_w2c"}
            assert is_floats(cam["cam_K"], 9) and is_floats(cam["cam_R_w2c"], 9)
            assert is_floats(cam["cam_t_w2c"], 3) and cam["depth_scale"] == 0.2
            assert (scene_dir / "rgb" / f"{int(im):06d}.png").is_file()
        gts, infos = load(scene_dir / "scene_gt.json"), load(scene_dir / "scene_gt_info.json")
        assert list(gts) == list(infos) == list(cams)
        masks = sorted(p.name for p in (scene_dir / "mask").iterdir())
        assert masks == sorted(p.name for p in (scene_dir / "mask_visib").iterdir())
        assert masks == sorted(f"{int(im):06d}_{g:06d}.png" for im in gts for g in range(len(gts[im])))
    assert sum(1 for _ in annotations(bop)) > 20
    for _, _, _, gt, info, _ in annotations(bop):
        assert set(gt) == {"obj_id", "cam_R_m2c", "cam_t_m2c"} and type(gt["obj_id"]) is int
        assert is_floats(gt["cam_R_m2c"], 9) and is_floats(gt["cam_t_m2c"], 3)
        assert set(info) == {"bbox_obj", "bbox_visib", "px_count_all", "px_count_valid",
                             "px_count_visib", "visib_fract"}
        assert all(type(v) is int for v in info["bbox_obj"] + info["bbox_visib"])
        assert len(info["bbox_obj"]) == len(info["bbox_visib"]) == 4
        assert type(info["visib_fract"]) is float


def test_models_are_bop_plys_in_mm(built, bop):
    info = load(bop / "models" / "models_info.json")
    ids = load(bop / "simgen_ids.json")
    assert list(info) == list(ids["objects"]) == [str(i) for i in range(1, len(info) + 1)]
    scene = open_scene(built).scene
    assert sorted(i for o in ids["objects"].values() for i in o["instances"]) == sorted(
        i["id"] for i in scene["instances"])
    for obj_id, entry in info.items():
        data = (bop / "models" / f"obj_{int(obj_id):06d}.ply").read_bytes()
        header = data[:data.index(b"end_header\n")].decode().splitlines()
        assert header[:2] == ["ply", "format binary_little_endian 1.0"]
        props = [line.split()[1:] for line in header if line.startswith("property")]
        assert props == [["float", a] for a in ("x", "y", "z", "nx", "ny", "nz")] + [
            ["uchar", c] for c in ("red", "green", "blue")] + [["list", "uchar", "int",
                                                                "vertex_indices"]]
        ply = read_ply(data)
        pts = ply["pts"]
        assert np.allclose(np.linalg.norm(ply["normals"], axis=1), 1, atol=1e-3)
        assert ply["faces"].min() >= 0 and ply["faces"].max() < len(pts)
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        assert np.allclose((lo + hi) / 2, 0, atol=1e-3)  # BOP: origin at the box centre
        assert [entry[f"min_{a}"] for a in "xyz"] == pytest.approx(lo.tolist())
        assert [entry[f"size_{a}"] for a in "xyz"] == pytest.approx((hi - lo).tolist())
        brute = max(np.linalg.norm(pts[i] - pts, axis=1).max() for i in range(len(pts)))
        assert entry["diameter"] == pytest.approx(brute, rel=1e-9)
    # upright furniture (turned about z only): the model's height in mm is its world box's in m
    scene_by_id = {i["id"]: i for i in scene["instances"]}
    for obj_id, obj in ids["objects"].items():
        if obj["class"] in ("desk", "cabinet", "bookshelf"):
            box = np.array(scene_by_id[obj["instances"][0]]["aabb"])
            assert info[obj_id]["size_z"] == pytest.approx((box[1, 2] - box[0, 2]) * 1000, abs=0.5)


def test_models_project_into_their_amodal_masks(bop):
    checked, hits = 0, []
    dilate = np.ones((3, 3), np.uint8)
    for scene_dir, im, gt_id, gt, info, cam in annotations(bop):
        if info["px_count_all"] < 300:
            continue  # small silhouettes: vertices on their edges decide it
        k, r, t = matrices(gt, cam)
        p = model(bop, gt["obj_id"])["pts"] @ r.T + t
        front = p[:, 2] > 50
        uv = p[front] @ k.T
        u, v = (np.rint(uv[:, :2] / uv[:, 2:]).astype(int)).T
        inside = (u >= 0) & (u < WIDTH) & (v >= 0) & (v < HEIGHT)
        mask = read_mask(scene_dir / "mask" / f"{im:06d}_{gt_id:06d}.png")
        near = cv2.dilate(mask.astype(np.uint8), dilate) > 0  # a vertex on an edge: a pixel off
        # > 0.9, not ~1: thin parts (a monitor's 5 mm cable) cover no pixel centre at 160x120,
        # so their vertices land beside the mask; a wrong pose misses by far more
        assert near[v[inside], u[inside]].mean() > 0.9, (scene_dir, im, gt_id)
        hits.append(mask[v[inside], u[inside]])
        checked += 1
    assert checked > 10 and np.concatenate(hits).mean() > 0.8


def test_visible_depth_lies_on_the_posed_model(bop):
    import trimesh

    rng = np.random.default_rng(0)
    checked = 0
    for scene_dir, im, gt_id, gt, info, cam in annotations(bop):
        if info["px_count_visib"] < 100:
            continue
        k, r, t = matrices(gt, cam)
        visible = read_mask(scene_dir / "mask_visib" / f"{im:06d}_{gt_id:06d}.png")
        depth = cv2.imread(str(scene_dir / "depth" / f"{im:06d}.png"), cv2.IMREAD_UNCHANGED)
        depth_mm = depth.astype(np.float64) * cam["depth_scale"]
        vs, us = np.nonzero(visible & (depth > 0))
        pick = rng.choice(len(vs), size=min(40, len(vs)), replace=False)
        vs, us, z = vs[pick], us[pick], depth_mm[vs[pick], us[pick]]
        cam_pts = np.stack([(us - k[0, 2]) * z / k[0, 0], (vs - k[1, 2]) * z / k[1, 1], z], 1)
        model_pts = (cam_pts - t) @ r  # R^T (p - t)
        ply = model(bop, gt["obj_id"])
        tris = ply["pts"][ply["faces"]]
        pairs = np.repeat(model_pts, len(tris), axis=0)
        closest = trimesh.triangles.closest_point(np.tile(tris, (len(model_pts), 1, 1)), pairs)
        dist = np.linalg.norm(closest - pairs, axis=1).reshape(len(model_pts), len(tris)).min(1)
        assert np.percentile(dist, 95) < 1.0 and dist.max() < 3.0, (scene_dir, im, gt_id)
        checked += 1
    assert checked > 10


def test_gt_info_agrees_with_the_masks_and_depth(built, bop):
    ids = load(bop / "simgen_ids.json")
    obj_of = {i: int(k) for k, o in ids["objects"].items() for i in o["instances"]}
    fully_hidden = 0
    for scene_dir, im, gt_id, gt, info, _ in annotations(bop):
        scene = ids["scenes"][str(int(scene_dir.name))]
        inst_id = scene["gt_instances"][str(im)][gt_id]
        assert obj_of[inst_id] == gt["obj_id"]
        amodal = read_mask(scene_dir / "mask" / f"{im:06d}_{gt_id:06d}.png")
        visible = read_mask(scene_dir / "mask_visib" / f"{im:06d}_{gt_id:06d}.png")
        src = built / scene["sequence"]
        ids_png = cv2.imread(str(src / "instance" / f"{im:06d}.png"), cv2.IMREAD_UNCHANGED)
        depth = cv2.imread(str(scene_dir / "depth" / f"{im:06d}.png"), cv2.IMREAD_UNCHANGED)
        assert np.array_equal(visible, ids_png == inst_id)
        assert not np.any(visible & ~amodal)  # mask_visib is a subset of mask
        assert info["px_count_all"] == amodal.sum() and info["px_count_visib"] == visible.sum()
        assert info["px_count_valid"] == np.count_nonzero(amodal & (depth > 0))
        assert info["visib_fract"] == info["px_count_visib"] / info["px_count_all"]
        if info["px_count_visib"]:
            ys, xs = np.nonzero(visible)
            assert info["bbox_visib"] == [xs.min(), ys.min(), xs.max() - xs.min(),
                                          ys.max() - ys.min()]
            ys, xs = np.nonzero(amodal)
            assert info["bbox_obj"] == [xs.min(), ys.min(), xs.max() - xs.min(),
                                        ys.max() - ys.min()]
        else:
            fully_hidden += 1
            assert info["bbox_obj"] == info["bbox_visib"] == [-1, -1, -1, -1]
        frames = [json.loads(line) for line in (src / "frames.jsonl").read_text().splitlines()]
        assert frames[im]["amodal"][str(inst_id)] == info["px_count_all"]
        assert frames[im]["visib_fract"][str(inst_id)] == pytest.approx(info["visib_fract"],
                                                                        abs=1e-6)


def test_frames_are_the_builds_bytes(built, bop):
    ids = load(bop / "simgen_ids.json")
    for sid, scene in ids["scenes"].items():
        for sub in ("rgb", "depth"):
            src = sorted((built / scene["sequence"] / sub).iterdir())
            dst = sorted((bop / "train" / f"{int(sid):06d}" / sub).iterdir())
            assert [p.name for p in src] == [p.name for p in dst]
            assert all(a.read_bytes() == b.read_bytes() for a, b in zip(src, dst, strict=True))


def test_camera_poses_agree_with_groundtruth(built, bop):
    ids = load(bop / "simgen_ids.json")
    for sid, scene in ids["scenes"].items():
        cams = load(bop / "train" / f"{int(sid):06d}" / "scene_camera.json")
        rows = read_groundtruth(built / scene["sequence"] / "groundtruth.txt")
        for im, (_, pose) in enumerate(rows):
            r = np.array(cams[str(im)]["cam_R_w2c"]).reshape(3, 3)
            t = np.array(cams[str(im)]["cam_t_w2c"])
            assert np.allclose(r, pose[:3, :3].T, atol=1e-7)
            assert np.allclose(-r.T @ t, pose[:3, 3] * 1000, atol=1e-4)  # the camera centre, mm


def test_model_poses_reproduce_scene_json(built, bop):
    """A model vertex through cam_R_m2c, cam_t_m2c and back to the world (cam_R_w2c, cam_t_w2c)
    is the simgen object-frame vertex through scene.json's pose."""
    ids = load(bop / "simgen_ids.json")
    scene = {i["id"]: i for i in open_scene(built).scene["instances"]}
    for scene_dir, im, gt_id, gt, _, cam in list(annotations(bop))[:30]:
        inst_id = ids["scenes"][str(int(scene_dir.name))]["gt_instances"][str(im)][gt_id]
        obj = ids["objects"][str(gt["obj_id"])]
        _, r, t = matrices(gt, cam)
        assert np.allclose(r @ r.T, np.eye(3), atol=1e-9) and np.linalg.det(r) > 0
        pts = model(bop, gt["obj_id"])["pts"][:20]
        r_w2c, t_w2c = np.array(cam["cam_R_w2c"]).reshape(3, 3), np.array(cam["cam_t_w2c"])
        world_mm = (pts @ r.T + t - t_w2c) @ r_w2c
        pose = np.array(scene[inst_id]["pose"])
        obj_pts = pts / 1000 + np.array(obj["origin_in_object_frame_m"])
        assert np.allclose(world_mm, (obj_pts @ pose[:3, :3].T + pose[:3, 3]) * 1000, atol=1e-3)


def test_gt_info_and_box_of_small_masks():
    amodal = np.zeros((6, 8), bool)
    amodal[1:4, 2:7] = True
    visible = amodal.copy()
    visible[:, 5:] = False
    depth = np.ones((6, 8), bool)
    depth[1, 2] = False
    assert mask_box(amodal) == [2, 1, 4, 2]  # bop_toolkit's calc_2d_bbox: max - min
    info = gt_info(amodal, visible, depth)
    assert info == {"bbox_obj": [2, 1, 4, 2], "bbox_visib": [2, 1, 2, 2], "px_count_all": 15,
                    "px_count_valid": 14, "px_count_visib": 9, "visib_fract": 0.6}
    hidden = gt_info(amodal, np.zeros_like(visible), depth)
    assert hidden["bbox_obj"] == hidden["bbox_visib"] == [-1, -1, -1, -1]
    assert hidden["visib_fract"] == 0.0 and hidden["px_count_all"] == 15
    cube = np.array([[x, y, z] for x in (0, 1) for y in (0, 2) for z in (0, 3)], float)
    assert diameter(cube) == pytest.approx(np.sqrt(14))
    assert diameter(np.array([[0, 0, 0], [1, 0, 0], [3, 0, 0.0]])) == 3.0  # flat: no hull


def test_cli_refuses_existing_and_replaces_its_own(built, bop, tmp_path):
    cmd = [sys.executable, "-m", "simgen.cli", "export", "bop", str(built)]
    before = all_files(bop)
    result = subprocess.run([*cmd, "--out", str(bop)], capture_output=True, text=True, cwd=ROOT)
    assert result.returncode == 2 and "output exists" in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1
    assert all_files(bop) == before
    other = tmp_path / "other"
    other.mkdir()
    (other / "keep.txt").write_text("mine")
    result = subprocess.run([*cmd, "--out", str(other), "--overwrite"], capture_output=True,
                            text=True, cwd=ROOT)
    assert result.returncode == 2 and "only a BOP export simgen wrote" in result.stderr
    assert all_files(other) == {"keep.txt": b"mine"}
    again = tmp_path / "again"
    result = subprocess.run([*cmd, "--out", str(again), "--quiet"], capture_output=True,
                            text=True, cwd=ROOT)
    assert result.returncode == 0, result.stderr
    assert "BOP dataset" in result.stdout and "annotations" in result.stdout
    assert all_files(again) == before  # deterministic
    (again / "train" / "000000" / "extra.txt").write_text("old")
    result = subprocess.run([*cmd, "--out", str(again), "--overwrite", "--quiet"],
                            capture_output=True, text=True, cwd=ROOT)
    assert result.returncode == 0, result.stderr
    assert not (again / "train" / "000000" / "extra.txt").exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no staging left
    result = subprocess.run([*cmd, "--out", str(built / "seq_00" / "bop")], capture_output=True,
                            text=True, cwd=ROOT)
    assert result.returncode == 2 and "would overwrite the dataset" in result.stderr


def test_build_without_amodal_is_refused(tmp_path):
    plain = tiny_build(tmp_path / "plain", (), sequences=1, frames=2)
    with pytest.raises(UserError, match=r"no amodal masks.*--streams amodal"):
        export_bop(plain, tmp_path / "B", progress=False)
    assert not (tmp_path / "B").exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


def test_bop_toolkit_reads_it(bop):
    inout = pytest.importorskip("bop_toolkit_lib.inout")  # not installed here: the schema tests
    for obj_id in load(bop / "models" / "models_info.json"):
        path = bop / "models" / f"obj_{int(obj_id):06d}.ply"
        theirs, ours = inout.load_ply(str(path)), read_ply(path.read_bytes())
        for key in ("pts", "normals", "colors", "faces"):
            assert np.array_equal(theirs[key], ours[key])
    scene_dir = bop / "train" / "000000"
    cams = inout.load_scene_camera(str(scene_dir / "scene_camera.json"))
    gts = inout.load_scene_gt(str(scene_dir / "scene_gt.json"))
    infos = inout.load_json(str(scene_dir / "scene_gt_info.json"), keys_to_int=True)
    assert sorted(cams) == sorted(gts) == sorted(infos) == list(range(4))
    assert cams[0]["cam_K"].shape == (3, 3) and gts[0][0]["cam_t_m2c"].shape == (3, 1)
