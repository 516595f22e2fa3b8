"""scene.glb's bytes: a glTF 2.0 binary whose one material shows what the frames show.

Every room structure (floor, ceiling, walls and the lintels over doors) and every instance is one
node with one mesh of one primitive: POSITION, COLOR_0 and TEXCOORD_0, all in the material
`atlas`, whose baseColorTexture is one PNG of cells (below). The colour model is the renderer's
with lighting left out (simgen.render.textures, shaders/mesh_lambert.frag): a fragment's base
colour is the face colour times the detail of its texture kind's tile (texel / 128, in linear
light), the worn fraction of an instance's surface blended towards a scuffed grey. glTF
multiplies COLOR_0, the base colour factor and the sRGB-decoded texture, each at most 1, so a face
takes one of three cells:

- `plain` faces (untextured in the frames too): the white cell, COLOR_0 = the face colour;
- textured faces without wear whose colour times the tile's brightest detail stays within 1: the
  kind's shared cell, detail / gain (grey, sRGB-encoded), COLOR_0 = the face colour x gain;
- the other textured faces (worn, or so bright that the product passes 1): a cell of their own,
  the renderer's base colour baked per texel (clipped at 1, as the frame clips it), COLOR_0 white.

The renderer repeats a tile by fract() of its texture coordinates (box-projected UVs, in tiles);
an atlas cannot repeat inside a cell, so each textured face is cut along the tiles' integer
lines into pieces that each lie in one tile, and a piece's TEXCOORD_0 is its place in that tile
mapped into its cell (inside a gutter of wrapped texels, as the renderer's atlas has). A cell's
image is upside down against simgen.render.textures' tile: the renderer uploads images first
row last (pyrender), while glTF's v = 0 is an image's first row. Without NORMAL viewers shade
the triangles flat, as the frames are drawn. Scenes built with flat colours (`--no-textures`) get
the renderer's flat meshes, every face plain.

Nodes: `world`, its child `z_up_world` (turns the z-up world into glTF's +Y-up frame), and under
it `room_<id>` (world coordinates) and `instance_<id>_<class>` (its mesh in the object frame,
matrix = its pose). Identical meshes (exact twins) are stored once.
"""

from __future__ import annotations

import hashlib
import json
import math
import struct
from dataclasses import dataclass
from functools import cache

import numpy as np

# glTF's enums (the OpenGL constants)
FLOAT, UNSIGNED_BYTE, UNSIGNED_SHORT, UNSIGNED_INT = 5126, 5121, 5123, 5125
ARRAY_BUFFER, ELEMENT_ARRAY_BUFFER = 34962, 34963
LINEAR, LINEAR_MIPMAP_LINEAR, CLAMP_TO_EDGE = 9729, 9987, 33071
TRIANGLES = 4
ROUGHNESS = 0.85  # the renderer's materials: matte, not metallic
PNG_LEVEL = 9  # libdeflate's level for the atlas (made once per build: the smaller file)
PLAIN = ("plain",)
# The renderer's wear blend: worn texels go to mix(colour, grey, WORN_MIX) * WORN_DARKEN, fully
# where the wear field lies 1 / WORN_EDGE below the worn fraction.
WORN_GREY, WORN_MIX, WORN_DARKEN, WORN_EDGE = 0.5, 0.45, 0.9, 16.0


@dataclass(frozen=True)
class Looks:
    """The scene's [materials], as simgen.pipeline.build.make_renderer reads them."""

    textured: bool
    wear: float
    texture_size: int


def scene_looks(scene: dict) -> Looks:
    looks = scene["config"]["preset"].get("materials") or {}  # absent from older scenes: flat
    return Looks(bool(looks.get("textures", False)), float(looks.get("wear", 0.0)),
                 int(looks.get("texture_size", 128)))


def srgb_encode(linear: np.ndarray) -> np.ndarray:
    """Linear light in [0, 1] -> sRGB-encoded values in [0, 1] (glTF's colour textures)."""
    x = np.clip(linear, 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)


def glb_tile(kind: str, size: int) -> np.ndarray:
    """(S, S, 4) uint8: the kind's tile as glTF samples it at tile coordinates (u, v) (image
    row v S, column u S): simgen.render.textures.texture upside down."""
    from simgen.render import textures

    return np.ascontiguousarray(textures.texture(kind, 0, size)[::-1])


@cache
def detail_gain(kind: str, size: int) -> float:
    """The kind's brightest detail factor (texel / 128): its shared cell is detail / gain."""
    from simgen.render.textures import NEUTRAL

    return float(glb_tile(kind, size)[..., 0].max()) / NEUTRAL


def base_colour_texels(kind: str, size: int, rgb, wear: float) -> np.ndarray:
    """(S, S, 3) linear base colour, clipped to [0, 1], of a face of colour `rgb` (3 bytes) and
    worn fraction `wear` at every texel of glb_tile: the frame shader's colour before lighting
    (face colour x texel / 128, the worn texels blended towards grey)."""
    from simgen.render.textures import NEUTRAL

    tile = glb_tile(kind, size).astype(np.float64)
    base = np.asarray(rgb, dtype=np.float64)[None, None, :3] / 255.0 * (tile[..., :3] / NEUTRAL)
    if wear > 0:
        worn = np.clip((wear - tile[..., 3:] / 255.0) * WORN_EDGE, 0.0, 1.0)
        scuffed = (base * (1 - WORN_MIX) + WORN_GREY * WORN_MIX) * WORN_DARKEN
        base = base * (1 - worn) + scuffed * worn
    return np.clip(base, 0.0, 1.0)


def face_look(kind: str, rgb: tuple, wear: float, size: int) -> tuple[tuple, tuple]:
    """(cell key, COLOR_0 RGBA bytes) of a face of `kind`, colour `rgb` and worn fraction `wear`:
    PLAIN, ("tile", kind) or ("baked", kind, rgb, wear), as the module describes."""
    rgb = tuple(int(c) for c in rgb[:3])
    if kind == "plain":
        return PLAIN, (*rgb, 255)
    scaled = tuple(round(c * detail_gain(kind, size)) for c in rgb)
    if wear == 0 and max(scaled) <= 255:
        return ("tile", kind), (*scaled, 255)
    return ("baked", kind, rgb, float(wear)), (255, 255, 255, 255)


def cell_image(key: tuple, size: int) -> np.ndarray:
    """(S, S, 3) uint8 sRGB-encoded image of a cell key, as glTF samples it."""
    from simgen.render.textures import NEUTRAL

    if key == PLAIN:
        return np.full((size, size, 3), 255, dtype=np.uint8)
    if key[0] == "tile":
        kind = key[1]
        detail = glb_tile(kind, size)[..., :3] / NEUTRAL / detail_gain(kind, size)
        return np.round(255 * srgb_encode(detail)).astype(np.uint8)
    _, kind, rgb, wear = key
    return np.round(255 * srgb_encode(base_colour_texels(kind, size, rgb, wear))).astype(np.uint8)


@dataclass(frozen=True)
class AtlasLayout:
    """Where each cell key's image sits in the atlas: cell k in column k % columns, row
    k // columns, each `pitch` texels a side (the tile and its gutter); the atlas's sides are
    powers of two."""

    keys: tuple
    size: int
    gutter: int
    columns: int
    width: int
    height: int

    @property
    def pitch(self) -> int:
        return self.size + 2 * self.gutter

    def texcoords(self, cells: np.ndarray, local: np.ndarray) -> np.ndarray:
        """(N, 2) float32 TEXCOORD_0 of tile coordinates `local` (in [0, 1]) in cells `cells`
        (indices into keys)."""
        row, col = np.divmod(cells, self.columns)
        u = (col * self.pitch + self.gutter + local[:, 0] * self.size) / self.width
        v = (row * self.pitch + self.gutter + local[:, 1] * self.size) / self.height
        return np.stack([u, v], axis=1).astype(np.float32)


def atlas_layout(keys: list[tuple], size: int) -> AtlasLayout:
    from simgen.render.textures import ATLAS_GUTTER

    gutter = int(round(ATLAS_GUTTER * size))
    pitch = size + 2 * gutter
    columns = math.ceil(math.sqrt(len(keys)))
    rows = math.ceil(len(keys) / columns)
    return AtlasLayout(tuple(keys), size, gutter, columns, 1 << (columns * pitch - 1).bit_length(),
                       1 << (rows * pitch - 1).bit_length())


def atlas_image(layout: AtlasLayout) -> np.ndarray:
    """(height, width, 3) uint8: every cell's image inside its gutter of wrapped texels."""
    g, pitch = layout.gutter, layout.pitch
    out = np.zeros((layout.height, layout.width, 3), dtype=np.uint8)
    for k, key in enumerate(layout.keys):
        row, col = divmod(k, layout.columns)
        cell = np.pad(cell_image(key, layout.size), ((g, g), (g, g), (0, 0)), mode="wrap")
        out[row * pitch:(row + 1) * pitch, col * pitch:(col + 1) * pitch] = cell
    return out


def encode_image(image: np.ndarray) -> bytes:
    import deflate

    from simgen.io.png import encode_png

    return encode_png(image, lambda raw: deflate.zlib_compress(raw, PNG_LEVEL))


# --------------------------------------------------------------------------------------------
# Faces cut into tiles


Corner = tuple[float, ...]  # (u, v, x, y, z)


def split_polygon(poly: list[Corner], axis: int, value: float) -> tuple[list, list]:
    """A convex polygon's corners cut by the line corner[axis] = value: the corners of its parts
    below and above it, in the polygon's order (an empty part has fewer than 3). Plain Python:
    the polygons are a few corners each, where numpy's per-call cost dominates."""
    below, above = [], []
    for i, a in enumerate(poly):
        b = poly[i + 1 - len(poly)]
        da, db = a[axis] - value, b[axis] - value
        if da <= 0:
            below.append(a)
        if da >= 0:
            above.append(a)
        if (da < 0 < db) or (db < 0 < da):
            t = da / (da - db)
            cut = tuple(x + t * (y - x) for x, y in zip(a, b, strict=True))
            cut = cut[:axis] + (value,) + cut[axis + 1:]
            below.append(cut)
            above.append(cut)
    return below, above


def _slices(poly: list[Corner], axis: int) -> list[list[Corner]]:
    """The polygon cut along every integer line of corner[axis] that crosses it."""
    out = []
    values = [c[axis] for c in poly]
    for line in range(math.floor(min(values)) + 1, math.ceil(max(values))):
        below, poly = split_polygon(poly, axis, float(line))
        if len(below) >= 3:
            out.append(below)
        if len(poly) < 3:
            return out
    return out + [poly]


def _area(poly: list[Corner]) -> float:
    return 0.5 * sum(a[0] * b[1] - b[0] * a[1] for a, b in zip(poly, poly[1:] + poly[:1],
                                                               strict=True))


def tile_pieces(corners: list[Corner]) -> list[list[Corner]]:
    """A triangle's corners, (u, v) first, cut into convex pieces that each lie in one tile
    [i, i + 1] x [j, j + 1] of (u, v), the triangle's orientation kept; slivers of no area left
    out."""
    if abs(_area(corners)) <= 1e-12:
        return [corners]
    return [piece for strip in _slices(corners, 0) for piece in _slices(strip, 1)
            if abs(_area(piece)) > 1e-12]


def tiled_triangles(positions: np.ndarray, uv: np.ndarray) -> tuple[np.ndarray, ...]:
    """Triangles ((3F, 3) positions, (3F, 2) UVs) cut into ones that each lie in one tile:
    their (3T, 3) positions, (3T, 2) UVs and (T,) source faces, in the faces' order. Faces
    inside one tile stay as they are (most of them), the others are cut (tile_pieces) and each
    piece is fanned from its first corner."""
    rows = np.concatenate([uv, positions], axis=1).reshape(-1, 3, 5)
    span = np.ceil(rows[..., :2].max(axis=1)) - np.floor(rows[..., :2].min(axis=1))
    whole = np.all(span <= 1, axis=1)
    cut, cut_sources = [], []
    for f in np.flatnonzero(~whole).tolist():
        for piece in tile_pieces([tuple(c) for c in rows[f].tolist()]):
            for k in range(1, len(piece) - 1):
                cut.append((piece[0], piece[k], piece[k + 1]))
                cut_sources.append(f)
    sources = np.concatenate([np.flatnonzero(whole), np.array(cut_sources, dtype=np.int64)])
    tris = np.concatenate([rows[whole], np.array(cut, dtype=np.float64).reshape(-1, 3, 5)])
    order = np.argsort(sources, kind="stable")  # the faces' order kept
    tris = tris[order].reshape(-1, 5)
    return tris[:, 2:], tris[:, :2], sources[order]


# --------------------------------------------------------------------------------------------
# Scene surfaces and their primitives


def flat_surface(mesh):
    """A trimesh mesh with face colours (the renderer's flat meshes) as a Surface of plain
    faces: its faces in order, each corner the face's colour."""
    from simgen.render.textures import Surface, texture_kinds

    corners = np.asarray(mesh.vertices, dtype=np.float64)[np.asarray(mesh.faces)].reshape(-1, 3)
    n = len(mesh.faces)
    colours = np.repeat(np.asarray(mesh.visual.face_colors, dtype=np.uint8)[:, :4], 3, axis=0)
    colours[:, 3] = 255
    return Surface(corners, np.zeros_like(corners), colours, np.zeros((3 * n, 2)),
                   np.zeros(3 * n), np.full(n, texture_kinds().index("plain"), dtype=np.int64))


def scene_surfaces(scene: dict, looks: Looks) -> list[tuple[str, object, np.ndarray | None]]:
    """(node name, Surface in the node's frame, node matrix or None) of every room structure and
    instance: the surfaces the renderer draws for the scene's looks."""
    from simgen.render import textures
    from simgen.render.meshes import instance_mesh, room_structure_mesh
    from simgen.scene import instances_from_dict, plan_from_dict

    plan = plan_from_dict(scene)
    walls = list(plan.walls)
    out = []
    for room in plan.rooms:
        fc, wc = (tuple(c) for c in scene["room_colours"][room.type])
        surf = (textures.structure_surface(room, walls, fc, wc) if looks.textured
                else flat_surface(room_structure_mesh(room, walls, fc, wc)))
        out.append((f"room_{room.id}", surf, None))
    for inst in instances_from_dict(scene):
        surf = (textures.instance_surface(inst, looks.wear) if looks.textured
                else flat_surface(instance_mesh(inst)))
        out.append((f"instance_{inst.id}_{inst.cls}", surf, np.asarray(inst.pose, float)))
    return out


def face_looks(surf, size: int) -> tuple[list[tuple], np.ndarray]:
    """Each face's cell key and its (F, 4) uint8 COLOR_0 (face_look)."""
    from simgen.render.textures import texture_kinds

    kinds = texture_kinds()
    seen: dict[tuple, tuple] = {}
    keys, colours = [], []
    for look in zip(surf.kinds.tolist(), map(tuple, surf.colours[::3, :3].tolist()),
                    surf.wear[::3].tolist(), strict=True):
        if look not in seen:
            seen[look] = face_look(kinds[look[0]], look[1], look[2], size)
        keys.append(seen[look][0])
        colours.append(seen[look][1])
    return keys, np.array(colours, dtype=np.uint8).reshape(-1, 4)


@dataclass
class Primitive:
    """One primitive's arrays: positions (N, 3) float32, COLOR_0 (N, 4) uint8, TEXCOORD_0
    (N, 2) float32, triangle indices (3T,)."""

    positions: np.ndarray
    colours: np.ndarray
    uv: np.ndarray
    indices: np.ndarray


def indexed(positions: np.ndarray, colours: np.ndarray, uv: np.ndarray) -> Primitive:
    """Corners (three per triangle) as a Primitive: the distinct corners in first-seen order,
    indexed."""
    positions, uv = positions.astype("<f4"), uv.astype("<f4")
    rows = np.ascontiguousarray(np.concatenate(
        [positions.view(np.uint8), colours.astype(np.uint8), uv.view(np.uint8)], axis=1))
    keys = rows.view(np.dtype((np.void, rows.shape[1]))).ravel()
    _, first, inverse = np.unique(keys, return_index=True, return_inverse=True)
    order = np.argsort(first, kind="stable")
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    keep = first[order]
    triangles = rank[inverse.ravel()].reshape(-1, 3)
    # a sliver whose corners round to the same float32 corner has no area: left out
    distinct = ((triangles[:, 0] != triangles[:, 1]) & (triangles[:, 1] != triangles[:, 2])
                & (triangles[:, 0] != triangles[:, 2]))
    return Primitive(positions[keep], colours[keep].astype(np.uint8), uv[keep],
                     triangles[distinct].ravel())


def atlas_primitive(surf, keys: list[tuple], colours: np.ndarray,
                    layout: AtlasLayout) -> Primitive:
    """A Surface with its faces' cell keys and COLOR_0 as one primitive in the atlas: textured
    faces cut into tiles (tiled_triangles), plain ones at their cell's centre."""
    cell_of = {key: k for k, key in enumerate(layout.keys)}
    cells = np.array([cell_of[k] for k in keys], dtype=np.int64)
    textured = np.array([k != PLAIN for k in keys], dtype=bool)
    corners = (3 * np.flatnonzero(textured)[:, None] + np.arange(3)).ravel()
    positions, uv, source = tiled_triangles(surf.positions[corners], surf.uv[corners])
    source = np.flatnonzero(textured)[source]
    tile = np.floor(uv.reshape(-1, 3, 2).mean(axis=1))  # the tile each triangle lies in
    local = np.clip(uv - np.repeat(tile, 3, axis=0), 0.0, 1.0)
    plain = np.flatnonzero(~textured)
    plain_corners = (3 * plain[:, None] + np.arange(3)).ravel()
    faces = np.concatenate([source, plain])
    order = np.argsort(faces, kind="stable")  # the surface's face order
    corner_faces = np.repeat(faces, 3)
    texcoords = layout.texcoords(cells[corner_faces], np.concatenate(
        [local, np.full((len(plain_corners), 2), 0.5)]))
    all_positions = np.concatenate([positions, surf.positions[plain_corners]])
    pick = (3 * order[:, None] + np.arange(3)).ravel()
    return indexed(all_positions[pick], colours[corner_faces][pick], texcoords[pick])


# --------------------------------------------------------------------------------------------
# The glTF document and its GLB container


def _padded(data: bytes, fill: bytes = b"\0") -> bytes:
    return data + fill * (-len(data) % 4)


class GltfBuilder:
    """Accumulates a glTF document and its binary buffer: every array one bufferView (4-byte
    aligned, with its target), the atlas one PNG bufferView, identical meshes stored once."""

    def __init__(self):
        self.doc: dict = {"asset": {"version": "2.0", "generator": "simgen"}, "scene": 0,
                          "scenes": [{"nodes": [0]}], "nodes": [], "meshes": [],
                          "accessors": [], "bufferViews": [], "buffers": []}
        self.chunks: list[bytes] = []
        self.offset = 0
        self.meshes: dict[bytes, int] = {}

    def view(self, data: bytes, target: int | None = None) -> int:
        entry = {"buffer": 0, "byteOffset": self.offset, "byteLength": len(data)}
        if target is not None:
            entry["target"] = target
        self.chunks.append(_padded(data))
        self.offset += len(self.chunks[-1])
        self.doc["bufferViews"].append(entry)
        return len(self.doc["bufferViews"]) - 1

    def accessor(self, array: np.ndarray, component: int, kind: str, target: int,
                 normalized: bool = False, bounds: bool = False) -> int:
        entry = {"bufferView": self.view(np.ascontiguousarray(array).tobytes(), target),
                 "componentType": component, "count": len(array), "type": kind}
        if normalized:
            entry["normalized"] = True
        if bounds:
            entry["min"] = [float(x) for x in array.min(axis=0)]
            entry["max"] = [float(x) for x in array.max(axis=0)]
        self.doc["accessors"].append(entry)
        return len(self.doc["accessors"]) - 1

    def atlas_material(self, png: bytes) -> None:
        """Material 0, `atlas`: matte, its base colour texture the atlas PNG (clamped at its
        edges, mip-mapped, as the renderer samples its own)."""
        self.doc["samplers"] = [{"magFilter": LINEAR, "minFilter": LINEAR_MIPMAP_LINEAR,
                                 "wrapS": CLAMP_TO_EDGE, "wrapT": CLAMP_TO_EDGE}]
        self.doc["images"] = [{"name": "atlas", "mimeType": "image/png",
                               "bufferView": self.view(png)}]
        self.doc["textures"] = [{"sampler": 0, "source": 0}]
        self.doc["materials"] = [{"name": "atlas", "pbrMetallicRoughness": {
            "baseColorTexture": {"index": 0}, "metallicFactor": 0.0,
            "roughnessFactor": ROUGHNESS}}]

    def mesh(self, prim: Primitive) -> int:
        digest = hashlib.sha256()
        for array in (prim.positions, prim.colours, prim.uv, prim.indices):
            digest.update(np.ascontiguousarray(array).tobytes())
        key = digest.digest()
        if key not in self.meshes:
            self.doc["meshes"].append({"primitives": [self.primitive(prim)]})
            self.meshes[key] = len(self.doc["meshes"]) - 1
        return self.meshes[key]

    def primitive(self, p: Primitive) -> dict:
        attributes = {"POSITION": self.accessor(p.positions, FLOAT, "VEC3", ARRAY_BUFFER,
                                                bounds=True),
                      "COLOR_0": self.accessor(p.colours, UNSIGNED_BYTE, "VEC4", ARRAY_BUFFER,
                                               normalized=True),
                      "TEXCOORD_0": self.accessor(p.uv, FLOAT, "VEC2", ARRAY_BUFFER)}
        wide = len(p.positions) > 65535
        indices = p.indices.astype("<u4" if wide else "<u2")
        return {"attributes": attributes, "mode": TRIANGLES, "material": 0,
                "indices": self.accessor(indices, UNSIGNED_INT if wide else UNSIGNED_SHORT,
                                         "SCALAR", ELEMENT_ARRAY_BUFFER)}

    def node(self, entry: dict) -> int:
        self.doc["nodes"].append(entry)
        return len(self.doc["nodes"]) - 1

    def glb(self) -> bytes:
        """The GLB container: a JSON chunk (space-padded) and a BIN chunk (zero-padded)."""
        binary = b"".join(self.chunks)
        self.doc["buffers"] = [{"byteLength": len(binary)}]
        text = _padded(json.dumps(self.doc, separators=(",", ":")).encode(), b" ")
        total = 12 + 8 + len(text) + 8 + len(binary)
        return b"".join([struct.pack("<4sII", b"glTF", 2, total),
                         struct.pack("<I4s", len(text), b"JSON"), text,
                         struct.pack("<I4s", len(binary), b"BIN\0"), binary])


def column_major(matrix: np.ndarray) -> list[float]:
    return [float(x) for x in np.asarray(matrix, dtype=np.float64).T.ravel()]


def scene_glb(scene: dict, z_up_to_y_up: np.ndarray) -> bytes:
    """scene.glb of a scene.json document (its user assets registered): the module's layout,
    the root node's matrix `z_up_to_y_up`."""
    looks = scene_looks(scene)
    size = looks.texture_size
    surfaces = scene_surfaces(scene, looks)
    looked = [face_looks(surf, size) for _, surf, _ in surfaces]
    keys = list(dict.fromkeys([PLAIN] + [k for face_keys, _ in looked for k in face_keys]))
    layout = atlas_layout(keys, size)
    builder = GltfBuilder()
    builder.node({"name": "world", "children": [1]})
    root = builder.node({"name": "z_up_world", "children": [],
                         "matrix": column_major(z_up_to_y_up)})
    for (name, surf, pose), (face_keys, colours) in zip(surfaces, looked, strict=True):
        entry = {"name": name, "mesh": builder.mesh(atlas_primitive(surf, face_keys, colours,
                                                                    layout))}
        if pose is not None:
            entry["matrix"] = column_major(pose)
        builder.doc["nodes"][root]["children"].append(builder.node(entry))
    builder.atlas_material(encode_image(atlas_image(layout)))
    return builder.glb()
