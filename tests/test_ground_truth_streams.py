"""The optional ground-truth streams (semantic, amodal, boxes, flow) of one tiny build, each
checked against the geometry: back-projected depth, poses, the instance masks and projections."""

from pathlib import Path

import numpy as np
import pytest

from simgen.geometry import backproject_pixels
from simgen.io.dataset import open_scene
from simgen.render.frame_truth import box_corners, pixel_rays
from simgen.scene import STRUCTURE_CLASSES, class_ids

ASKED = ("semantic", "flow", "amodal", "boxes")


@pytest.fixture(scope="module")
def built(tmp_path_factory) -> Path:
    from simgen.config import BuildOptions, load_preset
    from simgen.pipeline.build import build

    out = tmp_path_factory.mktemp("truth") / "scene"
    options = BuildOptions(rooms=2, seed=3, sequences=1, frames=4, width=160, height=120,
                           workers=1)
    build(load_preset("default"), options, out, progress=False, log=lambda *a: None,
          second_process=False, streams=ASKED)
    return out


@pytest.fixture(scope="module")
def seq(built):
    return open_scene(built).sequence("seq_00")


def world_points(seq, i: int) -> np.ndarray:
    """(H, W, 3) world point of every pixel (from the exact depth)."""
    depth = seq.depth(i).astype(np.float64)
    h, w = depth.shape
    v, u = np.mgrid[0:h, 0:w]
    return backproject_pixels(v.ravel(), u.ravel(), depth.ravel(), seq.camera.k,
                              seq.poses[i]).reshape(h, w, 3)


def away_from_walls(points: np.ndarray, rooms, margin: float) -> np.ndarray:
    """(H, W) True where the point lies inside a room's rectangle shrunk by `margin`."""
    out = np.zeros(points.shape[:2], dtype=bool)
    for room in rooms:
        xs, ys = [q[0] for q in room["polygon"]], [q[1] for q in room["polygon"]]
        out |= ((points[..., 0] > min(xs) + margin) & (points[..., 0] < max(xs) - margin)
                & (points[..., 1] > min(ys) + margin) & (points[..., 1] < max(ys) - margin))
    return out


def test_class_table_in_scene_json(built):
    scene = open_scene(built).scene
    names = [c["name"] for c in scene["classes"]]
    assert names[:4] == list(STRUCTURE_CLASSES)
    assert [c["id"] for c in scene["classes"]] == list(range(1, len(names) + 1))
    assert names[4:] == sorted(names[4:])
    assert {i["class"] for i in scene["instances"]} <= set(names)


def test_semantic_ids_follow_instances_and_structure(built, seq):
    scene = open_scene(built).scene
    ids = class_ids(scene)
    cls_of = {i["id"]: ids[i["class"]] for i in scene["instances"]}
    rooms = {r["id"]: r for r in scene["rooms"]}
    seen = set()
    for i in range(len(seq)):
        semantic, instance, depth = seq.stream("semantic", i), seq.instance(i), seq.depth(i)
        for inst_id in np.unique(instance[instance > 0]):
            assert np.all(semantic[instance == inst_id] == cls_of[int(inst_id)])
        points = world_points(seq, i)
        z = points[..., 2]
        structure = (instance == 0) & (depth > 0)
        inner = away_from_walls(points, rooms.values(), scene["wall_thickness"] / 2 + 0.03)
        floor = structure & inner & (np.abs(z) < 0.01)
        assert floor.any() and np.all(semantic[floor] == ids["floor"])
        heights = {r["height"] for r in rooms.values()}
        ceiling = structure & inner & np.any([np.abs(z - hgt) < 0.01 for hgt in heights], axis=0)
        assert np.all(semantic[ceiling] == ids["ceiling"])
        middle = structure & (z > 0.05) & (z < 1.9)  # below any door's top: no lintel here
        assert np.all(semantic[middle] == ids["wall"])
        seen |= set(np.unique(semantic[structure]).tolist())
    assert {ids["floor"], ids["wall"]} <= seen


def test_door_class_is_the_wall_above_a_door(built, seq):
    scene = open_scene(built).scene
    ids = class_ids(scene)
    lintels = [w for w in scene["walls"] if w["min"][2] > 0]
    assert lintels
    for i in range(len(seq)):
        semantic = seq.stream("semantic", i)
        door = semantic == ids["door"]
        if not door.any():
            continue
        p = world_points(seq, i)[door]
        inside = np.zeros(len(p), dtype=bool)
        for w in lintels:
            lo, hi = np.array(w["min"]) - 0.01, np.array(w["max"]) + 0.01
            inside |= np.all((p >= lo) & (p <= hi), axis=1)
        assert inside.all()


def test_amodal_visibility_and_truncation(seq):
    fractions, inside, cut, hidden = [], [], [], 0
    h, w = seq.camera.height, seq.camera.width
    for i in range(len(seq)):
        record = seq.frames[i]
        masks = seq.stream("amodal", i)
        instance = seq.instance(i)
        assert len(masks) == len(record["amodal"])
        for k, key in enumerate(record["amodal"]):  # ascending ids, as the masks
            visible = instance == int(key)
            assert masks[k].sum() == record["amodal"][key] >= visible.sum()
            assert np.all(masks[k][visible])  # the visible pixels are part of the amodal mask
            fraction = record["visib_fract"][key]
            assert fraction == pytest.approx(visible.sum() / record["amodal"][key], abs=1e-6)
            if record["amodal"][key] > visible.sum():
                hidden += 1
                assert fraction < 1.0
            fractions.append(fraction)
            # a footprint cut by the image crosses its border; one clear of it is not cut
            touches_border = masks[k][[0, -1]].any() or masks[k][:, [0, -1]].any()
            (cut if touches_border else inside).append(record["truncation"][key])
        assert masks.shape[1:] == (h, w)
    assert hidden > 0  # an instance behind another: amodal > visible
    assert inside and all(t == 0.0 for t in inside)  # fully inside the image: 0
    assert max(cut) > 0.1  # at the border: > 0
    assert 1.0 in fractions  # an instance in front of nothing: visib_fract 1


def test_boxes_contain_the_visible_masks(seq):
    k = seq.camera.k
    checked = 0
    for i in range(len(seq)):
        boxes = seq.frames[i]["boxes"]
        instance = seq.instance(i)
        for key in seq.frames[i]["visible"]:
            assert key in boxes  # a visible instance is in the frustum
            corners = box_corners(boxes[key])
            if np.any(corners[:, 2] <= 0.05):
                continue
            uv = corners @ k.T
            uv = uv[:, :2] / uv[:, 2:]
            v, u = np.nonzero(instance == int(key))
            assert u.min() >= uv[:, 0].min() - 1 and u.max() <= uv[:, 0].max() + 1
            assert v.min() >= uv[:, 1].min() - 1 and v.max() <= uv[:, 1].max() + 1
            checked += 1
    assert checked > 5


def test_flow_warps_colour_onto_the_next_frame(built, seq):
    """Frame k's pixels moved by the flow land on frame k+1's same surface point: where the flow
    is valid and the target pixel's depth agrees (not occluded), frame k+1's colour there is
    frame k's, to 12 levels for 90% of the pixels. Frame k+1 is drawn again under frame k's
    lighting (the lights change from frame to frame; flat shading is view independent); the rest
    are edges, rounded to the nearest pixel."""
    from simgen.pipeline.build import make_renderer

    h, w = seq.camera.height, seq.camera.width
    last = seq.stream("flow", len(seq) - 1)
    assert not last[..., 2].any()  # the last frame has no next one
    renderer = make_renderer(open_scene(built).scene, seq.camera)
    try:
        for i in range(len(seq) - 1):
            again = renderer.render(seq.poses[i + 1], seq.frames[i]["lighting"])
            flow = seq.stream("flow", i)
            v, u = np.nonzero(flow[..., 2] > 0)
            u1 = np.rint(u + flow[v, u, 0]).astype(int)
            v1 = np.rint(v + flow[v, u, 1]).astype(int)
            inside = (u1 >= 0) & (u1 < w) & (v1 >= 0) & (v1 < h)
            v, u, v1, u1 = v[inside], u[inside], v1[inside], u1[inside]
            rays = pixel_rays(seq.camera.k, h, w)
            relative = np.linalg.inv(seq.poses[i + 1]) @ seq.poses[i]
            z_expected = (rays[v, u] * seq.depth(i)[v, u, None]) @ relative[2, :3] + relative[2, 3]
            seen = np.abs(again.depth[v1, u1] - z_expected) < 0.01 * z_expected
            assert seen.mean() > 0.5
            diff = np.abs(seq.rgb(i)[v[seen], u[seen]].astype(int)
                          - again.rgb[v1[seen], u1[seen]].astype(int)).max(axis=1)
            assert np.mean(diff <= 12) > 0.9
    finally:
        renderer.close()


def test_default_streams_untouched_by_surface_ids(tmp_path, built):
    """The instance masks of a build with the semantic stream are those of a build without it."""
    from simgen.config import BuildOptions, load_preset
    from simgen.pipeline.build import build

    out = tmp_path / "plain"
    options = BuildOptions(rooms=2, seed=3, sequences=1, frames=4, width=160, height=120,
                           workers=1)
    build(load_preset("default"), options, out, progress=False, log=lambda *a: None,
          second_process=False)
    for sub in ("instance", "rgb", "depth"):
        for f in sorted((out / "seq_00" / sub).glob("*.png")):
            assert f.read_bytes() == (built / "seq_00" / sub / f.name).read_bytes()
    assert not (built / "seq_00" / "boxes").exists()  # a record-only stream has no folder


def test_record_only_stream_has_no_files(seq):
    from simgen.errors import UserError

    with pytest.raises(UserError, match="no files"):
        seq.stream("boxes", 0)
