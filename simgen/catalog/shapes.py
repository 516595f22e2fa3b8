"""Geometry for model builders: coloured shapes from cached unit primitives, the panels where
wear and stickers may go, the rests where accessories may lie, and the assembly of all three;
and the texture coordinates of any part (`box_uv`).

Shapes are in a model's design frame (metres, z up, front +y); the build fits the assembly to
the model's size afterwards, so a builder states each dimension once, in its own numbers.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from functools import cache

import numpy as np
import trimesh

from simgen.catalog.model import RGB, Vec3

# Section counts: enough to read as round at room scale, few enough to render fast.
ROUND_SECTIONS = 16
THIN_SECTIONS = 8


@dataclass(frozen=True, eq=False)
class Shape:
    role: str
    vertices: np.ndarray
    faces: np.ndarray
    shade: float = 1.0  # multiplies the material colour (leaf tones, shadowed trims)
    rgb: RGB | None = None  # fixed colour that ignores the material (books, accessories)


@cache
def unit_primitive(kind: str, resolution: int = 0) -> tuple[np.ndarray, np.ndarray]:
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


def rot_x(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def unit(v: Sequence[float] | np.ndarray) -> np.ndarray:
    a = np.asarray(v, dtype=np.float64)
    return a / np.linalg.norm(a)


def frame_with_z(direction: np.ndarray) -> np.ndarray:
    """A rotation (columns x', y', z') whose z' is `direction` (unit)."""
    z = unit(direction)
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = unit(helper - helper.dot(z) * z)
    return np.stack([x, np.cross(z, x), z], axis=1)


def placed(template: np.ndarray, scale: Sequence[float], rotation: np.ndarray | None,
           translation: Sequence[float]) -> np.ndarray:
    vertices = template * np.asarray(scale, dtype=np.float64)
    if rotation is not None:
        vertices = vertices @ rotation.T
    return vertices + np.asarray(translation, dtype=np.float64)


def box(role: str, size: Sequence[float], centre: Sequence[float], *,
        rotation: np.ndarray | None = None, shade: float = 1.0,
        rgb: RGB | None = None) -> Shape:
    vertices, faces = unit_primitive("box")
    return Shape(role, placed(vertices, size, rotation, centre), faces, shade, rgb)


def cylinder(role: str, radius: float, z0: float, z1: float, xy: Sequence[float] = (0.0, 0.0),
             *, radius_top: float | None = None, sections: int = ROUND_SECTIONS,
             shade: float = 1.0, rgb: RGB | None = None) -> Shape:
    """Vertical cylinder from z0 to z1, or a frustum when `radius_top` differs from `radius`."""
    template, faces = unit_primitive("cylinder", sections)
    vertices = template.copy()
    if radius_top is not None:
        top = vertices[:, 2] > 0.0
        vertices[top, :2] *= radius_top / radius
    centre = (xy[0], xy[1], (z0 + z1) / 2.0)
    return Shape(role, placed(vertices, (radius, radius, z1 - z0), None, centre), faces,
                 shade, rgb)


def rod(role: str, start: Sequence[float], end: Sequence[float], radius: float, *,
        sections: int = THIN_SECTIONS, shade: float = 1.0, rgb: RGB | None = None) -> Shape:
    """Cylinder from `start` to `end` (any direction)."""
    a, b = np.asarray(start, dtype=np.float64), np.asarray(end, dtype=np.float64)
    template, faces = unit_primitive("cylinder", sections)
    rotation = frame_with_z(b - a)
    vertices = placed(template, (radius, radius, np.linalg.norm(b - a)), rotation, (a + b) / 2)
    return Shape(role, vertices, faces, shade, rgb)


def ellipsoid(role: str, radii: Sequence[float], centre: Sequence[float], *,
              rotation: np.ndarray | None = None, subdivisions: int = 1, shade: float = 1.0,
              rgb: RGB | None = None) -> Shape:
    template, faces = unit_primitive("sphere", subdivisions)
    return Shape(role, placed(template, radii, rotation, centre), faces, shade, rgb)


@cache
def _cushion_sphere(subdivisions: int, squareness: float, floor: float) -> tuple[np.ndarray, np.ndarray]:
    """Unit icosphere pushed towards a square footprint (0 = round, 1 = square corners) and
    flattened below z = `floor` (a resting bottom)."""
    vertices, faces = unit_primitive("sphere", subdivisions)
    out = vertices.copy()
    radial = np.hypot(out[:, 0], out[:, 1])
    longest = np.abs(out[:, :2]).max(axis=1)
    stretch = np.ones_like(radial)
    off_axis = longest > 1e-12
    stretch[off_axis] = (radial[off_axis] / longest[off_axis]) ** squareness
    out[:, :2] *= stretch[:, None]
    out[:, 2] = np.maximum(out[:, 2], floor)
    out.setflags(write=False)
    return out, faces


def pillow(role: str, radii: Sequence[float], centre: Sequence[float], *, squareness: float = 0.0,
           floor: float = -1.0, subdivisions: int = 2, shade: float = 1.0,
           rgb: RGB | None = None) -> Shape:
    """An ellipsoid with a squarer footprint and a flat bottom at `floor` (in units of the z
    radius below the centre: -1 keeps the whole ellipsoid, 0 cuts at the equator)."""
    template, faces = _cushion_sphere(subdivisions, squareness, floor)
    return Shape(role, placed(template, radii, None, centre), faces, shade, rgb)


def tube(role: str, r_inner: float, r_outer: float, z0: float, z1: float,
         xy: Sequence[float] = (0.0, 0.0), *, sections: int = ROUND_SECTIONS, shade: float = 1.0,
         rgb: RGB | None = None) -> Shape:
    """A vertical open-ended tube (the wall of a basket or a rim), closed as a solid ring."""
    ring = trimesh.creation.annulus(r_min=r_inner, r_max=r_outer, height=z1 - z0, sections=sections)
    vertices = np.array(ring.vertices, dtype=np.float64) + (xy[0], xy[1], (z0 + z1) / 2)
    return Shape(role, vertices, np.array(ring.faces, dtype=np.int64), shade, rgb)


def cone(role: str, radius: float, height: float, base: Sequence[float],
         direction: Sequence[float] = (0.0, 0.0, 1.0), *, sections: int = THIN_SECTIONS,
         shade: float = 1.0, rgb: RGB | None = None) -> Shape:
    template, faces = unit_primitive("cone", sections)
    vertices = placed(template, (radius, radius, height), frame_with_z(unit(direction)), base)
    return Shape(role, vertices, faces, shade, rgb)


def box_uv(vertices: np.ndarray, faces: np.ndarray, tile: float,
           shift: Sequence[float] = (0.0, 0.0)) -> np.ndarray:
    """Texture coordinates (F, 3, 2) of every face corner by box projection, in texture tiles.

    Each face is projected along the axis its normal is closest to, onto the other two axes,
    measured from the part's bounding-box corner in metres / `tile`, plus `shift`; u follows the
    longer of the two in the part's extent (so wood grain runs along a board). So a corner's UV
    lies in [shift, shift + extent / tile] and distances along a face are kept exactly on faces
    square to an axis (tilted faces are foreshortened by their tilt, as box projection does).
    """
    return parts_box_uv([vertices], [faces], [tile], shift)


_IN_PLANE = np.array([[1, 2], [0, 2], [0, 1]])  # by projection axis: the other two axes


def stack_parts(vertices: Sequence[np.ndarray], faces: Sequence[np.ndarray]
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Several parts as one mesh: their vertices (float64) and faces (int64, re-indexed into
    them) concatenated in order, and the part of each face."""
    vertices = [np.asarray(v, dtype=np.float64) for v in vertices]
    faces = [np.asarray(f, dtype=np.int64) for f in faces]
    offsets = np.cumsum([0] + [len(v) for v in vertices[:-1]])
    part = np.repeat(np.arange(len(faces)), [len(f) for f in faces])
    return (np.concatenate(vertices),
            np.concatenate([f + o for f, o in zip(faces, offsets, strict=True)]), part)


def parts_box_uv(vertices: Sequence[np.ndarray], faces: Sequence[np.ndarray],
                 tiles: Sequence[float], shift: Sequence[float] = (0.0, 0.0)) -> np.ndarray:
    """box_uv of several parts (each its own vertices, faces and tile) in one numpy pass, their
    faces concatenated in order: the same numbers as part by part (every step is elementwise or
    per part), for a model's hundreds of small parts at once."""
    for tile in tiles:
        if not tile > 0 or not math.isfinite(tile):
            raise ValueError(f"texture tile must be a positive number of metres, got {tile!r}")
    lo = np.array([np.asarray(v, dtype=np.float64).min(axis=0) for v in vertices])
    extent = np.array([np.asarray(v, dtype=np.float64).max(axis=0) for v in vertices]) - lo
    all_vertices, all_faces, part = stack_parts(vertices, faces)
    corners = all_vertices[all_faces] - lo[part][:, None, :]  # (F, 3, 3)
    normals = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    in_plane = _IN_PLANE[np.argmax(np.abs(normals), axis=1)]  # (F, 2)
    rows = np.arange(len(all_faces))
    face_extent = extent[part]
    longer_second = face_extent[rows, in_plane[:, 1]] > face_extent[rows, in_plane[:, 0]]
    u_axis = np.where(longer_second, in_plane[:, 1], in_plane[:, 0])
    v_axis = np.where(longer_second, in_plane[:, 0], in_plane[:, 1])
    uv = np.stack([corners[rows[:, None], np.arange(3)[None, :], u_axis[:, None]],
                   corners[rows[:, None], np.arange(3)[None, :], v_axis[:, None]]], axis=-1)
    face_tile = np.asarray(tiles, dtype=np.float64)[part]
    return uv / face_tile[:, None, None] + np.asarray(shift, dtype=np.float64)


# --------------------------------------------------------------------------------------------
# Assemblies: a model's shapes plus where decorations may go


@dataclass(frozen=True)
class Panel:
    """A flat visible patch of a face where wear and stickers may go."""

    role: str  # role of the face under it (wear darkens that colour)
    centre: Vec3
    normal: Vec3  # outward
    half: tuple[float, float]  # half extents along u (horizontal) and v (up the face)
    up: Vec3 = (0.0, 0.0, 1.0)  # hint for v; ignored when parallel to the normal

    def axes(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(u, v, n), right-handed, with n the outward normal."""
        n = unit(self.normal)
        up = np.asarray(self.up, dtype=np.float64)
        if abs(up.dot(n)) > 0.99:
            up = np.array([0.0, 1.0, 0.0])
        v = unit(up - up.dot(n) * n)
        return np.cross(v, n), v, n


@dataclass(frozen=True)
class Rest:
    """A horizontal rectangle (top at centre z) where an accessory may lie."""

    centre: Vec3
    half: tuple[float, float]


AccessoryMaker = Callable[[np.random.Generator], list[Shape]]


@dataclass(frozen=True)
class Ledge:
    """A surface inside a model that others may stand on (a shelf board, a sofa's seat), besides
    its top: `name` (unique in the model, "<kind>_<k>" or "<kind>"), the height z of the surface,
    the free rectangle (x0, y0, x1, y1) on it that no part of the model covers, and the free
    height above it (to the board above; the model's top where nothing is above)."""

    name: str
    z: float
    rect: tuple[float, float, float, float]
    headroom: float


@dataclass(frozen=True)
class BookRow:
    """A run of a shelf board kept for a row of upright books, which the scene fills with book
    instances of their own (the model draws none): the board's ledge name `surface` (the books
    stand on that board), its height z, the rectangle (x0, y0, x1, y1) the row may take (x0..x1
    along the board, y0 at the back panel, y1 - y0 the deepest book) and the free height above
    it."""

    surface: str
    z: float
    rect: tuple[float, float, float, float]
    headroom: float


def surface_kind(name: str) -> str:
    """The kind of a named surface: "shelf" for shelf_0, shelf_1, ...; other names are their own
    kind ("top", "seat")."""
    stem, _, number = name.rpartition("_")
    return stem if stem and number.isdigit() else name


@dataclass(frozen=True, eq=False)
class Assembly:
    shapes: tuple[Shape, ...]
    panels: Mapping[str, Panel]
    accessories: Mapping[str, AccessoryMaker] = field(default_factory=dict)
    ledges: tuple[Ledge, ...] = ()
    book_rows: tuple[BookRow, ...] = ()


def face(role: str, centre: Vec3, normal: Vec3, half: tuple[float, float],
         up: Vec3 = (0.0, 0.0, 1.0)) -> Panel:
    return Panel(role, centre, normal, half, up)


def facet(role: str, r0: float, r1: float, z0: float, z1: float, z_centre: float,
          half_v: float, *, sections: int = ROUND_SECTIONS,
          xy: Sequence[float] = (0.0, 0.0)) -> Panel:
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
    return Panel(role, tuple(centre), tuple(unit(normal)), (half_u, half_v))


PLUS_X: Vec3 = (1.0, 0.0, 0.0)
MINUS_Y: Vec3 = (0.0, -1.0, 0.0)
PLUS_Y: Vec3 = (0.0, 1.0, 0.0)
PLUS_Z: Vec3 = (0.0, 0.0, 1.0)

