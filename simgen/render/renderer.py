"""Stage 6: rendering, headless through EGL (Mesa llvmpipe on CPU machines), in one geometry pass.

Each frame is one pass that writes three render targets from the same fragments: colour (RGBA8),
the instance id (R16UI, from a per-vertex id: 0 = room structure or background) and metric depth
(R32F, the fragment's z in the camera frame, computed by the shader, so no depth-buffer inversion
and no read-back of the depth buffer). Masks therefore agree with colour and depth pixel for pixel.

Speed on a software rasteriser: each room is one vertex buffer per material (its structure and
furniture in world coordinates, with per-vertex colour, normal and instance id), laid out so that
every instance is one contiguous range. Per frame, rooms the camera cannot see through doors are
skipped (2-D portal culling), instances outside the view frustum are dropped by their bounding
boxes, and the visible ranges of a room go out in one multi-draw call, near to far, after one
program bind and one upload of the camera and the few ceiling lights nearest the camera among the
visible rooms. The projection puts the image's top row at window row 0, so the read-back needs no
flip. With --antialias the colour comes from a separate 4x MSAA pass (ids and depth never do:
resolving samples would blend them).
"""

from __future__ import annotations

import ctypes
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from simgen.io.dataset import CameraModel
from simgen.pipeline.light import CeilingLight
from simgen.scene import FloorPlan, Instance, Room, WallBox

SHADER_DIR = Path(__file__).resolve().parent / "shaders"
VERTEX_SHADER = SHADER_DIR / "frame.vert"
FRAGMENT_SHADER = SHADER_DIR / "mesh_lambert.frag"
MAX_LIGHTS = 4  # point lights shaded per frame: the nearest lit ones in the visible rooms
UNUSED_LIGHT_HEIGHT = 1e4  # metres: where an unused light slot sits
STRUCTURE_ID = 0
MAX_INSTANCE_ID = 65535  # masks are 16-bit PNGs
CEILING_COLOUR = (0.93, 0.93, 0.91)
SLAB = 0.05  # floor and ceiling slab thickness
ZNEAR, ZFAR = 0.05, 60.0
MSAA_SAMPLES = 4
# One vertex: world position, world normal, RGBA colour (normalised bytes), instance id;
# textured materials add their texture coordinates.
VERTEX = np.dtype([("position", "<f4", 3), ("normal", "<f4", 3), ("colour", "u1", 4),
                   ("id", "<u2"), ("pad", "<u2")])
TEXTURED_VERTEX = np.dtype(VERTEX.descr + [("uv", "<f4", 2)])


def _import_pyrender():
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


def _angle(v: np.ndarray) -> float:
    return float(np.arctan2(v[1], v[0]))


def _wrap(a: float) -> float:
    return (a + np.pi) % (2 * np.pi) - np.pi


def visible_rooms(plan: FloorPlan, xy: np.ndarray, yaw: float, half_fov: float,
                  max_depth: int = 6) -> set[int]:
    """Rooms the camera can see: its own, and those seen through doors inside the view wedge,
    narrowing the wedge at every door (portal culling in the floor plane; conservative)."""
    here = [r.id for r in plan.rooms if r.rect.contains(*xy)]
    seen = set(here)
    stack = [(rid, -half_fov, half_fov, 0, ()) for rid in here]
    while stack:
        rid, lo, hi, depth, through = stack.pop()
        if depth >= max_depth:
            continue
        for door in plan.doors_of(rid):
            if door.id in through:
                continue
            other = door.rooms[1] if door.rooms[0] == rid else door.rooms[0]
            a, b = (np.asarray(p) - xy for p in door.segment())
            if min(np.linalg.norm(a), np.linalg.norm(b)) < 0.3 or _point_seg_dist(a, b) < 0.3:
                dlo, dhi = -np.pi, np.pi  # standing in the doorway: it does not narrow the view
            else:
                aa, ab = _wrap(_angle(a) - yaw), _wrap(_angle(b) - yaw)
                dlo, dhi = min(aa, ab), max(aa, ab)
                if dhi - dlo > np.pi:  # the segment straddles the backward direction
                    continue
            nlo, nhi = max(lo, dlo), min(hi, dhi)
            if nlo < nhi:
                seen.add(other)
                stack.append((other, nlo, nhi, depth + 1, through + (door.id,)))
    return seen


def _point_seg_dist(a: np.ndarray, b: np.ndarray) -> float:
    """Distance from the origin to segment ab."""
    ab = b - a
    t = np.clip(-a @ ab / max(ab @ ab, 1e-12), 0.0, 1.0)
    return float(np.linalg.norm(a + t * ab))


def projection_matrix(camera: CameraModel, znear: float = ZNEAR, zfar: float = ZFAR) -> np.ndarray:
    """Clip coordinates from the OpenCV camera frame (x right, y down, z forward).

    Pixel (u, v) of the image, centre at integer coordinates as in K, lands on the centre of
    window pixel (u, v): window row 0 is the image's top row, so glReadPixels returns the image
    top row first. Clip w is the camera z; z in [near, far] maps to NDC [-1, 1].
    """
    w, h = camera.width, camera.height
    p = np.zeros((4, 4))
    p[0, 0] = 2.0 * camera.fx / w
    p[0, 2] = 2.0 * (camera.cx + 0.5) / w - 1.0
    p[1, 1] = 2.0 * camera.fy / h
    p[1, 2] = 2.0 * (camera.cy + 0.5) / h - 1.0
    p[2, 2] = (zfar + znear) / (zfar - znear)
    p[2, 3] = -2.0 * zfar * znear / (zfar - znear)
    p[3, 2] = 1.0
    return p


def world_to_camera(pose: np.ndarray) -> np.ndarray:
    """The inverse of a rigid camera-to-world pose."""
    v = np.eye(4)
    r = pose[:3, :3]
    v[:3, :3] = r.T
    v[:3, 3] = -r.T @ pose[:3, 3]
    return v


def frustum_planes(clip: np.ndarray) -> np.ndarray:
    """(6, 4) planes (n, d) of the view frustum of a world-to-clip matrix: a world point p is
    inside when n . p + d >= 0 for every row (Gribb and Hartmann)."""
    r = clip
    return np.stack([r[3] + r[0], r[3] - r[0], r[3] + r[1], r[3] - r[1], r[3] + r[2],
                     r[3] - r[2]])


def boxes_in_view(planes: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """(N,) True for the axis-aligned boxes (lo, hi: (N, 3)) not entirely outside one plane of
    the frustum (conservative: a box near a frustum corner may be kept)."""
    n, d = planes[:, :3], planes[:, 3]
    corner = np.where(n[None] > 0, hi[:, None], lo[:, None])  # (N, 6, 3), farthest along n
    return ((corner * n[None]).sum(-1) + d[None] >= 0).all(axis=1)


def _coloured_mesh(pyrender, mesh, material):
    """A pyrender mesh keeping the per-face colours. pyrender drops them when a material is
    passed, and its own default material is alpha-blended (drawn in the slower transparent
    pass), so the opaque material is swapped in afterwards."""
    out = pyrender.Mesh.from_trimesh(mesh, smooth=False)
    for prim in out.primitives:
        prim.material = material
    return out


@dataclass
class RenderedFrame:
    rgb: np.ndarray  # (H, W, 3) uint8
    depth: np.ndarray  # (H, W) float32 metres, 0 = nothing
    instance: np.ndarray  # (H, W) uint16
    visible: dict[int, int]  # instance id -> pixel count
    rooms_drawn: tuple[int, ...]
    pieces_drawn: int = 0  # instances and room structures that passed culling


def _colour_bytes(colour: np.ndarray | None, n: int) -> np.ndarray:
    if colour is None:
        return np.full((n, 4), 255, dtype=np.uint8)
    colour = np.asarray(colour)
    if colour.dtype == np.uint8:
        return colour[:, :4]
    return np.round(np.clip(colour[:, :4], 0.0, 1.0) * 255).astype(np.uint8)


def _primitive_vertices(prim, pose: np.ndarray, piece_id: int, textured: bool) -> np.ndarray:
    """One pyrender primitive as world-space vertices, three per triangle."""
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
    out["id"] = piece_id
    if textured:
        out["uv"] = take(prim.texcoord_0)
    return out


def instance_pixel_counts(ids: np.ndarray, largest_id: int) -> dict[int, int]:
    """Pixels per instance id in a uint16 mask, the background (0) left out. OpenCV's histogram
    takes a third of np.bincount's time, which first widens every pixel to int64 (0.3 against
    0.9 ms a VGA frame, on the renderer's thread between frames); its float32 counts are exact
    integers for the at most 4096 x 4096 = 2^24 pixels of a frame."""
    import cv2

    hist = cv2.calcHist([ids], [0], None, [largest_id + 1], [0, largest_id + 1]).ravel()
    seen = np.flatnonzero(hist[1:]) + 1
    return dict(zip(seen.tolist(), hist[seen].astype(np.int64).tolist(), strict=True))


def light_slots(lights: list[tuple]) -> np.ndarray:
    """(MAX_LIGHTS, 4) float32 shader slots from (position, intensity) pairs: xyz position, w
    intensity; an unused slot has intensity 0 and sits far above, so that it adds exactly 0."""
    slots = np.zeros((MAX_LIGHTS, 4), dtype=np.float32)
    slots[:, 2] = UNUSED_LIGHT_HEIGHT
    for k, (position, intensity) in enumerate(lights[:MAX_LIGHTS]):
        slots[k, :3], slots[k, 3] = position, intensity
    return slots


def _is_textured(material) -> bool:
    return getattr(material, "baseColorTexture", None) is not None


@dataclass
class _Batch:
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
    vao: int | None = None
    vbo: int | None = None


def room_batches(room_id: int, pieces: list[tuple[object, np.ndarray, int]]) -> list[_Batch]:
    """Batches of one room from (pyrender mesh, object-to-world pose, id) pieces, grouped by
    material in first-seen order."""
    groups: dict[int, list] = {}
    for mesh, pose, piece_id in pieces:
        for prim in mesh.primitives:
            key = id(prim.material)
            if key not in groups:
                groups[key] = [prim.material, []]
            textured = _is_textured(prim.material)
            groups[key][1].append((piece_id, _primitive_vertices(prim, pose, piece_id, textured)))
    batches = []
    for material, parts in groups.values():
        counts = np.array([len(v) for _, v in parts], dtype=np.int32)
        first = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int32)
        lo = np.array([v["position"].min(axis=0) for _, v in parts])
        hi = np.array([v["position"].max(axis=0) for _, v in parts])
        batches.append(_Batch(room_id, material, np.concatenate([v for _, v in parts]), first,
                              counts, lo, hi, np.array([i == STRUCTURE_ID for i, _ in parts])))
    return batches


def _make_platform(width: int, height: int):
    """pyrender's headless GL platform (EGL, or OSMesa when PYOPENGL_PLATFORM says so)."""
    _import_pyrender()
    if os.environ.get("PYOPENGL_PLATFORM") == "osmesa":
        from pyrender.platforms.osmesa import OSMesaPlatform

        platform = OSMesaPlatform(width, height)
    else:
        from pyrender.platforms import egl

        device = egl.get_device_by_index(int(os.environ.get("EGL_DEVICE_ID", "0")))
        platform = egl.EGLPlatform(width, height, device=device)
    platform.init_context()
    platform.make_current()
    return platform


def _compile_program(textured: bool, shadows: bool = False) -> int:
    from OpenGL.GL import GL_FRAGMENT_SHADER, GL_VERTEX_SHADER
    from OpenGL.GL.shaders import compileProgram, compileShader

    defines = f"#define MAX_POINT_LIGHTS {MAX_LIGHTS}\n"
    if textured:
        defines += "#define HAS_BASE_COLOR_TEX 1\n"
    if shadows:  # the maps' sampler is bound to unit 1 in the shader (420pack's binding)
        defines += "#extension GL_ARB_shading_language_420pack : require\n#define SHADOWS 1\n"

    def source(path: Path) -> str:
        version, rest = path.read_text().split("\n", 1)
        return f"{version}\n{defines}{rest}"

    return compileProgram(compileShader(source(VERTEX_SHADER), GL_VERTEX_SHADER),
                          compileShader(source(FRAGMENT_SHADER), GL_FRAGMENT_SHADER),
                          validate=False)


class _Program:
    """A compiled frame shader and its uniform locations."""

    def __init__(self, textured: bool, shadows: bool = False):
        from OpenGL.GL import glGetUniformLocation

        self.id = _compile_program(textured, shadows)
        names = ["PV", "depth_row", "ambient_light", "light_color", "point_lights",
                 "material.base_color_factor"]
        if textured:
            names.append("material.base_color_texture")
        if shadows:
            names += ["shadow_maps"] + [f"light_{f}[{k}]" for k in range(MAX_LIGHTS)
                                        for f in ("pv", "layer")]
        self.loc = {n: glGetUniformLocation(self.id, n) for n in names}


class _Targets:
    """The frame's framebuffer: colour RGBA8, instance id R16UI and depth R32F render targets
    and a depth buffer; with `samples` > 1, a colour-only multisampled framebuffer beside it."""

    def __init__(self, width: int, height: int, samples: int = 0):
        from OpenGL import GL

        self.width, self.height = width, height
        self.fbo = GL.glGenFramebuffers(1)
        GL.glBindFramebuffer(GL.GL_FRAMEBUFFER, self.fbo)
        self.buffers = list(GL.glGenRenderbuffers(4))
        formats = (GL.GL_RGBA8, GL.GL_R16UI, GL.GL_R32F, GL.GL_DEPTH_COMPONENT24)
        attachments = (GL.GL_COLOR_ATTACHMENT0, GL.GL_COLOR_ATTACHMENT1, GL.GL_COLOR_ATTACHMENT2,
                       GL.GL_DEPTH_ATTACHMENT)
        for rb, fmt, att in zip(self.buffers, formats, attachments, strict=True):
            GL.glBindRenderbuffer(GL.GL_RENDERBUFFER, rb)
            GL.glRenderbufferStorage(GL.GL_RENDERBUFFER, fmt, width, height)
            GL.glFramebufferRenderbuffer(GL.GL_FRAMEBUFFER, att, GL.GL_RENDERBUFFER, rb)
        self._check()
        self.ms_fbo = None
        if samples > 1:
            self.ms_fbo = GL.glGenFramebuffers(1)
            GL.glBindFramebuffer(GL.GL_FRAMEBUFFER, self.ms_fbo)
            ms = list(GL.glGenRenderbuffers(2))
            for rb, fmt, att in zip(ms, (GL.GL_RGBA8, GL.GL_DEPTH_COMPONENT24),
                                    (GL.GL_COLOR_ATTACHMENT0, GL.GL_DEPTH_ATTACHMENT),
                                    strict=True):
                GL.glBindRenderbuffer(GL.GL_RENDERBUFFER, rb)
                GL.glRenderbufferStorageMultisample(GL.GL_RENDERBUFFER, samples, fmt, width,
                                                    height)
                GL.glFramebufferRenderbuffer(GL.GL_FRAMEBUFFER, att, GL.GL_RENDERBUFFER, rb)
            self.buffers += ms
            self._check()
        GL.glBindFramebuffer(GL.GL_FRAMEBUFFER, 0)

    @staticmethod
    def _check() -> None:
        from OpenGL import GL

        status = GL.glCheckFramebufferStatus(GL.GL_FRAMEBUFFER)
        if status != GL.GL_FRAMEBUFFER_COMPLETE:
            raise RuntimeError(f"incomplete framebuffer (status 0x{int(status):x})")

    def delete(self) -> None:
        from OpenGL import GL

        GL.glDeleteFramebuffers(2 if self.ms_fbo else 1,
                                [f for f in (self.fbo, self.ms_fbo) if f])
        GL.glDeleteRenderbuffers(len(self.buffers), self.buffers)


def _upload(batch: _Batch) -> None:
    from OpenGL import GL

    batch.vao = GL.glGenVertexArrays(1)
    GL.glBindVertexArray(batch.vao)
    batch.vbo = GL.glGenBuffers(1)
    GL.glBindBuffer(GL.GL_ARRAY_BUFFER, batch.vbo)
    data = np.ascontiguousarray(batch.vertices)
    GL.glBufferData(GL.GL_ARRAY_BUFFER, data.nbytes, data, GL.GL_STATIC_DRAW)
    dtype = data.dtype
    stride = dtype.itemsize

    def offset(name: str):
        return ctypes.c_void_p(dtype.fields[name][1])

    GL.glEnableVertexAttribArray(0)
    GL.glVertexAttribPointer(0, 3, GL.GL_FLOAT, False, stride, offset("position"))
    GL.glEnableVertexAttribArray(1)
    GL.glVertexAttribPointer(1, 3, GL.GL_FLOAT, False, stride, offset("normal"))
    GL.glEnableVertexAttribArray(2)
    GL.glVertexAttribPointer(2, 4, GL.GL_UNSIGNED_BYTE, True, stride, offset("colour"))
    GL.glEnableVertexAttribArray(3)
    GL.glVertexAttribIPointer(3, 1, GL.GL_UNSIGNED_SHORT, stride, offset("id"))
    if "uv" in dtype.names:
        GL.glEnableVertexAttribArray(4)
        GL.glVertexAttribPointer(4, 2, GL.GL_FLOAT, False, stride, offset("uv"))
    GL.glBindVertexArray(0)
    GL.glBindBuffer(GL.GL_ARRAY_BUFFER, 0)
    batch.vertices = None  # on the GL side now


class SceneRenderer:
    """The GL resources of one built scene; `render` draws one posed frame.

    `cull=False` draws every piece of the visible rooms (frames are the same: tested); it exists
    to check the per-instance culling.
    """

    def __init__(self, plan: FloorPlan, instances: list[Instance], room_colours: dict,
                 lights: list[CeilingLight], camera: CameraModel, antialias: bool = False,
                 cull: bool = True, textured: bool = False, wear: float = 0.0,
                 texture_size: int = 128, shadows: bool = False):
        """`textured`: draw simgen.render.textures' materials, `wear` being the preset's
        materials.wear; `shadows`: the ceiling lights cast shadows (both colour only: ids and
        depth come from the same triangles)."""
        self.shadows = shadows
        too_big = [i.id for i in instances if not 0 < i.id <= MAX_INSTANCE_ID]
        if too_big:
            raise ValueError(f"instance id {too_big[0]} outside 1..{MAX_INSTANCE_ID}")
        self.largest_id = max((i.id for i in instances), default=0)
        pyrender = _import_pyrender()
        self.plan = plan
        self.camera = camera
        self.lights = lights
        self.cull = cull
        diag = np.hypot(camera.width / 2, camera.height / 2)
        self.half_fov = float(np.arctan(diag / camera.fx)) + np.radians(5)
        self.projection = projection_matrix(camera)
        material = pyrender.MetallicRoughnessMaterial(
            metallicFactor=0.0, roughnessFactor=0.85, alphaMode="OPAQUE",
            baseColorFactor=[1.0, 1.0, 1.0, 1.0])
        meshes = {} if textured else {inst.id: instance_mesh(inst) for inst in instances}
        if textured:
            from simgen.render.textures import pyrender_material

            looks = pyrender_material(texture_size)
        self.batches: list[_Batch] = []
        for room in plan.rooms:
            floor_c, wall_c = room_colours[room.type]
            if textured:
                self.batches += room_batches(room.id, textured_pieces(
                    room, list(plan.walls), floor_c, wall_c,
                    [i for i in instances if i.room == room.id], wear, looks))
                continue
            structure = room_structure_mesh(room, list(plan.walls), floor_c, wall_c)
            pieces = [(_coloured_mesh(pyrender, structure, material), np.eye(4), STRUCTURE_ID)]
            pieces += [(_coloured_mesh(pyrender, meshes[i.id], material), i.pose, i.id)
                       for i in instances if i.room == room.id]
            self.batches += room_batches(room.id, pieces)
        self.room_centres = {r.id: np.array(r.rect.centre) for r in plan.rooms}
        self.platform = _make_platform(camera.width, camera.height)
        try:
            self._init_gl(antialias)
        except BaseException:
            self.platform.delete_context()
            raise

    def _init_gl(self, antialias: bool) -> None:
        from OpenGL import GL

        self.programs = {t: _Program(t, self.shadows)
                         for t in {_is_textured(b.material) for b in self.batches} | {False}}
        self.shadow_maps = None
        if self.shadows:
            from simgen.render.shadows import ShadowMaps

            self.shadow_maps = ShadowMaps(
                len(self.lights), MAX_LIGHTS,
                lambda clip, lo, hi: boxes_in_view(frustum_planes(clip), lo, hi))
        self.textures = []
        for batch in self.batches:
            _upload(batch)
            tex = getattr(batch.material, "baseColorTexture", None)
            if tex is not None and tex not in self.textures:
                tex._add_to_context()
                self.textures.append(tex)
        self.targets = _Targets(self.camera.width, self.camera.height,
                                MSAA_SAMPLES if antialias else 0)
        self._rgba = np.empty((self.camera.height, self.camera.width, 4), dtype=np.uint8)
        GL.glPixelStorei(GL.GL_PACK_ALIGNMENT, 1)

    def close(self) -> None:
        from OpenGL import GL

        if self.platform is None:
            return
        self.platform.make_current()
        for batch in self.batches:
            GL.glDeleteBuffers(1, [batch.vbo])
            GL.glDeleteVertexArrays(1, [batch.vao])
        for tex in self.textures:
            tex.delete()
        for program in self.programs.values():
            GL.glDeleteProgram(program.id)
        if self.shadow_maps is not None:
            self.shadow_maps.delete()
        self.targets.delete()
        self.platform.delete_context()
        self.platform = None

    def _lights(self, rooms: set[int], xy: np.ndarray, lighting: dict) -> list[tuple]:
        """(position, intensity) of the lit ceiling lights nearest the camera in the visible
        rooms, at most MAX_LIGHTS."""
        levels = lighting["lights"]
        cands = [lt for lt in self.lights if lt.room in rooms
                 and levels.get(lt.id, levels.get(str(lt.id), 0)) > 0]
        cands.sort(key=lambda lt: float(np.hypot(lt.position[0] - xy[0], lt.position[1] - xy[1])))
        return [(np.asarray(lt.position, dtype=np.float32),
                 float(levels.get(lt.id, levels.get(str(lt.id))))) for lt in cands[:MAX_LIGHTS]]

    def _set_frame_uniforms(self, program: _Program, clip: np.ndarray, depth_row: np.ndarray,
                            lights: list[tuple], lighting: dict) -> None:
        from OpenGL import GL

        loc = program.loc
        GL.glUseProgram(program.id)
        GL.glUniformMatrix4fv(loc["PV"], 1, GL.GL_TRUE, clip.astype(np.float32))
        GL.glUniform4fv(loc["depth_row"], 1, depth_row.astype(np.float32))
        colour = np.asarray(lighting["colour"], dtype=np.float32)
        GL.glUniform3fv(loc["ambient_light"], 1, colour * np.float32(lighting["ambient"]))
        GL.glUniform3fv(loc["light_color"], 1, colour)
        GL.glUniform4fv(loc["point_lights"], MAX_LIGHTS, light_slots(lights))
        if self.shadow_maps is not None:
            self.shadow_maps.bind(program)

    def _draw_list(self, rooms: set[int], planes: np.ndarray, cam: np.ndarray) -> list[tuple]:
        """(batch, first, count) to draw: the visible rooms nearest first; in each, the pieces in
        the frustum, furniture near to far, then the structure."""
        out = []
        order = sorted((b for b in self.batches if b.room in rooms),
                       key=lambda b: (float(np.linalg.norm(self.room_centres[b.room] - cam[:2])),
                                      b.room))
        for batch in order:
            keep = (boxes_in_view(planes, batch.lo, batch.hi) if self.cull
                    else np.ones(len(batch.first), dtype=bool))
            idx = np.flatnonzero(keep)
            if not len(idx):
                continue
            dist = np.linalg.norm((batch.lo[idx] + batch.hi[idx]) / 2 - cam, axis=1)
            idx = idx[np.lexsort((idx, dist, batch.structure[idx]))]
            out.append((batch, np.ascontiguousarray(batch.first[idx]),
                        np.ascontiguousarray(batch.count[idx])))
        return out

    def _draw(self, draws: list[tuple], uniforms) -> None:
        from OpenGL import GL

        GL.glEnable(GL.GL_DEPTH_TEST)
        GL.glDepthFunc(GL.GL_LESS)
        GL.glEnable(GL.GL_CULL_FACE)
        GL.glCullFace(GL.GL_BACK)
        GL.glFrontFace(GL.GL_CW)  # the y-down projection mirrors the window: CCW faces turn CW
        bound = None
        for batch, first, count in draws:
            program = self.programs[_is_textured(batch.material)]
            if program is not bound:
                uniforms(program)
                bound = program
            GL.glUniform4fv(program.loc["material.base_color_factor"], 1,
                            np.asarray(batch.material.baseColorFactor, dtype=np.float32))
            tex = getattr(batch.material, "baseColorTexture", None)
            if tex is not None:
                GL.glActiveTexture(GL.GL_TEXTURE0)
                tex._bind()
                GL.glUniform1i(program.loc["material.base_color_texture"], 0)
            GL.glBindVertexArray(batch.vao)
            GL.glMultiDrawArrays(GL.GL_TRIANGLES, first, count, len(first))
        GL.glBindVertexArray(0)

    def _clear(self, colour: bool, ids: bool) -> None:
        from OpenGL import GL

        zero_f = np.zeros(4, dtype=np.float32)
        if colour:
            GL.glClearBufferfv(GL.GL_COLOR, 0, zero_f)
        if ids:
            GL.glClearBufferuiv(GL.GL_COLOR, 1, np.zeros(4, dtype=np.uint32))
            GL.glClearBufferfv(GL.GL_COLOR, 2, zero_f)
        GL.glClearBufferfv(GL.GL_DEPTH, 0, np.ones(1, dtype=np.float32))

    def _read(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        import cv2
        from OpenGL import GL

        w, h = self.camera.width, self.camera.height
        # Colour is read as stored (RGBA) and its alpha dropped by OpenCV: Mesa's conversion to
        # RGB inside glReadPixels took 0.5 ms a frame, this 0.1 ms (the same bytes).
        rgba = self._rgba
        ids = np.empty((h, w), dtype=np.uint16)
        depth = np.empty((h, w), dtype=np.float32)
        GL.glBindFramebuffer(GL.GL_READ_FRAMEBUFFER, self.targets.fbo)
        for att, fmt, kind, out in ((GL.GL_COLOR_ATTACHMENT0, GL.GL_RGBA, GL.GL_UNSIGNED_BYTE,
                                     rgba),
                                    (GL.GL_COLOR_ATTACHMENT1, GL.GL_RED_INTEGER,
                                     GL.GL_UNSIGNED_SHORT, ids),
                                    (GL.GL_COLOR_ATTACHMENT2, GL.GL_RED, GL.GL_FLOAT, depth)):
            GL.glReadBuffer(att)
            GL.glReadPixels(0, 0, w, h, fmt, kind, out.ctypes.data)
        return cv2.cvtColor(rgba, cv2.COLOR_RGBA2RGB), ids, depth

    def render(self, pose: np.ndarray, lighting: dict) -> RenderedFrame:
        from OpenGL import GL

        xy = pose[:2, 3]
        forward = pose[:3, 2]
        rooms = visible_rooms(self.plan, xy, _angle(forward[:2]), self.half_fov)
        view = world_to_camera(pose)
        clip = self.projection @ view
        draws = self._draw_list(rooms, frustum_planes(clip), pose[:3, 3])
        lights = self._lights(rooms, xy, lighting)

        def uniforms(program):
            self._set_frame_uniforms(program, clip, view[2], lights, lighting)

        self.platform.make_current()
        if self.shadow_maps is not None:
            self.shadow_maps.prepare(self.batches, lights)
        w, h = self.camera.width, self.camera.height
        GL.glViewport(0, 0, w, h)
        all_targets = [GL.GL_COLOR_ATTACHMENT0, GL.GL_COLOR_ATTACHMENT1, GL.GL_COLOR_ATTACHMENT2]
        if self.targets.ms_fbo is None:
            GL.glBindFramebuffer(GL.GL_DRAW_FRAMEBUFFER, self.targets.fbo)
            GL.glDrawBuffers(3, all_targets)
            self._clear(colour=True, ids=True)
            self._draw(draws, uniforms)
        else:  # colour through MSAA, resolved; then ids and depth without it
            GL.glBindFramebuffer(GL.GL_DRAW_FRAMEBUFFER, self.targets.ms_fbo)
            GL.glDrawBuffers(1, all_targets[:1])
            self._clear(colour=True, ids=False)
            self._draw(draws, uniforms)
            GL.glBindFramebuffer(GL.GL_READ_FRAMEBUFFER, self.targets.ms_fbo)
            GL.glBindFramebuffer(GL.GL_DRAW_FRAMEBUFFER, self.targets.fbo)
            GL.glDrawBuffers(1, all_targets[:1])
            GL.glBlitFramebuffer(0, 0, w, h, 0, 0, w, h, GL.GL_COLOR_BUFFER_BIT, GL.GL_LINEAR)
            GL.glDrawBuffers(3, [GL.GL_NONE, *all_targets[1:]])
            self._clear(colour=False, ids=True)
            self._draw(draws, uniforms)
        rgb, ids, depth = self._read()
        visible = instance_pixel_counts(ids, self.largest_id)
        return RenderedFrame(rgb, depth, ids, visible, tuple(sorted(rooms)),
                             sum(len(f) for _, f, _ in draws))
