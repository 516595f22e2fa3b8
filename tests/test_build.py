"""End-to-end checks of `simgen build` on small scenes: geometry against poses, masks, TUM files,
scene invariants, determinism, atomic output and --resume."""

import json
from collections import Counter
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from scene_checks import interpenetrations, resting_errors

from simgen.config import BuildOptions, load_preset
from simgen.geometry import backproject
from simgen.io.dataset import open_scene
from simgen.io.scene_files import Z_UP_TO_Y_UP
from simgen.pipeline import build as build_mod
from simgen.pipeline.build import build
from simgen.pipeline.generate import generate_scene
from simgen.pipeline.layout import is_connected

SMALL = BuildOptions(rooms=2, seed=3, sequences=2, frames=16, width=160, height=120, workers=1)


@pytest.fixture(scope="module")
def small_scene(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("build") / "scene"
    build(load_preset("default"), SMALL, out, progress=False, log=lambda s: None)
    return out


def test_output_layout(small_scene):
    for name in ("scene.json", "scene.glb", "preview.png"):
        assert (small_scene / name).is_file()
    for seq in ("seq_00", "seq_01"):
        for name in ("rgb.txt", "depth.txt", "groundtruth.txt", "camera.json", "frames.jsonl"):
            assert (small_scene / seq / name).is_file()
        assert len(list((small_scene / seq / "rgb").glob("*.png"))) == SMALL.frames
    assert not (small_scene.parent / ".scene.partial").exists()


def test_masked_depth_backprojects_into_instance_boxes(small_scene):
    ds = open_scene(small_scene)
    boxes = {i["id"]: (np.array(i["aabb"][0]), np.array(i["aabb"][1]))
             for i in ds.scene["instances"]}
    checked = 0
    for name in ds.sequence_names:
        seq = ds.sequence(name)
        for i in range(0, len(seq), 3):
            depth, ids = seq.depth(i), seq.instance(i)
            for inst_id in np.unique(ids[ids > 0]):
                pts = backproject(depth, ids == inst_id, seq.camera.k, seq.poses[i])
                lo, hi = boxes[int(inst_id)]
                inside = np.all((pts >= lo - 0.01) & (pts <= hi + 0.01), axis=1)
                assert inside.mean() >= 0.99, (name, i, inst_id, inside.mean())
                checked += 1
    assert checked > 10


def test_masks_name_real_instances_and_match_visibility(small_scene):
    ds = open_scene(small_scene)
    known = set(ds.instances())
    seq = ds.sequence("seq_00")
    for i, rec in enumerate(seq.frames):
        ids = seq.instance(i)
        present = set(np.unique(ids).tolist()) - {0}
        assert present <= known
        visible = {int(k): v for k, v in rec["visible"].items()}
        assert set(visible) == present
        for k, count in visible.items():
            assert count == int((ids == k).sum()) > 0


def test_tum_files_parse_with_a_plain_reader(small_scene):
    for seq in ("seq_00", "seq_01"):
        folder = small_scene / seq
        for name in ("rgb.txt", "depth.txt", "groundtruth.txt"):
            rows = [ln.split() for ln in (folder / name).read_text().splitlines()
                    if ln and not ln.startswith("#")]
            stamps = [float(r[0]) for r in rows]
            assert len(rows) == SMALL.frames and np.all(np.diff(stamps) > 0)
            if name == "groundtruth.txt":
                q = np.array([[float(v) for v in r[4:8]] for r in rows])
                np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-6)
            else:
                assert all((folder / r[1]).is_file() for r in rows)
        cam = json.loads((folder / "camera.json").read_text())
        assert {"fx", "fy", "cx", "cy", "width", "height", "depth_scale"} <= set(cam)
        assert (cam["width"], cam["height"], cam["depth_scale"]) == (160, 120, 5000.0)


def test_frames_record_lighting_and_sequences_differ(small_scene):
    ds = open_scene(small_scene)
    profiles = [s["profile"]["name"] for s in ds.scene["sequences"]]
    assert profiles[0] != profiles[1]
    seq0, seq1 = ds.sequence("seq_00"), ds.sequence("seq_01")
    assert seq0.frames[0]["lighting"]["profile"] == profiles[0]
    levels = [sum(f["lighting"]["lights"].values()) for f in seq0.frames]
    assert np.ptp(levels) > 0  # per-frame variation
    assert not np.allclose(seq0.poses[:, :3, 3], seq1.poses[:, :3, 3])


@pytest.fixture(scope="module")
def default_scene():
    return generate_scene(load_preset("default"), BuildOptions(rooms=4, seed=0))  # whole tours


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_default_scene_has_repeated_furniture(seed):
    insts = generate_scene(load_preset("default"),
                           BuildOptions(rooms=4, seed=seed, frames=10)).instances
    assert len({i.cls for i in insts}) >= 8
    per_model = Counter((i.cls, i.model) for i in insts)
    big_classes = {cls for (cls, _), n in per_model.items() if n >= 4}
    assert len(big_classes) >= 3, per_model


def test_default_scene_is_connected_and_visited(default_scene):
    assert is_connected(default_scene.plan)
    for seq, poses in zip(default_scene.sequences, default_scene.poses, strict=False):
        assert sorted(seq["rooms_visited"]) == [r.id for r in default_scene.plan.rooms]
        rooms_seen = {default_scene.plan.room_of_point(*p[:2, 3]) for p in poses}
        assert rooms_seen >= {r.id for r in default_scene.plan.rooms}


def _rect_distance(xy, lo, hi):
    d = np.maximum(np.maximum(lo - xy, xy - hi), 0.0)
    return float(np.hypot(*d))


def test_trajectories_keep_the_safety_margin(default_scene):
    margin = load_preset("default").trajectory.safety_margin
    obstacles = [(np.array(i.aabb[0][:2]), np.array(i.aabb[1][:2]))
                 for i in default_scene.instances if i.support is None]
    obstacles += [(np.array(w.lo[:2]), np.array(w.hi[:2])) for w in default_scene.plan.walls
                  if w.lo[2] < 2.0]
    for poses in default_scene.poses:
        for p in poses:
            xy = p[:2, 3]
            nearest = min(_rect_distance(xy, lo, hi) for lo, hi in obstacles)
            assert nearest >= margin - 0.01


def test_no_two_instances_interpenetrate(default_scene):
    assert interpenetrations(default_scene.instances) == []


def test_settled_objects_rest_on_their_support(default_scene):
    assert any(i.support is not None for i in default_scene.instances), "monitors on desks"
    assert default_scene.settle_report["settled"]
    assert resting_errors(default_scene.instances) == []


def test_same_seed_same_bytes_other_seed_differs(tmp_path):
    """Also across --workers: the second build renders its two sequences in two processes."""
    opts = BuildOptions(rooms=2, seed=5, sequences=2, frames=4, width=96, height=72, workers=1)
    outs = []
    for k, (seed, workers) in enumerate(((5, 1), (5, 2), (6, 1))):
        out = tmp_path / f"b{k}"
        build(load_preset("default"), replace(opts, seed=seed, workers=workers), out,
              progress=False, log=lambda s: None)
        outs.append(out)
    a, b, c = outs
    assert (a / "scene.json").read_bytes() == (b / "scene.json").read_bytes()
    for seq in ("seq_00", "seq_01"):
        for sub in ("rgb", "depth", "instance"):
            for f in sorted((a / seq / sub).glob("*.png")):
                assert f.read_bytes() == (b / seq / sub / f.name).read_bytes()
    assert (a / "scene.json").read_bytes() != (c / "scene.json").read_bytes()


def test_interrupted_build_leaves_nothing_complete_and_resume_finishes(tmp_path, monkeypatch):
    opts = BuildOptions(rooms=2, seed=1, sequences=1, frames=6, width=96, height=72, workers=1)
    out = tmp_path / "scene"
    real_write = build_mod.SequenceWriter.write_frame

    def crash_at_frame_3(self, index, *a, **k):
        if index == 3:
            raise KeyboardInterrupt
        return real_write(self, index, *a, **k)

    monkeypatch.setattr(build_mod.SequenceWriter, "write_frame", crash_at_frame_3)
    with pytest.raises(KeyboardInterrupt):
        build(load_preset("default"), opts, out, progress=False, log=lambda s: None)
    assert not out.exists()
    assert (tmp_path / ".scene.partial" / "seq_00" / "rgb" / "000002.png").is_file()
    monkeypatch.setattr(build_mod.SequenceWriter, "write_frame", real_write)
    summary = build(load_preset("default"), opts, out, resume=True, progress=False,
                    log=lambda s: None)
    assert summary["frames_rendered"] == 3
    ref = tmp_path / "ref"
    build(load_preset("default"), opts, ref, progress=False, log=lambda s: None)
    for f in sorted((ref / "seq_00" / "rgb").glob("*.png")):
        assert f.read_bytes() == (out / "seq_00" / "rgb" / f.name).read_bytes()
    assert (ref / "seq_00/groundtruth.txt").read_text() == (out / "seq_00/groundtruth.txt").read_text()


def test_glb_is_y_up_and_converts_back_to_the_scene_boxes(small_scene):
    """glTF is +Y-up: trimesh reads scene.glb with the building upright (height along +y), and
    undoing the root rotation gives every instance node back its scene.json box."""
    import trimesh

    glb = trimesh.load(small_scene / "scene.glb", force="scene")
    scene = json.loads((small_scene / "scene.json").read_text())
    lo, hi = glb.bounds
    assert lo[1] > -0.2 and 2.0 < hi[1] < 4.0  # floor at y = 0, ceiling a few metres up
    y_up_to_z_up = np.linalg.inv(Z_UP_TO_Y_UP)
    names = set(glb.graph.nodes_geometry)
    assert {f"room_{r['id']}" for r in scene["rooms"]} <= names
    for inst in scene["instances"]:
        node = f"instance_{inst['id']}_{inst['class']}"
        transform, geometry = glb.graph[node]
        mesh = glb.geometry[geometry].copy()
        mesh.apply_transform(y_up_to_z_up @ transform)
        np.testing.assert_allclose(mesh.bounds, np.array(inst["aabb"]), atol=1e-4, err_msg=node)
