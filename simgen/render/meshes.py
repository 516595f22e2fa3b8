"""The meshes a frame draws, as simgen.render.renderer uploads them: each room one vertex buffer
per material (its structure and furniture in world coordinates, with per-vertex colour, normal and
instance id), laid out so that every instance is one contiguous range (a `Batch`)."""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from simgen.scene import FloorPlan, Instance, Room, WallBox

STRUCTURE_ID = 0
MAX_INSTANCE_ID = 65535  # masks are 16-bit PNGs
# With surface ids on (the semantic stream), the id pass tells structure surfaces apart by these
# reserved ids (simgen.scene.STRUCTURE_CLASSES' kinds); the renderer maps them back to 0 in the
# instance ids, so instance ids then stay below FIRST_SURFACE_ID.
SURFACE_IDS = {"floor": 65535, "ceiling": 65534, "wall": 65533, "door": 65532}
FIRST_SURFACE_ID = min(SURFACE_IDS.values())
BOX_FACES = 12  # triangles of one trimesh box, as the structure meshes are built
CEILING_COLOUR = (0.93, 0.93, 0.91)
SLAB = 0.05  # floor and ceiling slab thickness
# One vertex: world position, world normal, RGBA colour (normalised bytes), instance id;
# textured materials add their texture coordinates.
VERTEX = np.dtype([("position", "<f4", 3), ("normal", "<f4", 3), ("colour", "u1", 4),
                   ("id", "<u2"), ("pad", "<u2")])
TEXTURED_VERTEX = np.dtype(VERTEX.descr + [("uv", "<f4", 2)])


def import_pyrender():
    # Must be set before the first OpenGL import anywhere in the process.
    os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
    import pyrender

    return pyrender


def _box_mesh(lo, hi, colour):
    import trimesh

    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    m = trimesh.creation.box(extents=hi - lo)
    m.apply_translation((lo + hi) / 2)
    m.visual.face_colors = np.tile(np.r_[np.asarray(colour) * 255, 255].astype(np.uint8),
                                   (len(m.faces), 1))
    return m


def room_structure_mesh(room: Room, walls: list[WallBox], floor_colour, wall_colour):
    """Floor slab, ceiling slab and wall pieces of one room, merged into one coloured mesh."""
    import trimesh

    r = room.rect
    parts = [_box_mesh((r.x0, r.y0, -SLAB), (r.x1, r.y1, 0.0), floor_colour),
             _box_mesh((r.x0, r.y0, room.height), (r.x1, r.y1, room.height + SLAB),
                       CEILING_COLOUR)]
    parts += [_box_mesh(w.lo, w.hi, wall_colour) for w in walls if w.room == room.id]
    return trimesh.util.concatenate(parts)


def structure_surface_ids(room: Room, walls: list[WallBox]) -> np.ndarray:
    """(F,) uint16 reserved surface id of each triangle of the room's structure, in the order
    room_structure_mesh and simgen.render.textures.structure_surface build it (floor slab,
    ceiling slab, then the room's wall pieces): a wall piece above a door opening (a lintel,
    its bottom above the floor) is "door", the others "wall"."""
    kinds = ["floor", "ceiling"] + ["door" if w.lo[2] > 0 else "wall"
                                    for w in walls if w.room == room.id]
    return np.repeat(np.array([SURFACE_IDS[k] for k in kinds], dtype=np.uint16), BOX_FACES)


def object_box(inst: Instance) -> tuple[np.ndarray, np.ndarray]:
    """The instance's mesh bounds (lo, hi) in its own frame (before its pose)."""
    bounds = np.asarray(instance_mesh(inst).bounds, dtype=float)
    return bounds[0], bounds[1]


def instance_mesh(inst: Instance):
    from simgen import catalog

    return catalog.build_mesh(catalog.get_model(inst.model), inst.material,
                              catalog.Variation.from_dict(inst.variation))


def textured_pieces(room: Room, walls: list[WallBox], floor_colour, wall_colour,
                    instances: list[Instance], wear: float, material) -> list[tuple]:
    """A room's (pyrender mesh, pose, id) pieces in simgen.render.textures' atlas material: the
    triangles of the flat pieces in their order, with UVs and per-instance wear."""
    from simgen.render import textures
    structure = textures.structure_surface(room, walls, floor_colour, wall_colour)
    pieces = [(textures.pyrender_mesh(structure, material), np.eye(4), STRUCTURE_ID)]
    pieces += [(textures.pyrender_mesh(textures.instance_surface(i, wear), material), i.pose, i.id)
               for i in instances]
    return pieces



def _coloured_mesh(pyrender, mesh, material):
    """A pyrender mesh keeping the per-face colours. pyrender drops them when a material is
    passed, and its own default material is alpha-blended (drawn in the slower transparent
    pass), so the opaque material is swapped in afterwards."""
    out = pyrender.Mesh.from_trimesh(mesh, smooth=False)
    for prim in out.primitives:
        prim.material = material
    return out



def _colour_bytes(colour: np.ndarray | None, n: int) -> np.ndarray:
    if colour is None:
        return np.full((n, 4), 255, dtype=np.uint8)
    colour = np.asarray(colour)
    if colour.dtype == np.uint8:
        return colour[:, :4]
    return np.round(np.clip(colour[:, :4], 0.0, 1.0) * 255).astype(np.uint8)


def _primitive_vertices(prim, pose: np.ndarray, piece_id, textured: bool) -> np.ndarray:
    """One pyrender primitive as world-space vertices, three per triangle; `piece_id` is one id,
    or one per triangle."""
    order = None if prim.indices is None else np.asarray(prim.indices).reshape(-1)
    take = (lambda a: a) if order is None else (lambda a: np.asarray(a)[order])
    positions = take(prim.positions)
    out = np.zeros(len(positions), dtype=TEXTURED_VERTEX if textured else VERTEX)
    out["position"] = positions @ pose[:3, :3].T + pose[:3, 3]
    if prim.normals is not None:
        normal_matrix = np.linalg.inv(pose[:3, :3]).T
        normals = take(prim.normals) @ normal_matrix.T
        out["normal"] = normals / np.maximum(np.linalg.norm(normals, axis=1, keepdims=True),
                                             1e-12)
    else:  # flat normals of the triangles
        tri = out["position"].reshape(-1, 3, 3)
        face = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        face /= np.maximum(np.linalg.norm(face, axis=1, keepdims=True), 1e-12)
        out["normal"] = np.repeat(face, 3, axis=0)
    out["colour"] = _colour_bytes(None if prim.color_0 is None else take(prim.color_0),
                                  len(positions))
    out["id"] = piece_id if np.ndim(piece_id) == 0 else np.repeat(piece_id, 3)
    if textured:
        out["uv"] = take(prim.texcoord_0)
    return out



def is_textured(material) -> bool:
    return getattr(material, "baseColorTexture", None) is not None


@dataclass
class Batch:
    """The triangles of one room drawn with one material, as ranges of one vertex buffer: one
    range (piece) per instance or room structure."""

    room: int
    material: object  # a pyrender material: base colour factor, optional base colour texture
    vertices: np.ndarray
    first: np.ndarray  # (P,) int32 first vertex of each piece
    count: np.ndarray  # (P,) int32 vertices of each piece
    lo: np.ndarray  # (P, 3) world bounding box of each piece
    hi: np.ndarray
    structure: np.ndarray  # (P,) bool: room structure (drawn after the furniture)
    ids: np.ndarray | None = None  # (P,) the instance id of each piece, 0 = room structure
    vao: int | None = None
    vbo: int | None = None


def room_batches(room_id: int, pieces: list[tuple[object, np.ndarray, int]],
                 structure_ids: np.ndarray | None = None) -> list[Batch]:
    """Batches of one room from (pyrender mesh, object-to-world pose, id) pieces, grouped by
    material in first-seen order. `structure_ids`: the structure's per-triangle surface ids
    for the id pass (None: its triangles get STRUCTURE_ID)."""
    groups: dict[int, list] = {}
    for mesh, pose, piece_id in pieces:
        drawn_id = piece_id
        if piece_id == STRUCTURE_ID and structure_ids is not None:
            if len(mesh.primitives) != 1:
                raise ValueError("surface ids need the room structure as one primitive")
            drawn_id = structure_ids
        for prim in mesh.primitives:
            key = id(prim.material)
            if key not in groups:
                groups[key] = [prim.material, []]
            textured = is_textured(prim.material)
            groups[key][1].append((piece_id, _primitive_vertices(prim, pose, drawn_id, textured)))
    batches = []
    for material, parts in groups.values():
        counts = np.array([len(v) for _, v in parts], dtype=np.int32)
        first = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int32)
        lo = np.array([v["position"].min(axis=0) for _, v in parts])
        hi = np.array([v["position"].max(axis=0) for _, v in parts])
        batches.append(Batch(room_id, material, np.concatenate([v for _, v in parts]), first,
                              counts, lo, hi, np.array([i == STRUCTURE_ID for i, _ in parts]),
                              np.array([i for i, _ in parts], dtype=np.int64)))
    return batches



def scene_batches(plan: FloorPlan, instances: list[Instance], room_colours: dict, textured: bool,
                  wear: float, texture_size: int, surface_ids: bool = False) -> list[Batch]:
    """Every room's batches: flat per-face colours in one opaque material, or (`textured`)
    simgen.render.textures' atlas material with `wear` (the preset's materials.wear);
    `surface_ids`: the structure's triangles carry SURFACE_IDS in the id pass."""
    pyrender = import_pyrender()
    material = pyrender.MetallicRoughnessMaterial(
        metallicFactor=0.0, roughnessFactor=0.85, alphaMode="OPAQUE",
        baseColorFactor=[1.0, 1.0, 1.0, 1.0])
    meshes = {} if textured else {inst.id: instance_mesh(inst) for inst in instances}
    if textured:
        from simgen.render.textures import pyrender_material

        looks = pyrender_material(texture_size)
    batches: list[Batch] = []
    for room in plan.rooms:
        floor_c, wall_c = room_colours[room.type]
        kinds = structure_surface_ids(room, list(plan.walls)) if surface_ids else None
        if textured:
            batches += room_batches(room.id, textured_pieces(
                room, list(plan.walls), floor_c, wall_c,
                [i for i in instances if i.room == room.id], wear, looks), kinds)
            continue
        structure = room_structure_mesh(room, list(plan.walls), floor_c, wall_c)
        pieces = [(_coloured_mesh(pyrender, structure, material), np.eye(4), STRUCTURE_ID)]
        pieces += [(_coloured_mesh(pyrender, meshes[i.id], material), i.pose, i.id)
                   for i in instances if i.room == room.id]
        batches += room_batches(room.id, pieces, kinds)
    return batches
