"""The GL side of simgen.render.renderer: the headless context, the frame shader programs, the
frame's render targets and the vertex-buffer upload of a batch."""

from __future__ import annotations

import ctypes
import os
from pathlib import Path

import numpy as np

from simgen.render.meshes import Batch, import_pyrender

SHADER_DIR = Path(__file__).resolve().parent / "shaders"
VERTEX_SHADER = SHADER_DIR / "frame.vert"
FRAGMENT_SHADER = SHADER_DIR / "mesh_lambert.frag"
MAX_LIGHTS = 4  # point lights shaded per frame: the nearest lit ones in the visible rooms


def make_platform(width: int, height: int):
    """pyrender's headless GL platform (EGL, or OSMesa when PYOPENGL_PLATFORM says so)."""
    import_pyrender()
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


class Program:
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


class Targets:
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


def upload_batch(batch: Batch) -> None:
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
