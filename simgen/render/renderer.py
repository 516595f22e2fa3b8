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

The pieces: simgen.render.meshes builds the batches, simgen.render.view holds the culling and
projection geometry, simgen.render.gl the context, programs, targets and uploads; this module is
the frame passes. What a build writes per frame from a RenderedFrame is simgen.render.streams'.
"""


from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from simgen.io.dataset import CameraModel
from simgen.pipeline.light import CeilingLight
from simgen.render.gl import FRAGMENT_SHADER as FRAGMENT_SHADER  # noqa: F401 (re-exported)
from simgen.render.gl import MAX_LIGHTS, Program, Targets, make_platform, upload_batch
from simgen.render.meshes import FIRST_SURFACE_ID, MAX_INSTANCE_ID, Batch, is_textured, scene_batches
from simgen.render.meshes import _coloured_mesh as _coloured_mesh  # noqa: F401
from simgen.render.meshes import import_pyrender as _import_pyrender  # noqa: F401
from simgen.render.meshes import instance_mesh as instance_mesh  # noqa: F401
from simgen.render.meshes import room_structure_mesh as room_structure_mesh  # noqa: F401
from simgen.render.view import (  # noqa: F401 (boxes_in_view ... re-exported)
    boxes_in_view,
    frustum_planes,
    heading,
    projection_matrix,
    visible_rooms,
    world_to_camera,
)
from simgen.scene import FloorPlan, Instance

UNUSED_LIGHT_HEIGHT = 1e4  # metres: where an unused light slot sits
MSAA_SAMPLES = 4


@dataclass
class RenderedFrame:
    rgb: np.ndarray  # (H, W, 3) uint8
    depth: np.ndarray  # (H, W) float32 metres, 0 = nothing
    instance: np.ndarray  # (H, W) uint16
    visible: dict[int, int]  # instance id -> pixel count
    rooms_drawn: tuple[int, ...]
    pieces_drawn: int = 0  # instances and room structures that passed culling
    surface: np.ndarray | None = None  # (H, W) uint16 ids with the structure's SURFACE_IDS
    amodal: dict | None = None  # id -> AmodalMask (simgen.render.amodal), when asked for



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



class SceneRenderer:
    """The GL resources of one built scene; `render` draws one posed frame.

    `cull=False` draws every piece of the visible rooms (frames are the same: tested); it exists
    to check the per-instance culling.
    """

    def __init__(self, plan: FloorPlan, instances: list[Instance], room_colours: dict,
                 lights: list[CeilingLight], camera: CameraModel, antialias: bool = False,
                 cull: bool = True, textured: bool = False, wear: float = 0.0,
                 texture_size: int = 128, shadows: bool = False, surface_ids: bool = False):
        """`textured`: draw simgen.render.textures' materials, `wear` being the preset's
        materials.wear; `shadows`: the ceiling lights cast shadows (both colour only: ids and
        depth come from the same triangles); `surface_ids`: frames also carry `surface`, the
        ids with the structure told apart (simgen.render.meshes.SURFACE_IDS; instance ids then
        below FIRST_SURFACE_ID)."""
        self.shadows = shadows
        self.surface_ids = surface_ids
        largest = FIRST_SURFACE_ID - 1 if surface_ids else MAX_INSTANCE_ID
        too_big = [i.id for i in instances if not 0 < i.id <= largest]
        if too_big:
            raise ValueError(f"instance id {too_big[0]} outside 1..{largest}")
        self.largest_id = max((i.id for i in instances), default=0)
        self.plan = plan
        self.camera = camera
        self.lights = lights
        self.cull = cull
        diag = np.hypot(camera.width / 2, camera.height / 2)
        self.half_fov = float(np.arctan(diag / camera.fx)) + np.radians(5)
        self.projection = projection_matrix(camera)
        self.batches: list[Batch] = scene_batches(plan, instances, room_colours, textured, wear,
                                                   texture_size, surface_ids)
        self._amodal = None  # simgen.render.amodal.AmodalPass, made on the first frame asking
        self.room_centres = {r.id: np.array(r.rect.centre) for r in plan.rooms}
        self.platform = make_platform(camera.width, camera.height)
        try:
            self._init_gl(antialias)
        except BaseException:
            self.platform.delete_context()
            raise

    def _init_gl(self, antialias: bool) -> None:
        from OpenGL import GL

        self.programs = {t: Program(t, self.shadows)
                         for t in {is_textured(b.material) for b in self.batches} | {False}}
        self.shadow_maps = None
        if self.shadows:
            from simgen.render.shadows import ShadowMaps

            self.shadow_maps = ShadowMaps(
                len(self.lights), MAX_LIGHTS,
                lambda clip, lo, hi: boxes_in_view(frustum_planes(clip), lo, hi))
        self.textures = []
        for batch in self.batches:
            upload_batch(batch)
            tex = getattr(batch.material, "baseColorTexture", None)
            if tex is not None and tex not in self.textures:
                tex._add_to_context()
                self.textures.append(tex)
        self.targets = Targets(self.camera.width, self.camera.height,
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
        if self._amodal is not None:
            self._amodal.delete()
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

    def _set_frame_uniforms(self, program: Program, clip: np.ndarray, depth_row: np.ndarray,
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
            program = self.programs[is_textured(batch.material)]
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

    def render(self, pose: np.ndarray, lighting: dict, amodal: bool = False) -> RenderedFrame:
        """One frame at camera-to-world `pose` under `lighting`; `amodal`: also each instance
        whose box is in the view frustum drawn alone (simgen.render.amodal)."""
        from OpenGL import GL

        xy = pose[:2, 3]
        forward = pose[:3, 2]
        rooms = visible_rooms(self.plan, xy, heading(forward[:2]), self.half_fov)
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
        surface = None
        if self.surface_ids:
            surface, ids = ids, np.where(ids >= FIRST_SURFACE_ID, 0, ids).astype(np.uint16)
        visible = instance_pixel_counts(ids, self.largest_id)
        frame = RenderedFrame(rgb, depth, ids, visible, tuple(sorted(rooms)),
                              sum(len(f) for _, f, _ in draws), surface)
        if amodal:
            if self._amodal is None:
                from simgen.render.amodal import AmodalPass

                self._amodal = AmodalPass(self.camera)
            frame.amodal = self._amodal.masks(self.batches, pose, ids, self._draw, uniforms)
        return frame
