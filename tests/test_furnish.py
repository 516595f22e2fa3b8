"""Furnishing rules and the arrangement registry: the one list that validation, help texts and
furnish read; pose generators against hand-computed slots and walls; counts and density."""

from __future__ import annotations

import numpy as np
import pytest

from simgen.config import FurnitureRule, Preset, RoomProgram, load_preset
from simgen.errors import UserError
from simgen.options import field_help, load_options
from simgen.pipeline import arrangements as arr
from simgen.pipeline.furnish import RoomFurnisher
from simgen.scene import FloorPlan, Rect, Room

OFFICE = {"type": "office", "size": [[6.0, 6.0], [5.0, 5.0]]}


def _preset(furniture: list[dict], clutter: list[dict] | None = None) -> Preset:
    program = {**OFFICE, "furniture": furniture, "clutter": clutter or []}
    return load_options(Preset, {"name": "t", "room_programs": [program]}, where="preset 't'")


def test_every_registered_arrangement_validates_and_is_in_the_help():
    names = arr.arrangement_names()
    assert {"auto", "rows", "wall", "centre", "free", "scatter", "back", "front", "front_of",
            "right_of", "near_seat", "wall_mounted"} <= set(names)
    help_text = field_help(FurnitureRule)["arrangement"]
    for name in names:
        assert f"{name}:" in help_text
    for name in names:
        kind = arr.get_arrangement(name).kind
        rule = {"cls": "mug", "arrangement": name, "per": "desk",
                **({"on": "desk"} if kind in ("surface", "any") else {})}
        _preset([{"cls": "desk"}, rule])  # accepted


def test_unknown_arrangement_lists_the_registry():
    with pytest.raises(UserError) as err:
        _preset([{"cls": "desk", "arrangement": "circle"}])
    message = str(err.value)
    assert "furniture[0].arrangement: unknown arrangement 'circle'" in message
    assert all(name in message for name in arr.arrangement_names())


def test_registering_a_name_twice_fails_and_unknown_names_are_listed():
    with pytest.raises(ValueError, match="registered twice"):
        arr.register_arrangement(arr.Arrangement("rows", "floor", "again", arr.row_poses))
    with pytest.raises(ValueError, match="known: auto, rows"):
        arr.get_arrangement("spiral")


@pytest.mark.parametrize("rule, message", [
    ({"cls": "keyboard", "arrangement": "front_of"},
     "clutter[0].arrangement: 'front_of' places next to each instance of a class: give it as `per`"),
    ({"cls": "mug", "arrangement": "scatter"},
     "clutter[0].arrangement: 'scatter' places on a support: give its class as `on`"),
    ({"cls": "mug", "on": "desk", "arrangement": "wall"},
     "clutter[0].arrangement: 'wall' places on the floor, not on 'desk': use a surface "
     "arrangement"),
    ({"cls": "mug", "on": "table"},
     "clutter[0].on: refers to class 'table', which this room does not furnish"),
])
def test_bad_clutter_rules_get_one_line(rule, message):
    with pytest.raises(UserError) as err:
        _preset([{"cls": "desk"}], [rule])
    assert str(err.value) == f"preset 't': room_programs[0].{message}"


def test_clutter_density_is_range_checked():
    with pytest.raises(UserError, match=r"clutter_density: 5.0 is outside \[0.0, 4.0\]"):
        load_options(Preset, {"name": "t", "room_programs": [{**OFFICE, "clutter_density": 5.0}]},
                     where="preset 't'")


# --- pose generators ----------------------------------------------------------------------------


def _site(rect: Rect, seed: int = 0) -> arr.FloorSite:
    return arr.FloorSite(np.random.default_rng(seed), rect, lambda pose, size: True)


def test_row_grid_matches_the_hand_computed_slots():
    rect = Rect(0.0, 0.0, 7.0, 6.0)
    poses = arr.row_grid(rect, (1.4, 0.7, 0.74), along_x=True, flip=False)
    # per row: (7 - 2 + 0.05) // 1.45 = 3; rows: (6 - 0.3) // (0.7 + 1.9) = 2
    assert len(poses) == 6
    xs = sorted({round(p[0, 3], 6) for p in poses})
    ys = sorted({round(p[1, 3], 6) for p in poses})
    assert xs == pytest.approx([1.0 + (i + 0.5) * 5.0 / 3 for i in range(3)])
    assert ys == pytest.approx([0.3 + 0.35, 0.3 + 0.35 + 2.6])
    assert all(abs(p[0, 0] - 1.0) < 1e-12 for p in poses)  # facing +y


@pytest.mark.parametrize("name, offset", [("wall", 0.25 + 0.005), ("wall_mounted", 0.25 + 0.001)])
def test_wall_poses_put_the_back_against_a_wall(name, offset):
    rect = Rect(0.0, 0.0, 5.0, 4.0)
    size = (0.8, 0.5, 1.0)
    for pose in arr.get_arrangement(name).poses(_site(rect), size, 40):
        x, y = pose[:2, 3]
        back = pose[:3, :3] @ np.array([0.0, -1.0, 0.0])  # the model's back, -y
        wall_point = np.array([x, y]) + back[:2] * offset
        to_wall = min(abs(wall_point[0] - rect.x0), abs(wall_point[0] - rect.x1),
                      abs(wall_point[1] - rect.y0), abs(wall_point[1] - rect.y1))
        assert to_wall < 1e-9


def _surface(anchor: arr.Anchor | None, seed: int = 1) -> arr.SurfaceSite:
    return arr.SurfaceSite(np.random.default_rng(seed), (-0.68, -0.33, 0.68, 0.33), anchor)


def test_front_of_is_in_front_of_the_anchor_and_right_of_to_its_right():
    monitor = arr.Anchor(0.1, -0.2, 0.3, (0.27, 0.1))
    c, s = np.cos(0.3), np.sin(0.3)
    for x, y, yaw in arr.front_of_poses(_surface(monitor), (0.22, 0.07), 10):
        u, v = c * (x - 0.1) + s * (y + 0.2), -s * (x - 0.1) + c * (y + 0.2)  # anchor frame
        assert abs(u) < 0.1 and 0.1 + 0.06 + 0.07 - 1e-9 <= v <= 0.1 + 0.06 + 0.2 + 0.07
        assert abs(yaw - 0.3) < 0.2
    for x, y, _ in arr.right_of_poses(_surface(monitor), (0.03, 0.06), 10):
        u, v = c * (x - 0.1) + s * (y + 0.2), -s * (x - 0.1) + c * (y + 0.2)
        assert u < -(0.27 + 0.04 + 0.03) + 1e-9 and abs(v) < 0.08


def test_near_seat_stays_near_the_edge_the_seat_is_at():
    seat = arr.Anchor(0.0, 0.75, -np.pi / 2, (0.3, 0.3))  # beyond the +y edge of the top
    for k, (x, y, _) in enumerate(arr.near_seat_poses(_surface(seat), (0.05, 0.05), 20)):
        radius = np.hypot(0.05, 0.05)
        # a hand's reach in from the +y edge, growing each try, never past the middle
        assert y == pytest.approx(max(0.33 - radius - (0.1 + 0.01 * k), 0.0))
        assert abs(x) < 0.68


def test_scatter_keeps_the_object_on_the_top():
    for x, y, yaw in arr.scatter_poses(_surface(None), (0.1, 0.15), 200):
        c, s = abs(np.cos(yaw)), abs(np.sin(yaw))
        hx, hy = c * 0.1 + s * 0.15, s * 0.1 + c * 0.15  # half extents of the turned box
        assert -0.68 <= x - hx and x + hx <= 0.68 + 1e-9
        assert -0.33 <= y - hy and y + hy <= 0.33 + 1e-9


# --- counts -------------------------------------------------------------------------------------


def _furnisher(seed: int = 0) -> RoomFurnisher:
    room = Room(0, "office", Rect(0.0, 0.0, 6.0, 5.0), 2.8)
    plan = FloorPlan((room,), (), (), 0.12)
    return RoomFurnisher(room, plan, load_preset("default"), np.random.default_rng(seed), 1)


def test_density_scales_room_level_counts_without_bias():
    f = _furnisher()
    rule = FurnitureRule(cls="mug", count=(3, 3), on="desk")
    assert [f.draw_count(rule, 2.0) for _ in range(5)] == [6] * 5
    halves = [f.draw_count(rule, 0.5) for _ in range(4000)]
    assert set(halves) == {1, 2} and np.mean(halves) == pytest.approx(1.5, abs=0.05)
    assert f.draw_count(rule, 0.0) == 0


def test_counts_per_instance_are_not_scaled():
    f = _furnisher()
    rule = FurnitureRule(cls="mug", count=(1, 1), per="desk", on="desk")
    assert [f.draw_count(rule, 3.0) for _ in range(5)] == [1] * 5


def test_rules_place_monitors_at_the_back_and_keyboards_in_front():
    f = _furnisher(3)
    program = RoomProgram(type="office", furniture=(
        FurnitureRule(cls="desk", count=(2, 2), arrangement="rows"),
        FurnitureRule(cls="monitor", per="desk", on="desk", arrangement="back"),
    ), clutter=(FurnitureRule(cls="keyboard", per="monitor", arrangement="front_of"),))
    for rule in program.furniture:
        f.apply(rule)
    for rule in program.clutter:
        f.apply(rule)
    desks, monitors = f.by_class["desk"], f.by_class["monitor"]
    keyboards = f.by_class["keyboard"]
    assert len(desks) == len(monitors) == len(keyboards) == 2
    for mon, kb in zip(monitors, keyboards, strict=True):
        desk = f.by_id[mon.instance.support]
        assert kb.instance.support == desk.instance.id
        m_local = (np.linalg.inv(desk.instance.pose) @ mon.instance.pose)[:3, 3]
        k_local = (np.linalg.inv(desk.instance.pose) @ kb.instance.pose)[:3, 3]
        assert m_local[1] < -0.1 < 0.0 < k_local[1] + 0.1 and k_local[1] > m_local[1] + 0.15
        assert abs(k_local[0] - m_local[0]) < 0.1
