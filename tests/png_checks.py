"""Reading PNG files chunk by chunk, for tests of what simgen writes."""

from __future__ import annotations

import struct
import zlib


def png_chunks(data: bytes) -> dict[bytes, bytes]:
    """Chunk type -> data of a PNG file (IDAT chunks joined), every chunk's CRC checked."""
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    at, chunks = 8, {}
    while at < len(data):
        (n,) = struct.unpack(">I", data[at:at + 4])
        kind, body = data[at + 4:at + 8], data[at + 8:at + 8 + n]
        (crc,) = struct.unpack(">I", data[at + 8 + n:at + 12 + n])
        assert crc == zlib.crc32(kind + body), kind
        chunks[kind] = chunks.get(kind, b"") + body
        at += 12 + n
    return chunks
