"""Stage 5: camera trajectories. A clearance map of the floor (walls, door openings and
furniture rasterised at 5 cm) gives a graph of cells at least a safety margin from everything;
a tour visits every room in depth-first order through the doors along shortest paths, is
smoothed (never below the margin) and sampled at constant speed with a look-around yaw."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from simgen.config import TrajectoryConfig
from simgen.freespace import CELL, Grid, cell_graph, clearance_grid, room_box
from simgen.geometry import camera_pose_look
from simgen.scene import FloorPlan, Instance, Room


@dataclass(frozen=True)
class Trajectory:
    poses: np.ndarray  # (N, 4, 4) camera-to-world, OpenCV camera frame
    path_xy: np.ndarray  # (M, 2) the smoothed path
    rooms_visited: tuple[int, ...]
    min_clearance: float


def _room_waypoints(grid: Grid, index: np.ndarray, component: np.ndarray, start_comp: int,
                    room: Room, extra: bool, rng: np.random.Generator) -> list[int]:
    """Node ids to visit in one room: its most open reachable cell, plus a random open one in
    large rooms. Only the room's own window of the grid is read."""
    r0, r1, c0, c1 = room_box(grid.origin, room.rect, grid.room_ids.shape)
    window = (slice(r0, r1), slice(c0, c1))
    in_room = (grid.room_ids[window] == room.id) & (index[window] >= 0)
    rr, cc = np.nonzero(in_room)
    if rr.size == 0:
        return []
    rr, cc = rr + r0, cc + c0
    nodes = index[rr, cc]
    reach = component[nodes] == start_comp
    if not reach.any():
        return []
    nodes, rr, cc = nodes[reach], rr[reach], cc[reach]
    clear = grid.clearance[rr, cc]
    picks = [int(nodes[np.argmax(clear + rng.uniform(0, 0.05, clear.size))])]
    if extra:
        open_enough = np.nonzero(clear >= np.quantile(clear, 0.6))[0]
        picks.append(int(nodes[rng.choice(open_enough)]))
        rng.shuffle(picks)
    return picks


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


def shortest_path(graph, node_xy: np.ndarray, src: int, dst: int) -> list[int]:
    """Nodes of the cheapest path from src to dst on a symmetric graph whose edge costs are at
    least the distance between the nodes' `node_xy`. Dijkstra stops at a cost limit that starts
    at a few times the straight line and doubles until dst is reached, so a leg costs as much as
    the floor around it, not the whole building's."""
    from scipy.sparse.csgraph import dijkstra

    if src == dst:
        return [src]
    limit = 3.0 * float(np.hypot(*(node_xy[dst] - node_xy[src]))) + 4 * CELL
    reached = 0
    while True:
        dist, pred = dijkstra(graph, directed=True, indices=src, return_predecessors=True,
                              limit=limit)
        if np.isfinite(dist[dst]):
            break
        now = int(np.isfinite(dist).sum())
        if now == reached:  # the limit grew and nothing new came in: dst is elsewhere
            raise RuntimeError("waypoint not reachable")
        reached, limit = now, limit * 2.0
    path, node = [], dst
    while node != src:
        path.append(int(node))
        node = pred[node]
    path.append(src)
    return path[::-1]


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
    from scipy.sparse.csgraph import connected_components

    from simgen.layout import door_graph

    grid = grid or clearance_grid(plan, instances)
    # Plan one cell further from obstacles than promised: clearance is measured between cell
    # centres, so the true distance can be up to one cell less.
    half_graph, index = cell_graph(grid, cfg.safety_margin + CELL)
    graph = (half_graph + half_graph.T).tocsr()
    _, component = connected_components(graph, directed=False)
    order = _tour_order(door_graph(plan), start_room, rng)
    # The tour lives in the largest free region (furnishing keeps every door reachable).
    start_comp = int(np.bincount(component).argmax())
    start_nodes = _room_waypoints(grid, index, component, start_comp, plan.rooms[start_room],
                                  False, rng)
    if not start_nodes:
        raise RuntimeError(f"the camera cannot move in room {start_room}: no free floor")
    waypoints, visited = [], []
    for room_id in order:
        big = plan.rooms[room_id].rect.area > 24
        wps = _room_waypoints(grid, index, component, start_comp, plan.rooms[room_id], big,
                              rng)
        if wps:
            waypoints += wps
            visited.append(room_id)
    if len(waypoints) < 2:
        raise RuntimeError("the floor plan leaves no room to move the camera")
    cells = np.argwhere(index >= 0)
    node_rc = np.empty((len(cells), 2), dtype=int)
    node_rc[index[cells[:, 0], cells[:, 1]]] = cells
    node_xy = grid.to_world(node_rc)
    route = [waypoints[0]]
    for a, b in zip(waypoints[:-1], waypoints[1:], strict=False):
        route += shortest_path(graph, node_xy, a, b)[1:]
    path = grid.to_world(node_rc[route]).astype(float)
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
    turn = np.zeros_like(heading)
    for k, (p, h, room) in enumerate(zip(xy, heading, rooms_of_points(plan, xy), strict=True)):
        if room < 0:
            continue
        d = focus[room] - p
        if np.hypot(*d) < 0.5:
            continue
        delta = (np.arctan2(d[1], d[0]) - h + np.pi) % (2 * np.pi) - np.pi
        turn[k] = 0.6 * np.clip(delta, -1.2, 1.2)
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
