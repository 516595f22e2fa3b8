"""Atomic writes: every file simgen writes is written under a temporary name beside it and renamed
onto its name when complete, so a reader sees the old file or the new one, never half of one."""

from __future__ import annotations

import json
import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path


def temporary_name(path: Path, keep_extension: bool = True) -> Path:
    """`.STEM.tmpPID.EXT` beside `path`: hidden, this process's own, and with the extension kept
    for writers that choose the format from it (trimesh, matplotlib). keep_extension=False gives
    `.NAME.tmpPID` instead, for writers that record their file's name less its last extension
    (torch.save names its zip archive's folder so: `.last.pt` whatever the PID)."""
    path = Path(path)
    if not keep_extension:
        return path.with_name(f".{path.name}.tmp{os.getpid()}")
    return path.with_name(f".{path.stem}.tmp{os.getpid()}{path.suffix}")


@contextmanager
def atomic_path(path: Path, keep_extension: bool = True) -> Iterator[Path]:
    """A temporary path for the block to write (named by temporary_name); renamed onto `path`
    when the block ends, removed when it raises (the file at `path`, if any, is then left as it
    was)."""
    path = Path(path)
    tmp = temporary_name(path, keep_extension)
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        if tmp.is_file() or tmp.is_symlink():
            tmp.unlink()


def write_bytes_atomic(path: Path, data: bytes) -> None:
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def write_text_atomic(path: Path, text: str) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(text)


def write_json_atomic(path: Path, data: object, **dump_options) -> None:
    """json.dumps(data, **dump_options) and a newline, written atomically."""
    write_text_atomic(path, json.dumps(data, **dump_options) + "\n")
