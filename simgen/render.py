"""Stage 6: rendering with pyrender, headless through EGL (Mesa llvmpipe on CPU machines).

Per frame: a colour pass, and a segmentation pass that yields the exact instance ids (24-bit
colour codes) and the depth. Depth comes from the SEG pass because pyrender always renders colour
with 4x MSAA, whose depth is not sampled at pixel centres (errors of metres at object edges).

Speed (DESIGN.md section 7): cost grows with what is in the scene graph, so every instance is
one mesh with per-face colours, rooms the camera cannot see through doors (2-D portal culling)
are hidden, and only the few ceiling lights nearest the camera among the visible rooms are on.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from simgen.dataset import CameraModel
from simgen.geometry import CV_TO_GL
from simgen.light import CeilingLight
from simgen.scene import FloorPlan, Instance, Room, WallBox

SHADER_DIR = Path(__file__).resolve().parent / "shaders"
SHADINGS = ("lambert", "pbr")  # simgen's fast shader, pyrender's own
MAX_LIGHTS = 4  # pyrender shades at most 4 point lights per mesh without per-node sorting
STRUCTURE_ID = 0
CEILING_COLOUR = (0.93, 0.93, 0.91)
SLAB = 0.05  # floor and ceiling slab thickness


_MSAA_SAMPLES = {"samples": 4}


def _import_pyrender():
    # Must be set before the first OpenGL import anywhere in the process.
    os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
    import pyrender
    import pyrender.renderer as pyrender_renderer

    if not hasattr(pyrender_renderer, "_simgen_original_ms_storage"):
        # pyrender hard-codes 4x MSAA for its framebuffer. On llvmpipe that costs about 40% of
        # the colour pass, so the sample count is made a choice (read when a renderer creates
        # its framebuffer, i.e. on its first frame).
        original = pyrender_renderer.glRenderbufferStorageMultisample
        pyrender_renderer._simgen_original_ms_storage = original

        def storage(target, samples, fmt, width, height):
            return original(target, _MSAA_SAMPLES["samples"], fmt, width, height)

        pyrender_renderer.glRenderbufferStorageMultisample = storage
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


def id_to_colour(instance_id: int) -> np.ndarray:
    return np.array([instance_id & 255, (instance_id >> 8) & 255, (instance_id >> 16) & 255],
                    dtype=np.uint8)


def colour_to_id(seg: np.ndarray) -> np.ndarray:
    """Instance ids from the 24-bit seg colours, as uint16 (masks are 16-bit PNGs; a scene with
    more than 65535 instances is refused when it is built)."""
    if seg[..., 2].any():
        raise ValueError("instance id above 65535 in a segmentation image")
    return seg[..., 0].astype(np.uint16) | (seg[..., 1].astype(np.uint16) << 8)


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


def _index_hashed_node_class(pyrender):
    class IndexHashedNode(pyrender.Node):
        def __init__(self, index: int, **kwargs):
            super().__init__(**kwargs)
            self._index = index

        def __hash__(self) -> int:
            return self._index

    return IndexHashedNode


def _deterministic_node_order(scene) -> list:
    """Visible opaque nodes near to far (so the depth test rejects hidden fragments before
    they are shaded), instances before room structure, ties broken by name."""
    cam = scene.get_pose(scene.main_camera_node)[:3, 3]
    nodes = [n for n in scene.mesh_nodes if n.mesh.is_visible]
    return sorted(nodes, key=lambda n: (n.mesh.is_transparent, n.name.startswith("room_"),
                                        float(np.linalg.norm(scene.get_pose(n)[:3, 3] - cam)),
                                        n.name))


def _shader_cache(pyrender, shading: str):
    """pyrender's shader cache with simgen's Lambert colour shader in place of its PBR one."""
    from pyrender.shader_program import ShaderProgramCache

    class LambertShaderCache(ShaderProgramCache):
        def get_program(self, vertex_shader, fragment_shader, geometry_shader=None,
                        defines=None):
            if fragment_shader == "mesh.frag":
                fragment_shader = str(SHADER_DIR / "mesh_lambert.frag")
            return super().get_program(vertex_shader, fragment_shader, geometry_shader, defines)

    return LambertShaderCache() if shading == "lambert" else ShaderProgramCache()


def _framebuffer_reader(renderer):
    """pyrender's framebuffer read-back, except that depth is read only when a pass needs it
    (the mask pass): for the colour pass the depth blit, float read and conversion to metres
    would be thrown away. Same values as pyrender's (tested against it)."""
    from OpenGL.GL import (
        GL_COLOR_BUFFER_BIT,
        GL_DEPTH_BUFFER_BIT,
        GL_DEPTH_COMPONENT,
        GL_DRAW_FRAMEBUFFER,
        GL_FLOAT,
        GL_LINEAR,
        GL_NEAREST,
        GL_READ_FRAMEBUFFER,
        GL_RGB,
        GL_UNSIGNED_BYTE,
        glBindFramebuffer,
        glBlitFramebuffer,
        glReadPixels,
    )
    from pyrender.constants import RenderFlags

    def read(scene, flags):
        w, h = renderer._main_fb_dims
        want_depth = bool(flags & (RenderFlags.SEG | RenderFlags.DEPTH_ONLY))
        glBindFramebuffer(GL_READ_FRAMEBUFFER, renderer._main_fb_ms)
        glBindFramebuffer(GL_DRAW_FRAMEBUFFER, renderer._main_fb)
        glBlitFramebuffer(0, 0, w, h, 0, 0, w, h, GL_COLOR_BUFFER_BIT, GL_LINEAR)
        if want_depth:
            glBlitFramebuffer(0, 0, w, h, 0, 0, w, h, GL_DEPTH_BUFFER_BIT, GL_NEAREST)
        glBindFramebuffer(GL_READ_FRAMEBUFFER, renderer._main_fb)
        depth = None
        if want_depth:
            z = np.frombuffer(glReadPixels(0, 0, w, h, GL_DEPTH_COMPONENT, GL_FLOAT),
                              dtype=np.float32).reshape(h, w)[::-1]
            cam = scene.main_camera_node.camera
            near, far = cam.znear, cam.zfar
            ndc = 2.0 * z - 1.0  # the perspective inversion pyrender applies
            depth = np.where(z < 1.0, (2.0 * near * far) / (far + near - ndc * (far - near)),
                             0.0).astype(np.float32)
            if flags & RenderFlags.DEPTH_ONLY:
                return depth
        colour = np.frombuffer(glReadPixels(0, 0, w, h, GL_RGB, GL_UNSIGNED_BYTE),
                               dtype=np.uint8).reshape(h, w, 3)[::-1]
        return colour, depth

    return read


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


class SceneRenderer:
    """Holds the pyrender scene of one built scene; `render` draws one posed frame.

    The scene holds every room twice: for the colour pass, one merged mesh per room (structure
    and furniture); for the segmentation pass, the structure and one node per instance. Each
    pass shows only its own nodes of the rooms in view. pyrender's per-node cost is Python
    (uniform binding, lighting), so the colour pass draws a handful of nodes instead of one per
    instance; one scene (not two) keeps every mesh uploaded in the one GL context.
    """

    def __init__(self, plan: FloorPlan, instances: list[Instance], room_colours: dict,
                 lights: list[CeilingLight], camera: CameraModel, antialias: bool = False,
                 shading: str = "lambert"):
        import trimesh

        if shading not in SHADINGS:
            raise ValueError(f"shading must be one of {SHADINGS}, got {shading!r}")
        pyrender = _import_pyrender()
        self.pyrender = pyrender
        self.plan = plan
        self.camera = camera
        self.lights = lights
        diag = np.hypot(camera.width / 2, camera.height / 2)
        self.half_fov = float(np.arctan(diag / camera.fx)) + np.radians(5)
        self.scene = pyrender.Scene(bg_color=[0.0, 0.0, 0.0, 0.0], ambient_light=[0.3] * 3)
        material = pyrender.MetallicRoughnessMaterial(
            metallicFactor=0.0, roughnessFactor=0.85, alphaMode="OPAQUE",
            baseColorFactor=[1.0, 1.0, 1.0, 1.0])
        self.colour_nodes: dict[int, list] = {r.id: [] for r in plan.rooms}
        self.seg_nodes: dict[int, list] = {r.id: [] for r in plan.rooms}
        self.seg_map = {}
        meshes = {inst.id: instance_mesh(inst) for inst in instances}
        for room in plan.rooms:
            floor_c, wall_c = room_colours[room.type]
            structure = room_structure_mesh(room, list(plan.walls), floor_c, wall_c)
            furniture = [meshes[i.id].copy().apply_transform(i.pose) for i in instances
                         if i.room == room.id]
            merged = trimesh.util.concatenate([structure, *furniture])
            self.colour_nodes[room.id].append(self.scene.add(
                _coloured_mesh(pyrender, merged, material), name=f"merged_{room.id:04d}"))
            node = self.scene.add(_coloured_mesh(pyrender, structure, material),
                                  name=f"room_{room.id:04d}")
            self.seg_nodes[room.id].append(node)
            self.seg_map[node] = id_to_colour(STRUCTURE_ID)
        for inst in instances:
            node = self.scene.add(_coloured_mesh(pyrender, meshes[inst.id], material),
                                  name=f"instance_{inst.id:06d}", pose=inst.pose)
            self.seg_nodes[inst.room].append(node)
            self.seg_map[node] = id_to_colour(inst.id)
        cam = pyrender.IntrinsicsCamera(camera.fx, camera.fy, camera.cx + 0.5, camera.cy + 0.5,
                                        znear=0.05, zfar=60.0)
        self.cam_node = self.scene.add(cam, pose=np.eye(4))
        # pyrender sums the lights in the iteration order of a set of nodes; nodes hashed by a
        # fixed index make that order, and so the float rounding of every pixel, repeatable.
        self.light_nodes = []
        index_hashed_node = _index_hashed_node_class(pyrender)
        for k in range(MAX_LIGHTS):
            node = index_hashed_node(k, light=pyrender.PointLight(color=np.ones(3), intensity=0.0))
            self.scene.add_node(node)
            self.light_nodes.append(node)
        self.renderer = pyrender.OffscreenRenderer(camera.width, camera.height)
        # pyrender draws nodes sorted by distance to the camera with ties left in the order of
        # a set, which varies between runs and changes anti-aliased edge pixels. Breaking ties
        # by node name makes frames byte-identical for the same seed.
        self.renderer._renderer._sorted_mesh_nodes = _deterministic_node_order
        self.renderer._renderer._program_cache = _shader_cache(pyrender, shading)
        self.renderer._renderer._read_main_framebuffer = _framebuffer_reader(
            self.renderer._renderer)
        _MSAA_SAMPLES["samples"] = 4 if antialias else 0
        self.renderer.render(self.scene, flags=pyrender.RenderFlags.DEPTH_ONLY)  # framebuffer

    def close(self) -> None:
        self.renderer.delete()

    def _show(self, nodes: dict[int, list], rooms: set[int]) -> None:
        """Show exactly the given pass's nodes of the given rooms."""
        for group in (self.colour_nodes, self.seg_nodes):
            for rid, room_nodes in group.items():
                visible = group is nodes and rid in rooms
                for node in room_nodes:
                    node.mesh.is_visible = visible

    def _set_lights(self, rooms: set[int], xy: np.ndarray, lighting: dict) -> None:
        cands = [lt for lt in self.lights if lt.room in rooms
                 and lighting["lights"].get(lt.id, lighting["lights"].get(str(lt.id), 0)) > 0]
        cands.sort(key=lambda lt: float(np.hypot(lt.position[0] - xy[0], lt.position[1] - xy[1])))
        colour = np.asarray(lighting["colour"], dtype=float)
        for k, node in enumerate(self.light_nodes):
            if k < len(cands):
                lt = cands[k]
                level = lighting["lights"].get(lt.id, lighting["lights"].get(str(lt.id)))
                pose = np.eye(4)
                pose[:3, 3] = lt.position
                self.scene.set_pose(node, pose)
                node.light.intensity = float(level)
                node.light.color = colour
            else:
                node.light.intensity = 0.0
        self.scene.ambient_light = colour * lighting["ambient"]

    def render(self, pose: np.ndarray, lighting: dict) -> RenderedFrame:
        pyrender = self.pyrender
        xy = pose[:2, 3]
        forward = pose[:3, 2]
        rooms = visible_rooms(self.plan, xy, _angle(forward[:2]), self.half_fov)
        self._set_lights(rooms, xy, lighting)
        self.scene.set_pose(self.cam_node, pose @ CV_TO_GL)
        self._show(self.colour_nodes, rooms)
        rgb, _ = self.renderer.render(self.scene, flags=pyrender.RenderFlags.NONE)
        self._show(self.seg_nodes, rooms)
        seg, depth = self.renderer.render(self.scene, flags=pyrender.RenderFlags.SEG,
                                          seg_node_map=self.seg_map)
        ids = colour_to_id(np.ascontiguousarray(seg))
        counts = np.bincount(ids.ravel(), minlength=1)
        visible = {int(i): int(c) for i, c in enumerate(counts) if i and c}
        return RenderedFrame(np.ascontiguousarray(rgb[..., :3]), depth.astype(np.float32),
                             ids, visible, tuple(sorted(rooms)))
