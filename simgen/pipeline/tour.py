"""The camera's tour, before any timing: a clearance map of the floor (simgen.pipeline.freespace)
gives the cells at least a safety margin from everything; the tour visits every room in
depth-first order through the doors, at each room's most open cells, along shortest paths
through the rooms between, and is smoothed without coming below the margin. Also where the
camera tends to look in each room (`room_focus`). simgen.pipeline.trajectory times the tour."""

from __future__ import annotations

import numpy as np

from simgen.pipeline.freespace import CELL, Grid, cell_graph, graph_of_cells, path_penalty, room_box
from simgen.scene import FloorPlan, Instance, Room


def room_waypoints(grid: Grid, component: np.ndarray, start_comp: int, room: Room,
                   extra: bool, rng: np.random.Generator) -> list[tuple[int, int]]:
    """Cells to visit in one room: its most open cell reachable in the tour's region, plus a
    random open one in large rooms. Only the room's own window of the grid is read."""
    r0, r1, c0, c1 = room_box(grid.origin, room.rect, grid.room_ids.shape)
    window = (slice(r0, r1), slice(c0, c1))
    rr, cc = np.nonzero((grid.room_ids[window] == room.id) & (component[window] == start_comp))
    if rr.size == 0:
        return []
    rr, cc = rr + r0, cc + c0
    clear = grid.clearance[rr, cc]
    picks = [int(np.argmax(clear + rng.uniform(0, 0.05, clear.size)))]
    if extra:
        open_enough = np.nonzero(clear >= np.quantile(clear, 0.6))[0]
        picks.append(int(rng.choice(open_enough)))
        rng.shuffle(picks)
    return [(int(rr[k]), int(cc[k])) for k in picks]


def tour_order(graph_rooms: dict[int, set[int]], start: int, rng: np.random.Generator
               ) -> list[int]:
    """The rooms in the order a depth-first walk of the door graph from `start` first enters
    them, neighbours taken in a random order."""
    order, seen, stack = [], set(), [start]
    while stack:
        r = stack.pop()
        if r in seen:
            continue
        seen.add(r)
        order.append(r)
        nbrs = sorted(graph_rooms[r] - seen)
        rng.shuffle(nbrs)
        stack.extend(nbrs)
    return order


def _ellipse_window(ok: np.ndarray, src: np.ndarray, dst: np.ndarray, reach: float
                    ) -> tuple[tuple[int, int, int, int], np.ndarray]:
    """The window of cells x with |x - src| + |x - dst| <= reach (in cells) and the `ok` ones
    among them."""
    h, w = ok.shape
    centre, half_axis = (src + dst) / 2.0, reach / 2.0
    r0, r1 = max(int(np.floor(centre[0] - half_axis)), 0), min(int(centre[0] + half_axis) + 2, h)
    c0, c1 = max(int(np.floor(centre[1] - half_axis)), 0), min(int(centre[1] + half_axis) + 2, w)
    rr, cc = np.mgrid[r0:r1, c0:c1]
    inside = (np.hypot(rr - src[0], cc - src[1]) + np.hypot(rr - dst[0], cc - dst[1])) <= reach
    return (r0, r1, c0, c1), ok[r0:r1, c0:c1] & inside


def shortest_path(clearance: np.ndarray, ok: np.ndarray, src: tuple[int, int],
                  dst: tuple[int, int]) -> list[tuple[int, int]]:
    """Cells of the cheapest 8-connected path between two `ok` cells on `cell_graph`'s costs.
    Every step costs at least its length times the lowest penalty p, so a path costing at most
    L only visits cells x with |x - src| + |x - dst| <= L / p: Dijkstra runs on that ellipse,
    limited to L, with L from twice the straight line, doubled until dst is reached. A leg
    costs as much as the floor around it, not the whole building's, and the path is the one
    Dijkstra finds on the whole graph."""
    from scipy.sparse.csgraph import dijkstra

    if src == dst:
        return [src]
    s, d = np.array(src, float), np.array(dst, float)
    p_min = float(path_penalty(np.array(clearance.max()))) * (1 - 1e-9)
    limit = 2.0 * p_min * CELL * float(np.hypot(*(d - s))) + 4 * CELL
    everything = 2.0 * float(np.hypot(*ok.shape))  # an ellipse this wide holds every cell
    while True:
        reach = limit / (p_min * CELL)
        (r0, _, c0, _), sub_ok = _ellipse_window(ok, s, d, reach)
        graph, index = cell_graph(clearance[r0:r0 + sub_ok.shape[0], c0:c0 + sub_ok.shape[1]],
                                  sub_ok)
        a, b = index[src[0] - r0, src[1] - c0], index[dst[0] - r0, dst[1] - c0]
        dist, pred = dijkstra(graph, directed=False, indices=a, return_predecessors=True,
                              limit=limit)
        if np.isfinite(dist[b]):
            break
        if reach > everything:
            raise RuntimeError("waypoint not reachable")
        limit *= 2.0
    cells = np.argwhere(sub_ok)  # node k is the k-th ok cell in raster order
    path, node = [], b
    while node != a:
        path.append(node)
        node = pred[node]
    path.append(a)
    return [(int(cells[k][0]) + r0, int(cells[k][1]) + c0) for k in path[::-1]]


def room_route(plan: FloorPlan, a_room: int, a_xy: np.ndarray, b_room: int, b_xy: np.ndarray
               ) -> list[int]:
    """The rooms a walk from a (in a_room) to b (in b_room) passes through: the door sequence
    with the fewest metres along straight lines from a through the door centres to b."""
    import heapq

    if a_room == b_room:
        return [a_room]
    doors_of: dict[int, list] = {r.id: [] for r in plan.rooms}
    for d in plan.doors:
        for r in d.rooms:
            doors_of[r].append(d)
    goal = (-1, -1)
    where = {(a_room, -1): np.asarray(a_xy, float)}  # state (room, door come through) -> xy
    best, came_from = {(a_room, -1): 0.0}, {}
    heap, pushed = [(0.0, 0, (a_room, -1))], 1
    while heap:
        cost, _, state = heapq.heappop(heap)
        if state == goal:
            break
        if cost > best[state]:
            continue
        room, xy = state[0], where[state]
        steps = [(goal, np.asarray(b_xy, float))] if room == b_room else []
        steps += [((d.rooms[1] if d.rooms[0] == room else d.rooms[0], d.id), np.array(d.centre))
                  for d in doors_of[room] if d.id != state[1]]
        for nxt, nxt_xy in steps:
            c = cost + float(np.hypot(*(nxt_xy - xy)))
            if c < best.get(nxt, np.inf):
                best[nxt], came_from[nxt], where[nxt] = c, state, nxt_xy
                heapq.heappush(heap, (c, pushed, nxt))
                pushed += 1
    if goal not in came_from:
        raise RuntimeError(f"room {b_room} cannot be reached from room {a_room} through doors")
    rooms, state = [], came_from[goal]
    while state in came_from or state == (a_room, -1):
        rooms.append(state[0])
        if state == (a_room, -1):
            break
        state = came_from[state]
    return rooms[::-1]


def route_path(grid: Grid, ok: np.ndarray, plan: FloorPlan, src: tuple[int, int],
               dst: tuple[int, int]) -> list[tuple[int, int]]:
    """Cells of the cheapest path between two cells through the rooms of their `room_route`
    only, on `graph_of_cells`' costs: a leg costs as much as the rooms it crosses. When those
    rooms do not connect the two (furniture closing a room off in the middle), the path is
    searched on the whole floor instead."""
    from scipy.sparse.csgraph import dijkstra

    if src == dst:
        return [src]
    rooms = room_route(plan, int(grid.room_ids[src]), grid.to_world(np.array(src)),
                       int(grid.room_ids[dst]), grid.to_world(np.array(dst)))
    rr, cc = [], []
    for rid in rooms:
        r0, r1, c0, c1 = room_box(grid.origin, plan.rooms[rid].rect, grid.room_ids.shape)
        r, c = np.nonzero((grid.room_ids[r0:r1, c0:c1] == rid) & ok[r0:r1, c0:c1])
        rr.append(r + r0)
        cc.append(c + c0)
    rr, cc = np.concatenate(rr), np.concatenate(cc)
    width = grid.room_ids.shape[1]
    flat = rr.astype(np.int64) * width + cc
    order = np.argsort(flat)
    rr, cc, flat = rr[order], cc[order], flat[order]
    a, b = np.searchsorted(flat, [src[0] * width + src[1], dst[0] * width + dst[1]])
    dist, pred = dijkstra(graph_of_cells(grid.clearance, rr, cc), directed=False, indices=a,
                          return_predecessors=True)
    if not np.isfinite(dist[b]):
        return shortest_path(grid.clearance, ok, src, dst)
    path, node = [], b
    while node != a:
        path.append(node)
        node = pred[node]
    path.append(a)
    return [(int(rr[k]), int(cc[k])) for k in path[::-1]]


def _resample(points: np.ndarray, step: float) -> np.ndarray:
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    keep = np.concatenate([[True], seg > 1e-9])
    points, s = points[keep], s[keep]
    n = max(int(s[-1] / step) + 1, 2)
    t = np.linspace(0.0, s[-1], n)
    return np.stack([np.interp(t, s, points[:, 0]), np.interp(t, s, points[:, 1])], axis=1)


SMOOTHING_M = (0.0, 0.12, 0.25, 0.4, 0.6)  # Gaussian widths over arc length, weakest first


def smooth_path(path: np.ndarray, grid: Grid, margin: float) -> np.ndarray:
    """Gaussian smoothing over arc length, at each place as strong as the margin allows there:
    each point takes the widest of SMOOTHING_M whose curve keeps the margin over that width
    around it, and neighbouring points blend between widths (over 0.3 m), so one tight
    passage does not leave the whole path with the grid's 45-degree corners. Where a blend
    would come closer than the margin the widths step down there; the result never does."""
    from scipy.ndimage import gaussian_filter1d, minimum_filter1d

    dense = _resample(path, CELL)
    curves = [dense] + [gaussian_filter1d(dense, w / CELL, axis=0, mode="nearest")
                        for w in SMOOTHING_M[1:]]
    level = np.zeros(len(dense))
    for k, w in enumerate(SMOOTHING_M[1:], start=1):
        safe = grid.clearance_at(curves[k]) >= margin
        level[minimum_filter1d(safe, 2 * int(np.ceil(w / CELL)) + 1, mode="nearest")] = k
    for _ in range(8):
        f = np.clip(gaussian_filter1d(minimum_filter1d(level, 2 * int(0.3 / CELL) + 1),
                                      0.1 / CELL, mode="nearest"), 0, len(curves) - 1)
        lo = np.floor(f).astype(int)
        hi = np.minimum(lo + 1, len(curves) - 1)
        stack = np.stack(curves)
        frac = (f - lo)[:, None]
        idx = np.arange(len(dense))
        out = stack[lo, idx] * (1 - frac) + stack[hi, idx] * frac
        bad = grid.clearance_at(out) < margin
        if not bad.any():
            return out
        level[minimum_filter1d(~bad, 2 * int(0.3 / CELL) + 1, mode="nearest") == 0] -= 1
        level = np.maximum(level, 0)
    return dense


def room_focus(plan: FloorPlan, instances: list[Instance]) -> dict[int, np.ndarray]:
    """Where the camera should tend to look in each room: the centroid of its furniture (the
    room centre when empty)."""
    centres: dict[int, list[np.ndarray]] = {}
    for i in instances:
        centres.setdefault(i.room, []).append(np.mean([i.aabb[0][:2], i.aabb[1][:2]], axis=0))
    return {room.id: np.mean(centres[room.id], axis=0) if room.id in centres
            else np.array(room.rect.centre) for room in plan.rooms}


def rooms_of_points(plan: FloorPlan, xy: np.ndarray) -> np.ndarray:
    """`plan.room_of_point` for many points at once: the first room whose rectangle holds each
    point, -1 for none."""
    out = np.full(len(xy), -1, dtype=int)
    for room in reversed(plan.rooms):
        r = room.rect
        inside = (r.x0 <= xy[:, 0]) & (xy[:, 0] <= r.x1) & (r.y0 <= xy[:, 1]) & (xy[:, 1] <= r.y1)
        out[inside] = room.id
    return out
