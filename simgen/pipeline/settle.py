"""Stage 3: physics. Objects placed on supports are dropped and simulated with pybullet until
every one is at rest (mean linear and angular speeds over a window of steps below a threshold),
one world per room. Supports (as the convex hulls of their parts) and the floor are static;
dynamic bodies are convex hulls of their meshes."""

from __future__ import annotations

import os
import sys
from dataclasses import dataclass

import numpy as np

from simgen import catalog
from simgen.geometry import make_pose, matrix_from_quat, quat_from_matrix
from simgen.pipeline.clutter import surface_height
from simgen.scene import Instance

TIME_STEP = 1.0 / 240.0


@dataclass(frozen=True)
class SettleConfig:
    speed_threshold: float = 0.01  # m/s and rad/s, by norm, mean over a window of rest_steps
    rest_steps: int = 24  # steps per window; at rest after two windows of mean speeds below
    max_steps: int = 2400  # 10 s of simulated time
    fell_tolerance: float = 0.05  # an object whose base ends this far below its support is dropped


@dataclass(frozen=True)
class SettleReport:
    steps: int
    settled: bool
    dropped: tuple[int, ...]  # ids of objects that fell off their support


def _add_static_box(p, client: int, lo, hi) -> int:
    lo, hi = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
    shape = p.createCollisionShape(p.GEOM_BOX, halfExtents=((hi - lo) / 2).tolist(),
                                   physicsClientId=client)
    return p.createMultiBody(0, shape, basePosition=((hi + lo) / 2).tolist(),
                             physicsClientId=client)


def _instance_mesh(inst: Instance):
    return catalog.build_mesh(catalog.get_model(inst.model), inst.material,
                              catalog.Variation.from_dict(inst.variation))


def import_pybullet():
    """pybullet, imported with stderr pointed at /dev/null: its import prints a "pybullet build
    time" line there (from C, so sys.stderr cannot catch it), into every `simgen build` output."""
    if "pybullet" in sys.modules:
        return sys.modules["pybullet"]
    sys.stderr.flush()
    saved = os.dup(2)
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 2)
        import pybullet
    finally:
        os.dup2(saved, 2)
        os.close(saved)
        os.close(devnull)
    return pybullet


def centre_of_mass(mesh) -> np.ndarray:
    """Over the middle of the object's base (catalog models are designed to stand: a desk lamp
    has a heavy base, a mug's weight is in its body, not its handle), at the height of the
    convex hull's centroid. A vertex mean leans towards detailed parts and tips them over."""
    v = mesh.vertices
    base = v[v[:, 2] < v[:, 2].min() + 1e-3, :2]
    x, y = (base.min(axis=0) + base.max(axis=0)) / 2
    return np.array([x, y, mesh.convex_hull.center_mass[2]])


def _body_states(p, client: int, bodies: dict) -> np.ndarray:
    """(N, 7) positions and unit quaternions of the dynamic bodies."""
    return np.array([[*pos, *quat] for pos, quat in (
        p.getBasePositionAndOrientation(body, physicsClientId=client)
        for body, _ in bodies.values())], dtype=float)


def _mean_speed(before: np.ndarray, after: np.ndarray, seconds: float) -> float:
    """The largest mean linear (m/s) or angular (rad/s) speed of any body between two states.
    Means over a window, not the speeds of one step: the contact solver's single-step jitter
    (a few cm/s for one step, a fraction of a millimetre) is not motion."""
    linear = np.linalg.norm(after[:, :3] - before[:, :3], axis=1)
    dots = np.clip(np.abs(np.sum(after[:, 3:] * before[:, 3:], axis=1)), 0.0, 1.0)
    angular = 2.0 * np.arccos(dots)
    return float(max(linear.max(), angular.max()) / seconds)


def _add_support(p, client: int, inst: Instance) -> None:
    """A support as static convex hulls of its parts (boards, sides, the books of a bookshelf):
    what stands inside it (on a shelf board, a sofa's seat) touches the parts it would touch."""
    spec = catalog.get_model(inst.model)
    parts = catalog.build_parts(spec, inst.material, catalog.Variation.from_dict(inst.variation))
    quat = quat_from_matrix(inst.pose[:3, :3]).tolist()
    for part in parts:
        extent = part.vertices.max(axis=0) - part.vertices.min(axis=0)
        if extent.min() < 1e-3:  # a sticker or wear patch: flat on a face, nothing to hold
            continue
        shape = p.createCollisionShape(p.GEOM_MESH, vertices=part.vertices.tolist(),
                                       physicsClientId=client)
        p.createMultiBody(0, shape, basePosition=inst.pose[:3, 3].tolist(),
                          baseOrientation=quat, physicsClientId=client)


def _add_standing(p, client: int, inst: Instance, mesh) -> None:
    """A supported instance whose model does not settle (a book in a bookshelf's row): a static
    convex hull where it stands, for the others to rest against."""
    shape = p.createCollisionShape(p.GEOM_MESH, vertices=mesh.vertices.tolist(),
                                   physicsClientId=client)
    p.createMultiBody(0, shape, basePosition=inst.pose[:3, 3].tolist(),
                      baseOrientation=quat_from_matrix(inst.pose[:3, :3]).tolist(),
                      physicsClientId=client)


def _settles(inst: Instance) -> bool:
    return inst.support is not None and catalog.get_model(inst.model).dynamic


def _room_groups(instances: list[Instance]) -> dict[int, list[Instance]]:
    """The instances that settle together, by the room of their support: each room is its own
    world, so the cost grows with the rooms (a contact never crosses a wall)."""
    by_id = {i.id: i for i in instances}
    groups: dict[int, list[Instance]] = {}
    for inst in instances:
        if inst.support is not None:
            groups.setdefault(by_id[inst.support].room, []).append(inst)
    return dict(sorted(groups.items()))


def _settle_world(group: list[Instance], meshes: dict, supports: list[Instance],
                  config: SettleConfig) -> tuple[dict[int, np.ndarray], int, bool]:
    """Final poses (by instance id) of the instances of `group` that settle (`meshes`: theirs,
    by id), dropped onto `supports`, the group's standing instances and the floor in one
    pybullet world; the steps taken and whether every body came to rest."""
    dynamic = [inst for inst in group if _settles(inst)]
    if not dynamic:
        return {}, 0, True
    p = import_pybullet()
    client = p.connect(p.DIRECT)
    try:
        p.setGravity(0, 0, -9.81, physicsClientId=client)
        p.setTimeStep(TIME_STEP, physicsClientId=client)
        _add_static_box(p, client, (-1e3, -1e3, -0.1), (1e3, 1e3, 0.0))  # floor
        for inst in supports:
            _add_support(p, client, inst)
        for inst in group:
            if not _settles(inst):
                _add_standing(p, client, inst, meshes[inst.id])
        bodies = {}
        for inst in dynamic:
            mesh = meshes[inst.id]
            com = centre_of_mass(mesh)
            shape = p.createCollisionShape(p.GEOM_MESH, vertices=(mesh.vertices - com).tolist(),
                                           physicsClientId=client)
            start = inst.pose @ make_pose(np.eye(3), com)
            quat = quat_from_matrix(start[:3, :3])
            body = p.createMultiBody(catalog.get_model(inst.model).mass, shape,
                                     basePosition=start[:3, 3].tolist(),
                                     baseOrientation=quat.tolist(), physicsClientId=client)
            p.changeDynamics(body, -1, lateralFriction=0.8, rollingFriction=0.001,
                             physicsClientId=client)
            bodies[inst.id] = (body, com)
        steps, calm_windows = 0, 0
        previous = _body_states(p, client, bodies)
        while steps < config.max_steps and calm_windows < 2:  # two calm windows in a row
            for _ in range(config.rest_steps):
                p.stepSimulation(physicsClientId=client)
            steps += config.rest_steps
            current = _body_states(p, client, bodies)
            calm = _mean_speed(previous, current, config.rest_steps * TIME_STEP) \
                < config.speed_threshold
            calm_windows = calm_windows + 1 if calm else 0
            previous = current
        poses = {}
        for inst_id, (body, com) in bodies.items():
            pos, quat = p.getBasePositionAndOrientation(body, physicsClientId=client)
            com_pose = make_pose(matrix_from_quat(np.array(quat)), np.array(pos))
            poses[inst_id] = com_pose @ make_pose(np.eye(3), -com)
        return poses, steps, calm_windows >= 2
    finally:
        p.disconnect(client)


def settle(instances: list[Instance], config: SettleConfig = SettleConfig()
           ) -> tuple[list[Instance], SettleReport]:
    """Final poses of the dynamic instances (those with a support); others are unchanged.
    Each room settles in its own world (SettleReport.steps: the most any room took)."""
    by_id = {i.id: i for i in instances}
    meshes = {i.id: _instance_mesh(i) for i in instances if i.support is not None}
    poses: dict[int, np.ndarray] = {}
    steps, settled = 0, True
    for group in _room_groups(instances).values():
        supports = [by_id[k] for k in sorted({i.support for i in group})]
        room_poses, room_steps, room_settled = _settle_world(group, meshes, supports, config)
        poses.update(room_poses)
        steps, settled = max(steps, room_steps), settled and room_settled
    out, dropped = [], []
    for inst in instances:
        if inst.id not in poses:
            out.append(inst)
            continue
        pose = poses[inst.id]
        if pose[2, 3] < surface_height(by_id[inst.support], inst.surface or "top") \
                - config.fell_tolerance:
            dropped.append(inst.id)
            continue
        v = meshes[inst.id].vertices @ pose[:3, :3].T + pose[:3, 3]
        aabb = (tuple(map(float, v.min(0))), tuple(map(float, v.max(0))))
        out.append(Instance(inst.id, inst.cls, inst.model, inst.material, inst.variation,
                            inst.room, pose, aabb, inst.support, inst.colour, inst.surface))
    return out, SettleReport(steps, settled, tuple(dropped))
