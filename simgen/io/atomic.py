"""Atomic writes: every file simgen writes is written under a temporary name beside it and renamed
onto its name when complete, so a reader sees the old file or the new one, never half of one.

A write that fails for the disk's sake (full, a quota, a file size limit, no permission) is a
WriteError naming the file it was to be: one line for the user, the temporary removed and the
file at that name, if any, as it was."""

from __future__ import annotations

import errno
import json
import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from simgen.errors import UserError

# What a failed write's reason leaves unsaid: RLIMIT_FSIZE and a full disk both end in EFBIG on
# some file systems, and ENOSPC names no file of its own.
_HINTS = {errno.EFBIG: " (disk full or a file size limit?)",
          errno.ENOSPC: " (disk full: free some space)",
          errno.EDQUOT: " (over the disk quota: free some space)"}


class WriteError(OSError, UserError):
    """A file that could not be written. An OSError still (errno and strerror kept, `filename`
    the file it was to be), so that handlers that tell a full disk by its errno keep doing so; a
    UserError too, so that the CLI prints its one line and exits 2."""

    def __str__(self) -> str:
        return f"cannot write {self.filename}: {self.strerror}{_HINTS.get(self.errno, '')}"


def write_error(exc: OSError, path: Path) -> WriteError:
    """`exc`, raised while writing the file `path`, as the WriteError naming `path`."""
    if isinstance(exc, WriteError):
        return exc
    return WriteError(exc.errno, exc.strerror or str(exc) or type(exc).__name__, os.fspath(path))


def _is_about(exc: OSError, *paths: Path) -> bool:
    """True when `exc` names no file or one of `paths` (an error about another file, one the
    block read, is not a failed write of this one)."""
    return exc.filename is None or os.fsdecode(exc.filename) in {os.fsdecode(p) for p in paths}


def temporary_name(path: Path, keep_extension: bool = True) -> Path:
    """`.STEM.tmpPID.EXT` beside `path`: hidden, this process's own, and with the extension kept
    for writers that choose the format from it (trimesh, matplotlib). keep_extension=False gives
    `.NAME.tmpPID` instead, for writers that record their file's name less its last extension
    (torch.save names its zip archive's folder so: `.last.pt` whatever the PID)."""
    path = Path(path)
    if not keep_extension:
        return path.with_name(f".{path.name}.tmp{os.getpid()}")
    return path.with_name(f".{path.stem}.tmp{os.getpid()}{path.suffix}")


def _remove(tmp: Path) -> None:
    try:
        if tmp.is_file() or tmp.is_symlink():
            tmp.unlink()
    except OSError:  # a read-only disk: the error that brought us here is the one to report
        pass


@contextmanager
def atomic_path(path: Path, keep_extension: bool = True) -> Iterator[Path]:
    """A temporary path for the block to write (named by temporary_name); renamed onto `path`
    when the block ends, removed when it raises (the file at `path`, if any, is then left as it
    was). An OSError of the write or the rename becomes a WriteError naming `path`."""
    path = Path(path)
    tmp = temporary_name(path, keep_extension)
    try:
        yield tmp
        os.replace(tmp, path)
    except OSError as exc:
        if not _is_about(exc, tmp, path):
            raise
        raise write_error(exc, path) from None
    finally:
        _remove(tmp)


@contextmanager
def writing(path: Path) -> Iterator[None]:
    """For a block that writes the file `path` in place, inside a staging folder whose rename is
    the atomic step: an OSError of the write is the WriteError naming `path`."""
    try:
        yield
    except OSError as exc:
        if not _is_about(exc, path):
            raise
        raise write_error(exc, path) from None


def write_bytes_atomic(path: Path, data: bytes) -> None:
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def write_text_atomic(path: Path, text: str) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(text)


def write_json_atomic(path: Path, data: object, **dump_options) -> None:
    """json.dumps(data, **dump_options) and a newline, written atomically."""
    write_text_atomic(path, json.dumps(data, **dump_options) + "\n")
