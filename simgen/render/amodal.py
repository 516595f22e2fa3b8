"""The amodal pass (the `amodal` stream): each instance whose world box is in the view frustum
drawn alone, unoccluded, into an enlarged view of the same camera.

The enlarged view is the image widened by MARGIN of its width and height on every side (the
same focal length, the principal point moved by the margin), so an instance's footprint in it
is its projection inside the image (its amodal mask) plus what the image cuts off (truncation).
Only the ids are drawn (the frame's own R16UI program output), each instance inside the
scissor rectangle of its projected box, read back from that rectangle alone, so an instance
costs about its own footprint.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from simgen.render.view import ZNEAR, boxes_in_view, frustum_planes, projection_matrix, world_to_camera

MARGIN = 0.5  # the enlarged view: the image plus half its size on every side


@dataclass(frozen=True)
class AmodalMask:
    """One instance drawn alone: its (H, W) bool mask in the image (the visible pixels
    included) and its footprint, in pixels, in the enlarged view."""

    mask: np.ndarray
    footprint: int

    @property
    def pixels(self) -> int:
        return int(np.count_nonzero(self.mask))

    @property
    def truncation(self) -> float:
        """The fraction of the footprint outside the image (0 when it has none)."""
        return 0.0 if self.footprint <= 0 else max(0.0, 1.0 - self.pixels / self.footprint)


def enlarged_camera(camera):
    """The camera of the enlarged view and the image's offset (columns, rows) in it."""
    dx, dy = int(round(MARGIN * camera.width)), int(round(MARGIN * camera.height))
    return replace(camera, cx=camera.cx + dx, cy=camera.cy + dy, width=camera.width + 2 * dx,
                   height=camera.height + 2 * dy), (dx, dy)


def scissor_rect(clip: np.ndarray, lo: np.ndarray, hi: np.ndarray, width: int, height: int
                 ) -> tuple[int, int, int, int]:
    """(x, y, w, h) window pixels holding the projection of the box (lo, hi), a pixel of slack
    around it; the whole view when a corner is not in front of the near plane."""
    corners = np.array([[x, y, z, 1.0] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])
                        for z in (lo[2], hi[2])])
    p = corners @ clip.T
    if np.any(p[:, 3] <= ZNEAR):
        return 0, 0, width, height
    x = (p[:, 0] / p[:, 3] + 1) * width / 2
    y = (p[:, 1] / p[:, 3] + 1) * height / 2
    x0, y0 = max(int(np.floor(x.min())) - 1, 0), max(int(np.floor(y.min())) - 1, 0)
    x1, y1 = min(int(np.ceil(x.max())) + 1, width), min(int(np.ceil(y.max())) + 1, height)
    return x0, y0, max(x1 - x0, 0), max(y1 - y0, 0)


def instance_pieces(batches, planes: np.ndarray) -> dict[int, list[tuple]]:
    """id -> (batch, piece index) of each instance piece whose box is in the frustum."""
    out: dict[int, list[tuple]] = {}
    for batch in batches:
        keep = np.flatnonzero(boxes_in_view(planes, batch.lo, batch.hi) & ~batch.structure)
        for k in keep:
            out.setdefault(int(batch.ids[k]), []).append((batch, int(k)))
    return out


class AmodalPass:
    """The enlarged id target of a renderer's camera; `masks` draws a frame's instances."""

    def __init__(self, camera):
        from simgen.render.gl import Targets

        self.camera = camera
        self.big, self.offset = enlarged_camera(camera)
        self.projection = projection_matrix(self.big)
        self.targets = Targets(self.big.width, self.big.height)

    def delete(self) -> None:
        self.targets.delete()

    def masks(self, batches, pose: np.ndarray, visible_ids: np.ndarray, draw, uniforms
              ) -> dict[int, AmodalMask]:
        """id -> AmodalMask of every instance with a piece in the image's view frustum and
        pixels in the image; `draw(draws, uniforms)` is the renderer's draw call, `uniforms`
        its frame uniforms (the clip matrix is replaced by the enlarged view's)."""
        from OpenGL import GL

        view = world_to_camera(pose)
        image_clip = projection_matrix(self.camera) @ view
        clip = self.projection @ view

        def big_uniforms(program):
            uniforms(program)
            GL.glUniformMatrix4fv(program.loc["PV"], 1, GL.GL_TRUE, clip.astype(np.float32))

        GL.glBindFramebuffer(GL.GL_DRAW_FRAMEBUFFER, self.targets.fbo)
        GL.glBindFramebuffer(GL.GL_READ_FRAMEBUFFER, self.targets.fbo)
        GL.glViewport(0, 0, self.big.width, self.big.height)
        GL.glDrawBuffers(3, [GL.GL_NONE, GL.GL_COLOR_ATTACHMENT1, GL.GL_NONE])
        GL.glReadBuffer(GL.GL_COLOR_ATTACHMENT1)
        GL.glEnable(GL.GL_SCISSOR_TEST)
        out = {}
        try:
            for inst_id, pieces in sorted(instance_pieces(batches, frustum_planes(image_clip)).items()):
                lo = np.min([b.lo[k] for b, k in pieces], axis=0)
                hi = np.max([b.hi[k] for b, k in pieces], axis=0)
                draws = [(b, b.first[k:k + 1], b.count[k:k + 1]) for b, k in pieces]
                rect = scissor_rect(clip, lo, hi, self.big.width, self.big.height)
                if rect[2] == 0 or rect[3] == 0:
                    continue
                ids = self._draw_alone(rect, draws, draw, big_uniforms)
                found = self._mask(ids == inst_id, rect) | (visible_ids == inst_id)
                footprint = int(np.count_nonzero(ids == inst_id))
                if found.any():  # in the image (a footprint outside it alone is left out)
                    out[inst_id] = AmodalMask(found, max(footprint, int(found.sum())))
        finally:
            GL.glDisable(GL.GL_SCISSOR_TEST)
        return out

    def _draw_alone(self, rect, draws, draw, uniforms) -> np.ndarray:
        """The id target inside `rect` after drawing `draws` alone."""
        from OpenGL import GL

        x, y, w, h = rect
        GL.glScissor(x, y, w, h)
        GL.glClearBufferuiv(GL.GL_COLOR, 1, np.zeros(4, dtype=np.uint32))
        GL.glClearBufferfv(GL.GL_DEPTH, 0, np.ones(1, dtype=np.float32))
        draw(draws, uniforms)
        ids = np.empty((h, w), dtype=np.uint16)
        GL.glReadPixels(x, y, w, h, GL.GL_RED_INTEGER, GL.GL_UNSIGNED_SHORT, ids.ctypes.data)
        return ids

    def _mask(self, inside: np.ndarray, rect) -> np.ndarray:
        """A rectangle's mask of the enlarged view placed into the image's (H, W) mask."""
        x, y, w, h = rect
        dx, dy = self.offset
        out = np.zeros((self.camera.height, self.camera.width), dtype=bool)
        ix0, iy0 = max(x - dx, 0), max(y - dy, 0)
        ix1, iy1 = min(x + w - dx, self.camera.width), min(y + h - dy, self.camera.height)
        if ix0 < ix1 and iy0 < iy1:
            out[iy0:iy1, ix0:ix1] = inside[iy0 + dy - y:iy1 + dy - y, ix0 + dx - x:ix1 + dx - x]
        return out
