"""Placement on support surfaces and walls, for catalog entries of any class: the geometry that
simgen.pipeline.furnish uses to put clutter (and monitors, lamps, plants) on desk, table, cabinet and
shelf tops, and picture frames and clocks on walls.

A support's surfaces are found by name in its own mesh, so any model registered with
`support=True` (procedural or user-made) works: `top` is the union of its upward faces at the
support height, less a margin and less whatever rises above it (an accessory). An object is
accepted on a surface when its oriented footprint lies inside the usable top and its world
bounding box keeps `GAP` of clearance from every other instance's box (the check the settled
scene is held to, so that small motions during settling cannot make two objects interpenetrate).
The object starts `DROP_HEIGHT` above the top; simgen.pipeline.settle drops it with pybullet.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np
from shapely.geometry import MultiPoint, Polygon, box
from shapely.ops import unary_union

from simgen import catalog
from simgen.scene import Instance

DROP_HEIGHT = 0.03  # metres above the support at which small objects start to fall
SURFACE_MARGIN = 0.02  # metres kept free along the edges of a top
GAP = 0.01  # metres between the world boxes of neighbouring objects on supports


@dataclass
class Placed:
    instance: Instance
    footprint: Polygon
    z0: float
    z1: float
    local_bounds: np.ndarray  # (2, 3) mesh bounds in the object frame
    surfaces: dict[str, Surface] = field(default_factory=dict)  # by name, for supports


def footprint_of(mesh: catalog.Geometry, pose: np.ndarray) -> tuple[Polygon, float, float]:
    """Oriented 2-D footprint (the local bounding box turned by the pose) and world z range."""
    (x0, y0, z0), (x1, y1, z1) = mesh.bounds
    corners = np.array([[x0, y0, 0, 1], [x1, y0, 0, 1], [x1, y1, 0, 1], [x0, y1, 0, 1]]) @ pose.T
    return Polygon(corners[:, :2]), float(pose[2, 3] + z0), float(pose[2, 3] + z1)


def world_aabb(mesh: catalog.Geometry, pose: np.ndarray) -> tuple[tuple, tuple]:
    v = mesh.vertices @ pose[:3, :3].T + pose[:3, 3]
    return tuple(map(float, v.min(0))), tuple(map(float, v.max(0)))


def collides(fp: Polygon, z0: float, z1: float, placed: Iterable[Placed], tol: float = 1e-4
             ) -> bool:
    """True when the upright box (footprint, z0..z1) overlaps a placed instance's box."""
    x0, y0, x1, y1 = fp.bounds
    for p in placed:
        if not (z0 < p.z1 - tol and p.z0 < z1 - tol):
            continue
        px0, py0, px1, py1 = p.footprint.bounds
        if px0 > x1 or x0 > px1 or py0 > y1 or y0 > py1:
            continue  # apart in x or y: no common area (and no shapely call)
        if fp.intersection(p.footprint).area > tol:
            return True
    return False


def boxes_clear(aabb: tuple[tuple, tuple], others: Iterable[tuple[tuple, tuple]],
                gap: float = GAP) -> bool:
    """True when world box `aabb` keeps `gap` from every other box along at least one axis.
    `others`: (lo, hi) pairs, or their (N, 2, 3) array."""
    boxes = np.asarray(others if isinstance(others, np.ndarray) else list(others), dtype=float)
    if not boxes.size:
        return True
    lo, hi = np.asarray(aabb, dtype=float)
    overlap = np.minimum(hi, boxes[:, 1]) - np.maximum(lo, boxes[:, 0])
    return not bool(np.any(np.all(overlap > -gap, axis=1)))


def top_polygon(mesh: catalog.Geometry, top: float, margin: float = SURFACE_MARGIN):
    """The usable top of a support mesh (its frame): the upward faces at height `top`, shrunk by
    `margin`, less the region under anything that rises more than 3 mm above it."""
    tri = mesh.vertices[mesh.faces]
    flat = np.all(np.abs(tri[:, :, 2] - top) < 1e-6, axis=1)
    normal_z = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])[:, 2]
    pieces = [Polygon(t[:, :2]) for t in tri[flat & (normal_z > 0)]]
    surface = unary_union([p for p in pieces if p.area > 1e-12])
    above = tri[np.any(tri[:, :, 2] > top + 0.003, axis=1) & np.any(tri[:, :, 2] > top - 0.05,
                                                                     axis=1)]
    if len(above):
        surface = surface.difference(MultiPoint(above[:, :, :2].reshape(-1, 2)).convex_hull
                                     .buffer(margin))
    return surface.buffer(-margin)


@dataclass(frozen=True)
class Surface:
    """A named support surface: its world height, the support's pose, and the usable polygon
    in the support's frame."""

    support: int  # instance id
    name: str
    z: float
    pose: np.ndarray  # support object-to-world
    region: Polygon  # usable area, support frame
    headroom: float = float("inf")  # free height above the surface (to the shelf board above)

    @property
    def rect(self) -> tuple[float, float, float, float]:
        return tuple(float(b) for b in self.region.bounds)  # type: ignore[return-value]

    def to_local(self, pose_world: np.ndarray) -> tuple[float, float, float]:
        """(x, y, yaw) of a world pose in the support's frame."""
        local = np.linalg.inv(self.pose) @ pose_world
        return float(local[0, 3]), float(local[1, 3]), float(np.arctan2(local[1, 0], local[0, 0]))

    def world_pose(self, x: float, y: float, yaw: float, lift: float = DROP_HEIGHT) -> np.ndarray:
        """World pose of an object at (x, y, yaw) on the surface, `lift` above it."""
        c, s = np.cos(yaw), np.sin(yaw)
        local = np.array([[c, -s, 0, x], [s, c, 0, y], [0, 0, 1, 0], [0, 0, 0, 1.0]])
        pose = self.pose @ local
        pose[2, 3] = self.z + lift
        return pose


def surfaces_of(inst: Instance, mesh: catalog.Geometry) -> dict[str, Surface]:
    """The named surfaces of an instance (`mesh`: its mesh in its own frame): its top where the
    model is a support, and the model's ledges (shelf boards, a seat); empty when others cannot
    stand on it. Only instances standing on the floor carry others (settling keeps them
    static)."""
    if inst.support is not None:
        return {}
    spec = catalog.get_model(inst.model)
    variation = catalog.Variation.from_dict(inst.variation)
    out = {}
    if spec.support_height is not None:
        height = catalog.instance_support_height(spec, variation)
        region = top_polygon(mesh, height)
        if not region.is_empty:
            out["top"] = Surface(inst.id, "top", float(inst.pose[2, 3] + height), inst.pose,
                                 region)
    for ledge in catalog.instance_ledges(spec, variation):
        region = box(*ledge.rect).buffer(-SURFACE_MARGIN)
        if not region.is_empty:
            out[ledge.name] = Surface(inst.id, ledge.name, float(inst.pose[2, 3] + ledge.z),
                                      inst.pose, region, ledge.headroom)
    return out


def surfaces_named(surfaces: dict[str, Surface], kind: str) -> list[Surface]:
    """The surfaces of one kind: `kind` itself ("top", "seat") and its numbered ones ("shelf"
    gives shelf_0, shelf_1, ...), in the model's order."""
    return [s for name, s in surfaces.items() if catalog.surface_kind(name) == kind]


def surface_height(support: Instance, name: str) -> float:
    """World z of the named surface of a support (supports stand upright on the floor)."""
    spec = catalog.get_model(support.model)
    variation = catalog.Variation.from_dict(support.variation)
    if name == "top":
        height = catalog.instance_support_height(spec, variation)
        if height is None:
            raise ValueError(f"{support.model!r} has no top that others stand on")
        return float(support.pose[2, 3] + height)
    for ledge in catalog.instance_ledges(spec, variation):
        if ledge.name == name:
            return float(support.pose[2, 3] + ledge.z)
    raise ValueError(f"{support.model!r} has no surface {name!r}")


def local_footprint(mesh: catalog.Geometry, x: float, y: float, yaw: float) -> Polygon:
    """The object's bounding rectangle at (x, y, yaw) in the support's frame."""
    (x0, y0, _), (x1, y1, _) = mesh.bounds
    c, s = np.cos(yaw), np.sin(yaw)
    # affine_transform(box(x0, y0, x1, y1), [c, -s, s, c, x, y]) to the last bit (the same
    # products and sums, in box's corner order), without its two shapely round trips
    bx = np.array([x1, x1, x0, x0, x1])
    by = np.array([y0, y1, y1, y0, y0])
    return Polygon(np.stack([c * bx + -s * by + x, s * bx + c * by + y]).T)


def place_on_surface(surface: Surface, mesh: catalog.Geometry, candidates: Iterable,
                     others: Iterable[Placed]) -> np.ndarray | None:
    """The world pose of the first candidate (x, y, yaw in the surface frame) whose footprint
    lies inside the usable top and whose box keeps clear of every other instance (the support
    itself excepted: its top is below the drop height)."""
    others = [p for p in others if p.instance.id != surface.support]
    boxes = np.array([p.instance.aabb for p in others], dtype=float).reshape(-1, 2, 3)
    if mesh.bounds[1, 2] - mesh.bounds[0, 2] + DROP_HEIGHT + GAP > surface.headroom:
        return None  # too tall to be dropped in under the board above
    for x, y, yaw in candidates:
        # the cheap test first: a candidate must pass all three
        pose = surface.world_pose(x, y, yaw)
        if not boxes_clear(world_aabb(mesh, pose), boxes):
            continue
        if not surface.region.contains(local_footprint(mesh, x, y, yaw)):
            continue
        # The oriented boxes too (their corners can stand out of a round object's world box),
        # at the height the object will rest at.
        fp, z0, z1 = footprint_of(mesh, pose)
        if not collides(fp.buffer(GAP, join_style=2), z0 - DROP_HEIGHT - GAP, z1, others):
            return pose
    return None


def wall_mounted_height(spec: catalog.ModelSpec, rng: np.random.Generator) -> float:
    """Where the bottom of a wall-mounted instance hangs: the model's mount height, +-5 cm."""
    assert spec.mount_height is not None
    return float(spec.mount_height + rng.uniform(-0.05, 0.05))


def fits_on_wall(fp: Polygon, z0: float, z1: float, inside: Polygon, keepout, ceiling: float,
                 placed: Iterable[Placed]) -> bool:
    """A wall-mounted object fits when it lies inside the room's walls (`inside`: their polygon
    grown by 1e-6 against rounding, wall_reach), clear of every door zone, below the ceiling
    less 10 cm, and clear of every other instance."""
    return (z1 < ceiling - 0.1 and inside.contains(fp) and fp.intersection(keepout).area < 1e-6
            and not collides(fp, z0, z1, placed))


def wall_reach(walls: Polygon) -> Polygon:
    """The region a wall-mounted footprint must lie in: the room's walls grown by 1e-6."""
    return walls.buffer(1e-6)
