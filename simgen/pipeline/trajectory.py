"""Stage 5: camera trajectories. A clearance map of the floor (walls, door openings and
furniture rasterised at 5 cm) gives a graph of cells at least a safety margin from everything;
a tour visits every room in depth-first order through the doors along shortest paths and is
smoothed (never below the margin): simgen.pipeline.tour. The camera then moves along it like a
robot carrying it:
a look-around yaw, a speed profile at the preset's cruise speed that slows where the view turns
fast, with bounded acceleration and at rest at both ends (a continuous-time `Motion`), sampled
on the sensor clock (`fps`), every `stride`-th frame kept, with optional hand-held shake."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from simgen.config import TrajectoryConfig
from simgen.errors import UserError
from simgen.geometry import camera_pose_look
from simgen.pipeline.freespace import CELL, Grid, clearance_grid
from simgen.pipeline.tour import (
    room_focus,
    room_waypoints,
    rooms_of_points,
    route_path,
    smooth_path,
    tour_order,
)
from simgen.scene import FloorPlan, Instance


@dataclass(frozen=True)
class Trajectory:
    poses: np.ndarray  # (N, 4, 4) camera-to-world, OpenCV camera frame, of the saved frames
    timestamps: np.ndarray  # (N,) seconds on the sensor clock: k * stride / fps
    path_xy: np.ndarray  # (M, 2) the smoothed path
    rooms_visited: tuple[int, ...]  # rooms the saved frames stand in, in order of first entry
    min_clearance: float
    duration: float  # seconds one tour takes (a patrol of `legs` > 1 takes longer)
    sensor_frames: int  # frames of one tour on the sensor clock
    legs: int = 1  # > 1 when more frames were asked for than one tour holds: back and forth


@dataclass(frozen=True)
class Motion:
    """The camera as a function of time: knots at times `t` (s, from 0, increasing) and arc
    lengths `s` (m) with speeds `v` (m/s), camera centres `xyz`, headings `yaw` about world z
    (unwrapped) and `pitch`. Between two knots the camera accelerates uniformly from one speed
    to the other along the straight segment, turning in proportion to the distance covered (a
    segment of no length turns uniformly in time), so speed, acceleration and turn rate are
    those the knots promise at every instant, not only at the knots. The centre follows a cubic
    spline through the knots over arc length, so the direction of travel has no kinks; a new
    spline starts at each of `breaks` (knot indices where the camera stood still and turned)."""

    t: np.ndarray  # (M,)
    s: np.ndarray  # (M,)
    v: np.ndarray  # (M,)
    xyz: np.ndarray  # (M, 3)
    yaw: np.ndarray  # (M,)
    pitch: np.ndarray  # (M,)
    breaks: tuple[int, ...] = ()

    def fraction(self, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """For each time (clamped to the motion's span): its segment and how far along it
        (0..1) the camera is."""
        times = np.clip(np.asarray(times, dtype=float), self.t[0], self.t[-1])
        seg = np.clip(np.searchsorted(self.t, times, side="right") - 1, 0, len(self.t) - 2)
        tau, dt = times - self.t[seg], self.t[seg + 1] - self.t[seg]
        ds = self.s[seg + 1] - self.s[seg]
        safe_dt = np.where(dt > 0, dt, 1.0)
        accel = (self.v[seg + 1] - self.v[seg]) / safe_dt
        moved = self.v[seg] * tau + 0.5 * accel * tau ** 2
        u = np.where(ds > 0, moved / np.where(ds > 0, ds, 1.0), tau / safe_dt)
        return seg, np.clip(np.where(dt > 0, u, 1.0), 0.0, 1.0)

    def poses_at(self, times: np.ndarray) -> np.ndarray:
        """(N, 4, 4) camera-to-world poses at `times` (seconds)."""
        seg, u = self.fraction(times)

        def lerp(a: np.ndarray) -> np.ndarray:
            w = u.reshape((-1,) + (1,) * (a.ndim - 1))
            return a[seg] * (1 - w) + a[seg + 1] * w

        xyz = lerp(self.xyz)
        at = self.s[seg] + u * np.diff(self.s)[seg]
        bounds = [0, *self.breaks, len(self.t)]
        for lo, hi in zip(bounds[:-1], bounds[1:], strict=True):
            spline = centre_spline(self.s[lo:hi], self.xyz[lo:hi])
            here = (seg >= lo) & (seg < hi - 1)
            if spline is not None and here.any():
                xyz[here] = spline(at[here])
        yaw, pitch = lerp(self.yaw), lerp(self.pitch)
        return camera_pose_look(xyz, yaw, pitch)


def plan_trajectory(plan: FloorPlan, instances: list[Instance], cfg: TrajectoryConfig,
                    start_room: int, rng: np.random.Generator, grid: Grid | None = None, *,
                    fps: int = 30, stride: int | None = None, max_frames: int | None = None,
                    survey: bool = False) -> Trajectory:
    """A tour from `start_room` through every room it can reach, timed under the preset's
    kinematic limits and sampled on a sensor clock of `fps`: every `stride`-th sensor frame is
    kept (default: the preset's `stride`), at most `max_frames` of them (default: all; more
    than the tour holds and the camera patrols back and forth along it). `survey`: a mapping
    run, which stops at each room's spot and sweeps its view over the furniture
    (`survey_motion`, `cfg.survey_sweep_deg`)."""
    from scipy.ndimage import label

    from simgen.pipeline.layout import door_graph

    stride = cfg.stride if stride is None else stride
    grid = grid or clearance_grid(plan, instances)
    # Plan one cell further from obstacles than promised: clearance is measured between cell
    # centres, so the true distance can be up to one cell less.
    ok = grid.clearance >= cfg.safety_margin + CELL
    component, n_components = label(ok, structure=np.ones((3, 3)))
    order = tour_order(door_graph(plan), start_room, rng)
    if n_components == 0:
        raise RuntimeError(f"the camera cannot move in room {start_room}: no free floor")
    # The tour lives in the largest free region (furnishing keeps every door reachable).
    start_comp = int(np.bincount(component.ravel())[1:].argmax()) + 1
    if not room_waypoints(grid, component, start_comp, plan.rooms[start_room], False, rng):
        raise RuntimeError(f"the camera cannot move in room {start_room}: no free floor")
    waypoints = []
    for room_id in order:
        big = plan.rooms[room_id].rect.area > 24
        waypoints += room_waypoints(grid, component, start_comp, plan.rooms[room_id], big, rng)
    if len(waypoints) < 2:
        raise RuntimeError("the floor plan leaves no room to move the camera")
    route = [waypoints[0]]
    for a, b in zip(waypoints[:-1], waypoints[1:], strict=False):
        route += route_path(grid, ok, plan, a, b)[1:]
    path = grid.to_world(np.array(route)).astype(float)
    smooth = smooth_path(path, grid, cfg.safety_margin + CELL)
    phase, focus = float(rng.uniform(0, 2 * np.pi)), room_focus(plan, instances)
    if survey and cfg.survey_sweep_deg > 0:
        stops = grid.to_world(np.array(waypoints)).astype(float)
        motion = survey_motion(smooth, stops, cfg, phase, focus, plan)
    else:
        motion = timed_motion(smooth, cfg, phase, focus, plan)
    legs = 1
    tour_seconds = float(motion.t[-1])
    if max_frames is not None and motion.t[-1] * fps + 1e-9 < (max_frames - 1) * stride:
        # more frames asked for than one tour holds: patrol back and forth along it, turning
        # about on the spot at each end
        there, back = motion, timed_motion(smooth[::-1], cfg, phase, focus, plan)
        if there.t[-1] <= 0:
            # a tour of no length (its waypoints fall on one spot): the camera turns about there,
            # half a turn per leg, the legs counted up below
            back = Motion(back.t, back.s, back.v, back.xyz, there.yaw + np.pi, back.pitch)
            legs = 1
        else:
            legs = max(int(np.ceil((max_frames - 1) * stride / fps / there.t[-1])), 2) - 1
        while motion.t[-1] * fps + 1e-9 < (max_frames - 1) * stride:
            legs += 1
            motion = patrol([back if k % 2 else there for k in range(legs)],
                            np.radians(cfg.yaw_rate_deg))
    times = np.arange(int(np.floor(motion.t[-1] * fps + 1e-9)) + 1) / fps
    poses = add_shake(motion.poses_at(times), cfg, fps, rng)
    keep = np.arange(0, len(times), stride)[:max_frames]
    if len(keep) < 2:
        raise UserError(f"--stride: {stride} keeps {len(keep)} of the tour's {len(times)} sensor "
                        f"frames at {fps} fps; at least 2 are needed")
    poses = poses[keep]
    return Trajectory(poses, times[keep], smooth, rooms_in_order(plan, poses[:, :2, 3]),
                      float(grid.clearance_at(smooth).min()), tour_seconds,
                      int(np.floor(tour_seconds * fps + 1e-9)) + 1, legs)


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


def path_orientation(path: np.ndarray, cfg: TrajectoryConfig, phase: float,
                     focus: dict[int, np.ndarray] | None = None, plan: FloorPlan | None = None,
                     s_offset: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Height, yaw and pitch at each point of a path: the heading along it turned part of the way
    towards each room's furniture, plus the look-around sweep (`look_around` radians every
    `look_period` metres of path, from `phase`), a slight pitch sway and a 2 cm bob per 1.3 m.
    Where the path turns back on itself the heading turns about on the spot. `s_offset`: the
    arc length at the path's start (a piece of a longer path: sweep, sway and bob continue)."""
    from scipy.ndimage import gaussian_filter1d

    seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
    s = s_offset + np.concatenate([[0.0], np.cumsum(seg)])
    tangent = np.gradient(path, axis=0)
    still = np.nonzero(np.hypot(tangent[:, 0], tangent[:, 1]) < 1e-9)[0]  # a turning-back point
    tangent[still] = path[np.minimum(still + 1, len(path) - 1)] - path[still]
    heading = np.unwrap(np.arctan2(tangent[:, 1], tangent[:, 0]))
    heading = gaussian_filter1d(heading, 0.5 / CELL, mode="nearest")
    if focus and plan is not None:
        turn = _yaw_towards_focus(path, heading, plan, focus)
        heading = heading + gaussian_filter1d(turn, 0.6 / CELL, mode="nearest")
    yaw = heading + cfg.look_around * np.sin(2 * np.pi * s / cfg.look_period + phase)
    z = cfg.camera_height + 0.02 * np.sin(2 * np.pi * s / 1.3)
    pitch = cfg.pitch + 0.05 * np.sin(2 * np.pi * s / 5.0 + phase)
    return z, yaw, pitch


def speed_profile(ds: np.ndarray, dtheta: np.ndarray, cruise: float, turn_rate: float,
                  accel: float, curvature: np.ndarray | None = None) -> np.ndarray:
    """Speed (m/s) at each knot of a path with segment lengths `ds` (m), camera turns `dtheta`
    (rad) and the path's largest `curvature` (1/m) on each segment: at rest at both ends, never
    above `cruise`, slow enough on each segment that the camera turns at most `turn_rate`
    (rad/s) and the centripetal acceleration v^2 * curvature stays within `accel`, and changing
    by at most `accel` (m/s^2) along the path: the largest such profile (forward and backward
    passes of v^2 <= v0^2 + 2 a ds)."""
    with np.errstate(divide="ignore"):
        seg_limit = np.where(dtheta > 0, turn_rate * ds / np.maximum(dtheta, 1e-300), np.inf)
        if curvature is not None:
            seg_limit = np.minimum(seg_limit, np.where(
                curvature > 0, np.sqrt(accel / np.maximum(curvature, 1e-300)), np.inf))
    seg_limit = np.minimum(seg_limit, cruise)
    v = np.minimum(np.concatenate([[0.0], seg_limit]), np.concatenate([seg_limit, [0.0]]))
    for k in range(1, len(v)):
        v[k] = min(v[k], np.sqrt(v[k - 1] ** 2 + 2 * accel * ds[k - 1]))
    for k in range(len(v) - 2, -1, -1):
        v[k] = min(v[k], np.sqrt(v[k + 1] ** 2 + 2 * accel * ds[k]))
    return v


def knot_times(ds: np.ndarray, dtheta: np.ndarray, v: np.ndarray, turn_rate: float
               ) -> np.ndarray:
    """Time (s) at each knot: each segment at the mean of its end speeds (exact under constant
    acceleration), and never shorter than its turn takes at `turn_rate` (turning on the spot)."""
    mean_v = 0.5 * (v[:-1] + v[1:])
    with np.errstate(divide="ignore", invalid="ignore"):
        dt = np.where(mean_v > 0, ds / np.where(mean_v > 0, mean_v, 1.0), 0.0)
    dt = np.maximum(dt, dtheta / turn_rate)
    return np.concatenate([[0.0], np.cumsum(dt)])


def timed_motion(path: np.ndarray, cfg: TrajectoryConfig, phase: float = 0.0,
                 focus: dict[int, np.ndarray] | None = None, plan: FloorPlan | None = None,
                 s_offset: float = 0.0) -> Motion:
    """The path with its orientation (`path_orientation`) timed by `speed_profile`: cruise speed
    on the open path, slower where the view turns fast, bounded acceleration, at rest at both
    ends."""
    z, yaw, pitch = path_orientation(path, cfg, phase, focus, plan, s_offset)
    xyz = np.column_stack([path, z])
    ds = np.linalg.norm(np.diff(xyz, axis=0), axis=1)
    dtheta = np.hypot(np.diff(yaw), np.diff(pitch))
    turn_rate = np.radians(cfg.yaw_rate_deg)
    s = np.concatenate([[0.0], np.cumsum(ds)])
    v = speed_profile(ds, dtheta, cfg.cruise_speed, turn_rate, cfg.acceleration,
                      segment_curvature(s, xyz))
    return Motion(knot_times(ds, dtheta, v, turn_rate), s, v, xyz, yaw, pitch)


def patrol(legs: list[Motion], turn_rate: float) -> Motion:
    """The legs one after the other, each starting where the one before stopped (at rest),
    with a turn on the spot at `turn_rate` between them (the shorter way round); the yaw stays
    unwrapped across."""
    parts: list[Motion] = []
    breaks = []
    for leg in legs:
        t0 = s0 = 0.0
        yaw = leg.yaw
        start = sum(len(m.t) for m in parts)
        if parts:
            last = parts[-1]
            yaw = yaw + 2 * np.pi * np.round((last.yaw[-1] - yaw[0]) / (2 * np.pi))
            turn = float(np.hypot(yaw[0] - last.yaw[-1], leg.pitch[0] - last.pitch[-1]))
            t0, s0 = last.t[-1] + max(turn / turn_rate, 1e-6), last.s[-1]
            breaks.append(start)
        breaks += [start + b for b in leg.breaks]  # a leg's own stops (a mapping run's)
        parts.append(Motion(leg.t + t0, leg.s + s0, leg.v, leg.xyz, yaw, leg.pitch))
    cat = [np.concatenate([getattr(m, key) for m in parts])
           for key in ("t", "s", "v", "xyz", "yaw", "pitch")]
    return Motion(*cat, breaks=tuple(breaks))


def at_rest(motion: Motion, index: int, yaw: float | None = None) -> Motion:
    """One knot of `motion`: the camera standing there (looking along `yaw` if given), a leg for
    `patrol` to turn at."""
    k = index % len(motion.t)
    yaw_k = motion.yaw[k:k + 1] if yaw is None else np.array([yaw])
    return Motion(np.zeros(1), np.zeros(1), np.zeros(1), motion.xyz[k:k + 1], yaw_k,
                  motion.pitch[k:k + 1])


def survey_stop(leg: Motion, index: int, sweep: float, focus: dict[int, np.ndarray],
                plan: FloorPlan) -> list[Motion]:
    """Where a mapping run stops (knot `index` of `leg`): standing, it turns to look `sweep`
    radians to the left of the way to its room's furniture (the room's focus), then sweeps
    through it to `sweep` radians right, so the furniture is seen from the stop whatever way
    the tour came in. Where the stop is within 0.5 m of the focus (furniture all around) it
    turns a full circle instead."""
    k = index % len(leg.t)
    xy = leg.xyz[k, :2]
    room = int(rooms_of_points(plan, xy[None])[0])
    if room < 0:
        return []
    to_focus = focus.get(room, xy) - xy
    if np.hypot(*to_focus) < 0.5:
        return [at_rest(leg, k, float(leg.yaw[k]) + a) for a in np.radians([120, 240, 360])]
    towards = float(np.arctan2(to_focus[1], to_focus[0]))
    # the middle knot makes the sweep pass through the furniture, not the other way round
    return [at_rest(leg, k, towards + a) for a in (sweep, 0.0, -sweep)]


def survey_motion(path: np.ndarray, stops: np.ndarray, cfg: TrajectoryConfig, phase: float,
                  focus: dict[int, np.ndarray], plan: FloorPlan) -> Motion:
    """The tour as a mapping run: the path is cut at its nearest point to each room's stop
    (`stops`, world xy in tour order; no piece shorter than 0.5 m), each piece timed on its own
    (at rest at both ends, the look-around sweep continuing over the cuts), and at every stop,
    the start and the end too, the camera stands and sweeps its view over the room's furniture
    (`survey_stop`), turning at `yaw_rate_deg`."""
    seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    cuts = [0]
    for xy in stops[1:-1]:
        k = cuts[-1] + int(np.argmin(np.linalg.norm(path[cuts[-1]:] - xy, axis=1)))
        if s[k] - s[cuts[-1]] > 0.5 and s[-1] - s[k] > 0.5:  # no leg shorter than 0.5 m
            cuts.append(k)
    cuts.append(len(path) - 1)
    legs = [timed_motion(path[a:b + 1], cfg, phase, focus, plan, s_offset=s[a])
            for a, b in zip(cuts[:-1], cuts[1:], strict=True)]
    sweep = np.radians(cfg.survey_sweep_deg)
    parts = survey_stop(legs[0], 0, sweep, focus, plan)
    for leg in legs:
        parts += [leg, *survey_stop(leg, -1, sweep, focus, plan)]
    return patrol(parts, np.radians(cfg.yaw_rate_deg))


def centre_spline(s: np.ndarray, xyz: np.ndarray):
    """The cubic spline over arc length through the knots the camera centre follows (None when
    fewer than three knots are apart)."""
    from scipy.interpolate import CubicSpline

    distinct = np.concatenate([[True], np.diff(s) > 1e-9])
    return CubicSpline(s[distinct], xyz[distinct]) if distinct.sum() >= 3 else None


def segment_curvature(s: np.ndarray, xyz: np.ndarray, samples: int = 5) -> np.ndarray:
    """The largest curvature (1/m) of the centre's spline on each segment between knots,
    sampled at `samples` points along it (ends included)."""
    spline = centre_spline(s, xyz)
    if spline is None:
        return np.zeros(len(s) - 1)
    at = s[:-1, None] + np.diff(s)[:, None] * np.linspace(0.0, 1.0, samples)[None, :]
    d1, d2 = spline(at, 1), spline(at, 2)
    speed = np.linalg.norm(d1, axis=-1)
    kappa = np.linalg.norm(np.cross(d1, d2), axis=-1) / np.maximum(speed, 1e-9) ** 3
    return kappa.max(axis=1)


def frame_rates(poses: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Speed (m/s) and angular rate (rad/s) between consecutive poses `dt` seconds apart."""
    from scipy.spatial.transform import Rotation

    speed = np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1) / dt
    rel = np.einsum("nji,njk->nik", poses[:-1, :3, :3], poses[1:, :3, :3])
    return speed, Rotation.from_matrix(rel).magnitude() / dt


def shake_offsets(n: int, fps: int, hz: float, rng: np.random.Generator
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Hand-held shake at the sensor clock: (n, 3) camera translations and (n, 3) rotation
    vectors, Gaussian-filtered white noise (cut-off about `hz`) with unit standard deviation
    per axis, to be scaled by SHAKE_POSITION_M and SHAKE_ROTATION_RAD."""
    from scipy.ndimage import gaussian_filter1d

    sigma = fps / (2 * np.pi * hz)  # the filter's time constant, in frames
    noise = rng.standard_normal((n, 6))
    smooth = gaussian_filter1d(noise, sigma, axis=0, mode="reflect") if sigma > 0.3 else noise
    smooth = smooth / np.maximum(smooth.std(axis=0), 1e-12)
    return smooth[:, :3], smooth[:, 3:]


SHAKE_POSITION_M = 0.003  # shake = 1: 3 mm standard deviation per axis ...
SHAKE_ROTATION_RAD = np.radians(0.5)  # ... and 0.5 degrees about each axis


def add_shake(poses: np.ndarray, cfg: TrajectoryConfig, fps: int, rng: np.random.Generator
              ) -> np.ndarray:
    """`poses` with hand-held shake of strength `cfg.shake` (0: unchanged, no random draws),
    halved until the shaken motion keeps to `max_speed` and `max_angular_rate_deg`."""
    from scipy.spatial.transform import Rotation

    if cfg.shake == 0 or len(poses) < 2:
        return poses
    d_pos, d_rot = shake_offsets(len(poses), fps, cfg.shake_hz, rng)
    scale = cfg.shake
    while scale > 1e-3 * cfg.shake:
        out = poses.copy()
        out[:, :3, 3] += np.einsum("nij,nj->ni", poses[:, :3, :3], scale * SHAKE_POSITION_M * d_pos)
        shake_r = Rotation.from_rotvec(scale * SHAKE_ROTATION_RAD * d_rot).as_matrix()
        out[:, :3, :3] = poses[:, :3, :3] @ shake_r
        speed, rate = frame_rates(out, 1.0 / fps)
        if speed.max() <= cfg.max_speed and rate.max() <= np.radians(cfg.max_angular_rate_deg):
            return out
        scale /= 2
    return poses


def rooms_in_order(plan: FloorPlan, xy: np.ndarray) -> tuple[int, ...]:
    """The rooms the points stand in, in order of first entry."""
    rooms = rooms_of_points(plan, xy)
    _, first = np.unique(rooms, return_index=True)
    return tuple(int(rooms[k]) for k in sorted(first) if rooms[k] >= 0)
