"""Where `simgen localize` and `simgen bench` write their results: runs/ under the current folder
by default, and never inside a simgen build folder, which `simgen build --overwrite` replaces
whole (results and the bench's stage cache with it); and the lock that lets one writer at a time
write a results folder."""

from __future__ import annotations

import os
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


def output_lock(out: Path, writer: str = LOCALIZE_WRITER):
    """simgen.io.staging.output_lock with localize's writer name as the default: one writer of
    the results folder `out` at a time; a second gets a one-line error naming the first's pid."""
    from simgen.io.staging import output_lock as lock

    return lock(out, writer)
