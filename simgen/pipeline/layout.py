"""Stage 1: the floor plan. Rooms are axis-aligned rectangles grown one at a time against a
wall of an existing room (so the door graph is connected by construction), then extra doors
are opened between other neighbours, and walls are cut around the door openings."""

from __future__ import annotations

import numpy as np

from simgen.config import DOOR_SIDE_MARGIN, Preset, RoomProgram
from simgen.errors import UserError
from simgen.pipeline.rooms import get_room_type
from simgen.scene import Door, FloorPlan, Rect, Room, WallBox

MIN_SHARED_EDGE_MARGIN = DOOR_SIDE_MARGIN  # metres of wall kept either side of a door
PLACE_ATTEMPTS = 400
EPS = 1e-6


def choose_room_programs(preset: Preset, n_rooms: int, rng: np.random.Generator
                         ) -> list[RoomProgram]:
    by_type = {rp.type: rp for rp in preset.room_programs}
    chosen = [by_type[t] for t in preset.first_rooms[:n_rooms]]
    weights = np.array([rp.weight for rp in preset.room_programs])
    while len(chosen) < n_rooms:
        chosen.append(preset.room_programs[rng.choice(len(weights), p=weights / weights.sum())])
    return chosen


def _sample_size(rp: RoomProgram, rng: np.random.Generator) -> tuple[float, float]:
    (xa, xb), (ya, yb) = rp.size
    w = round(float(rng.uniform(xa, xb)), 1)
    d = round(float(rng.uniform(ya, yb)), 1)
    if get_room_type(rp.type).lengthwise:  # the longer side along x, no draw
        return max(w, d), min(w, d)
    if rng.random() < 0.5:  # orientation: swap half the time
        return w, d
    return d, w


def _attach(parent: Rect, size: tuple[float, float], side: int, need: float,
            rng: np.random.Generator) -> Rect | None:
    """A rectangle of `size` sharing a wall of at least `need` metres with `parent` on `side`
    (0 = +x, 1 = -x, 2 = +y, 3 = -y), or None if the sizes do not allow it."""
    w, d = size
    beside_x = side in (0, 1)  # against the parent's x0 or x1 wall: the room slides along y
    start, end, length = (parent.y0, parent.y1, d) if beside_x else (parent.x0, parent.x1, w)
    lo, hi = start - length + need, end - need
    if hi < lo:
        return None
    slide = round(float(rng.uniform(lo, hi)), 1)
    against = (parent.x1, parent.x0 - w, parent.y1, parent.y0 - d)[side]
    x0, y0 = (against, slide) if beside_x else (slide, against)
    return _rounded_rect(x0, y0, w, d)


def _rounded_rect(x0: float, y0: float, w: float, d: float) -> Rect:
    """Rooms on a 1 mm grid, so shared walls compare equal despite float sums."""
    return Rect(round(x0, 3), round(y0, 3), round(x0 + w, 3), round(y0 + d, 3))


def shared_edge(a: Rect, b: Rect) -> tuple[str, float, float, float] | None:
    """(axis, wall coordinate, start, end) of the wall two rectangles share, if any."""
    for axis, a_hi, a_lo, b_lo, b_hi in (("x", a.x1, a.x0, b.x0, b.x1), ("y", a.y1, a.y0, b.y0, b.y1)):
        if abs(a_hi - b_lo) < EPS or abs(a_lo - b_hi) < EPS:
            c = a_hi if abs(a_hi - b_lo) < EPS else a_lo
            if axis == "x":
                s, e = max(a.y0, b.y0), min(a.y1, b.y1)
            else:
                s, e = max(a.x0, b.x0), min(a.x1, b.x1)
            if e - s > EPS:
                return axis, c, s, e
    return None


def _door_on_edge(door_id: int, rooms: tuple[int, int], edge: tuple[str, float, float, float],
                  preset: Preset, rng: np.random.Generator) -> Door:
    axis, c, s, e = edge
    half = preset.door_width / 2
    lo, hi = s + half + MIN_SHARED_EDGE_MARGIN, e - half - MIN_SHARED_EDGE_MARGIN
    t = round(float(rng.uniform(lo, hi)), 2) if hi > lo else (s + e) / 2
    centre = (c, t) if axis == "x" else (t, c)
    return Door(door_id, rooms, centre, axis, preset.door_width, preset.door_height)


def place_rooms(programs: list[RoomProgram], preset: Preset, rng: np.random.Generator
                ) -> tuple[list[Room], list[tuple[int, int]]]:
    """Rooms and the parent-child pairs of the spanning tree that connects them."""
    need = preset.door_width + 2 * MIN_SHARED_EDGE_MARGIN
    heights = [round(float(rng.uniform(*preset.wall_height)), 2) for _ in programs]
    rects = [Rect(0.0, 0.0, *_sample_size(programs[0], rng))]
    tree: list[tuple[int, int]] = []
    for i in range(1, len(programs)):
        for attempt in range(PLACE_ATTEMPTS):
            # Prefer hubs (corridors) as parents, by their room type's hub_weight.
            parents = np.arange(len(rects))
            weights = np.array([get_room_type(programs[j].type).hub_weight for j in parents])
            parent = int(rng.choice(parents, p=weights / weights.sum()))
            size = _sample_size(programs[i], rng)
            if attempt > PLACE_ATTEMPTS // 2:  # shrink towards the minimum if the plan is crowded
                size = (max(size[0] * 0.8, need + 0.2), max(size[1] * 0.8, need + 0.2))
            cand = _attach(rects[parent], size, int(rng.integers(4)), need, rng)
            if cand is not None and all(cand.overlap_area(r) < EPS for r in rects):
                rects.append(cand)
                tree.append((parent, i))
                break
        else:
            raise UserError(_unplaceable(preset, programs[i], i, need))
    rooms = [Room(i, programs[i].type, r, heights[i]) for i, r in enumerate(rects)]
    return rooms, tree


def _unplaceable(preset: Preset, program: RoomProgram, index: int, need: float) -> str:
    k = preset.room_programs.index(program)
    return (f"preset {preset.name!r}: room_programs[{k}] ({program.type}, size "
            f"{[list(a) for a in program.size]}): room {index} found no free wall of "
            f"{need:.2f} m (door_width + {2 * MIN_SHARED_EDGE_MARGIN:.2f}) next to the rooms placed "
            f"before it in {PLACE_ATTEMPTS} attempts; give it or its neighbours larger sizes, "
            "or ask for fewer rooms")


def make_doors(rooms: list[Room], tree: list[tuple[int, int]], preset: Preset,
               rng: np.random.Generator) -> list[Door]:
    need = preset.door_width + 2 * MIN_SHARED_EDGE_MARGIN
    doors = []
    tree_pairs = set(tree)
    for a, b in tree:
        edge = shared_edge(rooms[a].rect, rooms[b].rect)
        doors.append(_door_on_edge(len(doors), (a, b), edge, preset, rng))
    for a in range(len(rooms)):
        for b in range(a + 1, len(rooms)):
            if (a, b) in tree_pairs or (b, a) in tree_pairs:
                continue
            edge = shared_edge(rooms[a].rect, rooms[b].rect)
            if edge and edge[3] - edge[2] >= need and rng.random() < preset.extra_door_prob:
                doors.append(_door_on_edge(len(doors), (a, b), edge, preset, rng))
    return doors


def _openings_on_side(room: Room, doors: list[Door], axis: str, coord: float
                      ) -> list[tuple[float, float, float]]:
    """(start, end, top) of the door openings in one wall of a room."""
    out = []
    for d in doors:
        if room.id in d.rooms and d.axis == axis:
            c = d.centre[0] if axis == "x" else d.centre[1]
            if abs(c - coord) < EPS:
                t = d.centre[1] if axis == "x" else d.centre[0]
                out.append((t - d.width / 2, t + d.width / 2, d.height))
    return sorted(out)


def make_walls(rooms: list[Room], doors: list[Door], thickness: float) -> list[WallBox]:
    """Each room owns a band of half the wall thickness inside its own rectangle, so two rooms'
    bands meet at their shared wall without overlapping."""
    half = thickness / 2
    boxes: list[WallBox] = []
    for room in rooms:
        r, h = room.rect, room.height
        sides = [  # (axis of walking through, wall coordinate, band lo/hi across, run start/end)
            ("x", r.x0, (r.x0, r.x0 + half), (r.y0, r.y1)),
            ("x", r.x1, (r.x1 - half, r.x1), (r.y0, r.y1)),
            ("y", r.y0, (r.y0, r.y0 + half), (r.x0 + half, r.x1 - half)),
            ("y", r.y1, (r.y1 - half, r.y1), (r.x0 + half, r.x1 - half)),
        ]
        for axis, coord, (b0, b1), (s, e) in sides:
            cursor = s
            pieces = []
            for o0, o1, top in _openings_on_side(room, doors, axis, coord):
                pieces.append((cursor, o0, 0.0, h))
                pieces.append((o0, o1, top, h))  # lintel
                cursor = o1
            pieces.append((cursor, e, 0.0, h))
            for p0, p1, z0, z1 in pieces:
                if p1 - p0 < EPS or z1 - z0 < EPS:
                    continue
                if axis == "x":
                    boxes.append(WallBox(room.id, (b0, p0, z0), (b1, p1, z1)))
                else:
                    boxes.append(WallBox(room.id, (p0, b0, z0), (p1, b1, z1)))
    return boxes


def make_floor_plan(preset: Preset, n_rooms: int, rng: np.random.Generator) -> FloorPlan:
    programs = choose_room_programs(preset, n_rooms, rng)
    rooms, tree = place_rooms(programs, preset, rng)
    doors = make_doors(rooms, tree, preset, rng)
    walls = make_walls(rooms, doors, preset.wall_thickness)
    return FloorPlan(tuple(rooms), tuple(doors), tuple(walls), preset.wall_thickness)


def door_graph(plan: FloorPlan) -> dict[int, set[int]]:
    graph: dict[int, set[int]] = {r.id: set() for r in plan.rooms}
    for d in plan.doors:
        a, b = d.rooms
        graph[a].add(b)
        graph[b].add(a)
    return graph


def is_connected(plan: FloorPlan) -> bool:
    graph = door_graph(plan)
    seen, stack = {0}, [0]
    while stack:
        for n in graph[stack.pop()]:
            if n not in seen:
                seen.add(n)
                stack.append(n)
    return len(seen) == len(plan.rooms)
