"""Stage work for the StageCache.run_parallel tests, importable by the processes it spawns."""

from __future__ import annotations

import os
from pathlib import Path


def write_pid(text: str, folder: Path) -> None:
    folder.mkdir(parents=True)
    (folder / "out.txt").write_text(f"{text} {os.getpid()}")


def fail(message: str, folder: Path) -> None:
    raise ValueError(message)
