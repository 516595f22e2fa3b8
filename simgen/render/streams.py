"""The per-frame streams a build writes: one registry, read by the writer and the readers alike.

A stream is one folder of the sequence (`seq_XX/<name>/000000.png`, ...) and declares, in one
`Stream` here, everything about it:

- `compute`: its values for one frame, from what the renderer (and the sensor) gave that frame: a
  `FrameData` (colour, metric depth through the sensor and exact, instance ids, camera pose and
  intrinsics, the scene record);
- `pixels`: those values as PNG pixels (uint8 or uint16, grey or RGB), and `deflate`, the
  deflater of its files (STREAM_DEFLATE: the same table bench/encode.py measures);
- `read`: a file back to the values (`simgen.io.dataset.Sequence.stream(name, i)`);
- `when`: "always" (rgb, depth, instance), "sensor" (depth_gt: whenever the sensor model is not
  ideal) or "asked" (optional: off unless a build asks for it by name, `build(..., streams=...)`);
- `record`: keys it adds to the frame's frames.jsonl line (a stream may have these alone, with no
  `compute`: then it has no folder and no files);
- `listed`: whether a TUM list `<name>.txt` ("timestamp name/000000.png" rows) sits beside
  rgb.txt; `named_after`: which TUM list's file names a reader follows (rgb or depth).

Adding a stream is one `register_stream(Stream(...))`, in this module for a built-in one.
`list_streams()` and `stream_help()` describe them (for a `--streams` flag).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

from simgen.errors import UserError
from simgen.io.png import deflate_rows, deflate_runs, encode_depth, encode_png, read_image, read_uint16

Inclusion = Literal["always", "sensor", "asked"]


@dataclass(frozen=True)
class FrameData:
    """What one frame's streams are computed from."""

    rgb: np.ndarray  # (H, W, 3) uint8, through the sensor
    depth: np.ndarray  # (H, W) float metres through the sensor, 0 = no reading
    exact_depth: np.ndarray  # the renderer's depth (the same array for the ideal sensor)
    instance: np.ndarray  # (H, W) uint16 ids, 0 = structure or background
    pose: np.ndarray  # (4, 4) camera-to-world
    camera: Any  # simgen.io.dataset.CameraModel: k, depth_scale, width, height
    scene: dict | None = None  # scene.json's record (instances and their classes), when known
    # what optional streams need, given when a build asks for them:
    surface: np.ndarray | None = None  # (H, W) uint16 ids with simgen.render.meshes.SURFACE_IDS
    next_pose: np.ndarray | None = None  # the next frame's camera-to-world (None: the last)
    amodal: dict | None = None  # id -> simgen.render.amodal.AmodalMask
    object_boxes: dict | None = None  # id -> (lo, hi) its mesh's bounds in its own frame


def _same(values: np.ndarray, camera) -> np.ndarray:
    return values


@dataclass(frozen=True)
class Stream:
    """One per-frame output (see the module docstring)."""

    name: str
    help: str
    compute: Callable[[FrameData], np.ndarray] | None  # None: no files (`record` alone)
    read: Callable[[Path, Any], np.ndarray] | None  # (file, camera) -> values
    pixels: Callable[[np.ndarray, Any], np.ndarray] = _same  # (values, camera) -> PNG pixels
    deflate: Callable[[np.ndarray], bytes] = deflate_rows
    when: Inclusion = "asked"
    listed: bool = False
    named_after: str = "rgb"
    missing: str = ""  # the message for a missing file, "{path}" filled in ("": the reader's)
    record: Callable[[FrameData], dict] | None = None  # its frames.jsonl keys
    needs: tuple[str, ...] = ()  # what the renderer must make: "surface", "amodal", "boxes"

    @property
    def folder(self) -> str:
        return self.name

    @property
    def has_files(self) -> bool:
        return self.compute is not None

    @property
    def optional(self) -> bool:
        return self.when == "asked"

    def encode(self, values: np.ndarray, camera) -> bytes:
        """The file of one frame's values (STREAM_DEFLATE's deflater: it may be swapped there)."""
        return encode_png(self.pixels(values, camera), STREAM_DEFLATE[self.name])


_STREAMS: dict[str, Stream] = {}
# Which deflate each stream's PNGs get (bench/encode.py measures the choice).
STREAM_DEFLATE: dict[str, Callable[[np.ndarray], bytes]] = {}


def register_stream(stream: Stream) -> Stream:
    """Add `stream` to the registry (a name registered twice is a programming error)."""
    if stream.name in _STREAMS:
        raise ValueError(f"stream {stream.name!r} is registered already")
    _STREAMS[stream.name] = stream
    STREAM_DEFLATE[stream.name] = stream.deflate
    return stream


def unregister_stream(name: str) -> None:
    """Remove a registered stream (tests that register their own)."""
    _STREAMS.pop(name)
    STREAM_DEFLATE.pop(name)


def list_streams() -> tuple[str, ...]:
    """Every registered stream's name, in registration order."""
    return tuple(_STREAMS)


def optional_streams() -> tuple[str, ...]:
    """The streams a build writes only when asked for them."""
    return tuple(name for name, s in _STREAMS.items() if s.optional)


def stream_help() -> str:
    """'name (help); ...' for every registered stream, the optional ones marked, for --help."""
    return "; ".join(f"{s.name} ({'optional: ' if s.optional else ''}{s.help})"
                     for s in _STREAMS.values())


def get_stream(name: str, where: str = "streams") -> Stream:
    """The registered stream `name`; an unknown name is a one-line UserError naming the known."""
    if not isinstance(name, str) or name not in _STREAMS:
        raise UserError(f"{where}: unknown stream {name!r} (known: {', '.join(_STREAMS)})")
    return _STREAMS[name]


def check_streams(names: Iterable[str], where: str = "streams") -> tuple[str, ...]:
    """Asked-for stream names checked against the registry, once each, in registry order."""
    if isinstance(names, str):
        names = (names,)
    asked = {get_stream(n, where).name for n in names}
    return tuple(n for n in _STREAMS if n in asked)


def frame_streams(sensed: bool, asked: Iterable[str] = ()) -> tuple[Stream, ...]:
    """The streams a sequence writes: the "always" ones, the "sensor" ones when `sensed` (the
    sensor model is not ideal), and the optional ones asked for by name."""
    asked = set(check_streams(asked))
    return tuple(s for s in _STREAMS.values() if s.when == "always"
                 or (s.when == "sensor" and sensed) or (s.optional and s.name in asked))


def stream_needs(asked: Iterable[str]) -> set[str]:
    """What the asked-for streams need from the renderer and the build (Stream.needs)."""
    return {need for name in check_streams(asked) for need in get_stream(name).needs}


# --- the built-in streams -------------------------------------------------------------------------


def _read_rgb(path: Path, camera) -> np.ndarray:
    import cv2

    return np.ascontiguousarray(read_image(path, cv2.IMREAD_COLOR)[..., ::-1])


def _tum_depth(values: np.ndarray, camera) -> np.ndarray:
    return encode_depth(values, camera.depth_scale)


def _read_depth(path: Path, camera) -> np.ndarray:
    return read_uint16(path, "depth image").astype(np.float32) / camera.depth_scale


def camera_normals(depth_m: np.ndarray, k: np.ndarray) -> np.ndarray:
    """(H, W, 3) float32 unit surface normals in camera axes (x right, y down, z forward), facing
    the camera, from a metric depth map's central differences; 0 where the pixel or one of its
    neighbours has no reading.

    With P = z (x, y, 1), x = (u - cx) / fx, the cross product dP/du x dP/dv is parallel to
    (-gu, -gv, gu x + gv y + z), gu = fx dz/du, gv = fy dz/dv, which points away from the camera
    (its dot product with the ray (x, y, 1) is z); the normal is its opposite, normalised."""
    import cv2

    h, w = depth_m.shape
    x = ((np.arange(w, dtype=np.float32) - k[0, 2]) / k[0, 0])[None, :]
    y = ((np.arange(h, dtype=np.float32) - k[1, 2]) / k[1, 1])[:, None]
    z = np.asarray(depth_m, dtype=np.float32)
    gv, gu = np.gradient(z)
    gu *= np.float32(k[0, 0])
    gv *= np.float32(k[1, 1])
    n = np.stack([gu, gv, -(gu * x + gv * y + z)], axis=-1)
    norm = np.linalg.norm(n, axis=-1)
    valid = cv2.erode((z > 0).astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool) & (norm > 0)
    out = np.zeros_like(n)
    out[valid] = n[valid] / norm[valid, None]
    return out


def _normal_pixels(normals: np.ndarray, camera) -> np.ndarray:
    """Unit normals -> uint8 RGB, (n + 1) / 2 * 255; (0, 0, 0), no unit vector's code, = none."""
    valid = np.any(normals != 0, axis=-1)
    rgb = np.rint((normals + 1.0) * 127.5).astype(np.uint8)
    rgb[~valid] = 0
    return rgb


def _read_normals(path: Path, camera) -> np.ndarray:
    rgb = _read_rgb(path, camera)
    normals = rgb.astype(np.float32) / np.float32(127.5) - 1.0
    normals[~np.any(rgb != 0, axis=-1)] = 0.0
    return normals


register_stream(Stream("rgb", "colour, 8-bit sRGB", lambda f: np.asarray(f.rgb, dtype=np.uint8),
                       _read_rgb, when="always", listed=True))
register_stream(Stream("depth", "metric depth, 16-bit TUM (value / depth_scale = metres)",
                       lambda f: f.depth, _read_depth, pixels=_tum_depth, when="always",
                       listed=True, named_after="depth"))
register_stream(Stream("instance", "instance ids, 16-bit, 0 = structure or background",
                       lambda f: np.asarray(f.instance, dtype=np.uint16),
                       lambda path, camera: read_uint16(path, "instance mask"),
                       deflate=deflate_runs, when="always",
                       missing="missing instance mask: {path} (not a simgen dataset with masks?)"))
register_stream(Stream("depth_gt", "the renderer's exact depth beside a sensor model's, 16-bit TUM",
                       lambda f: f.exact_depth, _read_depth, pixels=_tum_depth, when="sensor",
                       listed=True, named_after="depth",
                       missing="missing exact depth: {path} (built with the ideal sensor? its "
                               "depth/ is exact)"))
register_stream(Stream("normals", "camera-frame unit surface normals from the exact depth, RGB "
                                  "(n + 1) / 2 * 255, 0 = none",
                       lambda f: camera_normals(f.exact_depth, f.camera.k), _read_normals,
                       pixels=_normal_pixels))


def _register_ground_truth() -> None:
    """The optional ground-truth streams of simgen.render.frame_truth (docs/formats.md)."""
    from simgen.render import frame_truth as truth

    register_stream(Stream("semantic", "class ids, 16-bit: scene.json's classes (wall, floor, "
                                       "ceiling, door, then objects), 0 = nothing",
                           compute=truth.semantic_ids, deflate=deflate_runs,
                           read=lambda path, camera: read_uint16(path, "semantic image"),
                           needs=("surface",)))
    register_stream(Stream("flow", "forward optical flow to the next frame from exact depth and "
                                   "the two poses, KITTI's 16-bit RGB flow PNG",
                           compute=lambda f: truth.optical_flow(f.exact_depth, f.camera.k, f.pose,
                                                                f.next_pose),
                           read=truth.read_flow, pixels=truth.flow_pixels))
    register_stream(Stream("amodal", "in-frustum instances drawn alone: masks one below the "
                                     "other, and frames.jsonl's amodal, visib_fract, truncation",
                           compute=truth.amodal_stack, read=truth.read_amodal,
                           pixels=truth.amodal_pixels, deflate=deflate_runs,
                           record=truth.amodal_record, needs=("amodal",)))
    register_stream(Stream("boxes", "frames.jsonl's boxes: in-frustum instances' oriented 3D "
                                    "boxes in the camera frame (no files)",
                           compute=None, read=None, record=truth.camera_boxes, needs=("boxes",)))


_register_ground_truth()
