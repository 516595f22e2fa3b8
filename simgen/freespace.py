"""Free floor space: a clearance map of the floor plan (walls, door openings and furniture
rasterised at 5 cm) and the graph of cells far enough from everything for the camera. Used by
furnishing (to keep every door reachable) and by trajectory planning."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from simgen.scene import FloorPlan, Instance

CELL = 0.05  # metres per grid cell


@dataclass(frozen=True)
class Grid:
    origin: tuple[float, float]  # world xy of cell (0, 0)'s centre
    clearance: np.ndarray  # (H, W) metres to the nearest wall or furniture, 0 = blocked
    room_ids: np.ndarray  # (H, W) room index of the cell, -1 outside rooms

    def to_cell(self, xy: np.ndarray) -> np.ndarray:
        return np.round((np.asarray(xy) - self.origin) / CELL).astype(int)[..., ::-1]  # (row, col)

    def to_world(self, rc: np.ndarray) -> np.ndarray:
        return np.asarray(rc)[..., ::-1] * CELL + self.origin

    def clearance_at(self, xy: np.ndarray) -> np.ndarray:
        from scipy.ndimage import map_coordinates

        rc = ((np.asarray(xy) - self.origin) / CELL)[..., ::-1]
        return map_coordinates(self.clearance, rc.T, order=1, mode="constant", cval=0.0)


def _fill_polygon(mask: np.ndarray, origin, poly_xy: np.ndarray, value: int) -> None:
    import cv2

    pts = np.round((np.asarray(poly_xy) - origin) / CELL).astype(np.int32)
    cv2.fillPoly(mask, [pts], value)


def aabb_footprint(inst: Instance) -> np.ndarray:
    """The instance's world box seen from above: conservative for objects turned off-axis."""
    (x0, y0, _), (x1, y1, _) = inst.aabb
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])


def clearance_grid(plan: FloorPlan, instances: list[Instance]) -> Grid:
    import cv2
    from scipy.ndimage import distance_transform_edt

    xs = [v for r in plan.rooms for v in (r.rect.x0, r.rect.x1)]
    ys = [v for r in plan.rooms for v in (r.rect.y0, r.rect.y1)]
    origin = (min(xs) - 0.5, min(ys) - 0.5)
    shape = (int(np.ceil((max(ys) - min(ys) + 1) / CELL)) + 1,
             int(np.ceil((max(xs) - min(xs) + 1) / CELL)) + 1)
    room_ids = np.full(shape, -1, dtype=np.int32)
    free = np.zeros(shape, dtype=np.uint8)
    half = plan.wall_thickness / 2
    for room in plan.rooms:
        inner = room.rect.inset(half)
        _fill_polygon(free, origin, np.array(inner.polygon()), 1)
        ids = np.zeros(shape, dtype=np.uint8)
        _fill_polygon(ids, origin, np.array(room.rect.polygon()), 1)
        room_ids[(ids == 1) & (room_ids < 0)] = room.id
    for d in plan.doors:
        (ax, ay), (bx, by) = d.segment()
        if d.axis == "x":
            poly = [[ax - half - CELL, ay], [ax + half + CELL, ay], [bx + half + CELL, by],
                    [bx - half - CELL, by]]
        else:
            poly = [[ax, ay - half - CELL], [bx, by - half - CELL], [bx, by + half + CELL],
                    [ax, ay + half + CELL]]
        _fill_polygon(free, origin, np.array(poly), 1)
    for inst in instances:
        if inst.support is None:
            _fill_polygon(free, origin, aabb_footprint(inst), 0)
    # fillPoly rounds vertices to cells and includes boundary cells, so the free area can
    # overshoot the true one by about a cell: erode once to keep the clearance conservative.
    free = cv2.erode(free, np.ones((3, 3), np.uint8))
    clearance = distance_transform_edt(free) * CELL
    return Grid(origin, clearance.astype(np.float32), room_ids)


def cell_graph(grid: Grid, min_clear: float):
    """Sparse 8-connected graph over the cells with enough clearance; edge cost favours
    clearance so paths keep to the middle of passages."""
    from scipy.sparse import coo_matrix

    ok = grid.clearance >= min_clear
    h, w = ok.shape
    index = -np.ones((h, w), dtype=np.int64)
    index[ok] = np.arange(int(ok.sum()))
    rows, cols, costs = [], [], []
    penalty = 1.0 + 0.5 / np.maximum(grid.clearance, CELL)
    r0, c0 = np.nonzero(ok)
    for dr, dc in ((0, 1), (1, 0), (1, 1), (1, -1)):
        r1, c1 = r0 + dr, c0 + dc
        inside = (r1 >= 0) & (r1 < h) & (c1 >= 0) & (c1 < w)
        a_r, a_c, b_r, b_c = r0[inside], c0[inside], r1[inside], c1[inside]
        both = ok[b_r, b_c]
        a_r, a_c, b_r, b_c = a_r[both], a_c[both], b_r[both], b_c[both]
        cost = CELL * np.hypot(dr, dc) * 0.5 * (penalty[a_r, a_c] + penalty[b_r, b_c])
        rows.append(index[a_r, a_c])
        cols.append(index[b_r, b_c])
        costs.append(cost)
    rows, cols, costs = map(np.concatenate, (rows, cols, costs))
    n = int(ok.sum())
    graph = coo_matrix((costs, (rows, cols)), shape=(n, n)).tocsr()
    return graph, index




def door_probes(plan: FloorPlan, depth: float = 0.6) -> list[tuple[int, np.ndarray]]:
    """(room id, point) just inside each door on both sides: what must stay reachable."""
    probes = []
    for d in plan.doors:
        x, y = d.centre
        step = np.array([depth, 0.0]) if d.axis == "x" else np.array([0.0, depth])
        for p in (np.array([x, y]) - step, np.array([x, y]) + step):
            room = plan.room_of_point(*p)
            if room is not None:
                probes.append((room, p))
    return probes


def disconnected_probes(plan: FloorPlan, instances: list[Instance], min_clear: float
                        ) -> list[int]:
    """Indices of the door probes outside the largest connected free region (empty when the
    whole plan is passable)."""
    from scipy.ndimage import label

    probes = door_probes(plan)
    if len(probes) < 2:
        return []
    grid = clearance_grid(plan, instances)
    labels, _ = label(grid.clearance >= min_clear, structure=np.ones((3, 3)))
    h, w = labels.shape
    probe_labels = []
    for _, p in probes:
        r, c = grid.to_cell(p)
        # The nearest passable cell within 30 cm of the probe stands for it.
        win = labels[max(r - 6, 0): min(r + 7, h), max(c - 6, 0): min(c + 7, w)]
        vals = win[win > 0]
        probe_labels.append(int(np.bincount(vals).argmax()) if vals.size else 0)
    counts = np.bincount([v for v in probe_labels if v > 0]) if any(probe_labels) else None
    main = int(counts.argmax()) if counts is not None else -1
    return [i for i, v in enumerate(probe_labels) if v != main]
