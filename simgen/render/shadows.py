"""Shadows from the ceiling lights (--shadows): a depth map per light, seen from the light
looking down, for simgen.render.renderer's frame shader (shaders/mesh_lambert.frag with SHADOWS).

The scene does not move, so a light's map is drawn once, from every piece of the scene in its
frustum, the first time the light shades a frame, and kept in a layer of one depth texture
array; the shader compares a fragment's depth from the light with the map (bilinear, so edges
are slightly soft) and takes back that light's share where the fragment is hidden from it.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np

SHADER_DIR = Path(__file__).resolve().parent / "shaders"

SHADOW_MAP_SIZE = 1024  # texels a side
SHADOW_LAYERS = 16  # lights whose maps are kept at once
SHADOW_HALF_ANGLE = np.radians(65.0)  # of the map's square frustum
SHADOW_NEAR, SHADOW_FAR = 0.02, 30.0


def light_view_projection(position: np.ndarray, half_angle: float = SHADOW_HALF_ANGLE,
                          near: float = SHADOW_NEAR, far: float = SHADOW_FAR) -> np.ndarray:
    """World to clip of a ceiling light's shadow camera: at the light, looking straight down
    (the camera's -z is the world's -z, its y the world's y), a square frustum of `half_angle`."""
    f = 1.0 / np.tan(half_angle)
    proj = np.array([[f, 0.0, 0.0, 0.0], [0.0, f, 0.0, 0.0],
                     [0.0, 0.0, (far + near) / (near - far), 2.0 * far * near / (near - far)],
                     [0.0, 0.0, -1.0, 0.0]])
    view = np.eye(4)
    view[:3, 3] = -np.asarray(position, dtype=np.float64)
    return proj @ view


class ShadowMaps:
    """--shadows: depth maps of the ceiling lights, each drawn once from the light's position
    looking down, of every piece of the scene in its frustum (the scene does not move, so a map
    never changes), kept in the layers of one depth texture array (the least recently used
    light's layer is redrawn when a frame needs more lights than there are layers). The frame
    shader reads them with depth comparison (texture unit 1) to drop a light where a surface is
    hidden from it."""

    def __init__(self, n_lights: int, max_lights: int,
                 in_view: Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray],
                 size: int = SHADOW_MAP_SIZE):
        """`n_lights`: the scene's ceiling lights; `max_lights`: how many shade one frame;
        `in_view(clip, lo, hi)`: which boxes a world-to-clip matrix's frustum holds."""
        from OpenGL import GL
        from OpenGL.GL.shaders import compileProgram, compileShader

        self.size = size
        self.in_view = in_view
        self.n_layers = max(max_lights, min(n_lights, SHADOW_LAYERS))
        self.texture = GL.glGenTextures(1)
        GL.glBindTexture(GL.GL_TEXTURE_2D_ARRAY, self.texture)
        GL.glTexImage3D(GL.GL_TEXTURE_2D_ARRAY, 0, GL.GL_DEPTH_COMPONENT24, size, size,
                        self.n_layers, 0, GL.GL_DEPTH_COMPONENT, GL.GL_FLOAT, None)
        for param, value in ((GL.GL_TEXTURE_MIN_FILTER, GL.GL_LINEAR),
                             (GL.GL_TEXTURE_MAG_FILTER, GL.GL_LINEAR),
                             (GL.GL_TEXTURE_WRAP_S, GL.GL_CLAMP_TO_EDGE),
                             (GL.GL_TEXTURE_WRAP_T, GL.GL_CLAMP_TO_EDGE),
                             (GL.GL_TEXTURE_COMPARE_MODE, GL.GL_COMPARE_REF_TO_TEXTURE),
                             (GL.GL_TEXTURE_COMPARE_FUNC, GL.GL_LEQUAL)):
            GL.glTexParameteri(GL.GL_TEXTURE_2D_ARRAY, param, value)
        GL.glBindTexture(GL.GL_TEXTURE_2D_ARRAY, 0)
        self.fbo = GL.glGenFramebuffers(1)
        self.program = compileProgram(
            compileShader((SHADER_DIR / "shadow.vert").read_text(), GL.GL_VERTEX_SHADER),
            compileShader((SHADER_DIR / "shadow.frag").read_text(), GL.GL_FRAGMENT_SHADER),
            validate=False)
        self.pv_loc = GL.glGetUniformLocation(self.program, "PV")
        self.layer_of: dict[tuple, int] = {}  # light position -> layer, least recent first
        self.frame: list[tuple[int, np.ndarray]] = []  # (layer, world to clip) per shaded light

    def prepare(self, batches: list, lights: list[tuple]) -> None:
        """Make sure the maps of `lights` ((position, intensity): the frame's shaded lights)
        are drawn; remember their layers and matrices for `bind`."""
        from OpenGL import GL

        keys = [tuple(float(c) for c in position) for position, _ in lights]
        drawn = False
        for key in keys:
            if key in self.layer_of:
                self.layer_of[key] = self.layer_of.pop(key)  # most recently used last
                continue
            if len(self.layer_of) < self.n_layers:
                layer = len(self.layer_of)
            else:
                oldest = next(k for k in self.layer_of if k not in keys)
                layer = self.layer_of.pop(oldest)
            self.layer_of[key] = layer
            self._draw(batches, layer, light_view_projection(np.array(key)))
            drawn = True
        if drawn:
            GL.glBindFramebuffer(GL.GL_FRAMEBUFFER, 0)
        self.frame = [(self.layer_of[k], light_view_projection(np.array(k))) for k in keys]

    def _draw(self, batches: list, layer: int, clip: np.ndarray) -> None:
        from OpenGL import GL

        GL.glBindFramebuffer(GL.GL_FRAMEBUFFER, self.fbo)
        GL.glFramebufferTextureLayer(GL.GL_FRAMEBUFFER, GL.GL_DEPTH_ATTACHMENT, self.texture, 0,
                                     layer)
        GL.glDrawBuffer(GL.GL_NONE)
        GL.glReadBuffer(GL.GL_NONE)
        GL.glViewport(0, 0, self.size, self.size)
        GL.glUseProgram(self.program)
        GL.glEnable(GL.GL_DEPTH_TEST)
        GL.glDepthFunc(GL.GL_LESS)
        GL.glEnable(GL.GL_CULL_FACE)
        GL.glFrontFace(GL.GL_CCW)
        GL.glCullFace(GL.GL_FRONT)  # back faces' depth: lit faces do not shadow themselves
        GL.glClearBufferfv(GL.GL_DEPTH, 0, np.ones(1, dtype=np.float32))
        GL.glUniformMatrix4fv(self.pv_loc, 1, GL.GL_TRUE, clip.astype(np.float32))
        for batch in batches:
            idx = np.flatnonzero(self.in_view(clip, batch.lo, batch.hi))
            if len(idx):
                GL.glBindVertexArray(batch.vao)
                GL.glMultiDrawArrays(GL.GL_TRIANGLES, np.ascontiguousarray(batch.first[idx]),
                                     np.ascontiguousarray(batch.count[idx]), len(idx))
        GL.glBindVertexArray(0)
        GL.glCullFace(GL.GL_BACK)

    def bind(self, program) -> None:
        """The maps (texture unit 1), each shaded light's layer and matrix, for the frame
        shader."""
        from OpenGL import GL

        GL.glActiveTexture(GL.GL_TEXTURE1)
        GL.glBindTexture(GL.GL_TEXTURE_2D_ARRAY, self.texture)
        GL.glUniform1i(program.loc["shadow_maps"], 1)
        for k, (layer, clip) in enumerate(self.frame):
            GL.glUniform1i(program.loc[f"light_layer[{k}]"], layer)
            GL.glUniformMatrix4fv(program.loc[f"light_pv[{k}]"], 1, GL.GL_TRUE,
                                  clip.astype(np.float32))
        GL.glActiveTexture(GL.GL_TEXTURE0)

    def delete(self) -> None:
        from OpenGL import GL

        GL.glDeleteTextures([self.texture])
        GL.glDeleteFramebuffers(1, [self.fbo])
        GL.glDeleteProgram(self.program)
