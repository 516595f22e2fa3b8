"""The path policy of what simgen reads: a sequence folder or a frame file is read only where it
really lies inside the dataset folder, links followed; every metadata file (scene.json, the TUM
lists, frames.jsonl, camera.json, a ReID set's meta.json and crops.csv, a corpus's files) only
when it is a regular file of at most a bounded size.

A link that stays inside (one frame file aliasing another, `seq_01` naming `seq_00`) is read
like the file it names; a link that leads out of the dataset (a `seq_00` borrowed from another
build, a frame linked to /dev/zero) is refused with one line naming the path, before it is read.
A FIFO, a device, a socket or a folder where a file should be is refused the same way, never
opened for reading: a FIFO would block the command forever and /dev/zero never ends.
"""

from __future__ import annotations

import os
import stat
from pathlib import Path

from simgen.errors import UserError

MIB = 2**20
# The most bytes a metadata file may hold (real ones are far smaller: a 32-room scene.json is a
# few MiB, frames.jsonl about 1 KiB a frame, crops.csv about 400 bytes a crop).
JSON_FILE_LIMIT = 256 * MIB  # one JSON document: scene.json, camera.json, meta.json, corpus.json
TABLE_FILE_LIMIT = 1024 * MIB  # a table of lines: the TUM lists, frames.jsonl, crops.csv, manifests

_FILE_KINDS = ((stat.S_ISDIR, "a directory"), (stat.S_ISFIFO, "a FIFO"),
               (stat.S_ISSOCK, "a socket"), (stat.S_ISCHR, "a character device"),
               (stat.S_ISBLK, "a block device"))


def inside_dataset(path: Path, root: Path, what: str = "frame file") -> Path:
    """`path` with its links resolved, or a UserError naming it (a `what`) when that lies
    outside the dataset folder `root` (itself resolved too)."""
    real = Path(os.path.realpath(path))
    if not real.is_relative_to(os.path.realpath(root)):
        raise UserError(f"{what} links outside the dataset {root} (to {real}): {path}")
    return real


def file_kind(mode: int) -> str:
    """What a stat mode that is not a regular file's is, in words ("a FIFO", "a directory")."""
    return next((name for test, name in _FILE_KINDS if test(mode)), "not a regular file")


def check_regular(status: os.stat_result, path: Path, limit: int, what: str = "file") -> None:
    """A UserError naming `path` (a `what`) unless `status` is a regular file's of at most
    `limit` bytes."""
    if not stat.S_ISREG(status.st_mode):
        raise UserError(f"{what} is {file_kind(status.st_mode)}, not a regular file: {path}")
    if status.st_size > limit:
        raise UserError(f"{what} is {status.st_size:,} bytes, more than the {limit:,} such a "
                        f"file may hold: {path}")


def read_regular_bytes(path: Path, limit: int, what: str = "file", root: Path | None = None
                       ) -> bytes:
    """The bytes of the file `path` (a `what`, as the errors call it) when it is a regular file of
    at most `limit` bytes (and, with `root`, inside that dataset folder, links followed); a
    one-line UserError naming it otherwise, a missing file included. It is stat-ed before it is
    opened (a FIFO or a device is never opened), opened without blocking and checked again on
    the open file, so nothing swapped in between is read either."""
    path = Path(path)
    real = path if root is None else inside_dataset(path, root, what)
    flags = os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC | (os.O_NOFOLLOW if root is not None else 0)
    try:
        check_regular(os.stat(real), path, limit, what)
        fd = os.open(real, flags)
    except FileNotFoundError:
        raise UserError(f"missing {what}: {path}") from None
    except OSError as exc:
        raise UserError(f"cannot read {what} ({exc.strerror}): {path}") from None
    with os.fdopen(fd, "rb") as f:
        check_regular(os.fstat(f.fileno()), path, limit, what)
        try:
            data = f.read(limit + 1)
        except OSError as exc:
            raise UserError(f"cannot read {what} ({exc.strerror}): {path}") from None
    if len(data) > limit:
        raise UserError(f"{what} grew beyond {limit:,} bytes while it was read: {path}")
    return data


def read_regular_text(path: Path, limit: int, what: str = "file", root: Path | None = None
                      ) -> str:
    """read_regular_bytes decoded as UTF-8; text that is not is a one-line UserError naming the
    file and the first bad byte."""
    data = read_regular_bytes(path, limit, what, root)
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise UserError(f"{path}: not UTF-8 text (byte {exc.start})") from None


def file_sha256(path: Path) -> str:
    """The sha256 hex digest of a file, read in blocks (a checkpoint may be large)."""
    import hashlib

    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(MIB), b""):
            digest.update(block)
    return digest.hexdigest()
