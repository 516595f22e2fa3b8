"""Procedural furniture catalog: classes, models, materials and per-instance variation.

Every model is assembled from trimesh primitives (boxes, cylinders, cones, spheres) in a fixed
design frame, then fitted to its nominal size times the instance's scale. The mesh frame is the
contract with the rest of simgen:

- footprint centred at the origin in x/y, bottom exactly at z = 0;
- front facing +y (seat side of a chair, screen of a monitor, doors of a cabinet, open side of
  a bookshelf); a wall-placed model's back is at -y;
- at the identity variation the bounding box of the mesh is exactly `ModelSpec.size`; with a
  `Variation.scale` it is exactly `size * scale` before decorations. Stickers and wear stand at
  most 1.5 mm off a face; accessories stay inside the footprint but may rise above a support's top
  (a mug on a table).

Per-instance variation (colour shift, wear patches, a sticker, a scale change, an accessory) is
geometry with face colours, seeded only by `Variation.pattern_seed`: the same inputs give the
same arrays, and the identity variation gives the same mesh for every instance.
"""

from __future__ import annotations

import colorsys
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from functools import cache, partial
from typing import Any

import numpy as np
import trimesh

Vec3 = tuple[float, float, float]
RGB = tuple[float, float, float]

PLACEMENTS = ("wall", "free", "table", "desk", "seat", "surface")

# Section counts: enough to read as round at room scale, few enough to render fast.
ROUND_SECTIONS = 16
THIN_SECTIONS = 8
MAX_COLOUR_SHIFT = 0.12
MAX_SCALE_CHANGE = 0.04
MAX_WEAR_PATCHES = 5
# Offsets of surface decorations from their face: wear lies under stickers, both clear of the
# face by more than the depth buffer resolves at room distances.
WEAR_OFFSET = 0.0004
STICKER_OFFSET = 0.0011
STICKER_THICKNESS = 0.0008


# --------------------------------------------------------------------------------------------
# Public data types


@dataclass(frozen=True)
class Material:
    name: str
    colours: dict[str, RGB]  # part role -> RGB in [0, 1]

    def __hash__(self) -> int:  # the dict field would make the generated hash fail
        return hash((self.name, tuple(sorted(self.colours.items()))))


@dataclass(frozen=True)
class ModelSpec:
    name: str  # "<class>/<model>", globally unique
    cls: str
    size: Vec3  # bounding-box extent (x width, y depth, z height) at the identity variation
    placement: str  # one of PLACEMENTS
    materials: tuple[Material, ...]
    support_height: float | None = None  # z of the top others can stand on, None if no support
    dynamic: bool = False  # small objects settled by physics (surface placements)
    mass: float = 1.0  # kg
    sticker_sites: tuple[str, ...] = ()  # values `Variation.sticker` may take for this model
    accessories: tuple[str, ...] = ()  # values `Variation.accessory` may take for this model

    def material(self, name: str) -> Material:
        for material in self.materials:
            if material.name == name:
                return material
        known = ", ".join(m.name for m in self.materials)
        raise ValueError(f"unknown material {name!r} for model {self.name!r}; known: {known}")


def _float_triple(value: Any, field_name: str) -> Vec3:
    triple = tuple(float(x) for x in value)
    if len(triple) != 3 or not all(math.isfinite(x) for x in triple):
        raise ValueError(f"Variation.{field_name} must be 3 finite numbers, got {value!r}")
    return triple  # type: ignore[return-value]


@dataclass(frozen=True)
class Variation:
    colour_shift: Vec3 = (0.0, 0.0, 0.0)
    scale: Vec3 = (1.0, 1.0, 1.0)
    wear: int = 0  # number of wear patches
    sticker: str | None = None  # sticker site (see ModelSpec.sticker_sites), None = no sticker
    sticker_colour: RGB = (0.0, 0.0, 0.0)
    accessory: str | None = None  # see ModelSpec.accessories, None = no accessory
    pattern_seed: int = 0  # seeds where wear patches, sticker and accessory go

    def __post_init__(self) -> None:
        # Coerce lists (from JSON) to tuples so that equal variations compare and hash equal.
        object.__setattr__(self, "colour_shift", _float_triple(self.colour_shift, "colour_shift"))
        object.__setattr__(self, "scale", _float_triple(self.scale, "scale"))
        object.__setattr__(
            self, "sticker_colour", _float_triple(self.sticker_colour, "sticker_colour"))
        if any(s <= 0.0 for s in self.scale):
            raise ValueError(f"Variation.scale must be positive, got {self.scale}")
        if any(not 0.0 <= c <= 1.0 for c in self.sticker_colour):
            raise ValueError(f"Variation.sticker_colour must be in [0, 1], got "
                             f"{self.sticker_colour}")
        if int(self.wear) != self.wear or self.wear < 0:
            raise ValueError(f"Variation.wear must be an integer >= 0, got {self.wear!r}")
        if int(self.pattern_seed) != self.pattern_seed or self.pattern_seed < 0:
            raise ValueError(
                f"Variation.pattern_seed must be an integer >= 0, got {self.pattern_seed!r}")
        object.__setattr__(self, "wear", int(self.wear))
        object.__setattr__(self, "pattern_seed", int(self.pattern_seed))

    def to_dict(self) -> dict[str, Any]:
        return {
            "colour_shift": list(self.colour_shift),
            "scale": list(self.scale),
            "wear": self.wear,
            "sticker": self.sticker,
            "sticker_colour": list(self.sticker_colour),
            "accessory": self.accessory,
            "pattern_seed": self.pattern_seed,
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Variation:
        known = {f for f in cls.__dataclass_fields__}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"unknown Variation fields {unknown}; known: {sorted(known)}")
        return cls(**dict(d))

    def is_identity(self) -> bool:
        """True when the variation changes nothing (pattern_seed alone has no effect)."""
        return (self.colour_shift == (0.0, 0.0, 0.0) and self.scale == (1.0, 1.0, 1.0)
                and self.wear == 0 and self.sticker is None and self.accessory is None)


@dataclass(frozen=True, eq=False)
class Part:
    """One coloured piece of a built instance (model frame, metres)."""

    role: str  # material role, or "wear", "sticker", "accessory"
    vertices: np.ndarray  # (N, 3) float64
    faces: np.ndarray  # (M, 3) int64
    rgb: RGB


# --------------------------------------------------------------------------------------------
# Geometry: shapes built from cached unit primitives


@dataclass(frozen=True, eq=False)
class _Shape:
    role: str
    vertices: np.ndarray
    faces: np.ndarray
    shade: float = 1.0  # multiplies the material colour (leaf tones, shadowed trims)
    rgb: RGB | None = None  # fixed colour that ignores the material (books, accessories)


@cache
def _template(kind: str, resolution: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Unit primitive: box of side 1, cylinder radius 1 height 1 (z in [-0.5, 0.5]), cone radius 1
    height 1 (z in [0, 1]), unit icosphere. Read-only so that no caller can alter the cache."""
    if kind == "box":
        mesh = trimesh.creation.box(extents=(1.0, 1.0, 1.0))
    elif kind == "cylinder":
        mesh = trimesh.creation.cylinder(radius=1.0, height=1.0, sections=resolution)
    elif kind == "cone":
        mesh = trimesh.creation.cone(radius=1.0, height=1.0, sections=resolution)
    elif kind == "sphere":
        mesh = trimesh.creation.icosphere(subdivisions=resolution)
    else:
        raise ValueError(f"unknown primitive {kind!r}")
    vertices = np.array(mesh.vertices, dtype=np.float64)
    faces = np.array(mesh.faces, dtype=np.int64)
    vertices.setflags(write=False)
    faces.setflags(write=False)
    return vertices, faces


def _rot_x(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _rot_z(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _unit(v: Sequence[float] | np.ndarray) -> np.ndarray:
    a = np.asarray(v, dtype=np.float64)
    return a / np.linalg.norm(a)


def _frame_with_z(direction: np.ndarray) -> np.ndarray:
    """A rotation (columns x', y', z') whose z' is `direction` (unit)."""
    z = _unit(direction)
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = _unit(helper - helper.dot(z) * z)
    return np.stack([x, np.cross(z, x), z], axis=1)


def _placed(template: np.ndarray, scale: Sequence[float], rotation: np.ndarray | None,
            translation: Sequence[float]) -> np.ndarray:
    vertices = template * np.asarray(scale, dtype=np.float64)
    if rotation is not None:
        vertices = vertices @ rotation.T
    return vertices + np.asarray(translation, dtype=np.float64)


def _box(role: str, size: Sequence[float], centre: Sequence[float], *,
         rotation: np.ndarray | None = None, shade: float = 1.0,
         rgb: RGB | None = None) -> _Shape:
    vertices, faces = _template("box")
    return _Shape(role, _placed(vertices, size, rotation, centre), faces, shade, rgb)


def _cylinder(role: str, radius: float, z0: float, z1: float, xy: Sequence[float] = (0.0, 0.0),
              *, radius_top: float | None = None, sections: int = ROUND_SECTIONS,
              shade: float = 1.0, rgb: RGB | None = None) -> _Shape:
    """Vertical cylinder from z0 to z1, or a frustum when `radius_top` differs from `radius`."""
    template, faces = _template("cylinder", sections)
    vertices = template.copy()
    if radius_top is not None:
        top = vertices[:, 2] > 0.0
        vertices[top, :2] *= radius_top / radius
    centre = (xy[0], xy[1], (z0 + z1) / 2.0)
    return _Shape(role, _placed(vertices, (radius, radius, z1 - z0), None, centre), faces,
                  shade, rgb)


def _rod(role: str, start: Sequence[float], end: Sequence[float], radius: float, *,
         sections: int = THIN_SECTIONS, shade: float = 1.0, rgb: RGB | None = None) -> _Shape:
    """Cylinder from `start` to `end` (any direction)."""
    a, b = np.asarray(start, dtype=np.float64), np.asarray(end, dtype=np.float64)
    template, faces = _template("cylinder", sections)
    rotation = _frame_with_z(b - a)
    vertices = _placed(template, (radius, radius, np.linalg.norm(b - a)), rotation, (a + b) / 2)
    return _Shape(role, vertices, faces, shade, rgb)


def _ellipsoid(role: str, radii: Sequence[float], centre: Sequence[float], *,
               rotation: np.ndarray | None = None, subdivisions: int = 1, shade: float = 1.0,
               rgb: RGB | None = None) -> _Shape:
    template, faces = _template("sphere", subdivisions)
    return _Shape(role, _placed(template, radii, rotation, centre), faces, shade, rgb)


def _cone(role: str, radius: float, height: float, base: Sequence[float],
          direction: Sequence[float] = (0.0, 0.0, 1.0), *, sections: int = THIN_SECTIONS,
          shade: float = 1.0, rgb: RGB | None = None) -> _Shape:
    template, faces = _template("cone", sections)
    vertices = _placed(template, (radius, radius, height), _frame_with_z(_unit(direction)), base)
    return _Shape(role, vertices, faces, shade, rgb)


# --------------------------------------------------------------------------------------------
# Assemblies: a model's shapes plus where decorations may go


@dataclass(frozen=True)
class _Panel:
    """A flat visible patch of a face where wear and stickers may go."""

    role: str  # role of the face under it (wear darkens that colour)
    centre: Vec3
    normal: Vec3  # outward
    half: tuple[float, float]  # half extents along u (horizontal) and v (up the face)
    up: Vec3 = (0.0, 0.0, 1.0)  # hint for v; ignored when parallel to the normal

    def axes(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(u, v, n), right-handed, with n the outward normal."""
        n = _unit(self.normal)
        up = np.asarray(self.up, dtype=np.float64)
        if abs(up.dot(n)) > 0.99:
            up = np.array([0.0, 1.0, 0.0])
        v = _unit(up - up.dot(n) * n)
        return np.cross(v, n), v, n


@dataclass(frozen=True)
class _Rest:
    """A horizontal rectangle (top at centre z) where an accessory may lie."""

    centre: Vec3
    half: tuple[float, float]


AccessoryMaker = Callable[[np.random.Generator], list[_Shape]]


@dataclass(frozen=True, eq=False)
class _Assembly:
    shapes: tuple[_Shape, ...]
    panels: Mapping[str, _Panel]
    accessories: Mapping[str, AccessoryMaker] = field(default_factory=dict)


def _face(role: str, centre: Vec3, normal: Vec3, half: tuple[float, float],
          up: Vec3 = (0.0, 0.0, 1.0)) -> _Panel:
    return _Panel(role, centre, normal, half, up)


def _facet(role: str, r0: float, r1: float, z0: float, z1: float, z_centre: float,
           half_v: float, *, sections: int = ROUND_SECTIONS,
           xy: Sequence[float] = (0.0, 0.0)) -> _Panel:
    """The side facet nearest +y of a cylinder or frustum (radius r0 at z0, r1 at z1). Facets are
    flat, so a rigid sticker lies flush on one where it would float off a true curve."""
    half_angle = math.pi / sections
    phi = math.pi / 2 - half_angle  # ring vertices sit at multiples of 2 pi / sections
    radial = np.array((math.cos(phi), math.sin(phi), 0.0))

    def apothem(z: float) -> float:
        return (r0 + (r1 - r0) * (z - z0) / (z1 - z0)) * math.cos(half_angle)

    centre = np.array((xy[0], xy[1], z_centre)) + apothem(z_centre) * radial
    normal = radial * (z1 - z0) + np.array((0.0, 0.0, (r0 - r1) * math.cos(half_angle)))
    narrowest = min(apothem(z_centre - half_v), apothem(z_centre + half_v))
    half_u = 0.8 * narrowest * math.tan(half_angle)
    return _Panel(role, tuple(centre), tuple(_unit(normal)), (half_u, half_v))


PLUS_X: Vec3 = (1.0, 0.0, 0.0)
MINUS_Y: Vec3 = (0.0, -1.0, 0.0)
PLUS_Y: Vec3 = (0.0, 1.0, 0.0)
PLUS_Z: Vec3 = (0.0, 0.0, 1.0)


# --------------------------------------------------------------------------------------------
# Accessories (fixed colours: they are objects of their own, not part of the palette)

CUSHION_COLOURS: tuple[RGB, ...] = (
    (0.78, 0.25, 0.22), (0.93, 0.80, 0.35), (0.30, 0.55, 0.62), (0.55, 0.38, 0.62),
    (0.90, 0.88, 0.82), (0.35, 0.55, 0.30))
BOOK_COLOURS: tuple[RGB, ...] = (
    (0.62, 0.12, 0.12), (0.12, 0.24, 0.48), (0.14, 0.40, 0.22), (0.85, 0.72, 0.25),
    (0.90, 0.88, 0.84), (0.12, 0.12, 0.14), (0.52, 0.32, 0.18), (0.80, 0.42, 0.15),
    (0.42, 0.22, 0.45), (0.30, 0.58, 0.66))
MUG_COLOURS: tuple[RGB, ...] = (
    (0.95, 0.95, 0.93), (0.80, 0.15, 0.15), (0.15, 0.30, 0.60), (0.20, 0.20, 0.22),
    (0.95, 0.75, 0.20))
CABLE_COLOURS: tuple[RGB, ...] = ((0.05, 0.05, 0.05), (0.92, 0.92, 0.90), (0.35, 0.35, 0.36))
BAG_COLOURS: tuple[RGB, ...] = ((0.06, 0.06, 0.07), (0.60, 0.62, 0.64), (0.90, 0.90, 0.88))
TAG_COLOURS: tuple[RGB, ...] = ((0.96, 0.96, 0.94), (0.98, 0.85, 0.20), (0.40, 0.75, 0.95))
MARKER_COLOURS: tuple[RGB, ...] = (
    (0.85, 0.10, 0.10), (0.10, 0.25, 0.80), (0.08, 0.08, 0.08), (0.10, 0.60, 0.20))
COFFEE = (0.23, 0.13, 0.07)
STICK = (0.55, 0.45, 0.30)


def _pick(rng: np.random.Generator, colours: Sequence[RGB]) -> RGB:
    return colours[int(rng.integers(len(colours)))]


def _spot_in(rest: _Rest, rng: np.random.Generator, extent_x: float, extent_y: float
             ) -> tuple[float, float]:
    """A random centre that keeps an object of the given xy extent inside the rest."""
    free_x = max(rest.half[0] - extent_x / 2.0, 0.0)
    free_y = max(rest.half[1] - extent_y / 2.0, 0.0)
    return (rest.centre[0] + rng.uniform(-free_x, free_x),
            rest.centre[1] + rng.uniform(-free_y, free_y))


def _yawed_extent(size_x: float, size_y: float, yaw: float) -> tuple[float, float]:
    c, s = abs(math.cos(yaw)), abs(math.sin(yaw))
    return size_x * c + size_y * s, size_x * s + size_y * c


def _cushion_on(rest: _Rest, rng: np.random.Generator) -> list[_Shape]:
    rx = min(rest.half[0], 0.22) * rng.uniform(0.6, 0.9)
    ry = min(rest.half[1], 0.22) * rng.uniform(0.6, 0.9)
    rz = rng.uniform(0.03, 0.045)
    yaw = rng.uniform(-0.4, 0.4)
    x, y = _spot_in(rest, rng, *_yawed_extent(2 * rx, 2 * ry, yaw))
    centre = (x, y, rest.centre[2] + 0.9 * rz)  # sinks in a little
    return [_ellipsoid("accessory", (rx, ry, rz), centre, rotation=_rot_z(yaw),
                       rgb=_pick(rng, CUSHION_COLOURS))]


def _book_on(rest: _Rest, rng: np.random.Generator) -> list[_Shape]:
    yaw = rng.uniform(-0.5, 0.5)
    size_x = min(rng.uniform(0.15, 0.24), 1.6 * rest.half[0])
    size_y = min(rng.uniform(0.20, 0.28), 1.6 * rest.half[1])
    thickness = rng.uniform(0.02, 0.045)
    x, y = _spot_in(rest, rng, *_yawed_extent(size_x, size_y, yaw))
    return [_box("accessory", (size_x, size_y, thickness),
                 (x, y, rest.centre[2] + thickness / 2), rotation=_rot_z(yaw),
                 rgb=_pick(rng, BOOK_COLOURS))]


@cache
def _mug_handle_template() -> tuple[np.ndarray, np.ndarray]:
    torus = trimesh.creation.torus(major_radius=0.024, minor_radius=0.006, major_sections=8,
                                   minor_sections=6)
    vertices = np.array(torus.vertices) @ _rot_x(math.pi / 2).T  # ring in the x-z plane
    faces = np.array(torus.faces, dtype=np.int64)
    vertices.setflags(write=False)
    faces.setflags(write=False)
    return vertices, faces


def _mug_on(rest: _Rest, rng: np.random.Generator) -> list[_Shape]:
    radius, height = 0.04, rng.uniform(0.085, 0.105)
    x, y = _spot_in(rest, rng, 2 * radius + 0.06, 2 * radius + 0.06)
    z = rest.centre[2]
    colour = _pick(rng, MUG_COLOURS)
    yaw = rng.uniform(0.0, 2.0 * math.pi)
    handle_vertices, handle_faces = _mug_handle_template()
    handle_centre = (x + (radius + 0.008) * math.cos(yaw), y + (radius + 0.008) * math.sin(yaw),
                     z + height / 2)
    handle = _Shape("accessory", _placed(handle_vertices, (1, 1, 1), _rot_z(yaw), handle_centre),
                    handle_faces, rgb=colour)
    return [
        _cylinder("accessory", radius, z, z + height, (x, y), sections=12, rgb=colour),
        _cylinder("accessory", radius - 0.005, z + height, z + height + 0.001, (x, y),
                  sections=12, rgb=COFFEE),
        handle,
    ]


def _cable_along(path: Sequence[Vec3], rng: np.random.Generator, radius: float = 0.004,
                 wander: float = 0.01) -> list[_Shape]:
    """A cable through `path`; inner points wander in x/y so that no two cables match."""
    points = np.array(path, dtype=np.float64)
    points[1:-1, :2] += rng.uniform(-wander, wander, size=(len(points) - 2, 2))
    colour = _pick(rng, CABLE_COLOURS)
    shapes = [_rod("accessory", a, b, radius, sections=6, rgb=colour)
              for a, b in zip(points[:-1], points[1:], strict=True)]
    shapes += [_ellipsoid("accessory", (radius, radius, radius), p, subdivisions=0, rgb=colour)
               for p in points[1:-1]]
    return shapes


def _bag_round(radius: float, z0: float, z1: float, rng: np.random.Generator) -> list[_Shape]:
    """A bin liner folded over a round rim: a thin open ring, so the inside stays visible."""
    ring = trimesh.creation.annulus(r_min=radius, r_max=radius + 0.002, height=z1 - z0,
                                    sections=ROUND_SECTIONS)
    vertices = np.array(ring.vertices) + (0.0, 0.0, (z0 + z1) / 2)
    return [_Shape("accessory", vertices, np.array(ring.faces, dtype=np.int64),
                   rgb=_pick(rng, BAG_COLOURS))]


def _bag_square(size: float, z0: float, z1: float, rng: np.random.Generator) -> list[_Shape]:
    return [_box("accessory", (size, size, z1 - z0), (0.0, 0.0, (z0 + z1) / 2),
                 rgb=_pick(rng, BAG_COLOURS))]


def _plant_tag(rest: _Rest, height: float, rng: np.random.Generator) -> list[_Shape]:
    """A plant label on a stick, pushed into the soil, sized to the plant."""
    label_w, label_h = 0.4 * height, 0.25 * height
    x, y = _spot_in(rest, rng, label_w, 0.01)
    z = rest.centre[2]
    return [
        _rod("accessory", (x, y, z - 0.01), (x, y, z + height), 0.003, sections=6, rgb=STICK),
        _box("accessory", (label_w, 0.004, label_h), (x, y + 0.004, z + height - label_h),
             rgb=_pick(rng, TAG_COLOURS)),
    ]


def _marker_on(rest: _Rest, rng: np.random.Generator) -> list[_Shape]:
    length, radius = 0.13, 0.009
    x, y = _spot_in(rest, rng, length, 2 * radius)
    z = rest.centre[2] + radius
    colour = _pick(rng, MARKER_COLOURS)
    body = (0.92, 0.92, 0.92)
    return [
        _rod("accessory", (x - length / 2, y, z), (x + length / 3, y, z), radius, rgb=body),
        _rod("accessory", (x + length / 3, y, z), (x + length / 2, y, z), radius, rgb=colour),
    ]


# --------------------------------------------------------------------------------------------
# Model builders. Each returns the nominal design, front +y, roughly centred; the fit to the
# exact size happens in one place (`_fit`).


def _chair_four_leg() -> _Assembly:
    w, d, h = 0.46, 0.50, 0.86
    seat_top, seat_t, leg = 0.46, 0.04, 0.035
    xl, yl = w / 2 - leg / 2, d / 2 - leg / 2
    back_w, back_z, back_h = w - 2 * leg, h - 0.16, 0.24
    shapes = [
        _box("seat", (w, d, seat_t), (0, 0, seat_top - seat_t / 2)),
        *[_box("frame", (leg, leg, seat_top - seat_t), (sx * xl, yl, (seat_top - seat_t) / 2))
          for sx in (-1, 1)],
        *[_box("frame", (leg, leg, h), (sx * xl, -yl, h / 2)) for sx in (-1, 1)],
        *[_box("frame", (0.02, d - 2 * leg, 0.025), (sx * xl, 0, 0.16)) for sx in (-1, 1)],
        _box("frame", (w - 2 * leg, 0.02, 0.025), (0, yl, 0.16)),
        _box("seat", (back_w, 0.025, back_h), (0, -yl, back_z)),
        _box("frame", (back_w, 0.03, 0.03), (0, -yl, h - 0.015)),
    ]
    panels = {
        "back": _face("seat", (0, -yl - 0.0125, back_z), MINUS_Y, (back_w / 2 - 0.01, 0.1)),
        "front": _face("seat", (0, -yl + 0.0125, back_z), PLUS_Y, (back_w / 2 - 0.01, 0.1)),
        "side": _face("seat", (w / 2, 0, seat_top - seat_t / 2), PLUS_X,
                      (d / 2 - leg - 0.01, seat_t / 2 - 0.004)),
        "seat": _face("seat", (0, 0, seat_top), PLUS_Z, (w / 2 - leg - 0.01, d / 2 - leg - 0.01)),
    }
    seat = _Rest((0, 0.01, seat_top), (w / 2 - leg - 0.02, d / 2 - leg - 0.03))
    return _Assembly(tuple(shapes), panels, {"cushion": partial(_cushion_on, seat)})


def _chair_ladder_back() -> _Assembly:
    w, d, h = 0.44, 0.47, 0.95
    seat_top, seat_t, r_leg, r_post = 0.46, 0.035, 0.016, 0.019
    xl, yl = w / 2 - r_post, d / 2 - r_post
    slat_z = (seat_top + 0.16, seat_top + 0.29, seat_top + 0.42)
    shapes = [
        _box("seat", (w - 0.01, d - 0.01, seat_t), (0, 0, seat_top - seat_t / 2)),
        *[_cylinder("frame", r_leg, 0, seat_top - seat_t, (sx * xl, yl), sections=12)
          for sx in (-1, 1)],
        *[_cylinder("frame", r_post, 0, h - 0.035, (sx * xl, -yl), sections=12)
          for sx in (-1, 1)],
        *[_ellipsoid("frame", (0.021, 0.021, 0.021), (sx * xl, -yl, h - 0.021))
          for sx in (-1, 1)],
        *[_box("frame", (2 * xl, 0.018, 0.055), (0, -yl, z)) for z in slat_z],
        _rod("frame", (-xl, yl, 0.2), (xl, yl, 0.2), 0.011),
        _rod("frame", (-xl, -yl, 0.2), (xl, -yl, 0.2), 0.011),
        *[_rod("frame", (sx * xl, -yl, 0.14), (sx * xl, yl, 0.14), 0.011) for sx in (-1, 1)],
    ]
    top_slat = slat_z[-1]
    panels = {
        "back": _face("frame", (0, -yl - 0.009, top_slat), MINUS_Y, (xl - 0.04, 0.024)),
        "front": _face("frame", (0, -yl + 0.009, top_slat), PLUS_Y, (xl - 0.04, 0.024)),
        "seat": _face("seat", (0, 0.01, seat_top), PLUS_Z, (xl - 0.03, yl - 0.04)),
    }
    seat = _Rest((0, 0.01, seat_top), (xl - 0.03, yl - 0.04))
    return _Assembly(tuple(shapes), panels, {"cushion": partial(_cushion_on, seat)})


def _chair_stool_back() -> _Assembly:
    h, seat_top, seat_t, seat_r, cy = 0.95, 0.66, 0.045, 0.20, 0.02
    top, foot = 0.12, 0.16
    corners = [(sx, sy) for sx in (-1, 1) for sy in (-1, 1)]
    leg_top = {c: np.array((c[0] * top, cy + c[1] * top, seat_top - seat_t)) for c in corners}
    leg_foot = {c: np.array((c[0] * foot, cy + c[1] * foot, 0.0)) for c in corners}
    ring_t = 0.26 / (seat_top - seat_t)

    def on_leg(c: tuple[int, int]) -> np.ndarray:
        return leg_foot[c] + ring_t * (leg_top[c] - leg_foot[c])

    ring = [((-1, -1), (1, -1)), ((1, -1), (1, 1)), ((1, 1), (-1, 1)), ((-1, 1), (-1, -1))]
    band_y, band_z = -0.205, h - 0.045
    shapes = [
        _cylinder("seat", seat_r, seat_top - seat_t, seat_top, (0, cy)),
        *[_rod("frame", leg_foot[c], leg_top[c], 0.016) for c in corners],
        *[_rod("frame", on_leg(a), on_leg(b), 0.01) for a, b in ring],
        *[_rod("frame", (sx * 0.10, cy - 0.16, seat_top - 0.01), (sx * 0.11, band_y, band_z),
               0.012) for sx in (-1, 1)],
        _box("seat", (0.30, 0.02, 0.09), (0, band_y, band_z)),
    ]
    panels = {
        "back": _face("seat", (0, band_y - 0.01, band_z), MINUS_Y, (0.08, 0.035)),
        "front": _face("seat", (0, band_y + 0.01, band_z), PLUS_Y, (0.08, 0.035)),
        "seat": _face("seat", (0, cy, seat_top), PLUS_Z, (0.12, 0.12)),
    }
    seat = _Rest((0, cy + 0.01, seat_top), (0.11, 0.11))
    return _Assembly(tuple(shapes), panels, {"cushion": partial(_cushion_on, seat)})


def _office_chair(*, base_radius: float, seat: Vec3, seat_top: float, back: Vec3,
                  back_bottom: float, back_y: float, arm_z: float, headrest: bool) -> _Assembly:
    sw, sd, st = seat
    bw, bd, bh = back
    shapes: list[_Shape] = []
    for k in range(5):
        angle = math.pi / 2 + k * 2 * math.pi / 5  # one leg points forward
        direction = np.array((math.cos(angle), math.sin(angle), 0.0))
        tangent = np.array((-direction[1], direction[0], 0.0))
        shapes.append(_box("base", (base_radius, 0.045, 0.03),
                           (*(direction[:2] * base_radius / 2), 0.065), rotation=_rot_z(angle)))
        wheel = direction * base_radius + (0.0, 0.0, 0.025)
        shapes.append(_rod("base", wheel - 0.011 * tangent, wheel + 0.011 * tangent, 0.025,
                           sections=12, shade=0.6))
    column_top = seat_top - st - 0.04
    shapes += [
        _cylinder("base", 0.05, 0.05, 0.10),
        _cylinder("base", 0.028, 0.10, 0.30, shade=0.8),
        _cylinder("frame", 0.02, 0.30, column_top, sections=12),
        _box("frame", (0.22, 0.22, 0.04), (0, 0, column_top + 0.02)),
        _box("seat", (sw, sd, st), (0, 0.02, seat_top - st / 2)),
        _box("frame", (0.07, abs(back_y) - 0.05, 0.025), (0, (back_y - 0.05) / 2, column_top)),
        _box("frame", (0.07, 0.025, back_bottom + 0.1 - column_top),
             (0, back_y - bd / 2 - 0.0125, (column_top + back_bottom + 0.1) / 2)),
        _box("back", (bw, bd, bh), (0, back_y, back_bottom + bh / 2)),
    ]
    back_top = back_bottom + bh
    if headrest:
        shapes += [
            *[_box("frame", (0.03, 0.02, 0.06), (sx * 0.08, back_y, back_top + 0.01))
              for sx in (-1, 1)],
            _box("back", (0.30, 0.07, 0.12), (0, back_y, back_top + 0.09)),
        ]
    arm_x = sw / 2 + 0.03
    for sx in (-1, 1):
        shapes += [
            _box("frame", (0.03, 0.04, arm_z - seat_top + st / 2),
                 (sx * arm_x, -0.02, (arm_z + seat_top - st / 2) / 2)),
            _box("base", (0.07, 0.26, 0.03), (sx * arm_x, 0.0, arm_z + 0.015)),
        ]
    panels = {
        "back": _face("back", (0, back_y - bd / 2, back_bottom + 0.6 * bh), MINUS_Y,
                      (bw / 2 - 0.06, 0.3 * bh)),
        "side": _face("seat", (sw / 2, 0.05, seat_top - st / 2), PLUS_X,
                      (sd / 2 - 0.15, st / 2 - 0.008)),
        "seat": _face("seat", (0, 0.04, seat_top), PLUS_Z, (sw / 2 - 0.06, sd / 2 - 0.08)),
        "backrest": _face("back", (0, back_y + bd / 2, back_bottom + 0.55 * bh), PLUS_Y,
                          (bw / 2 - 0.06, 0.3 * bh)),
    }
    rest = _Rest((0, 0.04, seat_top), (sw / 2 - 0.08, sd / 2 - 0.1))
    return _Assembly(tuple(shapes), panels, {"cushion": partial(_cushion_on, rest)})


def _table_dining_rect() -> _Assembly:
    w, d, h, top_t, leg = 1.60, 0.90, 0.75, 0.035, 0.06
    xl, yl = w / 2 - 0.05 - leg / 2, d / 2 - 0.05 - leg / 2
    apron_z = h - top_t - 0.045
    shapes = [
        _box("top", (w, d, top_t), (0, 0, h - top_t / 2)),
        *[_box("leg", (leg, leg, h - top_t), (sx * xl, sy * yl, (h - top_t) / 2))
          for sx in (-1, 1) for sy in (-1, 1)],
        *[_box("leg", (2 * xl - leg, 0.022, 0.09), (0, sy * (d / 2 - 0.061), apron_z))
          for sy in (-1, 1)],
        *[_box("leg", (0.022, 2 * yl - leg, 0.09), (sx * (w / 2 - 0.061), 0, apron_z))
          for sx in (-1, 1)],
    ]
    panels = {
        "top": _face("top", (0, 0, h), PLUS_Z, (w / 2 - 0.05, d / 2 - 0.05)),
        "front": _face("leg", (0, d / 2 - 0.05, apron_z), PLUS_Y, (w / 2 - 0.2, 0.035)),
    }
    corner = _Rest((w / 2 - 0.25, -(d / 2 - 0.17), h), (0.17, 0.11))
    return _Assembly(tuple(shapes), panels,
                     {"mug": partial(_mug_on, corner), "book": partial(_book_on, corner)})


def _table_round_pedestal() -> _Assembly:
    r, h, top_t = 0.50, 0.75, 0.035
    shapes = [
        _cylinder("top", r, h - top_t, h, sections=24),
        _cylinder("leg", 0.06, 0.06, h - top_t),
        _cylinder("leg", 0.30, 0.0, 0.06, radius_top=0.10),
        _cylinder("leg", 0.16, h - top_t - 0.03, h - top_t, radius_top=0.22, shade=0.85),
    ]
    panels = {
        "top": _face("top", (0, 0, h), PLUS_Z, (0.28, 0.28)),
        "edge": _facet("top", r, r, h - top_t, h, h - top_t / 2, top_t / 2 - 0.004, sections=24),
    }
    corner = _Rest((0.22, -0.22, h), (0.1, 0.08))
    return _Assembly(tuple(shapes), panels,
                     {"mug": partial(_mug_on, corner), "book": partial(_book_on, corner)})


def _table_coffee() -> _Assembly:
    w, d, h, top_t, leg = 1.10, 0.60, 0.45, 0.04, 0.045
    xl, yl = w / 2 - 0.03 - leg / 2, d / 2 - 0.03 - leg / 2
    shapes = [
        _box("top", (w, d, top_t), (0, 0, h - top_t / 2)),
        _box("top", (2 * xl, 2 * yl, 0.02), (0, 0, 0.11), shade=0.9),
        *[_box("leg", (leg, leg, h - top_t), (sx * xl, sy * yl, (h - top_t) / 2))
          for sx in (-1, 1) for sy in (-1, 1)],
    ]
    panels = {
        "top": _face("top", (0, 0, h), PLUS_Z, (w / 2 - 0.05, d / 2 - 0.05)),
        "front": _face("top", (0, d / 2, h - top_t / 2), PLUS_Y, (w / 2 - 0.1, top_t / 2 - 0.004)),
    }
    corner = _Rest((-(w / 2 - 0.2), -(d / 2 - 0.15), h), (0.15, 0.1))
    return _Assembly(tuple(shapes), panels,
                     {"mug": partial(_mug_on, corner), "book": partial(_book_on, corner)})


def _desk_accessories(corner: _Rest, cable_path: Sequence[Vec3]) -> dict[str, AccessoryMaker]:
    return {"mug": partial(_mug_on, corner), "book": partial(_book_on, corner),
            "cable": partial(_cable_along, cable_path)}


def _desk_straight() -> _Assembly:
    w, d, h, top_t = 1.40, 0.70, 0.74, 0.03
    side_x = w / 2 - 0.05
    modesty_y = -d / 2 + 0.06
    shapes = [
        _box("top", (w, d, top_t), (0, 0, h - top_t / 2)),
        *[_box("frame", (0.03, d - 0.04, h - top_t), (sx * side_x, 0, (h - top_t) / 2))
          for sx in (-1, 1)],
        _box("frame", (2 * side_x - 0.03, 0.018, 0.35), (0, modesty_y, 0.495)),
    ]
    panels = {
        "top": _face("top", (0, 0, h), PLUS_Z, (w / 2 - 0.05, d / 2 - 0.05)),
        "side": _face("frame", (side_x + 0.015, 0, (h - top_t) / 2), PLUS_X,
                      (d / 2 - 0.06, 0.3)),
        "modesty": _face("frame", (0, modesty_y + 0.009, 0.495), PLUS_Y, (0.5, 0.15)),
    }
    corner = _Rest((w / 2 - 0.25, -(d / 2 - 0.16), h), (0.16, 0.1))
    cable = ((0.35, -0.33, h - top_t - 0.004), (0.37, -0.335, 0.45), (0.40, -0.335, 0.15),
             (0.45, -0.32, 0.004), (0.55, -0.25, 0.004))
    return _Assembly(tuple(shapes), panels, _desk_accessories(corner, cable))


def _desk_pedestal() -> _Assembly:
    w, d, h, top_t = 1.20, 0.60, 0.75, 0.03
    body_h = h - top_t
    ped_x, ped_w = w / 2 - 0.22, 0.40
    front_y = d / 2 - 0.03
    drawer_h, drawer_z = 0.215, (0.1275, 0.3525, 0.5775)
    shapes = [
        _box("top", (w, d, top_t), (0, 0, h - top_t / 2)),
        *[_box("frame", (0.05, 0.05, body_h), (-(w / 2 - 0.045), sy * (d / 2 - 0.045), body_h / 2))
          for sy in (-1, 1)],
        _box("frame", (ped_w, d - 0.05, body_h), (ped_x, (front_y - d / 2 + 0.02) / 2, body_h / 2)),
        _box("frame", (w - ped_w - 0.12, 0.018, 0.3), (-0.22, -d / 2 + 0.05, 0.5)),
        *[_box("drawer", (ped_w - 0.02, 0.015, drawer_h), (ped_x, front_y + 0.0075, z))
          for z in drawer_z],
        *[_box("handle", (0.12, 0.02, 0.015), (ped_x, front_y + 0.025, z + 0.07))
          for z in drawer_z],
    ]
    panels = {
        "top": _face("top", (0, 0, h), PLUS_Z, (w / 2 - 0.05, d / 2 - 0.05)),
        "front": _face("drawer", (ped_x, front_y + 0.015, drawer_z[1] - 0.03), PLUS_Y,
                       (0.17, 0.06)),
        "side": _face("frame", (ped_x + ped_w / 2, -0.005, body_h / 2), PLUS_X, (0.22, 0.3)),
    }
    corner = _Rest((-(w / 2 - 0.22), -(d / 2 - 0.16), h), (0.15, 0.1))
    cable = ((-0.1, -0.28, h - top_t - 0.004), (-0.12, -0.29, 0.45), (-0.1, -0.29, 0.15),
             (-0.05, -0.27, 0.004), (0.05, -0.2, 0.004))
    return _Assembly(tuple(shapes), panels, _desk_accessories(corner, cable))


def _desk_standing() -> _Assembly:
    w, d, h, top_t = 1.60, 0.75, 0.76, 0.025
    col_x = w / 2 - 0.18
    shapes = [
        _box("top", (w, d, top_t), (0, 0, h - top_t / 2)),
        *[_box("frame", (0.08, 0.06, h - top_t - 0.05), (sx * col_x, 0, (h - top_t + 0.05) / 2))
          for sx in (-1, 1)],
        *[_box("frame", (0.07, d - 0.05, 0.05), (sx * col_x, 0, 0.025)) for sx in (-1, 1)],
        *[_box("frame", (0.06, d - 0.15, 0.03), (sx * col_x, 0, h - top_t - 0.015))
          for sx in (-1, 1)],
        _box("frame", (2 * col_x - 0.08, 0.05, 0.05), (0, 0, 0.62)),
    ]
    panels = {
        "top": _face("top", (0, 0, h), PLUS_Z, (w / 2 - 0.05, d / 2 - 0.05)),
        "leg": _face("frame", (col_x, 0.03, 0.38), PLUS_Y, (0.03, 0.2)),
    }
    corner = _Rest((-(w / 2 - 0.25), -(d / 2 - 0.16), h), (0.16, 0.1))
    cable = ((0.45, -0.30, h - top_t - 0.004), (0.58, -0.08, 0.62), (col_x, -0.035, 0.35),
             (col_x, -0.034, 0.054))
    return _Assembly(tuple(shapes), panels, _desk_accessories(corner, cable))


def _sofa(w: float, seats: int) -> _Assembly:
    d, h, arm_w = 0.88, 0.84, 0.16 if seats > 1 else 0.15
    inner = w - 2 * arm_w
    cushion_w = inner / seats
    back_front = -d / 2 + 0.18
    shapes = [
        *[_cylinder("leg", 0.025, 0.0, 0.08, (sx * (w / 2 - 0.06), sy * (d / 2 - 0.1)), sections=12)
          for sx in (-1, 1) for sy in (-1, 1)],
        _box("body", (inner, d - 0.06, 0.22), (0, -0.03, 0.19)),
        *[_box("body", (arm_w, d - 0.06, 0.56), (sx * (w / 2 - arm_w / 2), -0.03, 0.36))
          for sx in (-1, 1)],
        _box("body", (inner, 0.18, h - 0.30), (0, -d / 2 + 0.09, (h + 0.30) / 2)),
    ]
    for k in range(seats):
        x = -inner / 2 + cushion_w * (k + 0.5)
        shapes += [
            _box("cushion", (cushion_w - 0.008, d / 2 - back_front, 0.13),
                 (x, (back_front + d / 2) / 2, 0.365)),
            _box("cushion", (cushion_w - 0.008, 0.14, 0.36), (x, back_front + 0.07, 0.61),
                 shade=0.95),
        ]
    panels = {
        "front": _face("body", (0, d / 2 - 0.06, 0.19), PLUS_Y, (inner / 2 - 0.05, 0.09)),
        "side": _face("body", (w / 2, -0.03, 0.36), PLUS_X, (d / 2 - 0.12, 0.22)),
        "arm": _face("body", (w / 2 - arm_w / 2, -0.03, 0.64), PLUS_Z,
                     (arm_w / 2 - 0.02, d / 2 - 0.12)),
        "seat": _face("cushion", (-inner / 2 + cushion_w / 2, 0.12, 0.43), PLUS_Z,
                      (cushion_w / 2 - 0.06, 0.12)),
    }
    rest = _Rest((0, 0.12, 0.43), (inner / 2 - 0.08, 0.12))
    return _Assembly(tuple(shapes), panels,
                     {"cushion": partial(_cushion_on, rest), "book": partial(_book_on, rest)})


def _bed(w: float, length: float, head_h: float, pillows: int) -> _Assembly:
    frame_z0, frame_z1, mattress_top = 0.12, 0.34, 0.54
    head_y = -length / 2 + 0.06
    foot_y = length / 2 - 0.02
    duvet_len = 1.35
    shapes = [
        *[_box("frame", (0.06, 0.06, frame_z0), (sx * (w / 2 - 0.05), y, frame_z0 / 2))
          for sx in (-1, 1) for y in (head_y + 0.05, foot_y - 0.05)],
        _box("frame", (w, foot_y - head_y, frame_z1 - frame_z0),
             (0, (foot_y + head_y) / 2, (frame_z0 + frame_z1) / 2)),
        _box("frame", (w, 0.06, head_h), (0, -length / 2 + 0.03, head_h / 2)),
        _box("mattress", (w - 0.04, foot_y - head_y - 0.04, mattress_top - frame_z1),
             (0, (foot_y + head_y) / 2, (frame_z1 + mattress_top) / 2)),
        _box("bedding", (w - 0.02, duvet_len, 0.04),
             (0, foot_y - duvet_len / 2, mattress_top + 0.02)),
        _box("bedding", (w - 0.02, 0.02, 0.18), (0, length / 2 - 0.01, mattress_top - 0.05)),
    ]
    pillow_w = (w - 0.12) / pillows
    for k in range(pillows):
        x = -(w - 0.12) / 2 + pillow_w * (k + 0.5)
        shapes.append(_ellipsoid("pillow", (pillow_w / 2 - 0.02, 0.18, 0.06),
                                 (x, head_y + 0.24, mattress_top + 0.05)))
    panels = {
        "front": _face("frame", (0, foot_y, 0.23), PLUS_Y, (w / 2 - 0.12, 0.08)),
        "side": _face("frame", (w / 2, 0.2, 0.23), PLUS_X, (0.6, 0.08)),
        "head": _face("frame", (0, head_y, (0.62 + head_h) / 2), PLUS_Y,
                      (w / 2 - 0.1, (head_h - 0.62) / 2 - 0.03)),
        "top": _face("bedding", (0, foot_y - duvet_len / 2, mattress_top + 0.04), PLUS_Z,
                     (w / 2 - 0.08, duvet_len / 2 - 0.1)),
    }
    rest = _Rest((0, 0.3, mattress_top + 0.04), (w / 2 - 0.2, 0.3))
    return _Assembly(tuple(shapes), panels,
                     {"cushion": partial(_cushion_on, rest), "book": partial(_book_on, rest)})


def _books_on_shelf(x0: float, x1: float, z: float, clearance: float, back_y: float,
                    max_depth: float, rng: np.random.Generator) -> list[_Shape]:
    """Upright books from x0 towards x1, left-aligned, backs against the back panel."""
    shapes = []
    x = x0
    while True:
        width = rng.uniform(0.02, 0.045)
        if x + width > x1:
            return shapes
        height = min(rng.uniform(0.55, 0.88) * clearance, 0.32)
        depth = rng.uniform(0.6, 1.0) * max_depth
        colour = BOOK_COLOURS[int(rng.integers(len(BOOK_COLOURS)))]
        shade = rng.uniform(0.85, 1.1)
        shapes.append(_box("books", (width, depth, height),
                           (x + width / 2, back_y + depth / 2, z + height / 2), shade=shade,
                           rgb=colour))
        x += width + 0.002


def _bookshelf(w: float, d: float, h: float, levels: int, divider: bool) -> _Assembly:
    t, plinth = 0.018, 0.07
    inner_w = w - 2 * t
    bottom = plinth + t  # top of the bottom board
    clearance = (h - t - bottom - (levels - 1) * t) / levels
    level_z = [bottom + k * (clearance + t) for k in range(levels)]
    back_y = -d / 2 + 0.006
    shapes = [
        *[_box("frame", (t, d, h), (sx * (w / 2 - t / 2), 0, h / 2)) for sx in (-1, 1)],
        _box("frame", (inner_w, d, t), (0, 0, h - t / 2)),
        _box("frame", (inner_w, d - 0.02, t), (0, -0.01, plinth + t / 2)),
        _box("frame", (inner_w, 0.018, plinth), (0, d / 2 - 0.031, plinth / 2)),
        _box("back", (inner_w, 0.006, h - plinth), (0, -d / 2 + 0.003, (h + plinth) / 2)),
        *[_box("frame", (inner_w, d - 0.02, t), (0, -0.01, z - t / 2)) for z in level_z[1:]],
    ]
    bays = [(-inner_w / 2, inner_w / 2)]
    if divider:
        shapes.append(_box("frame", (t, d - 0.02, h - t - bottom),
                           (0, -0.01, (h - t + bottom) / 2)))
        bays = [(-inner_w / 2, -t / 2), (t / 2, inner_w / 2)]
    # Two compartments keep a gap for a lying book and a mug (the accessories).
    gap_slots = [(len(bays) - 1, min(1, levels - 1)), (len(bays) - 1, levels - 1)]
    rng = np.random.default_rng(20240611)  # fixed: the books are part of the model design
    rests: list[_Rest] = []
    for level, z in enumerate(level_z):
        for bay, (x0, x1) in enumerate(bays):
            reserve = (x1 - x0) - 0.30 if (bay, level) in gap_slots else rng.uniform(0.7, 0.9) * (
                x1 - x0)
            fill_end = x0 + 0.005 + reserve
            shapes += _books_on_shelf(x0 + 0.005, fill_end, z, clearance, back_y, d - 0.06, rng)
            if (bay, level) in gap_slots:
                rests.append(_Rest(((fill_end + x1) / 2, -0.01, z),
                                   ((x1 - fill_end) / 2 - 0.02, (d - 0.02) / 2 - 0.03)))
    panels = {
        "side": _face("frame", (w / 2, 0, h / 2), PLUS_X, (d / 2 - 0.03, h / 2 - 0.1)),
        "plinth": _face("frame", (0, d / 2 - 0.022, plinth / 2), PLUS_Y,
                        (inner_w / 2 - 0.05, plinth / 2 - 0.01)),
        "top": _face("frame", (0, 0, h), PLUS_Z, (inner_w / 2 - 0.02, d / 2 - 0.03)),
    }
    return _Assembly(tuple(shapes), panels,
                     {"book": partial(_book_on, rests[0]), "mug": partial(_mug_on, rests[-1])})


def _cabinet(w: float, d: float, h: float, *, fronts: Sequence[tuple[float, float, float, float]],
             knobs: Sequence[tuple[float, float]], bars: Sequence[tuple[float, float]],
             plinth: float, front_panel: tuple[float, float, float, float]) -> _Assembly:
    """Box cabinet with door/drawer fronts (x centre, z centre, width, height), round knobs and bar
    handles (x, z) on the fronts; `front_panel` is (x, z, half u, half v) for stickers."""
    body_d = d - 0.045  # fronts and handles take the rest of the depth
    body_y = -d / 2 + body_d / 2
    front_y = -d / 2 + body_d
    shapes = [
        _box("body", (w, body_d, h - plinth), (0, body_y, (h + plinth) / 2)),
        *[_box("door", (fw, 0.018, fh), (fx, front_y + 0.009, fz)) for fx, fz, fw, fh in fronts],
        *[_rod("handle", (kx, front_y + 0.018, kz), (kx, d / 2, kz), 0.012, sections=10)
          for kx, kz in knobs],
        *[_box("handle", (0.16, 0.027, 0.018), (bx, front_y + 0.018 + 0.0135, bz))
          for bx, bz in bars],
    ]
    if plinth > 0:
        shapes.append(_box("body", (w - 0.04, body_d - 0.04, plinth), (0, body_y - 0.01,
                                                                       plinth / 2), shade=0.7))
    px, pz, pu, pv = front_panel
    panels = {
        "front": _face("door", (px, front_y + 0.018, pz), PLUS_Y, (pu, pv)),
        "side": _face("body", (w / 2, body_y, (h + plinth) / 2), PLUS_X,
                      (body_d / 2 - 0.04, (h - plinth) / 2 - 0.06)),
        "top": _face("body", (0, body_y, h), PLUS_Z, (w / 2 - 0.03, body_d / 2 - 0.03)),
    }
    top = _Rest((-(w / 2 - 0.16), body_y - 0.02, h), (0.12, min(0.1, body_d / 2 - 0.05)))
    return _Assembly(tuple(shapes), panels,
                     {"mug": partial(_mug_on, top), "book": partial(_book_on, top)})


def _cabinet_two_door() -> _Assembly:
    w, d, h, plinth = 0.90, 0.47, 0.95, 0.07
    door_h, door_z = h - plinth - 0.01, (h + plinth) / 2
    assembly = _cabinet(
        w, d, h, plinth=plinth,
        fronts=[(sx * w / 4, door_z, w / 2 - 0.004, door_h) for sx in (-1, 1)],
        knobs=[], bars=[], front_panel=(-w / 4 - 0.04, door_z, 0.13, 0.3))
    # Vertical bar handles either side of the gap between the doors.
    handles = tuple(_box("handle", (0.012, 0.027, 0.14),
                         (sx * 0.035, d / 2 - 0.0135, door_z + 0.15)) for sx in (-1, 1))
    return _Assembly(assembly.shapes + handles, assembly.panels, assembly.accessories)


def _cabinet_drawers() -> _Assembly:
    w, h, plinth, n = 0.80, 0.86, 0.06, 4
    front_h = (h - plinth - 0.01) / n
    zs = [plinth + 0.005 + front_h * (k + 0.5) for k in range(n)]
    return _cabinet(
        w, 0.47, h, plinth=plinth,
        fronts=[(0.0, z, w - 0.01, front_h - 0.006) for z in zs],
        knobs=[(sx * w / 4, z) for z in zs for sx in (-1, 1)], bars=[],
        front_panel=(0.0, zs[-1], 0.1, front_h / 2 - 0.03))


def _cabinet_filing() -> _Assembly:
    w, h, n = 0.47, 1.02, 3
    front_h = (h - 0.02) / n
    zs = [0.01 + front_h * (k + 0.5) for k in range(n)]
    assembly = _cabinet(
        w, 0.62, h, plinth=0.0,
        fronts=[(0.0, z, w - 0.02, front_h - 0.008) for z in zs],
        knobs=[], bars=[(0.0, z + 0.06) for z in zs],
        front_panel=(0.0, zs[1] - 0.06, 0.15, 0.06))
    label_y = 0.62 / 2 - 0.045 + 0.018 + 0.002
    labels = tuple(_box("handle", (0.09, 0.004, 0.04), (0.0, label_y, z + 0.12), shade=1.2)
                   for z in zs)
    return _Assembly(assembly.shapes + labels, assembly.panels, assembly.accessories)


def _monitor(panel_w: float, panel_h: float, panel_bottom: float, panel_d: float,
             base: tuple[float, float]) -> _Assembly:
    base_w, base_d = base
    base_t = 0.015
    panel_y0, panel_y1 = -0.025, -0.025 + panel_d  # rear, front of the panel
    bulge_y0 = panel_y0 - 0.02
    neck_y = bulge_y0 - 0.0125
    shapes = [
        _box("stand", (base_w, base_d, base_t), (0, neck_y + 0.05, base_t / 2)),
        _box("stand", (0.05, 0.025, panel_bottom + 0.6 * panel_h - base_t),
             (0, neck_y, (panel_bottom + 0.6 * panel_h + base_t) / 2)),
        _box("body", (panel_w, panel_d, panel_h), (0, (panel_y0 + panel_y1) / 2,
                                                   panel_bottom + panel_h / 2)),
        _box("body", (0.2, 0.02, 0.5 * panel_h),
             (0, panel_y0 - 0.01, panel_bottom + 0.55 * panel_h),
             shade=0.9),
        _box("screen", (panel_w - 0.02, 0.002, panel_h - 0.04),
             (0, panel_y1 + 0.001, panel_bottom + 0.03 + (panel_h - 0.04) / 2)),
    ]
    panels = {
        "bezel": _face("body", (panel_w / 4, panel_y1, panel_bottom + 0.015), PLUS_Y,
                       (0.08, 0.011)),
        "back": _face("body", (panel_w / 2 - 0.1, panel_y0, panel_bottom + 0.55 * panel_h),
                      MINUS_Y, (0.06, 0.3 * panel_h)),
    }
    cable = ((0.0, bulge_y0 - 0.002, panel_bottom + 0.3 * panel_h),
             (0.01, neck_y - 0.018, panel_bottom * 0.5),
             (0.02, neck_y - 0.025, base_t + 0.004))
    return _Assembly(tuple(shapes), panels, {"cable": partial(_cable_along, cable)})


def _lamp_floor(*, tripod: bool) -> _Assembly:
    shade_r0, shade_r1, shade_z0, shade_z1 = (0.22, 0.20, 1.30, 1.58) if tripod else (
        0.21, 0.18, 1.32, 1.60)
    shapes: list[_Shape]
    if tripod:
        joint_z = 0.95
        feet = [(0.26 * math.cos(a), 0.26 * math.sin(a), 0.0)
                for a in (math.pi / 2 + k * 2 * math.pi / 3 for k in range(3))]
        shapes = [
            *[_rod("base", foot, (0.0, 0.0, joint_z), 0.012) for foot in feet],
            _cylinder("base", 0.025, joint_z - 0.05, joint_z + 0.05, sections=12),
            _cylinder("pole", 0.01, joint_z + 0.05, shade_z0 + 0.05, sections=THIN_SECTIONS),
        ]
        cable = ((0.02, 0.0, joint_z - 0.04), (0.05, -0.06, 0.5), (0.06, -0.1, 0.1),
                 (0.05, -0.15, 0.004), (0.0, -0.2, 0.004))
        base_panel = _facet("base", 0.025, 0.025, joint_z - 0.05, joint_z + 0.05, joint_z, 0.035,
                            sections=12)
    else:
        shapes = [
            _cylinder("base", 0.15, 0.0, 0.03),
            _cylinder("pole", 0.012, 0.03, shade_z0 + 0.05, sections=THIN_SECTIONS),
        ]
        cable = ((0.0, -0.14, 0.007), (0.04, -0.175, 0.004), (0.02, -0.2, 0.004))
        base_panel = _face("base", (0, 0.08, 0.03), PLUS_Z, (0.05, 0.035))
    shapes += [
        _cylinder("shade", shade_r0, shade_z0, shade_z1, radius_top=shade_r1),
        _ellipsoid("bulb", (0.04, 0.04, 0.04), (0, 0, shade_z0 + 0.05)),
    ]
    panels = {
        "shade": _facet("shade", shade_r0, shade_r1, shade_z0, shade_z1,
                        (shade_z0 + shade_z1) / 2, 0.09),
        "base": base_panel,
    }
    return _Assembly(tuple(shapes), panels, {"cable": partial(_cable_along, cable)})


def _lamp_desk() -> _Assembly:
    head_y, head_z0, head_z1, head_r0, head_r1 = 0.17, 0.26, 0.36, 0.06, 0.022
    shapes = [
        _cylinder("base", 0.075, 0.0, 0.025),
        _ellipsoid("arm", (0.015, 0.015, 0.015), (0, -0.02, 0.035)),
        _rod("arm", (0, -0.02, 0.03), (0, 0.03, 0.30), 0.008),
        _ellipsoid("arm", (0.014, 0.014, 0.014), (0, 0.03, 0.30)),
        _rod("arm", (0, 0.03, 0.30), (0, head_y, head_z1), 0.007),
        _cylinder("shade", head_r0, head_z0, head_z1, (0, head_y), radius_top=head_r1),
        _ellipsoid("bulb", (0.02, 0.02, 0.02), (0, head_y, head_z0 + 0.012)),
    ]
    panels = {
        "base": _face("base", (0, 0.035, 0.025), PLUS_Z, (0.025, 0.025)),
    }
    # Off the back of the base to the floor at a corner of the footprint, clear of the base.
    cable = ((0.01, -0.055, 0.029), (0.04, -0.068, 0.018), (0.058, -0.062, 0.004))
    return _Assembly(tuple(shapes), panels,
                     {"cable": partial(_cable_along, cable, wander=0.003)})


# Leaf blobs (centre, radii, shade) in units of the crown size; fixed so the plant is one design.
_CROWN_BLOBS: tuple[tuple[Vec3, Vec3, float], ...] = (
    ((0.0, 0.0, 0.15), (0.62, 0.58, 0.55), 1.0),
    ((0.42, 0.25, -0.15), (0.5, 0.45, 0.42), 0.88),
    ((-0.42, 0.18, -0.05), (0.48, 0.46, 0.44), 1.1),
    ((-0.12, -0.45, -0.2), (0.5, 0.42, 0.4), 0.92),
    ((0.15, -0.2, 0.6), (0.4, 0.4, 0.38), 1.05),
    ((0.4, -0.32, 0.15), (0.42, 0.38, 0.4), 0.95),
    ((-0.25, 0.38, 0.45), (0.38, 0.36, 0.36), 1.15),
)


def _crown(centre: Vec3, size: float) -> list[_Shape]:
    return [_ellipsoid("leaves", tuple(size * r for r in radii),
                       tuple(c + size * o for c, o in zip(centre, offset, strict=True)),
                       shade=shade)
            for offset, radii, shade in _CROWN_BLOBS]


def _plant_floor_tall() -> _Assembly:
    pot_r0, pot_r1, pot_h = 0.12, 0.16, 0.34
    shapes = [
        _cylinder("pot", pot_r0, 0.0, pot_h, radius_top=pot_r1),
        _cylinder("pot", pot_r1 + 0.008, pot_h - 0.02, pot_h + 0.01, shade=0.92),
        _cylinder("soil", pot_r1 - 0.005, pot_h, pot_h + 0.012),
        _rod("trunk", (0, 0, pot_h), (0.02, 0.0, 0.85), 0.018),
        *_crown((0.0, 0.0, 1.0), 0.3),
    ]
    panels = {
        "pot": _facet("pot", pot_r0, pot_r1, 0.0, pot_h, pot_h / 2, 0.09),
    }
    soil = _Rest((0.0, 0.10, pot_h + 0.012), (0.06, 0.02))
    return _Assembly(tuple(shapes), panels, {"tag": partial(_plant_tag, soil, 0.12)})


def _plant_bush() -> _Assembly:
    box_w, box_h = 0.40, 0.32
    shapes = [
        _box("pot", (box_w, box_w, box_h), (0, 0, box_h / 2)),
        _box("pot", (box_w + 0.02, box_w + 0.02, 0.03), (0, 0, box_h), shade=0.92),
        _box("soil", (box_w - 0.02, box_w - 0.02, 0.012), (0, 0, box_h + 0.015)),
        *_crown((0.0, 0.0, 0.53), 0.24),
        *[_cone("leaves", 0.04, 0.22, (0.12 * math.cos(a), 0.12 * math.sin(a), 0.5),
                (0.6 * math.cos(a), 0.6 * math.sin(a), 1.0), shade=0.8)
          for a in (k * 2 * math.pi / 5 + 0.3 for k in range(5))],
    ]
    panels = {
        "front": _face("pot", (0, box_w / 2 + 0.0, box_h / 2 - 0.02), PLUS_Y, (0.15, 0.1)),
        "side": _face("pot", (box_w / 2, 0, box_h / 2 - 0.02), PLUS_X, (0.15, 0.1)),
    }
    soil = _Rest((0.0, 0.15, box_h + 0.021), (0.1, 0.02))
    return _Assembly(tuple(shapes), panels, {"tag": partial(_plant_tag, soil, 0.1)})


def _plant_succulent() -> _Assembly:
    pot_r, pot_h = 0.06, 0.085
    base = (0.0, 0.0, pot_h)
    shapes = [
        _cylinder("pot", pot_r, 0.0, pot_h),
        _cylinder("soil", pot_r - 0.004, pot_h, pot_h + 0.006),
        _cone("leaves", 0.016, 0.11, base, shade=1.1),
        *[_cone("leaves", 0.014, 0.09, base,
                (math.sin(0.55) * math.cos(a), math.sin(0.55) * math.sin(a), math.cos(0.55)),
                shade=0.85 + 0.05 * (k % 3))
          for k, a in enumerate(k * 2 * math.pi / 6 for k in range(6))],
        *[_ellipsoid("leaves", (0.018, 0.018, 0.014), (0.03 * math.cos(a), 0.03 * math.sin(a),
                                                       pot_h + 0.012), subdivisions=0, shade=0.95)
          for a in (k * 2 * math.pi / 3 + 0.5 for k in range(3))],
    ]
    panels = {"pot": _facet("pot", pot_r, pot_r, 0.0, pot_h, pot_h / 2, 0.025)}
    soil = _Rest((0.0, 0.035, pot_h + 0.006), (0.01, 0.005))
    return _Assembly(tuple(shapes), panels, {"tag": partial(_plant_tag, soil, 0.07)})


def _bin_round() -> _Assembly:
    r0, r1, h = 0.125, 0.15, 0.40
    shapes = [
        _cylinder("body", r0, 0.0, h, radius_top=r1),
        _cylinder("rim", r1 + 0.005, h - 0.015, h + 0.005),
        _cylinder("inside", r1 - 0.007, h + 0.005, h + 0.006),
    ]
    panels = {"front": _facet("body", r0, r1, 0.0, h, h / 2, 0.08)}
    return _Assembly(tuple(shapes), panels,
                     {"bag": partial(_bag_round, r1 + 0.0075, h - 0.07, h + 0.01)})


def _bin_square_pedal() -> _Assembly:
    side, h = 0.28, 0.42
    shapes = [
        _box("body", (side, side, h), (0, 0, h / 2)),
        _box("lid", (side + 0.01, side + 0.01, 0.03), (0, 0, h + 0.015)),
        _box("pedal", (0.14, 0.05, 0.02), (0, side / 2 + 0.025, 0.02)),
    ]
    panels = {
        "front": _face("body", (0, side / 2, 0.25), PLUS_Y, (0.1, 0.1)),
        "side": _face("body", (side / 2, 0, 0.25), PLUS_X, (0.1, 0.1)),
    }
    return _Assembly(tuple(shapes), panels,
                     {"bag": partial(_bag_square, side + 0.006, h - 0.05, h)})


def _whiteboard_mobile() -> _Assembly:
    d, h = 0.55, 1.90
    post_x, board_w, board_z0, board_z1 = 0.72, 1.38, 0.85, 1.75
    board_zc = (board_z0 + board_z1) / 2
    shapes = [
        *[_box("frame", (0.05, d, 0.04), (sx * post_x, 0, 0.02)) for sx in (-1, 1)],
        *[_box("frame", (0.04, 0.04, h - 0.04), (sx * post_x, 0, (h + 0.04) / 2))
          for sx in (-1, 1)],
        _box("frame", (2 * post_x - 0.04, 0.03, 0.04), (0, 0, 0.30)),
        _box("board", (board_w, 0.02, board_z1 - board_z0), (0, 0, board_zc)),
        *[_box("trim", (board_w + 0.02, 0.026, 0.02), (0, 0, z)) for z in (board_z0, board_z1)],
        *[_box("trim", (0.02, 0.026, board_z1 - board_z0 + 0.02), (sx * (board_w / 2), 0, board_zc))
          for sx in (-1, 1)],
        _box("trim", (1.2, 0.07, 0.015), (0, 0.048, board_z0 - 0.0175)),
    ]
    panels = {
        "front": _face("board", (0.35, 0.01, board_z1 - 0.22), PLUS_Y, (0.3, 0.18)),
        "back": _face("board", (-0.3, -0.01, board_zc), MINUS_Y, (0.3, 0.3)),
    }
    tray = _Rest((0, 0.048, board_z0 - 0.01), (0.55, 0.02))
    return _Assembly(tuple(shapes), panels, {"marker": partial(_marker_on, tray)})


def _whiteboard_easel() -> _Assembly:
    tilt = 0.2  # leans back: the board's top is further from the viewer
    rotation = _rot_x(tilt)
    normal = rotation @ np.array((0.0, 1.0, 0.0))
    up = rotation @ np.array((0.0, 0.0, 1.0))
    board_c = np.array((0.0, 0.05, 1.25))
    board_w, board_h = 0.72, 0.95
    tray_y = board_c[1] - up[1] * board_h / 2 + 0.015
    tray_z = board_c[2] - up[2] * board_h / 2 - 0.01
    shapes = [
        _box("trim", (board_w, 0.025, board_h), board_c, rotation=rotation),
        _box("board", (board_w - 0.04, 0.002, board_h - 0.04), board_c + normal * 0.0135,
             rotation=rotation),
        *[_rod("trim", (sx * 0.33, 0.25, 0.0), (sx * 0.30, -0.02, 1.72), 0.014) for sx in (-1, 1)],
        _rod("trim", (0.0, -0.33, 0.0), (0.0, -0.06, 1.68), 0.014),
        _box("trim", (board_w, 0.06, 0.02), (0, tray_y, tray_z)),
    ]
    face_c = board_c + normal * 0.0145 + up * 0.2 + np.array((0.12, 0.0, 0.0))
    panels = {
        "front": _face("board", tuple(face_c), tuple(normal), (0.18, 0.2), up=tuple(up)),
        "back": _face("trim", tuple(board_c - normal * 0.0125), tuple(-normal), (0.25, 0.3),
                      up=tuple(up)),
    }
    tray = _Rest((0, tray_y, tray_z + 0.01), (0.3, 0.015))
    return _Assembly(tuple(shapes), panels, {"marker": partial(_marker_on, tray)})


# --------------------------------------------------------------------------------------------
# Materials


def _mat(name: str, **colours: RGB) -> Material:
    return Material(name, dict(colours))


OAK, WALNUT, BEECH = (0.70, 0.53, 0.33), (0.38, 0.25, 0.16), (0.80, 0.66, 0.47)
WHITE, OFF_WHITE, BLACK = (0.92, 0.92, 0.90), (0.86, 0.84, 0.80), (0.10, 0.10, 0.11)
GREY, DARK_GREY, CHROME = (0.55, 0.56, 0.58), (0.28, 0.29, 0.30), (0.76, 0.77, 0.79)
BRASS, GREEN_PAINT, RED = (0.72, 0.58, 0.30), (0.30, 0.42, 0.32), (0.62, 0.14, 0.14)
GREY_FABRIC, BLUE_FABRIC = (0.45, 0.46, 0.48), (0.20, 0.30, 0.55)
BEIGE, BROWN_LEATHER, BLACK_LEATHER = (0.82, 0.75, 0.62), (0.45, 0.28, 0.16), (0.13, 0.12, 0.12)
MUSTARD, RUSH = (0.80, 0.62, 0.20), (0.74, 0.64, 0.42)
SCREEN, LEAVES = (0.04, 0.05, 0.07), (0.22, 0.45, 0.20)
SOIL, WARM_LIGHT = (0.24, 0.17, 0.11), (1.0, 0.95, 0.8)

CHAIR_MATERIALS = (
    _mat("oak_burgundy", frame=OAK, seat=(0.50, 0.12, 0.16)),
    _mat("black_grey", frame=BLACK, seat=GREY_FABRIC),
    _mat("white_blue", frame=WHITE, seat=BLUE_FABRIC),
)
LADDER_MATERIALS = (
    _mat("walnut_rush", frame=WALNUT, seat=RUSH),
    _mat("green_rush", frame=GREEN_PAINT, seat=RUSH),
    _mat("beech_natural", frame=BEECH, seat=(0.86, 0.80, 0.66)),
)
STOOL_MATERIALS = (
    _mat("black_oak", frame=BLACK, seat=OAK),
    _mat("chrome_red", frame=CHROME, seat=RED),
    _mat("white_mustard", frame=WHITE, seat=MUSTARD),
)
TASK_CHAIR_MATERIALS = (
    _mat("black_mesh", base=BLACK, frame=DARK_GREY, seat=BLACK, back=(0.18, 0.18, 0.2)),
    _mat("grey_fabric", base=BLACK, frame=GREY, seat=GREY_FABRIC, back=GREY_FABRIC),
    _mat("blue_fabric", base=DARK_GREY, frame=DARK_GREY, seat=BLUE_FABRIC, back=BLUE_FABRIC),
)
EXECUTIVE_MATERIALS = (
    _mat("black_leather", base=CHROME, frame=DARK_GREY, seat=BLACK_LEATHER, back=BLACK_LEATHER),
    _mat("brown_leather", base=CHROME, frame=DARK_GREY, seat=BROWN_LEATHER, back=BROWN_LEATHER),
    _mat("white_leather", base=CHROME, frame=GREY, seat=OFF_WHITE, back=OFF_WHITE),
)
TABLE_MATERIALS = (
    _mat("oak", top=OAK, leg=OAK),
    _mat("walnut", top=WALNUT, leg=WALNUT),
    _mat("white_black", top=WHITE, leg=BLACK),
)
DESK_MATERIALS = (
    _mat("white", top=WHITE, frame=GREY, drawer=WHITE, handle=CHROME),
    _mat("oak_black", top=OAK, frame=BLACK, drawer=OAK, handle=BLACK),
    _mat("grey", top=(0.62, 0.62, 0.60), frame=DARK_GREY, drawer=GREY, handle=CHROME),
)
SOFA_MATERIALS = (
    _mat("grey_fabric", body=GREY_FABRIC, cushion=(0.50, 0.51, 0.53), leg=WALNUT),
    _mat("blue_fabric", body=BLUE_FABRIC, cushion=(0.24, 0.34, 0.60), leg=OAK),
    _mat("brown_leather", body=BROWN_LEATHER, cushion=(0.50, 0.31, 0.18), leg=BLACK),
)
BED_MATERIALS = (
    _mat("oak_white", frame=OAK, mattress=WHITE, bedding=(0.88, 0.90, 0.93), pillow=WHITE),
    _mat("walnut_grey", frame=WALNUT, mattress=WHITE, bedding=(0.48, 0.50, 0.54),
         pillow=(0.75, 0.76, 0.78)),
    _mat("white_blue", frame=WHITE, mattress=OFF_WHITE, bedding=(0.35, 0.48, 0.68),
         pillow=(0.80, 0.86, 0.94)),
)
BOOKSHELF_MATERIALS = (
    _mat("white", frame=WHITE, back=OFF_WHITE),
    _mat("oak", frame=OAK, back=(0.62, 0.47, 0.30)),
    _mat("black", frame=BLACK, back=DARK_GREY),
)
CABINET_MATERIALS = (
    _mat("white", body=WHITE, door=WHITE, handle=CHROME),
    _mat("oak", body=OAK, door=OAK, handle=BLACK),
    _mat("grey_walnut", body=DARK_GREY, door=WALNUT, handle=BRASS),
)
FILING_MATERIALS = (
    _mat("grey_metal", body=GREY, door=(0.60, 0.61, 0.63), handle=CHROME),
    _mat("black_metal", body=BLACK, door=(0.14, 0.14, 0.15), handle=CHROME),
    _mat("beige_metal", body=BEIGE, door=(0.85, 0.79, 0.67), handle=DARK_GREY),
)
MONITOR_MATERIALS = (
    _mat("black", body=BLACK, stand=DARK_GREY, screen=SCREEN),
    _mat("silver", body=CHROME, stand=GREY, screen=SCREEN),
    _mat("white", body=WHITE, stand=OFF_WHITE, screen=SCREEN),
)
LAMP_MATERIALS = (
    _mat("white_shade", base=BLACK, pole=BLACK, shade=(0.95, 0.93, 0.88), bulb=WARM_LIGHT,
         arm=BLACK),
    _mat("brass_linen", base=BRASS, pole=BRASS, shade=(0.85, 0.78, 0.64), bulb=WARM_LIGHT,
         arm=BRASS),
    _mat("chrome_black", base=CHROME, pole=CHROME, shade=(0.15, 0.15, 0.16), bulb=WARM_LIGHT,
         arm=CHROME),
)
PLANT_MATERIALS = (
    _mat("terracotta", pot=(0.72, 0.38, 0.24), soil=SOIL, trunk=(0.40, 0.30, 0.20), leaves=LEAVES),
    _mat("white_ceramic", pot=WHITE, soil=SOIL, trunk=(0.40, 0.30, 0.20),
         leaves=(0.30, 0.52, 0.22)),
    _mat("concrete", pot=(0.60, 0.60, 0.58), soil=SOIL, trunk=(0.35, 0.27, 0.18),
         leaves=(0.16, 0.38, 0.22)),
)
BIN_MATERIALS = (
    _mat("grey_plastic", body=GREY, rim=DARK_GREY, inside=(0.08, 0.08, 0.09), lid=DARK_GREY,
         pedal=BLACK),
    _mat("black_metal", body=BLACK, rim=DARK_GREY, inside=(0.03, 0.03, 0.03), lid=BLACK,
         pedal=CHROME),
    _mat("white", body=WHITE, rim=GREY, inside=(0.12, 0.12, 0.13), lid=WHITE, pedal=GREY),
)
WHITEBOARD_MATERIALS = (
    _mat("aluminium", board=(0.97, 0.97, 0.97), trim=CHROME, frame=GREY),
    _mat("black_frame", board=(0.96, 0.96, 0.95), trim=DARK_GREY, frame=BLACK),
)


# --------------------------------------------------------------------------------------------
# The registry


def _spec(name: str, size: Vec3, placement: str, materials: tuple[Material, ...], *,
          mass: float, stickers: tuple[str, ...], accessories: tuple[str, ...],
          support: bool = False) -> ModelSpec:
    return ModelSpec(name=name, cls=name.split("/")[0], size=size, placement=placement,
                     materials=materials, support_height=size[2] if support else None,
                     dynamic=placement == "surface", mass=mass, sticker_sites=stickers,
                     accessories=accessories)


_TABLE_ACC = ("mug", "book")
_DESK_ACC = ("mug", "book", "cable")

_REGISTRY: tuple[tuple[ModelSpec, Callable[[], _Assembly]], ...] = (
    (_spec("chair/four_leg", (0.46, 0.5, 0.86), "seat", CHAIR_MATERIALS, mass=5.0,
           stickers=("back", "front", "side"), accessories=("cushion",)), _chair_four_leg),
    (_spec("chair/ladder_back", (0.444, 0.469, 0.95), "seat", LADDER_MATERIALS, mass=5.5,
           stickers=("back", "front"), accessories=("cushion",)), _chair_ladder_back),
    (_spec("chair/stool_back", (0.4, 0.437, 0.951), "seat", STOOL_MATERIALS, mass=6.0,
           stickers=("back", "front"), accessories=("cushion",)), _chair_stool_back),
    (_spec("office_chair/task", (0.63, 0.625, 1.02), "seat", TASK_CHAIR_MATERIALS, mass=12.0,
           stickers=("back", "side"), accessories=("cushion",)),
     partial(_office_chair, base_radius=0.30, seat=(0.50, 0.48, 0.07), seat_top=0.52,
             back=(0.46, 0.05, 0.46), back_bottom=0.56, back_y=-0.25, arm_z=0.70,
             headrest=False)),
    (_spec("office_chair/executive", (0.67, 0.685, 1.22), "seat", EXECUTIVE_MATERIALS, mass=18.0,
           stickers=("back", "side"), accessories=("cushion",)),
     partial(_office_chair, base_radius=0.32, seat=(0.54, 0.52, 0.11), seat_top=0.54,
             back=(0.52, 0.09, 0.50), back_bottom=0.57, back_y=-0.27, arm_z=0.72,
             headrest=True)),
    (_spec("table/dining_rect", (1.6, 0.9, 0.75), "table", TABLE_MATERIALS, mass=30.0,
           stickers=("top", "front"), accessories=_TABLE_ACC, support=True), _table_dining_rect),
    (_spec("table/round_pedestal", (1.0, 1.0, 0.75), "table", TABLE_MATERIALS, mass=25.0,
           stickers=("top", "edge"), accessories=_TABLE_ACC, support=True),
     _table_round_pedestal),
    (_spec("table/coffee", (1.1, 0.6, 0.45), "table", TABLE_MATERIALS, mass=15.0,
           stickers=("top", "front"), accessories=_TABLE_ACC, support=True), _table_coffee),
    (_spec("desk/straight", (1.4, 0.7, 0.74), "desk", DESK_MATERIALS, mass=30.0,
           stickers=("side", "modesty", "top"), accessories=_DESK_ACC, support=True),
     _desk_straight),
    (_spec("desk/pedestal", (1.2, 0.605, 0.75), "desk", DESK_MATERIALS, mass=40.0,
           stickers=("front", "side", "top"), accessories=_DESK_ACC, support=True),
     _desk_pedestal),
    (_spec("desk/standing", (1.6, 0.75, 0.76), "desk", DESK_MATERIALS, mass=35.0,
           stickers=("leg", "top"), accessories=_DESK_ACC, support=True), _desk_standing),
    (_spec("sofa/armchair", (0.9, 0.88, 0.84), "wall", SOFA_MATERIALS, mass=25.0,
           stickers=("front", "side"), accessories=("cushion", "book")), partial(_sofa, 0.90, 1)),
    (_spec("sofa/two_seat", (1.6, 0.88, 0.84), "wall", SOFA_MATERIALS, mass=40.0,
           stickers=("front", "side"), accessories=("cushion", "book")), partial(_sofa, 1.60, 2)),
    (_spec("sofa/three_seat", (2.1, 0.88, 0.84), "wall", SOFA_MATERIALS, mass=55.0,
           stickers=("front", "side"), accessories=("cushion", "book")), partial(_sofa, 2.10, 3)),
    (_spec("bed/single", (1.0, 2.05, 1.0), "wall", BED_MATERIALS, mass=45.0,
           stickers=("front", "side", "head"), accessories=("cushion", "book")),
     partial(_bed, 1.00, 2.05, 1.00, 1)),
    (_spec("bed/double", (1.6, 2.1, 1.1), "wall", BED_MATERIALS, mass=70.0,
           stickers=("front", "side", "head"), accessories=("cushion", "book")),
     partial(_bed, 1.60, 2.10, 1.10, 2)),
    (_spec("bookshelf/tall", (0.8, 0.3, 1.8), "wall", BOOKSHELF_MATERIALS, mass=35.0,
           stickers=("side", "plinth"), accessories=("book", "mug"), support=True),
     partial(_bookshelf, 0.80, 0.30, 1.80, 5, False)),
    (_spec("bookshelf/low_wide", (1.2, 0.35, 0.9), "wall", BOOKSHELF_MATERIALS, mass=30.0,
           stickers=("side", "plinth"), accessories=("book", "mug"), support=True),
     partial(_bookshelf, 1.20, 0.35, 0.90, 2, True)),
    (_spec("cabinet/two_door", (0.9, 0.47, 0.95), "wall", CABINET_MATERIALS, mass=35.0,
           stickers=("front", "side"), accessories=_TABLE_ACC, support=True), _cabinet_two_door),
    (_spec("cabinet/drawers", (0.8, 0.47, 0.86), "wall", CABINET_MATERIALS, mass=40.0,
           stickers=("front", "side"), accessories=_TABLE_ACC, support=True), _cabinet_drawers),
    (_spec("cabinet/filing", (0.47, 0.62, 1.02), "wall", FILING_MATERIALS, mass=30.0,
           stickers=("front", "side"), accessories=_TABLE_ACC, support=True), _cabinet_filing),
    (_spec("monitor/standard", (0.54, 0.2, 0.44), "surface", MONITOR_MATERIALS, mass=4.0,
           stickers=("bezel", "back"), accessories=("cable",)),
     partial(_monitor, 0.54, 0.32, 0.12, 0.035, (0.24, 0.20))),
    (_spec("monitor/ultrawide", (0.82, 0.22, 0.47), "surface", MONITOR_MATERIALS, mass=7.0,
           stickers=("bezel", "back"), accessories=("cable",)),
     partial(_monitor, 0.82, 0.36, 0.11, 0.04, (0.36, 0.22))),
    (_spec("lamp/floor_drum", (0.42, 0.42, 1.6), "free", LAMP_MATERIALS, mass=4.0,
           stickers=("shade",), accessories=("cable",)), partial(_lamp_floor, tripod=False)),
    (_spec("lamp/tripod", (0.474, 0.492, 1.583), "free", LAMP_MATERIALS, mass=3.5,
           stickers=("shade", "base"), accessories=("cable",)), partial(_lamp_floor, tripod=True)),
    (_spec("lamp/desk", (0.15, 0.305, 0.366), "surface", LAMP_MATERIALS, mass=1.2,
           stickers=("base",), accessories=("cable",)), _lamp_desk),
    (_spec("plant/floor_tall", (0.546, 0.483, 1.294), "free", PLANT_MATERIALS, mass=8.0,
           stickers=("pot",), accessories=("tag",)), _plant_floor_tall),
    (_spec("plant/bush", (0.444, 0.443, 0.765), "free", PLANT_MATERIALS, mass=12.0,
           stickers=("front", "side"), accessories=("tag",)), _plant_bush),
    (_spec("plant/succulent", (0.12, 0.12, 0.195), "surface", PLANT_MATERIALS, mass=0.6,
           stickers=("pot",), accessories=("tag",)), _plant_succulent),
    (_spec("bin/round", (0.31, 0.31, 0.406), "free", BIN_MATERIALS, mass=1.5,
           stickers=("front",), accessories=("bag",)), _bin_round),
    (_spec("bin/square_pedal", (0.29, 0.335, 0.45), "free", BIN_MATERIALS, mass=3.0,
           stickers=("front", "side"), accessories=("bag",)), _bin_square_pedal),
    (_spec("whiteboard/mobile", (1.49, 0.55, 1.9), "wall", WHITEBOARD_MATERIALS, mass=18.0,
           stickers=("front", "back"), accessories=("marker",)), _whiteboard_mobile),
    (_spec("whiteboard/easel", (0.72, 0.608, 1.724), "wall", WHITEBOARD_MATERIALS, mass=7.0,
           stickers=("front", "back"), accessories=("marker",)), _whiteboard_easel),
)

_MODELS: dict[str, ModelSpec] = {spec.name: spec for spec, _ in _REGISTRY}
_BUILDERS: dict[str, Callable[[], _Assembly]] = {spec.name: build for spec, build in _REGISTRY}
CLASSES: tuple[str, ...] = tuple(dict.fromkeys(spec.cls for spec, _ in _REGISTRY))


def all_models() -> tuple[ModelSpec, ...]:
    return tuple(_MODELS.values())


def models_of(cls: str) -> tuple[ModelSpec, ...]:
    if cls not in CLASSES:
        raise ValueError(f"unknown furniture class {cls!r}; known: {', '.join(CLASSES)}")
    return tuple(spec for spec in _MODELS.values() if spec.cls == cls)


def get_model(name: str) -> ModelSpec:
    try:
        return _MODELS[name]
    except KeyError:
        raise ValueError(f"unknown model {name!r}; known: {', '.join(_MODELS)}") from None


def instance_size(model: ModelSpec, variation: Variation) -> Vec3:
    """Bounding-box extent of an instance's body (decorations aside)."""
    return tuple(s * k for s, k in zip(model.size, variation.scale, strict=True))  # type: ignore


def instance_support_height(model: ModelSpec, variation: Variation) -> float | None:
    if model.support_height is None:
        return None
    return model.support_height * variation.scale[2]


# --------------------------------------------------------------------------------------------
# Variation sampling


# Per-kind probability at strength 1; at strength s each is s times this.
KIND_PROBABILITY = {"colour": 0.9, "scale": 0.7, "wear": 0.6, "sticker": 0.5, "accessory": 0.4}


def _bright_colour(rng: np.random.Generator) -> RGB:
    rgb = colorsys.hsv_to_rgb(rng.uniform(0.0, 1.0), rng.uniform(0.7, 1.0), rng.uniform(0.85, 1.0))
    return tuple(round(c, 4) for c in rgb)  # type: ignore[return-value]


def sample_variation(rng: np.random.Generator, strength: float, model: ModelSpec) -> Variation:
    """A random instance variation. Each kind is drawn with probability strength * its
    KIND_PROBABILITY and a magnitude that grows with strength; at strength > 0 at least the colour
    shift is drawn, so no instance is an exact copy. Strength 0 gives the identity."""
    if not 0.0 <= strength <= 1.0 or math.isnan(strength):
        raise ValueError(f"variation strength must be in [0, 1], got {strength}")
    if strength == 0.0:
        return Variation()
    chosen = {kind for kind, p in KIND_PROBABILITY.items() if rng.random() < strength * p}
    if not model.sticker_sites:
        chosen.discard("sticker")
    if not model.accessories:
        chosen.discard("accessory")
    if not chosen:
        chosen = {"colour"}
    fields: dict[str, Any] = {}
    if "colour" in chosen:
        shift = rng.uniform(-MAX_COLOUR_SHIFT, MAX_COLOUR_SHIFT, size=3) * strength
        fields["colour_shift"] = tuple(float(round(c, 4)) for c in shift)
    if "scale" in chosen:
        scale = 1.0 + rng.uniform(-MAX_SCALE_CHANGE, MAX_SCALE_CHANGE, size=3) * strength
        fields["scale"] = tuple(float(round(s, 4)) for s in scale)
    if "wear" in chosen:
        fields["wear"] = 1 + int(rng.integers(0, 1 + round((MAX_WEAR_PATCHES - 1) * strength)))
    if "sticker" in chosen:
        fields["sticker"] = model.sticker_sites[int(rng.integers(len(model.sticker_sites)))]
        fields["sticker_colour"] = _bright_colour(rng)
    if "accessory" in chosen:
        fields["accessory"] = model.accessories[int(rng.integers(len(model.accessories)))]
    if chosen & {"wear", "sticker", "accessory"}:
        fields["pattern_seed"] = int(rng.integers(0, 2**31 - 1))
    return Variation(**fields)


# --------------------------------------------------------------------------------------------
# Building


@cache
def _nominal(name: str) -> _Assembly:
    assembly = _BUILDERS[name]()
    for shape in assembly.shapes:
        shape.vertices.setflags(write=False)
    return assembly


def _bounds(shapes: Sequence[_Shape]) -> tuple[np.ndarray, np.ndarray]:
    stacked = np.concatenate([s.vertices for s in shapes])
    return stacked.min(axis=0), stacked.max(axis=0)


def _fit(nominal: _Assembly, target: Vec3) -> tuple[np.ndarray, np.ndarray]:
    """(origin, gain) of the per-axis map p -> (p - origin) * gain that puts the body's bounding
    box at exactly `target`, centred in x/y, bottom at z = 0."""
    lo, hi = _bounds(nominal.shapes)
    origin = np.array(((lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, lo[2]))
    return origin, np.asarray(target, dtype=np.float64) / (hi - lo)


def _clip_rgb(rgb: np.ndarray) -> RGB:
    return tuple(float(c) for c in np.clip(rgb, 0.0, 1.0))  # type: ignore[return-value]


# A screen is dark glass and a bulb is light: neither takes the instance's palette shift.
UNSHIFTED_ROLES = frozenset({"screen", "bulb"})


def _body_colour(shape: _Shape, material: Material, shift: np.ndarray) -> RGB:
    if shape.rgb is not None:
        base = np.asarray(shape.rgb)
    else:
        try:
            base = np.asarray(material.colours[shape.role])
        except KeyError:
            raise ValueError(f"material {material.name!r} has no colour for part role "
                             f"{shape.role!r}") from None
    if shape.role in UNSHIFTED_ROLES:
        return _clip_rgb(base * shape.shade)
    return _clip_rgb(base * shape.shade + shift)


def _worn(rgb: RGB, rng: np.random.Generator) -> RGB:
    """Wear darkens light surfaces and scuffs dark ones towards grey."""
    colour = np.asarray(rgb)
    if colour.mean() < 0.25:
        return _clip_rgb(colour + rng.uniform(0.3, 0.5) * (0.6 - colour))
    return _clip_rgb(colour * rng.uniform(0.55, 0.8) + np.array((0.02, 0.01, 0.0)))


def _wear_patch(panel: _Panel, rng: np.random.Generator, rgb: RGB, layer: int) -> _Shape:
    """An irregular flat blob (a triangle fan facing out of the panel)."""
    u, v, n = panel.axes()
    radius = min(rng.uniform(0.02, 0.06), panel.half[0], panel.half[1])
    cu = rng.uniform(-(panel.half[0] - radius), panel.half[0] - radius)
    cv = rng.uniform(-(panel.half[1] - radius), panel.half[1] - radius)
    centre = np.asarray(panel.centre) + cu * u + cv * v + n * (WEAR_OFFSET + 0.00005 * layer)
    corners = 7
    angles = (np.arange(corners) + rng.uniform(-0.3, 0.3, corners)) * (2 * math.pi / corners)
    radii = radius * rng.uniform(0.55, 1.0, corners)
    rim = (centre + np.outer(radii * np.cos(angles), u) + np.outer(radii * np.sin(angles), v))
    vertices = np.vstack([centre, rim])
    faces = np.array([(0, 1 + k, 1 + (k + 1) % corners) for k in range(corners)], dtype=np.int64)
    return _Shape("wear", vertices, faces, rgb=rgb)


def _sticker(panel: _Panel, rng: np.random.Generator, rgb: RGB) -> _Shape:
    u, v, n = panel.axes()
    size_u = min(rng.uniform(0.03, 0.08), 1.6 * panel.half[0])
    size_v = min(rng.uniform(0.03, 0.07), 1.6 * panel.half[1])
    cu = rng.uniform(-1.0, 1.0) * max(panel.half[0] - size_u / 2, 0.0)
    cv = rng.uniform(-1.0, 1.0) * max(panel.half[1] - size_v / 2, 0.0)
    centre = np.asarray(panel.centre) + cu * u + cv * v + n * STICKER_OFFSET
    return _box("sticker", (size_u, size_v, STICKER_THICKNESS), centre,
                rotation=np.stack([u, v, n], axis=1), rgb=rgb)


def _choose_panels(panels: Sequence[_Panel], count: int, rng: np.random.Generator
                   ) -> list[_Panel]:
    areas = np.array([p.half[0] * p.half[1] for p in panels])
    picks = rng.choice(len(panels), size=count, p=areas / areas.sum())
    return [panels[int(i)] for i in picks]


def _decorations(model: ModelSpec, nominal: _Assembly, material: Material, shift: np.ndarray,
                 variation: Variation) -> list[_Shape]:
    """Wear, sticker and accessory shapes in the nominal frame, each from its own stream so that
    adding one kind does not move the others."""
    wear_seq, sticker_seq, accessory_seq = np.random.SeedSequence(variation.pattern_seed).spawn(3)
    shapes: list[_Shape] = []
    if variation.wear:
        rng = np.random.default_rng(wear_seq)
        panels = list(nominal.panels.values())
        for layer, panel in enumerate(_choose_panels(panels, variation.wear, rng)):
            base = _clip_rgb(np.asarray(material.colours[panel.role]) + shift)
            shapes.append(_wear_patch(panel, rng, _worn(base, rng), layer))
    if variation.sticker is not None:
        if variation.sticker not in model.sticker_sites:
            raise ValueError(f"sticker site {variation.sticker!r} is not on model {model.name!r}; "
                             f"known: {', '.join(model.sticker_sites)}")
        shapes.append(_sticker(nominal.panels[variation.sticker],
                               np.random.default_rng(sticker_seq), variation.sticker_colour))
    if variation.accessory is not None:
        if variation.accessory not in model.accessories:
            raise ValueError(f"accessory {variation.accessory!r} does not fit model "
                             f"{model.name!r}; known: {', '.join(model.accessories)}")
        make = nominal.accessories[variation.accessory]
        shapes += make(np.random.default_rng(accessory_seq))
    return shapes


def build_parts(model: ModelSpec, material: str, variation: Variation) -> tuple[Part, ...]:
    """The instance as coloured parts in the model frame (body parts first, then decorations)."""
    if model.name not in _BUILDERS:
        raise ValueError(f"unknown model {model.name!r}; known: {', '.join(_MODELS)}")
    palette = model.material(material)
    nominal = _nominal(model.name)
    shift = np.asarray(variation.colour_shift)
    origin, gain = _fit(nominal, instance_size(model, variation))
    body = [(shape, _body_colour(shape, palette, shift)) for shape in nominal.shapes]
    extra = [(shape, shape.rgb) for shape in _decorations(model, nominal, palette, shift,
                                                          variation)]
    return tuple(Part(shape.role, (shape.vertices - origin) * gain, np.array(shape.faces), rgb)
                 for shape, rgb in body + extra)


def build_mesh(model: ModelSpec, material: str, variation: Variation) -> trimesh.Trimesh:
    """The instance as one mesh with per-face RGBA colours (uint8, alpha 255)."""
    parts = build_parts(model, material, variation)
    offsets = np.cumsum([0] + [len(p.vertices) for p in parts[:-1]])
    vertices = np.concatenate([p.vertices for p in parts])
    faces = np.concatenate([p.faces + offset for p, offset in zip(parts, offsets, strict=True)])
    rgba = [np.round(np.array((*p.rgb, 1.0)) * 255.0).astype(np.uint8) for p in parts]
    face_colours = np.concatenate([np.tile(c, (len(p.faces), 1))
                                   for p, c in zip(parts, rgba, strict=True)])
    return trimesh.Trimesh(vertices=vertices, faces=faces, face_colors=face_colours,
                           process=False)
