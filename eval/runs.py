"""Where `simgen localize` and `simgen bench` write their results: runs/ under the current folder
by default, and never inside a simgen build folder, which `simgen build --overwrite` replaces
whole (results and the bench's stage cache with it); and the lock that lets one writer at a time
write a results folder."""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from simgen.errors import UserError

RUNS_DIR = Path("runs")
LOCALIZE_WRITER = "simgen localize"  # how the lock's messages name the writer of OUT


def default_localize_out(dataset: Path) -> Path:
    """runs/localize/<the dataset folder's name>."""
    return RUNS_DIR / "localize" / Path(os.path.abspath(dataset)).name


def default_bench_out(suite_name: str) -> Path:
    """runs/bench/<suite name>."""
    return RUNS_DIR / "bench" / suite_name


def check_outside_builds(out: Path, flag: str = "--out") -> None:
    """`out` is not a simgen build folder nor inside one (the folder itself or any ancestor)."""
    from simgen.io.staging import is_simgen_build

    folder = Path(out).resolve()
    for candidate in (folder, *folder.parents):
        if candidate.is_dir() and is_simgen_build(candidate):
            where = "is" if candidate == folder else "is inside"
            raise UserError(f"{flag}: {out} {where} the simgen build {candidate}, which "
                            "`simgen build --overwrite` would delete; choose a folder outside "
                            "it (e.g. runs/)")


def _acquire(out: Path, writer: str):
    """StageLock.acquire on out; when it fails because the holder finished (and removed its lock
    file) while this writer waited, once more: the caller then sees the holder's results."""
    from simgen.io.staging import StageLock, lock_holder

    try:
        return StageLock.acquire(out, writer=writer)
    except UserError:
        if lock_holder(out) is not None:
            raise
    return StageLock.acquire(out, writer=writer)


@contextmanager
def output_lock(out: Path, writer: str = LOCALIZE_WRITER) -> Iterator[None]:
    """Hold an exclusive lock on the results folder `out` (made here if need be) for the block:
    simgen.io.staging.StageLock on OUT/.lock, which holds the writer's pid. A second writer of
    the same folder gets a one-line UserError naming the first's pid instead of overwriting its
    results. The lock file is removed when the block ends, and `out` too when this call made it
    and nothing was written into it."""
    from simgen.io.staging import LOCK_NAME

    out = Path(out)
    made = not out.exists()
    out.mkdir(parents=True, exist_ok=True)
    lock = _acquire(out, writer)
    try:
        yield
    finally:
        (out / LOCK_NAME).unlink(missing_ok=True)
        lock.release()
        if made and not any(out.iterdir()):
            out.rmdir()
