import numpy as np
import pytest

from simgen.config import Preset, RoomProgram, validate_preset
from simgen.errors import UserError
from simgen.pipeline.layout import choose_room_programs, is_connected, make_floor_plan, shared_edge
from simgen.scene import Rect

PRESET = Preset(name="t", door_width=1.1, room_programs=(
    RoomProgram("office", size=((4.0, 7.0), (4.0, 6.0))),
    RoomProgram("corridor", size=((6.0, 10.0), (1.8, 2.4))),
))


@pytest.mark.parametrize("n_rooms", [1, 2, 4, 9, 32])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_plans_are_connected_and_rooms_do_not_overlap(n_rooms, seed):
    plan = make_floor_plan(PRESET, n_rooms, np.random.default_rng(seed))
    assert len(plan.rooms) == n_rooms
    assert is_connected(plan)
    assert len(plan.doors) >= n_rooms - 1
    for a in plan.rooms:
        for b in plan.rooms:
            if a.id < b.id:
                assert a.rect.overlap_area(b.rect) < 1e-9


def test_doors_sit_in_the_wall_both_rooms_share():
    plan = make_floor_plan(PRESET, 8, np.random.default_rng(3))
    for d in plan.doors:
        a, b = (plan.rooms[i].rect for i in d.rooms)
        axis, coord, start, end = shared_edge(a, b)
        assert axis == d.axis
        along = d.centre[1] if axis == "x" else d.centre[0]
        across = d.centre[0] if axis == "x" else d.centre[1]
        assert across == pytest.approx(coord)
        assert start <= along - d.width / 2 and along + d.width / 2 <= end


def test_walls_leave_door_openings_free_and_stay_inside_their_room():
    plan = make_floor_plan(PRESET, 6, np.random.default_rng(5))
    for w in plan.walls:
        r = plan.rooms[w.room].rect
        assert r.x0 - 1e-9 <= w.lo[0] and w.hi[0] <= r.x1 + 1e-9
        assert r.y0 - 1e-9 <= w.lo[1] and w.hi[1] <= r.y1 + 1e-9
    for d in plan.doors:
        x, y = d.centre
        for w in plan.walls:
            inside = (w.lo[0] - 1e-6 <= x <= w.hi[0] + 1e-6 and w.lo[1] - 1e-6 <= y <= w.hi[1] + 1e-6)
            if inside:  # only a lintel above the opening may cover the door centre
                assert w.lo[2] >= d.height - 1e-9


def test_shared_edge_of_neighbours():
    assert shared_edge(Rect(0, 0, 2, 2), Rect(2, 1, 4, 5)) == ("x", 2, 1, 2)
    assert shared_edge(Rect(0, 0, 2, 2), Rect(3, 0, 4, 2)) is None


def test_same_seed_same_plan():
    a = make_floor_plan(PRESET, 5, np.random.default_rng(11))
    b = make_floor_plan(PRESET, 5, np.random.default_rng(11))
    c = make_floor_plan(PRESET, 5, np.random.default_rng(12))
    assert a == b
    assert a != c


def test_first_rooms_come_first_then_programs_by_weight():
    preset = Preset(name="w", first_rooms=("corridor",), room_programs=(
        RoomProgram("office", weight=3.0), RoomProgram("corridor", weight=1.0)))
    chosen = choose_room_programs(preset, 400, np.random.default_rng(0))
    assert chosen[0].type == "corridor"
    offices = sum(rp.type == "office" for rp in chosen[1:]) / 399
    assert 0.68 < offices < 0.82  # weight 3 of 4
    assert [rp.type for rp in choose_room_programs(preset, 1, np.random.default_rng(0))] == ["corridor"]


def test_walls_are_half_bands_that_meet_at_shared_walls():
    plan = make_floor_plan(PRESET, 2, np.random.default_rng(0))
    half = plan.wall_thickness / 2
    for w in plan.walls:
        thin = min(w.hi[0] - w.lo[0], w.hi[1] - w.lo[1])
        assert thin == pytest.approx(half)
        assert w.hi[2] == pytest.approx(plan.rooms[w.room].height)


def test_rooms_too_small_for_a_door_raise_a_user_error_naming_the_program():
    # Built in Python, so the preset check (which refuses this) is skipped: the layout still
    # gives a one-line error rather than a traceback.
    tiny = Preset(name="tiny", door_width=1.1, room_programs=(
        RoomProgram("bedroom", size=((1.5, 1.5), (1.5, 1.5))),))
    with pytest.raises(UserError) as info:
        make_floor_plan(tiny, 2, np.random.default_rng(0))
    message = str(info.value)
    assert message.startswith("preset 'tiny': room_programs[0] (bedroom, size [[1.5, 1.5], [1.5, 1.5]])")
    assert "1.80 m" in message and "\n" not in message
    with pytest.raises(UserError, match="room_programs\\[0\\].size: bedroom: x min 1.5 m is too small"):
        validate_preset(tiny)
    assert len(make_floor_plan(tiny, 1, np.random.default_rng(0)).rooms) == 1  # one room needs no door
