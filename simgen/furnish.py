"""Stage 2: furniture. Rule-based placement per room (rows of desks, chairs at tables and desks,
storage against walls, small objects on surfaces), with a 2-D footprint + height-interval
collision check so that no two instances interpenetrate. Small objects placed `on` a support
are left a few centimetres above it; the settle stage drops them with pybullet."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh
from shapely.geometry import Polygon, box
from shapely.ops import unary_union

from simgen import catalog
from simgen.config import FurnitureRule, Preset, RoomProgram
from simgen.geometry import pose_from_xy_yaw
from simgen.scene import Door, FloorPlan, Instance, Rect, Room

DROP_HEIGHT = 0.03  # metres above the support at which small objects start to fall
DOOR_KEEPOUT_DEPTH = 1.0  # free floor in front of each door, metres
WALL_GAP = 0.02
MAX_TRIES = 60

CLASS_COLOURS = {  # preview colours, stable per class
    "chair": (0.12, 0.47, 0.71), "office_chair": (1.0, 0.5, 0.05), "table": (0.17, 0.63, 0.17),
    "desk": (0.84, 0.15, 0.16), "sofa": (0.58, 0.4, 0.74), "bed": (0.55, 0.34, 0.29),
    "bookshelf": (0.89, 0.47, 0.76), "cabinet": (0.5, 0.5, 0.5), "monitor": (0.74, 0.74, 0.13),
    "lamp": (0.09, 0.75, 0.81), "plant": (0.2, 0.8, 0.3), "bin": (0.3, 0.3, 0.3),
}


@dataclass
class Placed:
    instance: Instance
    footprint: Polygon
    z0: float
    z1: float
    local_bounds: np.ndarray  # (2, 3) mesh bounds in the object frame


def footprint_of(mesh: trimesh.Trimesh, pose: np.ndarray) -> tuple[Polygon, float, float]:
    """Oriented 2-D footprint (the local bounding box turned by the pose) and world z range."""
    (x0, y0, z0), (x1, y1, z1) = mesh.bounds
    corners = np.array([[x0, y0, 0, 1], [x1, y0, 0, 1], [x1, y1, 0, 1], [x0, y1, 0, 1]]) @ pose.T
    return Polygon(corners[:, :2]), float(pose[2, 3] + z0), float(pose[2, 3] + z1)


def world_aabb(mesh: trimesh.Trimesh, pose: np.ndarray) -> tuple[tuple, tuple]:
    v = mesh.vertices @ pose[:3, :3].T + pose[:3, 3]
    return tuple(map(float, v.min(0))), tuple(map(float, v.max(0)))


def collides(fp: Polygon, z0: float, z1: float, placed: list[Placed], tol: float = 1e-4) -> bool:
    for p in placed:
        if z0 < p.z1 - tol and p.z0 < z1 - tol and fp.intersection(p.footprint).area > tol:
            return True
    return False


def door_keepouts(room: Room, doors: list[Door]) -> list[Polygon]:
    zones = []
    for d in doors:
        if room.id not in d.rooms:
            continue
        x, y = d.centre
        h = d.width / 2 + 0.2
        k = DOOR_KEEPOUT_DEPTH
        if d.axis == "x":
            zones.append(box(x - k, y - h, x + k, y + h))
        else:
            zones.append(box(x - h, y - k, x + h, y + k))
    return zones


class RoomFurnisher:
    """Places the furniture of one room; holds the partial state while the rules run."""

    def __init__(self, room: Room, plan: FloorPlan, preset: Preset, rng: np.random.Generator,
                 next_id: int):
        self.room = room
        self.preset = preset
        self.rng = rng
        self.next_id = next_id
        self.inner: Rect = room.rect.inset(plan.wall_thickness / 2 + WALL_GAP)
        self.inner_poly = box(self.inner.x0, self.inner.y0, self.inner.x1, self.inner.y1)
        self.keepout = unary_union(door_keepouts(room, list(plan.doors)))
        self.placed: list[Placed] = []
        self.by_class: dict[str, list[Placed]] = {}

    # --- model choice ---------------------------------------------------------------------

    def choose_models(self, rule: FurnitureRule) -> list[tuple[catalog.ModelSpec, str]]:
        models = list(catalog.models_of(rule.cls))
        want_surface = rule.on is not None
        fitting = [m for m in models if (m.placement == "surface") == want_surface] or models
        n = min(rule.models, len(fitting))
        picks = self.rng.choice(len(fitting), size=n, replace=False)
        out = []
        for i in picks:
            m = fitting[int(i)]
            out.append((m, m.materials[int(self.rng.integers(len(m.materials)))].name))
        return out

    def make_candidate(self, model: catalog.ModelSpec, material: str
                       ) -> tuple[trimesh.Trimesh, dict]:
        variation = catalog.sample_variation(self.rng, self.preset.twin_variation, model)
        return catalog.build_mesh(model, material, variation), variation.to_dict()

    # --- acceptance -----------------------------------------------------------------------

    def fits_floor(self, fp: Polygon, z0: float, z1: float) -> bool:
        return (self.inner_poly.contains(fp) and fp.intersection(self.keepout).area < 1e-6
                and not collides(fp, z0, z1, self.placed))

    def accept(self, model: catalog.ModelSpec, material: str, mesh: trimesh.Trimesh,
               variation: dict, pose: np.ndarray, support: int | None = None) -> Placed:
        fp, z0, z1 = footprint_of(mesh, pose)
        inst = Instance(self.next_id, model.cls, model.name, material, variation, self.room.id,
                        pose, world_aabb(mesh, pose), support,
                        CLASS_COLOURS.get(model.cls, (0.5, 0.5, 0.5)))
        self.next_id += 1
        placed = Placed(inst, fp, z0, z1, mesh.bounds.copy())
        self.placed.append(placed)
        self.by_class.setdefault(model.cls, []).append(placed)
        return placed

    def try_poses(self, model, material, poses) -> Placed | None:
        """Place one instance at the first candidate pose that fits (floor objects)."""
        mesh, variation = self.make_candidate(model, material)
        for pose in poses:
            fp, z0, z1 = footprint_of(mesh, pose)
            if self.fits_floor(fp, z0, z1):
                return self.accept(model, material, mesh, variation, pose)
        return None

    # --- pose generators ------------------------------------------------------------------

    def wall_poses(self, model: catalog.ModelSpec, n: int):
        """Back against a random wall (front, +y in the object frame, faces the room)."""
        r = self.inner
        _, depth, _ = model.size
        for _ in range(n):
            side = int(self.rng.integers(4))
            u = float(self.rng.uniform(0.0, 1.0))
            off = depth / 2 + 0.005
            if side == 0:
                yield pose_from_xy_yaw(r.x0 + u * r.width, r.y0 + off, 0.0, 0.0)
            elif side == 1:
                yield pose_from_xy_yaw(r.x0 + u * r.width, r.y1 - off, 0.0, np.pi)
            elif side == 2:
                yield pose_from_xy_yaw(r.x1 - off, r.y0 + u * r.depth, 0.0, np.pi / 2)
            else:
                yield pose_from_xy_yaw(r.x0 + off, r.y0 + u * r.depth, 0.0, -np.pi / 2)

    def free_poses(self, n: int, corner_bias: float = 0.6):
        r = self.inner
        for _ in range(n):
            if self.rng.random() < corner_bias:
                cx = r.x0 + 0.4 if self.rng.random() < 0.5 else r.x1 - 0.4
                cy = r.y0 + 0.4 if self.rng.random() < 0.5 else r.y1 - 0.4
                x, y = cx + self.rng.normal(0, 0.3), cy + self.rng.normal(0, 0.3)
            else:
                x, y = self.rng.uniform(r.x0, r.x1), self.rng.uniform(r.y0, r.y1)
            yield pose_from_xy_yaw(float(x), float(y), 0.0, float(self.rng.uniform(-np.pi, np.pi)))

    def centre_poses(self, n: int):
        cx, cy = self.inner.centre
        base_yaw = 0.0 if self.inner.width >= self.inner.depth else np.pi / 2
        for i in range(n):
            s = 0.0 if i == 0 else 0.4
            yield pose_from_xy_yaw(cx + float(self.rng.normal(0, s)),
                                   cy + float(self.rng.normal(0, s)), 0.0, base_yaw)

    def row_grid(self, model: catalog.ModelSpec, along_x: bool, flip: bool) -> list[np.ndarray]:
        """Desk slots in rows all facing the same way. Each row leaves room for its chairs and
        an aisle behind them, and the rows stop short of the walls so the aisles connect."""
        w, d, _ = model.size
        end_gap, chair_and_aisle = 1.0, 1.9
        r = self.inner
        length, span = (r.width, r.depth) if along_x else (r.depth, r.width)
        usable = length - 2 * end_gap
        per_row = max(int((usable + 0.05) // (w + 0.05)), 1)
        pitch_row = d + chair_and_aisle
        rows = max(int((span - 0.3) // pitch_row), 1)
        poses = []
        for j in range(rows):
            for i in range(per_row):
                a = end_gap + (i + 0.5) * (usable / per_row)
                b = 0.3 + d / 2 + j * pitch_row
                if along_x:  # desks face +y (or -y when flipped, rows from the far wall)
                    y, yaw = (r.y1 - b, np.pi) if flip else (r.y0 + b, 0.0)
                    poses.append(pose_from_xy_yaw(r.x0 + a, y, 0.0, yaw))
                else:
                    x, yaw = (r.x0 + b, -np.pi / 2) if flip else (r.x1 - b, np.pi / 2)
                    poses.append(pose_from_xy_yaw(x, r.y0 + a, 0.0, yaw))
        return poses

    def row_poses(self, model: catalog.ModelSpec) -> list[np.ndarray]:
        """The row grid (of four orientations) with the most slots clear of doors and walls."""
        w, d, h = model.size

        def free_slots(poses):
            ok = 0
            for pose in poses:
                corners = np.array([[-w / 2, -d / 2 - 0.0, 0, 1], [w / 2, -d / 2, 0, 1],
                                    [w / 2, d / 2 + 0.9, 0, 1], [-w / 2, d / 2 + 0.9, 0, 1]])
                fp = Polygon((corners @ pose.T)[:, :2])  # desk plus its chair zone
                ok += self.fits_floor(fp, 0.0, h)
            return ok

        grids = [self.row_grid(model, ax, fl) for ax in (True, False) for fl in (False, True)]
        return max(grids, key=free_slots)

    # --- rules ----------------------------------------------------------------------------

    def apply(self, rule: FurnitureRule) -> None:
        choices = self.choose_models(rule)
        if rule.on is not None:
            self.apply_on(rule, choices)
        elif rule.per is not None and choices[0][0].placement == "seat":
            self.apply_seats(rule, choices)
        else:
            self.apply_floor(rule, choices)

    def count_for(self, rule: FurnitureRule) -> int:
        n = int(self.rng.integers(rule.count[0], rule.count[1] + 1))
        if rule.per is not None:
            return n * len(self.by_class.get(rule.per, []))
        return n

    def apply_floor(self, rule: FurnitureRule, choices) -> None:
        count = self.count_for(rule)
        arrangement = rule.arrangement
        if arrangement == "auto":
            placement = choices[0][0].placement
            arrangement = {"wall": "wall", "table": "centre", "desk": "rows" if count >= 3
                           else "wall"}.get(placement, "free")
        if arrangement == "rows":
            placed = 0
            for pose in self.row_poses(choices[0][0]):
                if placed == count:
                    break
                model, material = choices[placed % len(choices)]
                placed += self.try_poses(model, material, [pose]) is not None
            return
        for k in range(count):
            model, material = choices[k % len(choices)]
            if arrangement == "wall":
                poses = self.wall_poses(model, MAX_TRIES)
            elif arrangement == "centre":
                poses = self.centre_poses(MAX_TRIES)
            else:
                poses = self.free_poses(MAX_TRIES)
            self.try_poses(model, material, poses)

    def apply_seats(self, rule: FurnitureRule, choices) -> None:
        """Chairs facing their table or desk: in front of a desk, around a table."""
        per_target = int(self.rng.integers(rule.count[0], rule.count[1] + 1))
        k = 0
        for target in list(self.by_class.get(rule.per, [])):
            (tx0, ty0, _), (tx1, ty1, _) = target.local_bounds
            is_desk = target.instance.cls == "desk"
            # Slots in the target frame: (x, y, facing yaw in the target frame).
            if is_desk:
                slots = [((tx0 + tx1) / 2, ty1, -np.pi / 2)]
            else:
                slots = _table_slots(tx0, tx1, ty0, ty1, per_target)
            for sx, sy, toward in slots[:per_target]:
                model, material = choices[k % len(choices)]
                k += 1
                mesh, variation = self.make_candidate(model, material)
                (cx0, cy0, _), (cx1, cy1, _) = mesh.bounds
                half_depth = (cy1 - cy0) / 2
                for gap in (0.08, 0.15, 0.25, 0.35):
                    # Chair front (+y) must face the target: yaw so that +y points along
                    # `toward + pi` (from the chair back to the target).
                    out_dir = np.array([np.cos(toward + np.pi), np.sin(toward + np.pi)])
                    local = np.array([sx, sy]) + out_dir * (gap + half_depth)
                    yaw_local = toward + np.pi / 2 + np.pi + float(self.rng.normal(0, 0.12))
                    pose = target.instance.pose @ pose_from_xy_yaw(local[0], local[1], 0.0,
                                                                   yaw_local)
                    pose[2, 3] = 0.0
                    fp, z0, z1 = footprint_of(mesh, pose)
                    if self.fits_floor(fp, z0, z1):
                        self.accept(model, material, mesh, variation, pose)
                        break

    def apply_on(self, rule: FurnitureRule, choices) -> None:
        supports = list(self.by_class.get(rule.on, []))
        if not supports:
            return
        if rule.per is not None:
            per = int(self.rng.integers(rule.count[0], rule.count[1] + 1))
            targets = [s for s in supports for _ in range(per)]
        else:
            n = int(self.rng.integers(rule.count[0], rule.count[1] + 1))
            targets = [supports[int(self.rng.integers(len(supports)))] for _ in range(n)]
        for k, support in enumerate(targets):
            model, material = choices[k % len(choices)]
            self.place_on(model, material, support)

    def place_on(self, model, material, support: Placed) -> Placed | None:
        spec = catalog.get_model(support.instance.model)
        if spec.support_height is None:
            return None
        top = support.instance.pose[2, 3] + catalog.instance_support_height(
            spec, catalog.Variation.from_dict(support.instance.variation))
        mesh, variation = self.make_candidate(model, material)
        (ox0, oy0, _), (ox1, oy1, _) = mesh.bounds
        (sx0, sy0, _), (sx1, sy1, _) = support.local_bounds
        margin = 0.03
        for attempt in range(MAX_TRIES):
            hx = max((sx1 - sx0) / 2 - (ox1 - ox0) / 2 - margin, 0.0)
            hy = max((sy1 - sy0) / 2 - (oy1 - oy0) / 2 - margin, 0.0)
            lx = (sx0 + sx1) / 2 + float(self.rng.uniform(-hx, hx))
            if model.cls == "monitor" and attempt < MAX_TRIES // 2:
                ly = (sy0 + sy1) / 2 - hy * float(self.rng.uniform(0.5, 1.0))  # back of the desk
                yaw = float(self.rng.normal(0, 0.1))
            else:
                ly = (sy0 + sy1) / 2 + float(self.rng.uniform(-hy, hy))
                yaw = float(self.rng.uniform(-np.pi, np.pi))
            pose = support.instance.pose @ pose_from_xy_yaw(lx, ly, 0.0, yaw)
            pose[2, 3] = top + DROP_HEIGHT
            fp, z0, z1 = footprint_of(mesh, pose)
            if support.footprint.buffer(1e-6).contains(fp) and not collides(fp, z0, z1,
                                                                            self.placed):
                return self.accept(model, material, mesh, variation, pose,
                                   support=support.instance.id)
        return None


def _table_slots(x0, x1, y0, y1, n):
    """Seat slots around a rectangular table, long sides first, evenly spaced."""
    long_is_x = (x1 - x0) >= (y1 - y0)
    slots = []
    per_long = max(int(round(n / 2 - (0.5 if n > 4 else 0))), 1) if n > 1 else 1
    for i in range(per_long):
        t = (i + 0.5) / per_long
        if long_is_x:
            x = x0 + t * (x1 - x0)
            slots += [(x, y1, -np.pi / 2), (x, y0, np.pi / 2)]
        else:
            y = y0 + t * (y1 - y0)
            slots += [(x1, y, np.pi), (x0, y, 0.0)]
    if long_is_x:
        slots += [(x1, (y0 + y1) / 2, np.pi), (x0, (y0 + y1) / 2, 0.0)]
    else:
        slots += [((x0 + x1) / 2, y1, -np.pi / 2), ((x0 + x1) / 2, y0, np.pi / 2)]
    return slots


def furnish_room(room: Room, program: RoomProgram, plan: FloorPlan, preset: Preset,
                 rng: np.random.Generator, next_id: int) -> list[Instance]:
    f = RoomFurnisher(room, plan, preset, rng, next_id)
    for rule in program.furniture:
        f.apply(rule)
    return [p.instance for p in f.placed]


def keep_doors_reachable(plan: FloorPlan, instances: list[Instance], min_clear: float
                         ) -> list[Instance]:
    """Remove furniture (latest placed first) until every door can be reached from every other
    with `min_clear` of clearance, so that a trajectory can visit every room. A removal takes
    whatever stands on the item with it. Each trial updates the reachability around the item
    only, so the cost grows with the rooms, not with their square."""
    from simgen.freespace import DoorReachability

    state = DoorReachability(plan, instances, min_clear)
    floor_by_room: dict[int, list[tuple[int, Instance]]] = {}
    for k, inst in enumerate(instances):
        if inst.support is None:
            floor_by_room.setdefault(inst.room, []).append((k, inst))
    removed: set[int] = set()
    bad = state.disconnected()
    while bad:
        rooms = {state.probes[i][0] for i in bad}
        candidates = sorted((ki for r in rooms for ki in floor_by_room.get(r, [])
                             if ki[1].id not in removed), key=lambda ki: ki[0], reverse=True)
        for _, cand in candidates:
            state.remove(cand)
            still_bad = state.disconnected()
            if len(still_bad) < len(bad):
                removed.add(cand.id)
                bad = still_bad
                break
            state.undo()
        else:
            break  # nothing removable helps: the plan itself is too tight; trajectories say so
    return [i for i in instances if i.id not in removed and i.support not in removed]


def renumber(instances: list[Instance]) -> list[Instance]:
    """Ids 1..N in placement order, supports remapped."""
    new_id = {inst.id: k + 1 for k, inst in enumerate(instances)}
    for inst in instances:
        inst.id = new_id[inst.id]
        inst.support = None if inst.support is None else new_id[inst.support]
    return instances


def furnish(plan: FloorPlan, preset: Preset, rng: np.random.Generator) -> list[Instance]:
    from simgen.freespace import CELL

    programs = {rp.type: rp for rp in preset.room_programs}
    instances: list[Instance] = []
    for room in plan.rooms:
        instances += furnish_room(room, programs[room.type], plan, preset, rng,
                                  next_id=len(instances) + 1)
    instances = keep_doors_reachable(plan, instances, preset.trajectory.safety_margin + 2 * CELL)
    return renumber(instances)
