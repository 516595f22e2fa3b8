"""The export's folders: the checks on --out, the swap of the finished hidden folder into place,
and the removal of what killed exports left (`.R.partial-PID-*`, `.R.old-PID`)."""

from __future__ import annotations

import glob
import os
import re
import shutil
from pathlib import Path

from simgen.errors import UserError


def check_output(out: Path, datasets: list[Path], overwrite: bool) -> None:
    """UserError unless `out` may be written: not inside an input dataset, and new, or (with
    `overwrite`) a ReID set or an empty folder."""
    resolved = out.resolve()
    for dataset in datasets:
        ds = Path(dataset).resolve()
        if resolved == ds or resolved in ds.parents:
            raise UserError(f"output {out} would contain or replace the input dataset {dataset}")
    if out.exists() or out.is_symlink():
        if not overwrite:
            raise UserError(f"output exists: {out} (use --overwrite to replace it)")
        if not out.is_dir() or not ((out / "meta.json").is_file() or not any(out.iterdir())):
            raise UserError(f"refusing to overwrite {out}: it is not a ReID set (no meta.json)")


def replace_folder(tmp: Path, out: Path) -> None:
    """Move the finished `tmp` to `out`; an existing `out` goes only once `tmp` is in place."""
    if not out.exists():
        os.replace(tmp, out)
        return
    backup = out.with_name(f".{out.name}.old-{os.getpid()}")
    if backup.exists():
        shutil.rmtree(backup)
    os.replace(out, backup)
    try:
        os.replace(tmp, out)
    except OSError:
        os.replace(backup, out)
        raise
    shutil.rmtree(backup)


_OWNED = re.compile(r"^\.(?P<name>.+)\.(?P<kind>partial|old)-(?P<pid>\d+)(?:-.*)?$")


def process_alive(pid: int) -> bool:
    """Whether process `pid` runs (a zombie, killed but not yet reaped, counts as dead)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return True
    return stat.rpartition(")")[2].split()[:1] != ["Z"]


def clean_stale(out: Path) -> list[Path]:
    """Remove the hidden folders that killed exports to `out` left: `.R.partial-PID-*` (half a
    set) and `.R.old-PID` (the previous set, moved aside for the swap: put back if `out` is
    gone). Folders of running processes are left alone. Returns what was removed or restored."""
    if not out.parent.is_dir():
        return []
    done = []
    for path in sorted(out.parent.glob(f".{glob.escape(out.name)}.*")):
        m = _OWNED.match(path.name)
        if m is None or m["name"] != out.name or not path.is_dir():
            continue
        if process_alive(int(m["pid"])):
            continue
        if m["kind"] == "old" and not out.exists() and (path / "meta.json").is_file():
            os.replace(path, out)
        else:
            shutil.rmtree(path)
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

