"""The export's folders: the checks on --out, the locked staging folder it writes into, the swap of
the finished set into place, and what is left after killed exports.

An export of R writes into `.R.partial` beside it (simgen.io.staging.staging_dir, the name a build
of R stages in), holding simgen.io.staging's flock on its `.lock` for the whole export: a second
writer of R (an export or a build) is refused naming the first. An existing R is moved into a
fresh `.R.old-PID-XXXXXXXX` only once the new set is complete. Every folder the export makes holds
simgen's marker file (REID_MARKER with REID_MARKER_TEXT; it stays in the published set), and only
marked folders of dead writers are ever deleted: a folder of another name, or of that name without
the marker, is left as it is.
"""

from __future__ import annotations

import os
import re
import shutil
import tempfile
from pathlib import Path

from simgen.errors import UserError
from simgen.export.reid_format import is_reid_set
from simgen.io.atomic import write_text_atomic
from simgen.io.dataset_paths import read_regular_bytes
from simgen.io.staging import LOCK_NAME, StageLock, dead_writers_leftovers, process_alive, staging_dir

REID_MARKER = ".simgen-reid"  # in every folder a ReID export makes: "simgen made this"
REID_MARKER_TEXT = "simgen-reid-export/1\n"
WRITER = "simgen reid export"  # how the lock's messages name this writer

__all__ = ["REID_MARKER", "REID_MARKER_TEXT", "check_output", "clean_stale", "has_marker",
           "make_parents", "open_stage", "process_alive", "publish", "remove_stage",
           "write_marker"]


def check_output(out: Path, datasets: list[Path], overwrite: bool) -> None:
    """UserError unless `out` may be written: not inside an input dataset, and new, or (with
    `overwrite`) a ReID set simgen wrote (simgen.export.reid_format.is_reid_set) or an empty
    folder."""
    resolved = out.resolve()
    for dataset in datasets:
        ds = Path(dataset).resolve()
        if resolved == ds or resolved in ds.parents:
            raise UserError(f"output {out} would contain or replace the input dataset {dataset}")
    if out.exists() or out.is_symlink():
        if not overwrite:
            raise UserError(f"output exists: {out} (use --overwrite to replace it)")
        if out.is_symlink() or not out.is_dir():
            raise UserError(f"refusing to overwrite {out}: it is not a ReID set (not a folder)")
        if not (is_reid_set(out) or not any(out.iterdir())):
            raise UserError(f"refusing to overwrite {out}: it is not a ReID set simgen wrote (no "
                            "meta.json of format simgen-reid)")


def has_marker(folder: Path) -> bool:
    """simgen's marker is in `folder`: a regular file (not a link) holding exactly its text."""
    marker = folder / REID_MARKER
    expected = REID_MARKER_TEXT.encode()
    try:
        return (not marker.is_symlink() and marker.is_file()
                and read_regular_bytes(marker, len(expected), "marker") == expected)
    except (OSError, UserError):  # gone meanwhile, or something else swapped in: not ours
        return False


def write_marker(folder: Path) -> None:
    """The marker, atomically: an export killed mid-write leaves no empty marker (which would
    read as another's folder), only the marker's temporary."""
    write_text_atomic(folder / REID_MARKER, REID_MARKER_TEXT)


def _is_marker_temporary(name: str) -> bool:
    prefix = f".{REID_MARKER}.tmp"
    return name.startswith(prefix) and name[len(prefix):].isdigit()


def _check_ours(stage: Path) -> list[Path]:
    """What `stage` holds besides its lock; UserError unless it is empty so (but for a killed
    export's half-written marker) or marked simgen's."""
    items = [p for p in stage.iterdir() if p.name != LOCK_NAME]
    if any(not _is_marker_temporary(p.name) for p in items) and not has_marker(stage):
        raise UserError(f"{stage} exists and is not a staging folder of simgen reid (no "
                        f"{REID_MARKER}): refusing to use or delete it; move it away or give "
                        "another --out")
    return items


def _clear_killed_stage(stage: Path) -> None:
    """Empty a staging folder this export now holds the lock of: one a killed export left (its
    marker in it) or one with nothing but the lock; any other is not simgen's and is refused."""
    for item in _check_ours(stage):
        if item.is_dir() and not item.is_symlink():
            shutil.rmtree(item)
        else:
            item.unlink()


def open_stage(out: Path, datasets: list[Path], overwrite: bool) -> tuple[Path, StageLock, bool]:
    """Make (or take over) `.OUT.partial`, lock it, empty it and mark it; returns it, its lock and
    whether this call created the folder. Under the lock `out` is checked again: a writer that
    finished while this one started has made it."""
    stage = staging_dir(out)
    if stage.is_symlink() or (stage.exists() and not stage.is_dir()):
        raise UserError(f"staging path {stage} exists and is not a folder: refusing to use it")
    try:
        stage.mkdir()
        created = True
    except FileExistsError:
        created = False
        if not (stage / LOCK_NAME).exists():  # refuse a foreign folder before adding a lock to it
            _check_ours(stage)
    lock = StageLock.acquire(stage, writer=WRITER)
    try:
        check_output(out, datasets, overwrite)
        _clear_killed_stage(stage)
        write_marker(stage)
    except BaseException:
        if created:
            remove_stage(stage)
        lock.release()
        raise
    return stage, lock, created


def remove_stage(stage: Path) -> None:
    """Delete a staging folder this export holds the lock of (its own: marked, or just made)."""
    shutil.rmtree(stage, ignore_errors=True)


def publish(stage: Path, out: Path) -> None:
    """Move the finished, locked `stage` to `out` and drop its lock file (the lock itself is held
    until the caller releases it). An existing `out` is moved into a fresh marked folder
    `.OUT.old-PID-XXXXXXXX` first and deleted once the new set is in place; it goes back if the
    new one cannot be moved in."""
    if not out.exists():
        os.replace(stage, out)
    else:
        trash = Path(tempfile.mkdtemp(prefix=f".{out.name}.old-{os.getpid()}-", dir=out.parent))
        write_marker(trash)
        old = trash / out.name
        os.replace(out, old)
        try:
            os.replace(stage, out)
        except OSError:
            os.replace(old, out)
            shutil.rmtree(trash)
            raise
        shutil.rmtree(trash)
    (out / LOCK_NAME).unlink(missing_ok=True)


def _backup_pattern(out: Path) -> re.Pattern:
    """The names of the backups of `out` exports move the old set into: `.R.old-PID-XXXXXXXX`
    (tempfile.mkdtemp's eight characters after the prefix publish gives it; marked), or
    `.R.old-PID` (exports before the marker; only ever put back)."""
    return re.compile(rf"\.{re.escape(out.name)}\.old-(?P<pid>\d+)(?P<unique>-[a-z0-9_]{{8}})?")


def _restore_or_remove(trash: Path, out: Path) -> None:
    """A marked backup of a killed export: its set goes back to `out` if that is missing, and
    the backup folder is deleted."""
    old = trash / out.name
    if not out.exists() and not out.is_symlink() and is_reid_set(old):
        os.replace(old, out)
    shutil.rmtree(trash)


def clean_stale(out: Path) -> list[Path]:
    """Deal with what killed exports to `out` left beside it: a marked `.R.old-PID-XXXXXXXX` of a
    dead process (the previous set, moved aside for the swap) is put back if `out` is missing and
    deleted otherwise; an unmarked `.R.old-PID` (older simgen) holding a ReID set is put back if
    `out` is missing, never deleted. A killed export's `.R.partial` is emptied by the next export
    that takes its lock (open_stage). Returns the folders restored or removed."""
    done = []
    for path, match in dead_writers_leftovers(out, _backup_pattern(out), "folder"):
        if match["unique"] and has_marker(path):
            _restore_or_remove(path, out)
        elif (not match["unique"] and not out.exists() and not out.is_symlink()
              and is_reid_set(path)):
            os.replace(path, out)
        else:
            continue
        done.append(path)
    return done


def make_parents(folder: Path) -> list[Path]:
    """mkdir -p `folder`; returns the folders it created, outermost first."""
    created = []
    for parent in reversed([folder, *folder.parents]):
        if not parent.exists():
            created.append(parent)
    folder.mkdir(parents=True, exist_ok=True)
    return created
