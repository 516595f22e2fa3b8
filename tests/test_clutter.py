"""Clutter: support surfaces from meshes, placement invariants after settling (resting on the
support, inside the room, no interpenetration, wall items flush and clear of doors), the
arrangements next to anchors, the centre of mass used by physics, counts and the share of frames
that show >= 3 objects on the default scene, and determinism with clutter."""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
import trimesh
from scene_checks import interpenetrations, resting_errors
from shapely.geometry import Point, box

from simgen import catalog
from simgen.config import BuildOptions, load_preset
from simgen.pipeline.build import build
from simgen.pipeline.clutter import boxes_clear, surface_height, surfaces_of, top_polygon
from simgen.pipeline.furnish import door_keepouts
from simgen.pipeline.generate import generate_scene
from simgen.pipeline.settle import centre_of_mass, settle
from simgen.scene import Instance


def _box_mesh(lo, hi) -> trimesh.Trimesh:
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    mesh = trimesh.creation.box(extents=hi - lo)
    mesh.apply_translation((hi + lo) / 2)
    return mesh


# --- surfaces ---------------------------------------------------------------------------------


def test_top_polygon_of_a_slab_is_its_top_less_the_margin():
    slab = _box_mesh((-0.5, -0.25, 0.0), (0.5, 0.25, 0.7))
    region = top_polygon(slab, 0.7, margin=0.02)
    assert region.area == pytest.approx(0.96 * 0.46, abs=1e-9)
    assert region.bounds == pytest.approx((-0.48, -0.23, 0.48, 0.23), abs=1e-9)


def test_top_polygon_leaves_out_what_stands_on_the_top_and_lower_faces():
    slab = _box_mesh((-0.5, -0.25, 0.0), (0.5, 0.25, 0.7))
    mug = _box_mesh((0.2, -0.05, 0.7), (0.3, 0.05, 0.8))  # an accessory, 10 cm tall
    step = _box_mesh((-0.5, 0.25, 0.0), (0.5, 0.35, 0.5))  # a lower face, not part of the top
    region = top_polygon(trimesh.util.concatenate([slab, mug, step]), 0.7, margin=0.02)
    assert not region.intersects(Point(0.25, 0.0).buffer(0.06))  # the accessory and its margin
    assert region.contains(Point(-0.3, 0.0))
    assert region.bounds[3] == pytest.approx(0.23, abs=1e-9)  # the lower step adds nothing


def test_every_support_model_has_a_top_at_its_support_height():
    for spec in catalog.all_models():
        if spec.support_height is None:
            continue
        mesh = catalog.build_mesh(spec, spec.materials[0].name, catalog.Variation())
        inst = Instance(1, spec.cls, spec.name, spec.materials[0].name,
                        catalog.Variation().to_dict(), 0, np.eye(4))
        top = surfaces_of(inst, mesh)["top"]
        assert top.z == pytest.approx(spec.support_height)
        w, d, _ = spec.size
        assert 0.3 * (w - 0.04) * (d - 0.04) < top.region.area <= (w - 0.04) * (d - 0.04) + 1e-9


def test_objects_standing_on_others_carry_nothing():
    spec = catalog.get_model("storage_box/lidded")  # a support, but it stands on a shelf itself
    mesh = catalog.build_mesh(spec, spec.materials[0].name, catalog.Variation())
    inst = Instance(2, spec.cls, spec.name, spec.materials[0].name,
                    catalog.Variation().to_dict(), 0, np.eye(4), support=1)
    assert surfaces_of(inst, mesh) == {}


def test_boxes_clear_needs_the_gap_along_one_axis():
    a = ((0.0, 0.0, 0.0), (1.0, 1.0, 1.0))
    assert boxes_clear(a, [((1.02, 0.0, 0.0), (2.0, 1.0, 1.0))], gap=0.01)
    assert not boxes_clear(a, [((1.005, 0.0, 0.0), (2.0, 1.0, 1.0))], gap=0.01)
    assert boxes_clear(a, [((0.5, 0.5, 1.02), (2.0, 2.0, 2.0))], gap=0.01)  # above it


def test_boxes_clear_takes_an_array_and_agrees_with_box_by_box():
    rng = np.random.default_rng(3)
    lo = rng.uniform(0, 2, (200, 3))
    others = [(tuple(a), tuple(a + s)) for a, s in zip(lo, rng.uniform(0.05, 0.5, (200, 3)),
                                                        strict=True)]
    box_a = ((0.9, 0.9, 0.9), (1.2, 1.3, 1.1))

    def clear_of(o):
        overlap = np.minimum(box_a[1], o[1]) - np.maximum(box_a[0], o[0])
        return not np.all(overlap > -0.01)

    for k in range(0, 200, 7):
        subset = others[k:k + 7]
        expected = all(clear_of(o) for o in subset)
        assert boxes_clear(box_a, subset, gap=0.01) == expected
        assert boxes_clear(box_a, np.array(subset), gap=0.01) == expected
    assert boxes_clear(box_a, [], gap=0.01)
    assert boxes_clear(box_a, np.zeros((0, 2, 3)), gap=0.01)


def test_collides_agrees_with_the_shapely_test_of_every_pair():
    from shapely.affinity import rotate
    from shapely.geometry import box as rect

    from simgen.pipeline.clutter import Placed, collides

    rng = np.random.default_rng(5)
    placed = []
    for k in range(60):
        x, y = rng.uniform(0, 4, 2)
        fp = rotate(rect(x, y, x + rng.uniform(0.1, 0.6), y + rng.uniform(0.1, 0.6)),
                    rng.uniform(0, 90))
        z0 = rng.uniform(0, 1)
        inst = Instance(k + 1, "box", "m", "x", {}, 0, np.eye(4))
        placed.append(Placed(inst, fp, z0, z0 + rng.uniform(0.05, 0.5), np.zeros((2, 3))))
    hits = 0
    for _ in range(200):
        x, y = rng.uniform(0, 4, 2)
        fp = rotate(rect(x, y, x + 0.3, y + 0.2), rng.uniform(0, 90))
        z0 = rng.uniform(0, 1)
        expected = any(z0 < p.z1 - 1e-4 and p.z0 < z0 + 0.3 - 1e-4
                       and fp.intersection(p.footprint).area > 1e-4 for p in placed)
        assert collides(fp, z0, z0 + 0.3, placed) == expected
        hits += expected
    assert 20 < hits < 180  # both outcomes are exercised


def test_local_footprint_is_the_turned_box_to_the_bit():
    from shapely.affinity import affine_transform
    from shapely.geometry import box as rect

    from simgen.pipeline.clutter import local_footprint

    mesh = trimesh.creation.box(extents=(0.3, 0.2, 0.1))
    (x0, y0, _), (x1, y1, _) = mesh.bounds
    for x, y, yaw in ((0.1, -0.2, 0.0), (0.37, 0.11, 1.234), (-0.5, 0.25, -2.9)):
        c, s = np.cos(yaw), np.sin(yaw)
        expected = affine_transform(rect(x0, y0, x1, y1), [c, -s, s, c, x, y])
        np.testing.assert_array_equal(np.asarray(local_footprint(mesh, x, y, yaw).exterior.coords),
                                      np.asarray(expected.exterior.coords))


# --- physics ------------------------------------------------------------------------------------


def test_centre_of_mass_is_over_the_base_not_the_vertex_mean():
    body = _box_mesh((-0.04, -0.04, 0.0), (0.04, 0.04, 0.1))
    handle = trimesh.creation.icosphere(subdivisions=3, radius=0.02)  # many vertices off the base
    handle.apply_translation((0.07, 0.0, 0.06))
    mesh = trimesh.util.concatenate([body, handle])
    com = centre_of_mass(mesh)
    assert com[:2] == pytest.approx((0.0, 0.0), abs=1e-9)  # the base is the body's square
    assert com[2] == pytest.approx(mesh.convex_hull.center_mass[2])
    assert mesh.vertices.mean(axis=0)[0] > 0.04  # what the vertex mean would have said


def _desk_and(model: str, x: float, yaw: float = 0.0) -> list[Instance]:
    desk = catalog.get_model("desk/straight")
    d_mesh = catalog.build_mesh(desk, desk.materials[0].name, catalog.Variation())
    out = [Instance(1, "desk", desk.name, desk.materials[0].name, catalog.Variation().to_dict(),
                    0, np.eye(4), (tuple(d_mesh.bounds[0]), tuple(d_mesh.bounds[1])))]
    spec = catalog.get_model(model)
    c, s = np.cos(yaw), np.sin(yaw)
    pose = np.array([[c, -s, 0, x], [s, c, 0, 0.0], [0, 0, 1, desk.support_height + 0.03],
                     [0, 0, 0, 1.0]])
    out.append(Instance(2, spec.cls, spec.name, spec.materials[0].name,
                        catalog.Variation().to_dict(), 0, pose, support=1))
    return out


@pytest.mark.parametrize("model", ["mug/tapered", "mug/straight", "lamp/desk", "bottle/flask",
                                   "laptop/open", "book_stack/five"])
def test_dropped_objects_land_upright_on_the_top(model):
    out, report = settle(_desk_and(model, 0.2, yaw=0.7))
    assert report.settled and report.dropped == ()
    inst = out[1]
    tilt = np.degrees(np.arccos(np.clip(inst.pose[2, 2], -1.0, 1.0)))
    assert tilt < 1.0, tilt
    assert abs(inst.aabb[0][2] - surface_height(out[0], "top")) < 0.01
    assert np.hypot(*(inst.pose[:2, 3] - (0.2, 0.0))) < 0.01  # dropped straight down


def test_an_object_over_the_edge_falls_and_is_dropped():
    out, report = settle(_desk_and("mug/straight", 0.78))  # its centre beyond the 0.7 m half
    assert report.dropped == (2,)
    assert [i.id for i in out] == [1]


# --- placement in scenes ----------------------------------------------------------------------


@pytest.fixture(scope="module")
def office():
    """One cluttered office (the default preset's first room), settled."""
    return generate_scene(load_preset("default"), BuildOptions(rooms=1, seed=4, frames=8))


def test_office_has_clutter_of_many_classes(office):
    classes = Counter(i.cls for i in office.instances)
    for cls in ("keyboard", "mouse", "mug", "picture_frame", "book"):
        assert classes[cls] >= 1, classes
    assert len(office.instances) >= 40


def test_supported_objects_rest_on_their_support_inside_its_top(office):
    by_id = {i.id: i for i in office.instances}
    supported = [i for i in office.instances if i.support is not None]
    assert len(supported) >= 20
    assert resting_errors(office.instances) == []
    for inst in supported:
        support = by_id[inst.support]
        local = np.linalg.inv(support.pose) @ inst.pose
        spec = catalog.get_model(support.model)
        w, d, _ = catalog.instance_size(spec, catalog.Variation.from_dict(support.variation))
        assert abs(local[0, 3]) < w / 2 and abs(local[1, 3]) < d / 2, inst.model


def test_every_instance_is_inside_its_room(office):
    half = office.plan.wall_thickness / 2
    for inst in office.instances:
        r = office.plan.rooms[inst.room].rect.inset(half - 1e-6)
        (x0, y0, _), (x1, y1, z1) = inst.aabb
        assert r.x0 <= x0 and x1 <= r.x1 and r.y0 <= y0 and y1 <= r.y1, inst.model
        assert z1 < office.plan.rooms[inst.room].height


def test_no_two_instances_interpenetrate(office):
    assert interpenetrations(office.instances) == []


def test_wall_items_hang_flush_at_their_height_clear_of_doors(office):
    room = office.plan.rooms[0]
    walls = room.rect.inset(office.plan.wall_thickness / 2)
    doors = door_keepouts(room, list(office.plan.doors))
    hung = [i for i in office.instances
            if catalog.get_model(i.model).placement == "wall_mounted"]
    assert hung
    for inst in hung:
        spec = catalog.get_model(inst.model)
        (x0, y0, z0), (x1, y1, _) = inst.aabb
        to_wall = min(x0 - walls.x0, walls.x1 - x1, y0 - walls.y0, walls.y1 - y1)
        assert 0.0 <= to_wall < 0.003, (inst.model, to_wall)  # back flush with a wall face
        assert abs(z0 - spec.mount_height) <= 0.05 + 1e-9
        back = inst.pose[:3, :3] @ np.array([0.0, -1.0, 0.0])  # the back faces the wall
        assert abs(np.abs(back[:2]).max() - 1.0) < 1e-9
        assert all(box(x0, y0, x1, y1).intersection(z).area < 1e-6 for z in doors)


def _local(anchor: Instance, inst: Instance) -> np.ndarray:
    return (np.linalg.inv(anchor.pose) @ inst.pose)[:3, 3]


def test_keyboard_in_front_of_each_monitor_and_mouse_to_its_right(office):
    monitors = [i for i in office.instances if i.cls == "monitor"]
    keyboards = [i for i in office.instances if i.cls == "keyboard"]
    mice = [i for i in office.instances if i.cls == "mouse"]
    assert monitors and len(keyboards) == len(monitors) and mice
    for kb in keyboards:
        mon = min(monitors, key=lambda m: np.hypot(*(m.pose[:2, 3] - kb.pose[:2, 3])))
        assert kb.support == mon.support
        x, y, _ = _local(mon, kb)
        assert y > 0.15 and abs(x) < 0.1, (x, y)  # in front (+y), centred on the monitor
    for mouse in mice:
        kb = min(keyboards, key=lambda k: np.hypot(*(k.pose[:2, 3] - mouse.pose[:2, 3])))
        x, y, _ = _local(kb, mouse)
        assert -0.45 < x < -0.2 and abs(y) < 0.06, (x, y)  # the user's right: -x


def test_mugs_stand_near_the_seat_they_belong_to(office):
    seats = [i for i in office.instances if i.cls == "office_chair"]
    mugs = [i for i in office.instances if i.cls == "mug"]
    assert len(mugs) >= len(seats) > 0
    for seat in seats:  # every seat has a mug within reach on its desk
        near = min(np.hypot(*(m.pose[:2, 3] - seat.pose[:2, 3])) for m in mugs)
        assert near < 0.9, near


def test_clutter_density_zero_leaves_the_furniture_alone():
    from dataclasses import replace

    preset = load_preset("default")
    bare = replace(preset, room_programs=tuple(replace(rp, clutter_density=0.0)
                                               for rp in preset.room_programs))
    opts = BuildOptions(rooms=1, seed=4, frames=8)
    dense = Counter(i.cls for i in generate_scene(preset, opts).instances)
    sparse = Counter(i.cls for i in generate_scene(bare, opts).instances)
    room_level = {"picture_frame", "wall_clock", "book", "backpack", "printer"}
    assert all(sparse[c] == 0 for c in room_level), sparse
    assert sparse["keyboard"] == dense["keyboard"] > 0  # per-monitor rules keep their count
    assert sum(sparse.values()) < sum(dense.values())


# --- frames and determinism ---------------------------------------------------------------------


def share_of_frames_with(folder: Path, objects: int, pixels: int) -> float:
    frames = shown = 0
    for seq in sorted(folder.glob("seq_*")):
        for line in (seq / "frames.jsonl").read_text().splitlines():
            visible = json.loads(line)["visible"]
            frames += 1
            shown += sum(1 for n in visible.values() if n >= pixels) >= objects
    return shown / frames


def test_small_build_is_byte_identical_and_frames_show_three_objects(tmp_path):
    """400 px at 640x480 is 25 px at 160x120 (the same solid angle)."""
    opts = BuildOptions(rooms=1, seed=2, sequences=1, frames=12, width=160, height=120,
                        workers=1)
    outs = []
    for k in range(2):
        outs.append(tmp_path / f"b{k}")
        build(load_preset("default"), opts, outs[-1], progress=False, log=lambda s: None)
    a, b = outs
    assert (a / "scene.json").read_bytes() == (b / "scene.json").read_bytes()
    for sub in ("rgb", "depth", "instance"):
        for f in sorted((a / "seq_00" / sub).glob("*.png")):
            assert f.read_bytes() == (b / "seq_00" / sub / f.name).read_bytes()
    assert share_of_frames_with(a, 3, 25) >= 0.9


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_default_scene_counts_and_frames(seed, tmp_path):
    """The issue's targets on `simgen build --rooms 4` (the default build: both sequences, whole
    camera paths, 640x480): >= 150 instances, >= 20 classes, >= 6 classes with >= 4 instances of
    one model; >= 90% of frames show >= 3 instances of >= 400 px. Minutes per seed."""
    out = tmp_path / "scene"
    build(load_preset("default"), BuildOptions(rooms=4, seed=seed, workers=2), out,
          progress=False, log=lambda s: None)
    insts = json.loads((out / "scene.json").read_text())["instances"]
    per_model = Counter((i["class"], i["model"]) for i in insts)
    assert len(insts) >= 150
    assert len({i["class"] for i in insts}) >= 20
    assert len({c for (c, _), n in per_model.items() if n >= 4}) >= 6
    assert share_of_frames_with(out, 3, 400) >= 0.9


@pytest.mark.parametrize("preset, classes, mean", [("synth", (9, 9), 5.0), ("lab", (19, 99), 10.0)])
def test_presets_after_the_papers_table_1(preset, classes, mean):
    """synth: DATOR-synth's 9 classes, >= 5 instances per class; lab: DATOR-lab's >= 19 classes,
    >= 10 instances per class (scene generation only: no frames)."""
    insts = generate_scene(load_preset(preset), BuildOptions(rooms=load_preset(preset).rooms,
                                                             seed=0, frames=8)).instances
    n_classes = len({i.cls for i in insts})
    assert classes[0] <= n_classes <= classes[1]
    assert len(insts) / n_classes >= mean
