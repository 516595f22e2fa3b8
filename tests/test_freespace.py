"""Direct tests of simgen.pipeline.freespace: the clearance map against hand-measured rooms and doors, the
cell graph's costs, the windowed passability against the whole map, and rasterising."""

import numpy as np
import pytest

from simgen.pipeline.freespace import (
    CELL,
    cell_graph,
    clearance_grid,
    graph_of_cells,
    passable_window,
    path_penalty,
    plan_frame,
    polygon_cells,
    structure_raster,
)
from simgen.scene import Door, FloorPlan, Instance, Rect, Room

WALL = 0.12


def _plan(doors=()) -> FloorPlan:
    """Two rooms side by side: [0, 4] x [0, 3] and [4, 8] x [0, 3]."""
    rooms = (Room(0, "office", Rect(0.0, 0.0, 4.0, 3.0), 2.8),
             Room(1, "office", Rect(4.0, 0.0, 8.0, 3.0), 2.8))
    return FloorPlan(rooms, tuple(doors), (), WALL)


def _box(inst_id: int, lo, hi) -> Instance:
    return Instance(id=inst_id, cls="cabinet", model="cabinet_0", material="wood", variation={},
                    room=0, pose=np.eye(4), aabb=(tuple(lo), tuple(hi)))


def test_clearance_of_an_empty_room_is_the_distance_to_its_walls():
    grid = clearance_grid(_plan(), [])
    inner = Rect(0.0, 0.0, 4.0, 3.0).inset(WALL / 2)
    for x, y in [(2.0, 1.5), (1.0, 1.0), (0.5, 2.0), (3.5, 0.4)]:
        r, c = grid.to_cell(np.array([x, y]))
        expected = min(x - inner.x0, inner.x1 - x, y - inner.y0, inner.y1 - y)
        # measured between cell centres on a raster eroded by one cell: within a cell above and
        # two below the true distance (the trajectory plans one cell further out for that)
        assert expected - 2 * CELL - 1e-6 <= grid.clearance[r, c] <= expected + CELL + 1e-6, (x, y)
    assert grid.room_ids[tuple(grid.to_cell(np.array([2.0, 1.5])))] == 0
    assert grid.room_ids[tuple(grid.to_cell(np.array([6.0, 1.5])))] == 1
    assert grid.room_ids[0, 0] == -1 and grid.clearance[0, 0] == 0.0


def test_a_door_opens_the_wall_between_rooms_and_furniture_blocks_the_floor():
    shut = clearance_grid(_plan(), [])
    door = Door(0, (0, 1), (4.0, 1.5), "x", 1.0, 2.1)
    open_ = clearance_grid(_plan([door]), [])
    at_door = tuple(open_.to_cell(np.array([4.0, 1.5])))
    assert shut.clearance[at_door] == 0.0
    assert open_.clearance[at_door] >= 0.5 - 2 * CELL  # half the door's width, less a cell
    cabinet = _box(1, (1.5, 1.0, 0.0), (2.5, 2.0, 1.0))
    blocked = clearance_grid(_plan([door]), [cabinet])
    assert blocked.clearance[tuple(blocked.to_cell(np.array([2.0, 1.5])))] == 0.0
    # 0.5 m left of the cabinet: clearance is that distance, within the raster's two cells
    near = blocked.clearance[tuple(blocked.to_cell(np.array([1.0, 1.5])))]
    assert 0.5 - 2 * CELL <= near <= 0.5 + CELL


def test_cells_and_world_points_round_trip():
    grid = clearance_grid(_plan(), [])
    rc = np.array([[10, 20], [35, 7]])
    np.testing.assert_array_equal(grid.to_cell(grid.to_world(rc)), rc)
    origin, shape = plan_frame(_plan())
    assert origin == (-0.5, -0.5) and shape == (int(np.ceil(4.0 / CELL)) + 1, int(np.ceil(9.0 / CELL)) + 1)


def test_graph_of_cells_costs_length_times_mean_penalty():
    clearance = np.full((3, 3), 0.5, np.float32)
    clearance[1, 1] = 0.1
    ok = np.ones((3, 3), bool)
    graph, index = cell_graph(clearance, ok)
    assert graph.nnz == 20  # 12 side steps and 8 diagonals in a 3x3 block, each stored once
    p_open, p_mid = 1 + 0.5 / 0.5, 1 + 0.5 / 0.1
    np.testing.assert_allclose(path_penalty(np.array([0.5, 0.1, 0.0])), [p_open, p_mid, 1 + 0.5 / CELL])
    side = graph[index[0, 0], index[0, 1]]
    diag_to_mid = graph[index[0, 0], index[1, 1]]
    np.testing.assert_allclose(side, CELL * p_open)
    np.testing.assert_allclose(diag_to_mid, CELL * np.sqrt(2) * 0.5 * (p_open + p_mid), rtol=1e-6)
    # the graph over a subset of cells (in raster order) joins only the cells given
    rr, cc = np.array([0, 0, 2]), np.array([0, 1, 2])
    sub = graph_of_cells(clearance, rr, cc)
    assert sub.nnz == 1 and np.isclose(sub[0, 1], CELL * p_open)
    assert graph_of_cells(clearance, np.array([], int), np.array([], int)).shape == (0, 0)


def test_passable_window_equals_thresholding_the_whole_map():
    from scipy.ndimage import distance_transform_edt

    from simgen.pipeline.freespace import _erode

    rng = np.random.default_rng(0)
    free = np.ones((80, 90), np.uint8)
    for _ in range(25):
        r, c = rng.integers(0, 80), rng.integers(0, 90)
        free[r:r + rng.integers(1, 6), c:c + rng.integers(1, 6)] = 0
    whole = (distance_transform_edt(_erode(free)) * CELL).astype(np.float32)
    for box in [(10, 30, 20, 50), (0, 12, 0, 15), (60, 80, 70, 90)]:
        for min_clear in (0.1, 0.35):
            got = passable_window(free, (0, 80, 0, 90), box, min_clear)
            want = whole[box[0]:box[1], box[2]:box[3]] >= min_clear
            np.testing.assert_array_equal(got, want, err_msg=f"{box} {min_clear}")


def test_polygon_cells_match_filling_a_large_canvas():
    import cv2

    origin = (-1.0, -2.0)
    poly = np.array([[0.0, 0.0], [1.3, 0.2], [0.9, 1.1], [-0.4, 0.8]])
    (r0, r1, c0, c1), mask = polygon_cells(origin, poly)
    canvas = np.zeros((200, 200), np.uint8)
    cv2.fillPoly(canvas, [np.round((poly - origin) / CELL).astype(np.int32)], 1)
    big = np.zeros_like(canvas, bool)
    big[r0:r1, c0:c1] = mask
    np.testing.assert_array_equal(big, canvas.astype(bool))


@pytest.mark.parametrize("half", [False, True])
def test_structure_raster_gives_shared_wall_cells_to_the_first_room(half):
    plan = _plan([Door(0, (0, 1), (4.0, 1.5), "x", 1.0, 2.1)] if half else [])
    origin, shape = plan_frame(plan)
    free, room_ids = structure_raster(plan, origin, shape)
    wall_cell = tuple(np.round((np.array([4.0, 0.5]) - origin) / CELL).astype(int)[::-1])
    assert room_ids[wall_cell] == 0 and free[wall_cell] == 0
    door_cell = tuple(np.round((np.array([4.0, 1.5]) - origin) / CELL).astype(int)[::-1])
    assert free[door_cell] == (1 if half else 0)
