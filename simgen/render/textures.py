"""Procedural material textures: small seamless tiles, one per texture kind, seeded.

A texture is an (S, S, 4) uint8 image that repeats seamlessly (every pattern is built on the
tile's own period: FFT-filtered noise, integer counts of rings, threads and tiles). Its RGB is a
*detail multiplier* around 1 (value / 128: 128 leaves the part's colour as it is), so the
palette colour and the twin colour shift of an instance survive texturing; its alpha is a wear
field with a uniform histogram, so a wear amount w in [0, 1] marks the fraction w of a surface
worn (alpha < 255 w). The renderer multiplies, per fragment, the face colour by 2 * rgb / 255
and blends the worn part towards a scuffed tone (docs/materials.md).

Kinds (the registry `GENERATORS`, names shared with `simgen.catalog.palette.TEXTURE_KINDS`):

- `wood`: growth rings running along u (the long axis of a board), warped by low-frequency
  noise, with fine fibres along u; strongly anisotropic (power at low u-frequencies).
- `fabric`: a plain weave, threads along u and v crossing over and under every thread period.
- `carpet`: isotropic fine pile noise over a faint low-frequency mottle.
- `tiles`: square tiles (`TILES_PER_TEXTURE` a side) with darker grout lines and per-tile shade.
- `plaster`: faint low-frequency isotropic mottle (painted walls and ceilings).
- `metal`: brushed streaks, long along u, fine across v.
- `plain`: no texture (uniform 128); smooth plastic, glass and paint are drawn as before.

Each texture is a pure function of (kind, seed, size) and cached per process.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from functools import cache

import numpy as np

DEFAULT_SIZE = 128
SIZES = (32, 512)  # allowed texture sizes (powers of two in this range)
TILES_PER_TEXTURE = 4
WEAVE_THREADS = 32  # threads per texture side (a thread period of size / 32 px)
WOOD_RINGS = 9  # growth rings across one texture along v
NEUTRAL = 128  # the detail value that leaves a colour unchanged

Generator = Callable[[np.random.Generator, int], np.ndarray]
GENERATORS: dict[str, Generator] = {}


def generator(kind: str) -> Callable[[Generator], Generator]:
    def register(fn: Generator) -> Generator:
        if kind in GENERATORS:
            raise ValueError(f"texture kind {kind!r} registered twice")
        GENERATORS[kind] = fn
        return fn

    return register


def texture_kinds() -> tuple[str, ...]:
    return tuple(GENERATORS)


def periodic_noise(rng: np.random.Generator, size: int, cycles_u: float,
                   cycles_v: float) -> np.ndarray:
    """Seamless Gaussian noise of zero mean and unit variance: white noise low-passed in the
    frequency domain by a Gaussian of standard deviation `cycles_u` (along u, axis 1) and
    `cycles_v` (along v, axis 0) cycles per tile. Periodic on the tile by construction."""
    white = rng.standard_normal((size, size))
    fv = np.fft.fftfreq(size) * size  # cycles per tile
    fu = np.fft.rfftfreq(size) * size
    gain = np.exp(-0.5 * ((fv[:, None] / cycles_v) ** 2 + (fu[None, :] / cycles_u) ** 2))
    gain[0, 0] = 0.0
    field = np.fft.irfft2(np.fft.rfft2(white) * gain, s=(size, size))
    return (field - field.mean()) / max(float(field.std()), 1e-12)


def _grid(size: int) -> tuple[np.ndarray, np.ndarray]:
    """(u, v) pixel-centre coordinates in [0, 1) of a tile (u along axis 1, v along axis 0)."""
    t = (np.arange(size) + 0.5) / size
    v, u = np.meshgrid(t, t, indexing="ij")
    return u, v


@generator("plain")
def plain(rng: np.random.Generator, size: int) -> np.ndarray:
    return np.zeros((size, size))


@generator("wood")
def wood(rng: np.random.Generator, size: int) -> np.ndarray:
    u, v = _grid(size)
    warp = periodic_noise(rng, size, 1.5, 1.5)
    phase = 2 * np.pi * (WOOD_RINGS * v + 0.35 * warp)
    rings = np.abs(np.sin(phase)) ** 3  # narrow dark latewood between wide earlywood
    fibres = periodic_noise(rng, size, 1.0, size / 6)
    return -0.22 * (rings - rings.mean()) + 0.05 * fibres


@generator("fabric")
def fabric(rng: np.random.Generator, size: int) -> np.ndarray:
    u, v = _grid(size)
    iu, iv = np.floor(u * WEAVE_THREADS), np.floor(v * WEAVE_THREADS)
    fu, fv = u * WEAVE_THREADS - iu, v * WEAVE_THREADS - iv
    over = (iu + iv) % 2 == 0  # the warp thread (along v) is on top
    across = np.where(over, np.sin(np.pi * fu), np.sin(np.pi * fv))  # thread's rounded profile
    pattern = across - across.mean()
    return 0.25 * pattern + 0.04 * periodic_noise(rng, size, size / 4, size / 4)


@generator("carpet")
def carpet(rng: np.random.Generator, size: int) -> np.ndarray:
    pile = periodic_noise(rng, size, size / 5, size / 5)
    mottle = periodic_noise(rng, size, 3.0, 3.0)
    return 0.14 * pile + 0.05 * mottle


@generator("tiles")
def tiles(rng: np.random.Generator, size: int) -> np.ndarray:
    u, v = _grid(size)
    n = TILES_PER_TEXTURE
    width = max(2.0 / size, 0.04 / n)  # grout: at least 2 px, else 4% of a tile
    du = np.abs(u * n - np.round(u * n)) / n  # distance to the nearest grout line, in tiles
    dv = np.abs(v * n - np.round(v * n)) / n
    grout = (np.minimum(du, dv) < width / 2).astype(float)
    shade = rng.normal(0.0, 0.05, size=(n, n))
    tile_shade = shade[np.minimum((v * n).astype(int), n - 1), np.minimum((u * n).astype(int), n - 1)]
    glaze = 0.015 * periodic_noise(rng, size, size / 8, size / 8)
    return np.where(grout > 0, -0.45, tile_shade + glaze)


@generator("plaster")
def plaster(rng: np.random.Generator, size: int) -> np.ndarray:
    return 0.016 * periodic_noise(rng, size, 5.0, 5.0) + 0.005 * periodic_noise(
        rng, size, size / 4, size / 4)


@generator("metal")
def metal(rng: np.random.Generator, size: int) -> np.ndarray:
    return 0.09 * periodic_noise(rng, size, 0.7, size / 3)


def wear_field(rng: np.random.Generator, size: int) -> np.ndarray:
    """(size, size) uint8 with a uniform histogram over 0..255 (ranks of seamless blotchy
    noise): thresholding it at 255 w marks the fraction w of the tile."""
    noise = periodic_noise(rng, size, 3.0, 3.0) + 0.35 * periodic_noise(rng, size, 10.0, 10.0)
    ranks = np.argsort(np.argsort(noise, axis=None, kind="stable"), kind="stable")
    return (ranks * 256 // ranks.size).reshape(size, size).astype(np.uint8)


def check_size(size: int) -> int:
    if int(size) != size or not SIZES[0] <= size <= SIZES[1] or size & (size - 1):
        raise ValueError(f"texture size must be a power of two in {SIZES[0]}..{SIZES[1]}, "
                         f"got {size!r}")
    return int(size)


@cache
def texture(kind: str, seed: int = 0, size: int = DEFAULT_SIZE) -> np.ndarray:
    """The (size, size, 4) uint8 tile of `kind` (RGB detail, alpha wear field); read-only."""
    if kind not in GENERATORS:
        raise ValueError(f"unknown texture kind {kind!r}; known: {', '.join(GENERATORS)}")
    size = check_size(size)
    index = tuple(GENERATORS).index(kind)
    detail_seq, wear_seq = np.random.SeedSequence([int(seed), index]).spawn(2)
    detail = GENERATORS[kind](np.random.default_rng(detail_seq), size)
    detail = detail - detail.mean()  # the tile's mean leaves the colour as it is
    grey = np.clip(np.round(NEUTRAL * (1.0 + detail)), 0, 255).astype(np.uint8)
    out = np.empty((size, size, 4), dtype=np.uint8)
    out[..., :3] = grey[..., None]
    out[..., 3] = wear_field(np.random.default_rng(wear_seq), size)
    out.setflags(write=False)
    return out


# --------------------------------------------------------------------------------------------
# Textured surfaces: what the colour pass draws (flat-shaded triangles with UVs and a kind)


@dataclass(frozen=True, eq=False)
class Surface:
    """Flat-shaded triangles, three corners each: corner positions, the face normal and face
    colour at each corner, texture coordinates (tiles), the wear amount (fraction of the
    surface worn, per corner) and each face's texture kind (index into `texture_kinds()`)."""

    positions: np.ndarray  # (3F, 3) float64
    normals: np.ndarray  # (3F, 3) float64, unit
    colours: np.ndarray  # (3F, 4) uint8, alpha 255
    uv: np.ndarray  # (3F, 2) float64
    wear: np.ndarray  # (3F,) float64 in [0, 1]
    kinds: np.ndarray  # (F,) int64

    def __len__(self) -> int:
        return len(self.kinds)

    def transformed(self, pose: np.ndarray) -> Surface:
        pose = np.asarray(pose, dtype=np.float64)
        rot = pose[:3, :3]
        normals = self.normals @ np.linalg.inv(rot)  # (R^-T n)^T = n^T R^-1
        norms = np.linalg.norm(normals, axis=1, keepdims=True)
        return replace(self, positions=self.positions @ rot.T + pose[:3, 3],
                       normals=normals / np.where(norms > 0, norms, 1.0))

    def select(self, faces: np.ndarray) -> Surface:
        corners = (3 * np.asarray(faces)[:, None] + np.arange(3)).ravel()
        return Surface(self.positions[corners], self.normals[corners], self.colours[corners],
                       self.uv[corners], self.wear[corners], self.kinds[faces])

    def by_kind(self) -> dict[str, Surface]:
        """The faces of each kind present, in `texture_kinds()` order."""
        names = texture_kinds()
        return {names[k]: self.select(np.flatnonzero(self.kinds == k))
                for k in np.unique(self.kinds)}


def concatenate(surfaces: list[Surface]) -> Surface:
    if not surfaces:
        raise ValueError("no surfaces to concatenate")
    return Surface(*(np.concatenate([getattr(s, f) for s in surfaces])
                     for f in ("positions", "normals", "colours", "uv", "wear", "kinds")))


def surface(vertices: np.ndarray, faces: np.ndarray, rgb, kind: str, tile: float,
            shift=(0.0, 0.0), wear: float = 0.0) -> Surface:
    """One part as a Surface: a single colour and kind, box-projected UVs of `tile` metres per
    texture (simgen.catalog.shapes.box_uv), shifted by `shift` tiles."""
    return parts_surface([Part(vertices, faces, rgb, kind, tile, wear)], shift)


@dataclass(frozen=True)
class Part:
    """A part for parts_surface: its mesh, colour, texture kind, tile (metres per texture) and
    worn fraction."""

    vertices: np.ndarray
    faces: np.ndarray
    rgb: tuple
    kind: str
    tile: float
    wear: float = 0.0


def parts_surface(parts: list[Part], shift=(0.0, 0.0)) -> Surface:
    """concatenate([surface(...) for each part]) with every part shifted by `shift`, in one
    numpy pass over all their faces (the same numbers: each step is elementwise or per part)."""
    from simgen.catalog.shapes import parts_box_uv, stack_parts

    if not parts:
        raise ValueError("no surfaces to concatenate")
    for p in parts:
        if p.kind not in GENERATORS:
            raise ValueError(f"unknown texture kind {p.kind!r}; known: {', '.join(GENERATORS)}")
        if not 0.0 <= p.wear <= 1.0:
            raise ValueError(f"wear must be in [0, 1], got {p.wear!r}")
    vertices, faces = [p.vertices for p in parts], [p.faces for p in parts]
    all_vertices, all_faces, part = stack_parts(vertices, faces)
    corners = all_vertices[all_faces]
    normals = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    norms = np.linalg.norm(normals, axis=1, keepdims=True)
    normals = np.repeat(normals / np.where(norms > 0, norms, 1.0), 3, axis=0)
    corner_part = np.repeat(part, 3)
    rgba = np.round(np.array([(*p.rgb, 1.0) for p in parts]) * 255.0).astype(np.uint8)
    kinds = texture_kinds()
    uv = parts_box_uv(vertices, faces, [p.tile for p in parts], shift)
    return Surface(corners.reshape(-1, 3), normals, rgba[corner_part], uv.reshape(-1, 2),
                   np.array([float(p.wear) for p in parts])[corner_part],
                   np.array([kinds.index(p.kind) for p in parts], dtype=np.int64)[part])


# --------------------------------------------------------------------------------------------
# Scene surfaces: instances and room structure as textured Surfaces, and as pyrender meshes

CEILING_COLOUR = (0.93, 0.93, 0.91)  # as simgen.render.renderer draws the untextured ceiling
SLAB = 0.05  # floor and ceiling slab thickness (simgen.render.renderer's)


def instance_surface(inst, wear: float = 0.0) -> Surface:
    """A scene instance (simgen.scene.Instance) as a textured Surface in its model frame."""
    from simgen import catalog

    return model_surface(catalog.get_model(inst.model), inst.material,
                         catalog.Variation.from_dict(inst.variation), wear)


def model_surface(model, material_name: str, var, wear: float = 0.0) -> Surface:
    """A catalog model (ModelSpec) in a material with a Variation as a textured Surface: the
    faces of simgen.catalog.build_mesh in its order and colours; each part's texture kind from
    its material and role, box-projected UVs shifted by the variation's `texture_shift`, and the
    worn fraction `texture_wear(variation, wear)` on its textured parts."""
    from simgen import catalog
    from simgen.catalog import palette, variation

    material = model.material(material_name)
    shift = variation.texture_shift(var)
    worn = variation.texture_wear(var, wear)
    parts = []
    for part in catalog.build_parts(model, material_name, var):
        kind = palette.texture_kind(material, part.role)
        parts.append(Part(part.vertices, part.faces, part.rgb, kind, palette.TILE_METRES[kind],
                          0.0 if kind == "plain" else worn))
    return parts_surface(parts, shift)


def _box(lo, hi) -> tuple[np.ndarray, np.ndarray]:
    import trimesh

    lo, hi = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
    m = trimesh.creation.box(extents=hi - lo)
    return np.asarray(m.vertices) + (lo + hi) / 2, np.asarray(m.faces)


def structure_surface(room, walls, floor_colour, wall_colour) -> Surface:
    """A room's floor slab, ceiling slab and wall pieces (simgen.scene Room and WallBoxes, as
    simgen.render.renderer.room_structure_mesh builds them) as a textured Surface in world coordinates:
    the floor of the room type's kind (palette.floor_kind), walls and ceiling plaster."""
    from simgen.catalog import palette

    r = room.rect
    boxes = [((r.x0, r.y0, -SLAB), (r.x1, r.y1, 0.0), floor_colour, palette.floor_kind(room.type)),
             ((r.x0, r.y0, room.height), (r.x1, r.y1, room.height + SLAB), CEILING_COLOUR,
              palette.CEILING_KIND)]
    boxes += [(w.lo, w.hi, wall_colour, palette.WALL_KIND) for w in walls if w.room == room.id]
    return parts_surface([Part(*_box(lo, hi), colour, kind, palette.TILE_METRES[kind])
                          for lo, hi, colour, kind in boxes])


# The atlas: every kind's tile in one texture, so that a room stays one vertex buffer drawn in
# the flat renderer's triangle order (its ids and depth then come out the same pixel for pixel).
# Kind k sits in cell (k % ATLAS_COLUMNS, k // ATLAS_COLUMNS), its tile surrounded by a gutter
# of ATLAS_GUTTER tiles of its own wrapped texels so that filtering never reaches a neighbour
# (up to mip level log2(ATLAS_GUTTER * size)). A vertex's u carries its kind: u = local u +
# kind * KIND_STRIDE, the local (u, v) of each triangle starting in [0, 1). The frame shader
# (shaders/mesh_lambert.frag) holds the same constants.
ATLAS_COLUMNS = 4
ATLAS_ROWS = 2
ATLAS_GUTTER = 0.125
KIND_STRIDE = 256.0


def atlas(size: int = DEFAULT_SIZE) -> np.ndarray:
    """(ATLAS_ROWS * pitch, ATLAS_COLUMNS * pitch, 4) uint8, pitch = size (1 + 2 gutter)."""
    size = check_size(size)
    gutter = int(round(ATLAS_GUTTER * size))
    pitch = size + 2 * gutter
    out = np.zeros((ATLAS_ROWS * pitch, ATLAS_COLUMNS * pitch, 4), dtype=np.uint8)
    for k, kind in enumerate(texture_kinds()):
        row, col = divmod(k, ATLAS_COLUMNS)
        cell = np.pad(texture(kind, 0, size), ((gutter, gutter), (gutter, gutter), (0, 0)),
                      mode="wrap")
        out[row * pitch:(row + 1) * pitch, col * pitch:(col + 1) * pitch] = cell
    return out


def encode_uv(surf: Surface) -> np.ndarray:
    """(3F, 2) float32 texture coordinates for the atlas: each triangle's UVs moved by whole
    tiles so that its smallest u and v lie in [0, 1) (the texture repeats, so nothing moves on
    the surface), then u offset by kind * KIND_STRIDE."""
    uv = surf.uv.reshape(-1, 3, 2)
    local = uv - np.floor(uv.min(axis=1, keepdims=True))
    if local.max(initial=0.0) >= KIND_STRIDE - 1:
        raise ValueError(f"a triangle spans {local.max():.0f} texture tiles; at most "
                         f"{KIND_STRIDE - 1:.0f} fit the atlas coordinates")
    local[..., 0] += surf.kinds[:, None] * KIND_STRIDE
    return local.reshape(-1, 2).astype(np.float32)


def pyrender_material(size: int = DEFAULT_SIZE):
    """The opaque pyrender material of every textured surface: the atlas as base colour texture
    (clamped at its edges, mip-mapped) and a base colour factor of 255/128, which makes a
    texel of 128 a factor of exactly 1 (the plain kind's whole tile)."""
    import pyrender
    from OpenGL.GL import GL_CLAMP_TO_EDGE, GL_LINEAR, GL_LINEAR_MIPMAP_LINEAR

    sampler = pyrender.Sampler(magFilter=GL_LINEAR, minFilter=GL_LINEAR_MIPMAP_LINEAR,
                               wrapS=GL_CLAMP_TO_EDGE, wrapT=GL_CLAMP_TO_EDGE)
    tex = pyrender.Texture(source=atlas(size), source_channels="RGBA", sampler=sampler)
    gain = 255.0 / NEUTRAL
    return pyrender.MetallicRoughnessMaterial(
        metallicFactor=0.0, roughnessFactor=0.85, alphaMode="OPAQUE",
        baseColorFactor=[gain, gain, gain, 1.0], baseColorTexture=tex)


def pyrender_mesh(surf: Surface, material):
    """A pyrender mesh of one primitive, the Surface's triangles in their order: corner
    positions, face normals, face colours whose alpha byte carries the wear (alpha =
    255 (1 - wear)) and the atlas coordinates (`encode_uv`)."""
    import pyrender

    colours = surf.colours.copy()
    colours[:, 3] = np.round(255.0 * (1.0 - surf.wear)).astype(np.uint8)
    return pyrender.Mesh([pyrender.Primitive(
        positions=surf.positions, normals=surf.normals, color_0=colours,
        texcoord_0=encode_uv(surf), material=material)])
