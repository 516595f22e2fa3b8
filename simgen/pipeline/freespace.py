"""Free floor space: a clearance map of the floor plan (walls, door openings and furniture
rasterised at 5 cm) and the graph of cells far enough from everything for the camera. Used by
furnishing (to keep every door reachable) and by trajectory planning.

Rooms, doors and items are rasterised one at a time on canvases of their own size, so building
the map costs as much as the building has floor. `DoorReachability` answers which door probes
share one passable region: passability is computed in windows, components are labelled per room
and joined across the doors, and removing or restoring an item updates only the rooms around it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from simgen.scene import Door, FloorPlan, Instance, Rect

CELL = 0.05  # metres per grid cell
PROBE_WINDOW = 6  # cells either side of a probe searched for the passable cells standing for it

Box = tuple[int, int, int, int]  # (row0, row1, col0, col1): a half-open window of cells
_SQUARE = np.ones((3, 3), np.uint8)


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


# --- rasterising -------------------------------------------------------------------------------


def plan_frame(plan: FloorPlan) -> tuple[tuple[float, float], tuple[int, int]]:
    """Origin (world xy of cell (0, 0)) and shape of the grid covering the plan plus 0.5 m."""
    xs = [v for r in plan.rooms for v in (r.rect.x0, r.rect.x1)]
    ys = [v for r in plan.rooms for v in (r.rect.y0, r.rect.y1)]
    origin = (min(xs) - 0.5, min(ys) - 0.5)
    shape = (int(np.ceil((max(ys) - min(ys) + 1) / CELL)) + 1,
             int(np.ceil((max(xs) - min(xs) + 1) / CELL)) + 1)
    return origin, shape


def _vertices(origin, poly_xy) -> np.ndarray:
    """Polygon vertices in cells, (col, row) as cv2 wants them."""
    return np.round((np.asarray(poly_xy) - origin) / CELL).astype(np.int32)


def polygon_cells(origin, poly_xy) -> tuple[Box, np.ndarray]:
    """The cells a filled polygon covers (boundary included): its bounding window and a boolean
    mask over it. The same cells as filling it into a grid of any size that holds it."""
    import cv2

    pts = _vertices(origin, poly_xy)
    (c0, r0), (c1, r1) = pts.min(0), pts.max(0) + 1
    canvas = np.zeros((r1 - r0, c1 - c0), np.uint8)
    cv2.fillPoly(canvas, [pts - np.array([c0, r0], np.int32)], 1)
    return (int(r0), int(r1), int(c0), int(c1)), canvas.astype(bool)


def clip_box(box: Box, shape: tuple[int, int]) -> Box:
    r0, r1, c0, c1 = box
    return max(r0, 0), min(r1, shape[0]), max(c0, 0), min(c1, shape[1])


def intersect_box(a: Box, b: Box) -> Box:
    return max(a[0], b[0]), min(a[1], b[1]), max(a[2], b[2]), min(a[3], b[3])


def expand_box(box: Box, k: int, shape: tuple[int, int]) -> Box:
    r0, r1, c0, c1 = box
    return clip_box((r0 - k, r1 + k, c0 - k, c1 + k), shape)


def _sl(box: Box) -> tuple[slice, slice]:
    return slice(box[0], box[1]), slice(box[2], box[3])


def _inner(outer: Box, inner: Box) -> tuple[slice, slice]:
    """Where `inner` lies in an array covering `outer`."""
    return (slice(inner[0] - outer[0], inner[1] - outer[0]),
            slice(inner[2] - outer[2], inner[3] - outer[2]))


def paint(grid: np.ndarray, box: Box, mask: np.ndarray, value) -> None:
    """Set the masked cells of a window (clipped to the grid) to `value`."""
    clipped = clip_box(box, grid.shape)
    if clipped[0] < clipped[1] and clipped[2] < clipped[3]:
        grid[_sl(clipped)][mask[_inner(box, clipped)]] = value


def room_box(origin, rect: Rect, shape: tuple[int, int]) -> Box:
    """The window holding every cell of a room (its rectangle, walls included)."""
    pts = _vertices(origin, rect.polygon())
    (c0, r0), (c1, r1) = pts.min(0), pts.max(0) + 1
    return clip_box((int(r0), int(r1), int(c0), int(c1)), shape)


def door_polygon(d: Door, half: float) -> np.ndarray:
    """The opening cut through the wall: the door's width, the wall's thickness plus a cell."""
    (ax, ay), (bx, by) = d.segment()
    if d.axis == "x":
        return np.array([[ax - half - CELL, ay], [ax + half + CELL, ay], [bx + half + CELL, by],
                         [bx - half - CELL, by]])
    return np.array([[ax, ay - half - CELL], [bx, by - half - CELL], [bx, by + half + CELL],
                     [ax, ay + half + CELL]])


def aabb_footprint(inst: Instance) -> np.ndarray:
    """The instance's world box seen from above: conservative for objects turned off-axis."""
    (x0, y0, _), (x1, y1, _) = inst.aabb
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])


def paint_add(grid: np.ndarray, box: Box, mask: np.ndarray, delta: int) -> None:
    """Add `delta` to the masked cells of a window (clipped to the grid)."""
    clipped = clip_box(box, grid.shape)
    if clipped[0] < clipped[1] and clipped[2] < clipped[3]:
        grid[_sl(clipped)][mask[_inner(box, clipped)]] += delta


def floor_items(instances: list[Instance]) -> list[Instance]:
    """The instances that block the floor (objects standing on others do not)."""
    return [i for i in instances if i.support is None]


def structure_raster(plan: FloorPlan, origin, shape) -> tuple[np.ndarray, np.ndarray]:
    """(free, room_ids): 1 where the floor is open before furnishing (inside the walls and
    through the door openings), and the room of each cell (-1 outside; a cell on a shared wall
    goes to the room listed first)."""
    room_ids = np.full(shape, -1, dtype=np.int32)
    free = np.zeros(shape, dtype=np.uint8)
    half = plan.wall_thickness / 2
    for room in plan.rooms:
        paint(free, *polygon_cells(origin, room.rect.inset(half).polygon()), 1)
        box, mask = polygon_cells(origin, room.rect.polygon())
        clipped = clip_box(box, shape)
        ids = room_ids[_sl(clipped)]
        ids[mask[_inner(box, clipped)] & (ids < 0)] = room.id
    for d in plan.doors:
        paint(free, *polygon_cells(origin, door_polygon(d, half)), 1)
    return free, room_ids


def _erode(free: np.ndarray) -> np.ndarray:
    """fillPoly rounds vertices to cells and includes boundary cells, so the free area can
    overshoot the true one by about a cell: erode once to keep the clearance conservative."""
    import cv2

    return cv2.erode(free, _SQUARE)


def clearance_grid(plan: FloorPlan, instances: list[Instance]) -> Grid:
    from scipy.ndimage import distance_transform_edt

    origin, shape = plan_frame(plan)
    free, room_ids = structure_raster(plan, origin, shape)
    for inst in floor_items(instances):
        paint(free, *polygon_cells(origin, aabb_footprint(inst)), 0)
    clearance = distance_transform_edt(_erode(free)) * CELL
    return Grid(origin, clearance.astype(np.float32), room_ids)


def passable_window(free: np.ndarray, window: Box, box: Box, min_clear: float) -> np.ndarray:
    """Cells of `box` with at least `min_clear` of clearance, from the free raster over `window`
    (`box` grown by `min_clear` plus two cells, clipped to the grid). The same as thresholding
    the whole building's clearance map: whether a cell lies closer than `min_clear` to a
    blocked one depends only on the cells within `min_clear` of it."""
    from scipy.ndimage import distance_transform_edt

    r0, r1, c0, c1 = box
    reach = int(np.ceil(min_clear / CELL)) + 1
    edt_box = intersect_box((r0 - reach, r1 + reach, c0 - reach, c1 + reach), window)
    eroded = _erode(free)[_inner(window, edt_box)]
    if eroded.all():  # nothing blocked within reach of the box
        return np.ones((box[1] - box[0], box[3] - box[2]), bool)
    dist = distance_transform_edt(eroded)[_inner(edt_box, box)]
    return (dist * CELL).astype(np.float32) >= min_clear


def cell_graph(clearance: np.ndarray, ok: np.ndarray):
    """`graph_of_cells` over every `ok` cell of a clearance map (or of a window of it), and the
    node of each cell (`index`, -1 where not ok)."""
    index = -np.ones(ok.shape, dtype=np.int64)
    index[ok] = np.arange(int(ok.sum()))
    return graph_of_cells(clearance, *np.nonzero(ok)), index


def graph_of_cells(clearance: np.ndarray, rr: np.ndarray, cc: np.ndarray):
    """Sparse 8-connected graph over the given cells (node k = the k-th cell; the cells must be
    in raster order); edge cost is the step length times the mean of the two cells' penalties
    1 + 0.5 m / clearance, so paths keep to the middle of passages and no edge costs less than
    its length. Each edge is stored once, from the cell earlier in raster order: use it as an
    undirected graph."""
    from scipy.sparse import coo_matrix

    h, w = clearance.shape
    m = len(rr)
    flat = rr.astype(np.int64) * w + cc
    penalty = path_penalty(clearance[rr, cc])
    rows, cols, costs = [], [], []
    for dr, dc in ((0, 1), (1, 0), (1, 1), (1, -1)):
        r1, c1 = rr + dr, cc + dc
        beside = r1 * w + c1
        pos = np.minimum(np.searchsorted(flat, beside), max(m - 1, 0))
        hit = (r1 < h) & (c1 >= 0) & (c1 < w) & (flat[pos] == beside) if m else pos > 0
        a, b = np.nonzero(hit)[0], pos[hit]
        rows.append(a)
        cols.append(b)
        costs.append(CELL * np.hypot(dr, dc) * 0.5 * (penalty[a] + penalty[b]))
    rows, cols, costs = map(np.concatenate, (rows, cols, costs))
    return coo_matrix((costs, (rows, cols)), shape=(m, m)).tocsr()


def path_penalty(clearance: np.ndarray) -> np.ndarray:
    """Cost per metre of walking through each cell (at least 1)."""
    return 1.0 + 0.5 / np.maximum(clearance, CELL)


# --- door reachability -------------------------------------------------------------------------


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


def _neighbour_pairs(a: np.ndarray, dr: int, dc: int) -> tuple[np.ndarray, np.ndarray]:
    """Every cell of `a` beside its neighbour at offset (dr, dc), as two aligned views."""
    h, w = a.shape
    first = a[0:h - dr, max(0, -dc):w - max(0, dc)]
    second = a[dr:h, max(0, dc):w - max(0, -dc)]
    return first, second


def _majority(counts: dict[int, int]) -> int:
    """The most frequent key, the smallest among ties; 0 for no keys."""
    if not counts:
        return 0
    return min(counts, key=lambda k: (-counts[k], k))


@dataclass
class _UnionFind:
    parent: dict[int, int] = field(default_factory=dict)

    def find(self, x: int) -> int:
        root = x
        while self.parent.get(root, root) != root:
            root = self.parent[root]
        while x != root:
            self.parent[x], x = root, self.parent.get(x, x)
        return root

    def union(self, a: int, b: int) -> None:
        ra, rb = self.find(a), self.find(b)
        if ra != rb:  # the smaller id stays the root: the component's first cell
            self.parent[max(ra, rb)] = min(ra, rb)


class DoorReachability:
    """Which door probes lie outside the largest connected region of floor with at least
    `min_clear` of clearance. A component's id is 1 + the flat index of its first cell in raster
    order, so the ids, and the answer, are those of labelling the whole building at once."""

    def __init__(self, plan: FloorPlan, instances: list[Instance], min_clear: float):
        self.plan, self.min_clear = plan, min_clear
        self.origin, self.shape = plan_frame(plan)
        self.base, self.room_ids = structure_raster(plan, self.origin, self.shape)
        self.cover = np.zeros(self.shape, np.int16)  # floor items over each cell
        self.cells = {}
        for inst in floor_items(instances):
            self.cells[inst.id] = polygon_cells(self.origin, aabb_footprint(inst))
            paint_add(self.cover, *self.cells[inst.id], 1)
        self.reach = int(np.ceil(min_clear / CELL)) + 1
        self.passable = np.zeros(self.shape, bool)
        self.labels = np.zeros(self.shape, np.int64)
        self.room_boxes = {r.id: room_box(self.origin, r.rect, self.shape) for r in plan.rooms}
        half = plan.wall_thickness / 2
        self.door_boxes = {}
        for d in plan.doors:
            box, _ = polygon_cells(self.origin, door_polygon(d, half))
            self.door_boxes[d.id] = expand_box(box, 2, self.shape)
        self.probes = door_probes(plan)
        self.probe_boxes = []
        for _, p in self.probes:
            r, c = np.round((p - self.origin) / CELL).astype(int)[::-1]
            w = PROBE_WINDOW
            self.probe_boxes.append(clip_box((r - w, r + w + 1, c - w, c + w + 1), self.shape))
        self.doors_of_room = self._index_by_room(list(self.door_boxes.items()))
        self.probes_of_room = self._index_by_room(list(enumerate(self.probe_boxes)))
        self.links: dict[int, set[tuple[int, int]]] = {}
        self.probe_counts: list[dict[int, int]] = [{} for _ in self.probes]
        self._undo: dict | None = None
        for box in self.room_boxes.values():
            self.passable[_sl(box)] = self._passable(box)
        self._relabel({r.id for r in plan.rooms})

    # --- local state -----------------------------------------------------------------------

    def _index_by_room(self, boxes: list[tuple[int, Box]]) -> dict[int, list[int]]:
        """room id -> keys of the windows holding any of its cells."""
        out: dict[int, list[int]] = {r.id: [] for r in self.plan.rooms}
        for key, box in boxes:
            for rid in np.unique(self.room_ids[_sl(box)]).tolist():
                if rid >= 0:
                    out[rid].append(key)
        return out

    def _passable(self, box: Box) -> np.ndarray:
        """Passable cells of a window, from the free raster around it."""
        outer = expand_box(box, self.reach + 1, self.shape)
        free = (self.base[_sl(outer)] & (self.cover[_sl(outer)] == 0)).astype(np.uint8)
        return passable_window(free, outer, box, self.min_clear)

    def _label_room(self, rid: int) -> None:
        from scipy.ndimage import label

        box = self.room_boxes[rid]
        region = self.room_ids[_sl(box)] == rid
        local, n = label(self.passable[_sl(box)] & region, structure=_SQUARE)
        keys = np.zeros(n + 1, np.int64)
        if n:
            flat = local.ravel()
            nz = np.flatnonzero(flat)
            lab, first = np.unique(flat[nz], return_index=True)
            pos = nz[first]
            width = box[3] - box[2]
            keys[lab] = (box[0] + pos // width) * self.shape[1] + box[2] + pos % width + 1
        self.labels[_sl(box)][region] = keys[local[region]]

    def _link_door(self, door_id: int) -> None:
        box = self.door_boxes[door_id]
        lab, rid = self.labels[_sl(box)], self.room_ids[_sl(box)]
        pairs: set[tuple[int, int]] = set()
        for dr, dc in ((0, 1), (1, 0), (1, 1), (1, -1)):
            (la, lb), (ra, rb) = _neighbour_pairs(lab, dr, dc), _neighbour_pairs(rid, dr, dc)
            sel = (la > 0) & (lb > 0) & (ra != rb)
            pairs |= set(zip(la[sel].tolist(), lb[sel].tolist(), strict=True))
        self.links[door_id] = pairs

    def _count_probe(self, i: int) -> None:
        vals = self.labels[_sl(self.probe_boxes[i])]
        keys, counts = np.unique(vals[vals > 0], return_counts=True)
        self.probe_counts[i] = dict(zip(keys.tolist(), counts.tolist(), strict=True))

    def _relabel(self, rooms: set[int]) -> dict:
        """Label the rooms again, then their doors' links and their probes' counts; returns
        what they held before."""
        doors = sorted({d for rid in rooms for d in self.doors_of_room[rid]})
        probes = sorted({p for rid in rooms for p in self.probes_of_room[rid]})
        before = {"labels": {rid: self.labels[_sl(self.room_boxes[rid])].copy() for rid in rooms},
                  "links": {d: self.links.get(d, set()) for d in doors},
                  "probes": {i: self.probe_counts[i] for i in probes}}
        for rid in sorted(rooms):
            self._label_room(rid)
        for door_id in doors:
            self._link_door(door_id)
        for i in probes:
            self._count_probe(i)
        return before

    def _change(self, inst_id: int, delta: int) -> dict:
        box, mask = self.cells[inst_id]
        paint_add(self.cover, box, mask, delta)
        out = expand_box(box, self.reach + 1, self.shape)
        undo = {"inst": inst_id, "delta": delta, "out": out, "passable": None}
        now = self._passable(out)
        if np.array_equal(now, self.passable[_sl(out)]):
            return undo  # the item left every cell as passable as it was
        undo["passable"] = self.passable[_sl(out)].copy()
        self.passable[_sl(out)] = now
        undo.update(self._relabel({int(r) for r in np.unique(self.room_ids[_sl(out)]) if r >= 0}))
        return undo

    # --- public ----------------------------------------------------------------------------

    def remove(self, inst: Instance) -> None:
        """Take a floor item out (items standing on others never block); `undo` puts it back."""
        self._undo = self._change(inst.id, -1) if inst.id in self.cells else None

    def restore(self, inst: Instance) -> None:
        """Put back an item taken out with `remove`, updating the state around it anew."""
        self._undo = None
        if inst.id in self.cells:
            self._change(inst.id, 1)

    def undo(self) -> None:
        """Go back to the state before the last `remove` (once)."""
        undo, self._undo = self._undo, None
        if undo is None:
            return
        box, mask = self.cells[undo["inst"]]
        paint_add(self.cover, box, mask, -undo["delta"])
        if undo["passable"] is None:
            return
        self.passable[_sl(undo["out"])] = undo["passable"]
        for rid, labels in undo["labels"].items():
            self.labels[_sl(self.room_boxes[rid])] = labels
        self.links.update(undo["links"])
        for i, counts in undo["probes"].items():
            self.probe_counts[i] = counts

    def probe_regions(self) -> list[int]:
        """Per probe, the id of the region its nearest passable cells belong to (0: none)."""
        uf = _UnionFind()
        for pairs in self.links.values():
            for a, b in pairs:
                uf.union(a, b)
        regions = []
        for counts in self.probe_counts:
            merged: dict[int, int] = {}
            for key, n in counts.items():
                root = uf.find(key)
                merged[root] = merged.get(root, 0) + n
            regions.append(_majority(merged))
        return regions

    def disconnected(self) -> list[int]:
        """Indices of the probes outside the region most probes share (empty when the whole
        plan is passable)."""
        if len(self.probes) < 2:
            return []
        regions = self.probe_regions()
        votes: dict[int, int] = {}
        for v in regions:
            if v > 0:
                votes[v] = votes.get(v, 0) + 1
        main = _majority(votes) if votes else -1
        return [i for i, v in enumerate(regions) if v != main]
