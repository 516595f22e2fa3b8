"""Stage 5: camera trajectories. A clearance map of the floor (walls, door openings and
furniture rasterised at 5 cm) gives a graph of cells at least a safety margin from everything;
a tour visits every room in depth-first order through the doors along shortest paths, is
smoothed (never below the margin) and sampled at constant speed with a look-around yaw."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from simgen.config import TrajectoryConfig
from simgen.freespace import CELL, Grid, cell_graph, clearance_grid, graph_of_cells, path_penalty, room_box
from simgen.geometry import camera_pose_look
from simgen.scene import FloorPlan, Instance, Room


@dataclass(frozen=True)
class Trajectory:
    poses: np.ndarray  # (N, 4, 4) camera-to-world, OpenCV camera frame
    path_xy: np.ndarray  # (M, 2) the smoothed path
    rooms_visited: tuple[int, ...]
    min_clearance: float


def _room_waypoints(grid: Grid, component: np.ndarray, start_comp: int, room: Room,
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


def _tour_order(graph_rooms: dict[int, set[int]], start: int, rng: np.random.Generator
                ) -> list[int]:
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


def smooth_path(path: np.ndarray, grid: Grid, margin: float) -> np.ndarray:
    """Gaussian smoothing over arc length, as strong as the margin allows."""
    from scipy.ndimage import gaussian_filter1d

    dense = _resample(path, CELL)
    for sigma_m in (0.6, 0.4, 0.25, 0.12, 0.0):
        if sigma_m == 0.0:
            return dense
        sm = gaussian_filter1d(dense, sigma_m / CELL, axis=0, mode="nearest")
        if grid.clearance_at(sm).min() >= margin:
            return sm
    return dense


def plan_trajectory(plan: FloorPlan, instances: list[Instance], cfg: TrajectoryConfig,
                    n_frames: int, start_room: int, rng: np.random.Generator,
                    grid: Grid | None = None) -> Trajectory:
    from scipy.ndimage import label

    from simgen.layout import door_graph

    grid = grid or clearance_grid(plan, instances)
    # Plan one cell further from obstacles than promised: clearance is measured between cell
    # centres, so the true distance can be up to one cell less.
    ok = grid.clearance >= cfg.safety_margin + CELL
    component, n_components = label(ok, structure=np.ones((3, 3)))
    order = _tour_order(door_graph(plan), start_room, rng)
    if n_components == 0:
        raise RuntimeError(f"the camera cannot move in room {start_room}: no free floor")
    # The tour lives in the largest free region (furnishing keeps every door reachable).
    start_comp = int(np.bincount(component.ravel())[1:].argmax()) + 1
    if not _room_waypoints(grid, component, start_comp, plan.rooms[start_room], False, rng):
        raise RuntimeError(f"the camera cannot move in room {start_room}: no free floor")
    waypoints, visited = [], []
    for room_id in order:
        big = plan.rooms[room_id].rect.area > 24
        wps = _room_waypoints(grid, component, start_comp, plan.rooms[room_id], big, rng)
        if wps:
            waypoints += wps
            visited.append(room_id)
    if len(waypoints) < 2:
        raise RuntimeError("the floor plan leaves no room to move the camera")
    route = [waypoints[0]]
    for a, b in zip(waypoints[:-1], waypoints[1:], strict=False):
        route += route_path(grid, ok, plan, a, b)[1:]
    path = grid.to_world(np.array(route)).astype(float)
    smooth = smooth_path(path, grid, cfg.safety_margin + CELL)
    poses = sample_poses(smooth, cfg, n_frames, rng, room_focus(plan, instances), plan)
    return Trajectory(poses, smooth, tuple(visited), float(grid.clearance_at(smooth).min()))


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


def _yaw_towards_focus(xy: np.ndarray, heading: np.ndarray, plan: FloorPlan | None,
                       focus: dict[int, np.ndarray]) -> np.ndarray:
    """Turn the heading part of the way towards the focus of the current room, so the camera
    looks at furniture rather than along walls."""
    if not focus:
        return np.zeros_like(heading)
    rooms = rooms_of_points(plan, xy)
    centres = np.zeros((max(focus) + 1, 2))
    for rid, c in focus.items():
        centres[rid] = c
    d = centres[np.maximum(rooms, 0)] - xy
    delta = (np.arctan2(d[:, 1], d[:, 0]) - heading + np.pi) % (2 * np.pi) - np.pi
    away = (rooms >= 0) & (np.hypot(d[:, 0], d[:, 1]) >= 0.5)
    turn = np.where(away, 0.6 * np.clip(delta, -1.2, 1.2), 0.0)
    return turn


def sample_poses(path: np.ndarray, cfg: TrajectoryConfig, n_frames: int,
                 rng: np.random.Generator, focus: dict[int, np.ndarray] | None = None,
                 plan: FloorPlan | None = None) -> np.ndarray:
    from scipy.ndimage import gaussian_filter1d

    seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    tangent = np.gradient(path, axis=0)
    heading = np.unwrap(np.arctan2(tangent[:, 1], tangent[:, 0]))
    heading = gaussian_filter1d(heading, 0.5 / CELL, mode="nearest")
    if focus and plan is not None:
        turn = _yaw_towards_focus(path, heading, plan, focus)
        heading = heading + gaussian_filter1d(turn, 0.6 / CELL, mode="nearest")
    t = np.linspace(0.0, s[-1], n_frames)
    xy = np.stack([np.interp(t, s, path[:, 0]), np.interp(t, s, path[:, 1])], axis=1)
    yaw = np.interp(t, s, heading)
    phase = float(rng.uniform(0, 2 * np.pi))
    yaw = yaw + cfg.look_around * np.sin(2 * np.pi * t / cfg.look_period + phase)
    z = cfg.camera_height + 0.02 * np.sin(2 * np.pi * t / 1.3)
    pitch = cfg.pitch + 0.05 * np.sin(2 * np.pi * t / 5.0 + phase)
    return np.stack([camera_pose_look(np.array([x, y, zz]), a, p)
                     for (x, y), zz, a, p in zip(xy, z, yaw, pitch, strict=False)])
