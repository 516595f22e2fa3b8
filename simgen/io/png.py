"""The frame files' encoding: 16-bit TUM depth, and PNGs whose bytes are a function of their
pixels (Up-filtered rows, then a deterministic deflater), plus the one image reader every stream
uses and cv2's encoders writing through simgen.io.atomic (the ReID crops). A leaf (but for
simgen.io.atomic): simgen.render.streams and simgen.io.dataset build on it."""

from __future__ import annotations

import struct
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import deflate as libdeflate
import numpy as np
from zlib_ng import zlib_ng

from simgen.errors import UserError
from simgen.io.atomic import write_bytes_atomic

DEPTH_SCALE = 5000.0

_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
PNG_IEND = b"\x00\x00\x00\x00IEND\xaeB`\x82"  # the last chunk of every complete PNG
PNG_HEAD_BYTES = 33  # signature and IHDR chunk
_PNG_UP = 2  # the filter type: each byte minus the byte above it


def encode_depth(depth_m: np.ndarray, scale: float = DEPTH_SCALE) -> np.ndarray:
    """Metres -> uint16 TUM depth; readings beyond the 16-bit range (and NaN) become 0 (no
    reading)."""
    raw = np.multiply(depth_m, scale)
    np.rint(raw, out=raw)
    raw[~((raw >= 0) & (raw <= 65535))] = 0
    return raw.astype(np.uint16)


def _png_chunk(kind: bytes, data: bytes) -> bytes:
    crc = libdeflate.crc32(data, libdeflate.crc32(kind))
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", crc)


def deflate_rows(raw: np.ndarray) -> bytes:
    """libdeflate at level 1: the colour and depth frames' streams."""
    return libdeflate.zlib_compress(raw, 1)


def deflate_runs(raw: np.ndarray) -> bytes:
    """zlib-ng at level 2: the instance masks' streams, mostly long runs of one id, which it
    deflates 7x faster than libdeflate into files as small."""
    return zlib_ng.compress(raw, 2)


def encode_png(image: np.ndarray, deflate: Callable[[np.ndarray], bytes] = deflate_rows) -> bytes:
    """A PNG file of an (H, W) grey or (H, W, 3) RGB image, 8- or 16-bit: every row Up-filtered
    (numpy), then deflated by `deflate` (the filtered rows -> a zlib stream). Both deflaters
    above give bytes that depend on the rows alone, so a seed's frames are the same files on
    every machine with the same package versions; both release the GIL, so frames encode in
    parallel on threads. ISA-L's level 1, used before, was about 2x faster, but its streams
    were not a function of the rows alone (docs/rendering.md)."""
    if image.ndim not in (2, 3) or (image.ndim == 3 and image.shape[2] != 3):
        raise ValueError(f"encode_png: expected (H, W) or (H, W, 3), got {image.shape}")
    if image.dtype not in (np.uint8, np.uint16):
        raise ValueError(f"encode_png: expected uint8 or uint16, got {image.dtype}")
    h, w = image.shape[:2]
    bits = 8 * image.dtype.itemsize
    rows = np.ascontiguousarray(image, dtype=">u2" if bits == 16 else np.uint8)
    rows = rows.reshape(h, -1).view(np.uint8)
    raw = np.empty((h, rows.shape[1] + 1), dtype=np.uint8)
    raw[:, 0] = _PNG_UP
    raw[0, 1:] = rows[0]
    np.subtract(rows[1:], rows[:-1], out=raw[1:, 1:])  # modulo 256, as the filter is defined
    data = deflate(raw)
    header = struct.pack(">IIBBBBB", w, h, bits, 0 if image.ndim == 2 else 2, 0, 0, 0)
    return (_PNG_SIGNATURE + _png_chunk(b"IHDR", header) + _png_chunk(b"IDAT", data)
            + _png_chunk(b"IEND", b""))


def encode_image(image: np.ndarray, extension: str, params: list[int]) -> bytes:
    """The bytes cv2.imwrite writes for `image` as an `extension` file (".png", ".jpg") with the
    cv2.IMWRITE_* `params`, made in memory (the same bytes: one encoder)."""
    import cv2

    ok, encoded = cv2.imencode(extension, np.ascontiguousarray(image), params)
    if not ok:
        raise ValueError(f"cv2 cannot encode a {image.dtype} {image.shape} image as {extension}")
    return encoded.tobytes()


def write_image_file(path: Path, image: np.ndarray, params: list[int]) -> None:
    """cv2.imwrite's file, its format the extension of `path`, encoded in memory and written
    through simgen.io.atomic: a failing disk is one WriteError naming `path` (never a half file,
    nor libpng's own "Write Error" on stderr, as when libpng writes the file itself)."""
    write_bytes_atomic(Path(path), encode_image(image, Path(path).suffix, params))


def read_image(path: Path, flags: int) -> np.ndarray:
    """cv2.imread, or a one-line UserError naming the file when it is missing or corrupt."""
    import cv2

    image = cv2.imread(str(path), flags)
    if image is None:
        raise UserError(f"missing or corrupt image: {path}")
    return image


def read_uint16(path: Path, what: str) -> np.ndarray:
    """A 16-bit single-channel PNG as stored, or a UserError: '`what` is not 16-bit: path'."""
    import cv2

    raw = read_image(path, cv2.IMREAD_UNCHANGED)
    if raw.dtype != np.uint16:
        raise UserError(f"{what} is not 16-bit: {path}")
    return raw


@dataclass(frozen=True)
class PngHeader:
    width: int
    height: int
    bit_depth: int
    colour_type: int


def parse_png_header(head: bytes, tail: bytes, path: Path, what: str = "frame image"
                     ) -> PngHeader:
    """IHDR of a PNG from its first PNG_HEAD_BYTES and its last bytes (which must be the IEND
    chunk: a truncated file is refused before any decoder sees it); UserError naming `path` (a
    `what`)."""
    if len(head) < PNG_HEAD_BYTES or head[:8] != _PNG_SIGNATURE or head[12:16] != b"IHDR":
        raise UserError(f"corrupt {what} (not a PNG): {path}")
    if tail[-len(PNG_IEND):] != PNG_IEND:
        raise UserError(f"corrupt {what} (truncated PNG): {path}")
    width, height, bit_depth, colour_type = struct.unpack(">IIBB", head[16:26])
    return PngHeader(width, height, bit_depth, colour_type)
