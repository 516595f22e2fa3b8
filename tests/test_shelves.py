"""Surfaces inside supports (shelf boards, a sofa's seat): the ledges the catalog declares, objects
placed on them and settled against the support's parts, the `surface` key of clutter rules, and
settling room by room."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
from scene_checks import interpenetrations, resting_errors

from simgen import catalog
from simgen.config import BuildOptions, FurnitureRule, load_preset
from simgen.errors import UserError
from simgen.options import load_options
from simgen.pipeline.clutter import DROP_HEIGHT, surface_height, surfaces_named, surfaces_of
from simgen.pipeline.generate import generate_scene
from simgen.pipeline.settle import settle
from simgen.scene import Instance


def _part_boxes(model: str, variation=catalog.Variation()):
    spec = catalog.get_model(model)
    parts = catalog.build_parts(spec, spec.materials[0].name, variation)
    return [(p.vertices.min(axis=0), p.vertices.max(axis=0)) for p in parts]


@pytest.mark.parametrize("model", ["bookshelf/tall", "bookshelf/low_wide"])
@pytest.mark.parametrize("scale", [(1.0, 1.0, 1.0), (1.1, 0.9, 1.2)])
def test_each_shelf_ledge_is_free_space_on_a_board_under_the_next(model, scale):
    """The box over a ledge (its rectangle, from z to z + headroom) touches the model's parts
    only at its faces: the board under it, the board over it, the books and sides beside it."""
    variation = catalog.Variation(scale=scale)
    ledges = catalog.instance_ledges(catalog.get_model(model), variation)
    assert [ledge.name for ledge in ledges] == [f"shelf_{k}" for k in range(len(ledges))]
    boxes = _part_boxes(model, variation)
    for ledge in ledges:
        x0, y0, x1, y1 = ledge.rect
        lo, hi = np.array([x0, y0, ledge.z]), np.array([x1, y1, ledge.z + ledge.headroom])
        overlaps = [np.minimum(hi, b_hi) - np.maximum(lo, b_lo) for b_lo, b_hi in boxes]
        assert max(o.min() for o in overlaps) < 1e-6, ledge.name
        assert x1 - x0 > 0.15 and y1 - y0 > 0.2
        under = [o for o in overlaps if abs(o[2]) < 1e-6 and o[0] > 0.1 and o[1] > 0.1]
        over = [b_lo for (b_lo, _), o in zip(boxes, overlaps, strict=True)
                if abs(b_lo[2] - hi[2]) < 1e-6 and o[0] > 0.1 and o[1] > 0.1]
        assert under, f"{ledge.name} stands on no board"
        assert over, f"no board {ledge.headroom} m above {ledge.name}"


def test_sofa_seat_ledge_lies_on_the_seat_cushions_in_front_of_the_back():
    (seat,) = catalog.instance_ledges(catalog.get_model("sofa/two_seat"), catalog.Variation())
    boxes = [(lo, hi) for lo, hi in _part_boxes("sofa/two_seat")]
    x0, y0, x1, y1 = seat.rect
    tops = [hi[2] for lo, hi in boxes if lo[0] < x0 + 0.2 < hi[0] and lo[1] < y1 - 0.05 < hi[1]]
    assert max(tops) == pytest.approx(seat.z, abs=1e-6)  # the seat cushion is the highest there
    lo, hi = np.array([x0, y0, seat.z]), np.array([x1, y1, seat.z + seat.headroom])
    assert max((np.minimum(hi, b_hi) - np.maximum(lo, b_lo)).min() for b_lo, b_hi in boxes) < 1e-6


def _support(model: str, room: int = 0, at=(0.0, 0.0), yaw: float = 0.0) -> Instance:
    spec = catalog.get_model(model)
    c, s = np.cos(yaw), np.sin(yaw)
    pose = np.array([[c, -s, 0, at[0]], [s, c, 0, at[1]], [0, 0, 1, 0], [0, 0, 0, 1.0]])
    variation = catalog.Variation().to_dict()
    inst = Instance(1, spec.cls, spec.name, spec.materials[0].name, variation, room, pose)
    v = catalog.build_mesh(spec, inst.material, catalog.Variation()).vertices
    v = v @ pose[:3, :3].T + pose[:3, 3]
    inst.aabb = (tuple(v.min(0)), tuple(v.max(0)))
    return inst


def _on(support: Instance, surface: str, model: str, new_id: int, x: float, y: float
        ) -> Instance:
    """`model` at (x, y) of the named surface (support frame), DROP_HEIGHT above it."""
    mesh = catalog.build_mesh(catalog.get_model(support.model), support.material,
                              catalog.Variation.from_dict(support.variation))
    pose = surfaces_of(support, mesh)[surface].world_pose(x, y, 0.0)
    spec = catalog.get_model(model)
    return Instance(new_id, spec.cls, spec.name, spec.materials[0].name,
                    catalog.Variation().to_dict(), support.room, pose, support=support.id,
                    surface=surface)


@pytest.mark.parametrize("shelf", ["shelf_0", "shelf_3"])
def test_a_mug_on_a_shelf_board_settles_on_it_not_pushed_out(shelf):
    shelfs = _support("bookshelf/tall", yaw=0.5)
    ledge = {ledge.name: ledge for ledge in catalog.instance_ledges(
        catalog.get_model(shelfs.model), catalog.Variation())}[shelf]
    x, y = (ledge.rect[0] + ledge.rect[2]) / 2, (ledge.rect[1] + ledge.rect[3]) / 2
    mug = _on(shelfs, shelf, "mug/straight", 2, x, y)
    start = mug.pose[:2, 3].copy()
    out, report = settle([shelfs, mug])
    assert report.settled and report.dropped == ()
    landed = out[1]
    assert abs(landed.aabb[0][2] - surface_height(shelfs, shelf)) < 0.01
    assert landed.aabb[0][2] < surface_height(shelfs, "top") - 0.3  # inside, not on the top
    assert np.hypot(*(landed.pose[:2, 3] - start)) < 0.01
    assert interpenetrations(out) == []


def test_a_cushion_on_a_sofa_seat_settles_on_the_seat():
    sofa = _support("sofa/three_seat")
    cushion = _on(sofa, "seat", "cushion/square", 2, 0.3, 0.1)
    out, report = settle([sofa, cushion])
    assert report.settled and report.dropped == ()
    assert abs(out[1].aabb[0][2] - surface_height(sofa, "seat")) < 0.01
    assert resting_errors(out) == [] and interpenetrations(out) == []


def test_rooms_settle_in_worlds_of_their_own():
    """An object's settled pose does not depend on what settles in another room."""
    a = _support("desk/straight", room=0)
    b = replace(_support("desk/straight", room=1, at=(5.0, 0.0)), id=3)
    mug_a = _on(a, "top", "mug/tapered", 2, 0.1, 0.05)
    mug_b = replace(_on(b, "top", "lamp/desk", 4, -0.2, 0.0), support=3)
    both, _ = settle([a, mug_a, b, mug_b])
    alone, _ = settle([a, mug_a])
    assert np.array_equal(both[1].pose, alone[1].pose)
    assert not np.array_equal(both[3].pose, mug_b.pose)  # room 1 was settled too


def test_surfaces_named_picks_a_kind_and_its_numbered_members():
    surfaces = {name: name for name in ("top", "shelf_0", "shelf_1", "shelfish", "seat")}
    assert surfaces_named(surfaces, "shelf") == ["shelf_0", "shelf_1"]
    assert surfaces_named(surfaces, "top") == ["top"]
    assert surfaces_named(surfaces, "seat") == ["seat"]


def test_too_tall_objects_are_not_put_on_a_shelf():
    """A fern fits under the next board; one 30% taller does not, wherever it would stand."""
    from simgen.pipeline.clutter import place_on_surface

    shelfs = _support("bookshelf/tall")
    mesh = catalog.build_mesh(catalog.get_model(shelfs.model), shelfs.material,
                              catalog.Variation())
    surface = surfaces_of(shelfs, mesh)["shelf_0"]
    vase = catalog.get_model("potted_plant/fern")
    short = catalog.build_mesh(vase, vase.materials[0].name, catalog.Variation())
    cx, cy = surface.region.centroid.x, surface.region.centroid.y
    assert place_on_surface(surface, short, [(cx, cy, 0.0)], []) is not None
    grown = catalog.build_mesh(vase, vase.materials[0].name, catalog.Variation(scale=(1, 1, 1.3)))
    assert grown.bounds[1, 2] + DROP_HEIGHT > surface.headroom
    assert place_on_surface(surface, grown, [(cx, cy, 0.0)], []) is None


# --- rules and scenes ---------------------------------------------------------------------------


def test_surface_rules_need_on_and_a_surface_the_class_offers():
    with pytest.raises(UserError, match=r"surface: 'shelf' is a surface of the `on` class"):
        load_options(FurnitureRule, {"cls": "book", "surface": "shelf"})
    with pytest.raises(UserError, match=r"surface: 'desk' models offer no 'shelf' surface "
                                        r"\(they offer: top\)"):
        load_options(FurnitureRule, {"cls": "book", "on": "desk", "surface": "shelf"})
    rule = load_options(FurnitureRule, {"cls": "book", "on": "bookshelf", "surface": "shelf"})
    assert rule.surface == "shelf"


@pytest.fixture(scope="module")
def living_room():
    """The default preset's living room alone (1 room), settled."""
    preset = load_preset("default")
    living = [p for p in preset.room_programs if p.type == "living_room"]
    return generate_scene(replace(preset, room_programs=tuple(living),
                                  first_rooms=("living_room",)),
                          BuildOptions(rooms=1, seed=2, frames=8))


def test_books_stand_on_shelf_boards_and_cushions_on_sofa_seats(living_room):
    by_id = {i.id: i for i in living_room.instances}
    on_shelves = [i for i in living_room.instances if (i.surface or "").startswith("shelf_")]
    cushions = [i for i in living_room.instances if i.cls == "cushion"]
    assert {i.cls for i in on_shelves} >= {"book"}
    assert cushions and all(i.surface == "seat" and by_id[i.support].cls == "sofa"
                            for i in cushions)
    for inst in on_shelves:
        support = by_id[inst.support]
        ledge = {ledge.name: ledge for ledge in catalog.instance_ledges(
            catalog.get_model(support.model),
            catalog.Variation.from_dict(support.variation))}[inst.surface]
        corners = np.array([[x, y, z, 1.0] for x in (inst.aabb[0][0], inst.aabb[1][0])
                            for y in (inst.aabb[0][1], inst.aabb[1][1])
                            for z in (inst.aabb[0][2], inst.aabb[1][2])])
        local = (corners @ np.linalg.inv(support.pose).T)[:, :3]
        assert local[:, 2].max() - support.pose[2, 3] < ledge.z + ledge.headroom, inst.model
    assert resting_errors(living_room.instances) == []
    assert interpenetrations(living_room.instances) == []


def test_scene_json_records_the_surface_and_reads_old_files(living_room):
    inst = next(i for i in living_room.instances if i.surface == "seat")
    d = json.loads(json.dumps(inst.to_dict()))
    assert d["surface"] == "seat" and Instance.from_dict(d).surface == "seat"
    del d["surface"]  # a scene.json written before surfaces had names
    assert Instance.from_dict(d).surface == "top"
    floor = next(i for i in living_room.instances if i.support is None).to_dict()
    assert floor["surface"] is None and Instance.from_dict(floor).surface is None
