"""Output folders a build owns: the hidden staging folder (`.OUT.partial`) a build writes into,
its lock, the checks before anything is written, and the rename that publishes a complete build."""

from __future__ import annotations

import errno
import json
import os
import shutil
import time
from pathlib import Path

from simgen.errors import UserError
from simgen.io.atomic import write_json_atomic

COMPLETE_MARKER = ".complete"
BUILD_MARKER = ".simgen-build"  # in every staging and output folder: "simgen built this"
BUILD_MARKER_TEXT = "simgen-build/1\n"
LOCK_NAME = ".lock"  # in the staging folder, flock-ed by the build writing it; holds its pid


def staging_dir(out: Path) -> Path:
    return out.parent / f".{out.name}.partial"


def is_simgen_build(folder: Path) -> bool:
    """True for a folder simgen built: it holds simgen's marker file, or (builds made before the
    marker existed) a scene.json in simgen's scene format."""
    marker = folder / BUILD_MARKER
    if marker.is_file():
        return marker.read_bytes() == BUILD_MARKER_TEXT.encode()
    try:
        scene = json.loads((folder / "scene.json").read_bytes().decode("utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return False
    return isinstance(scene, dict) and str(scene.get("format", "")).startswith("simgen-scene/")


def _is_simgen_stage(stage: Path) -> bool:
    """A staging folder simgen made: marked, or holding only its lock (a build killed at once)."""
    names = {p.name for p in stage.iterdir()}
    return is_simgen_build(stage) or names <= {LOCK_NAME}


def stage_in_use(stage: Path) -> bool:
    """A staging folder with anything but its lock in it. An empty one is what a build holds
    for an instant before it takes the lock, or what one killed at that instant left."""
    if not stage.is_dir():
        return stage.exists()
    return any(p.name != LOCK_NAME for p in stage.iterdir())


def _lock_pid(path: Path, wait_s: float = 1.0) -> str:
    """The pid the lock's holder wrote. It writes it just after taking the lock, so an empty
    file is read again for up to wait_s."""
    deadline = time.monotonic() + wait_s
    while True:
        try:
            text = path.read_text().strip()
        except (OSError, UnicodeDecodeError):
            return "unknown"
        if text.isdigit() or time.monotonic() >= deadline:
            return text if text.isdigit() else "unknown"
        time.sleep(0.02)


def lock_holder(stage: Path) -> str | None:
    """The pid of the live process holding the staging folder's lock, or None when no process
    holds it (a lock file left by a process that died holds nothing: flock dies with it)."""
    import fcntl

    path = stage / LOCK_NAME
    try:
        fd = os.open(path, os.O_RDONLY)
    except FileNotFoundError:
        return None
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
    except BlockingIOError:
        return _lock_pid(path)
    finally:
        os.close(fd)  # closing also drops the probe's shared lock
    return None


def _busy(stage: Path, pid: str) -> UserError:
    return UserError(f"another simgen build (pid {pid}) is writing {stage}: wait for it to "
                     "finish, or give this build another --out")


class StageLock:
    """An exclusive flock on the staging folder's lock file, held for the whole build. The kernel
    drops it when the process dies, so a build killed by any signal leaves no stale lock."""

    def __init__(self, path: Path, fd: int):
        self.path, self.fd = path, fd

    @classmethod
    def acquire(cls, stage: Path, attempts: int = 20) -> StageLock:
        import fcntl

        path = stage / LOCK_NAME
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        for _ in range(attempts):  # retries ride out another build's momentary probe
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
            except BlockingIOError:
                time.sleep(0.05)
        else:
            os.close(fd)
            raise _busy(stage, _lock_pid(path))
        try:
            same_file = os.stat(path).st_ino == os.fstat(fd).st_ino
        except FileNotFoundError:
            same_file = False
        if not same_file:  # the holder finished and moved the folder while we waited
            os.close(fd)
            raise _busy(stage, _lock_pid(path))
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        return cls(path, fd)

    def release(self) -> None:
        os.close(self.fd)


def check_out_location(out: Path) -> None:
    """--out must be creatable: a named folder whose nearest existing ancestor is a writable
    folder."""
    if out.name in ("", ".", ".."):
        raise UserError(f"--out: {str(out)!r} does not name a folder (give e.g. --out out/)")
    ancestor = out.parent
    while not ancestor.exists() and ancestor != ancestor.parent:
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        raise UserError(f"--out: {out} is under a file, not a folder: {ancestor}")
    if not os.access(ancestor, os.W_OK | os.X_OK):
        raise UserError(f"--out: cannot write under {ancestor} (read-only or no permission)")


def check_output(out: Path, resume: bool, overwrite: bool, stage_exists: bool | None = None) -> None:
    """Refuse to touch existing output unless asked; raises before anything is written.
    `stage_exists` overrides the look at the staging folder (once this build has made it)."""
    stage = staging_dir(out)
    check_out_location(out)
    if stage_exists is None:
        holder = lock_holder(stage) if stage.is_dir() else None
        if holder is not None:
            raise _busy(stage, holder)
        stage_exists = stage_in_use(stage)
    if out.exists() and not out.is_dir():
        raise UserError(f"output path exists and is not a folder: {out}")
    if out.exists() and not overwrite:
        if not is_simgen_build(out):  # --overwrite would not help: say what will
            raise UserError(f"output folder exists and is not a simgen build: {out} (give "
                            "another --out; simgen replaces only folders it built)")
        raise UserError(f"output folder exists: {out} (pass --overwrite to replace it)")
    if out.exists() and not is_simgen_build(out):
        raise UserError(f"--overwrite: {out} is not a folder simgen built (no {BUILD_MARKER} "
                        "or simgen scene.json): refusing to replace it")
    if stage_exists and not stage.is_dir():
        raise UserError(f"staging path exists and is not a folder: {stage}")
    if stage_exists and not (resume or overwrite):
        raise UserError(f"an interrupted build exists at {stage}: pass --resume to finish it "
                        "or --overwrite to start over")
    if stage_exists and not _is_simgen_stage(stage):
        raise UserError(f"{stage} is not a staging folder simgen made (no {BUILD_MARKER}): "
                        "refusing to resume into or replace it")
    if resume and not stage_exists and not out.exists():
        raise UserError(f"nothing to resume: no interrupted build at {stage}")


def _staged_config(stage: Path):
    """The config of the interrupted build's scene.json (None when it never got written)."""
    path = stage / "scene.json"
    if not path.is_file():
        return None
    try:
        old = json.loads(path.read_bytes().decode("utf-8"))
    except UnicodeDecodeError:
        raise UserError(f"{path}: not UTF-8 text: pass --overwrite to start over") from None
    except json.JSONDecodeError as exc:
        raise UserError(f"{path}: corrupt JSON at line {exc.lineno}: pass --overwrite to start "
                        "over") from None
    if not isinstance(old, dict) or not isinstance(old.get("config"), dict):
        raise UserError(f"{path}: no 'config' object: pass --overwrite to start over")
    return old["config"]


def _clear_stage(stage: Path) -> None:
    """--overwrite without --resume: start over, keeping the lock this build holds."""
    for item in stage.iterdir():
        if item.name == LOCK_NAME:
            continue
        if item.is_dir() and not item.is_symlink():
            shutil.rmtree(item)
        else:
            item.unlink()


def prepare_stage(stage: Path, scene: dict, resume: bool, existed: bool) -> None:
    if existed and resume:
        old = _staged_config(stage)
        if old is not None and old != scene["config"]:
            raise UserError(f"the interrupted build at {stage} used other options or another "
                            "preset: rerun with the same flags, or pass --overwrite")
    elif existed:
        _clear_stage(stage)
    (stage / BUILD_MARKER).write_text(BUILD_MARKER_TEXT)
    write_json_atomic(stage / "scene.json", scene, indent=1)


def publish(stage: Path, out: Path) -> None:
    """Move the complete staging folder into place; an old build is swapped out only now."""
    if out.exists():
        trash = out.parent / f".{out.name}.old"
        shutil.rmtree(trash, ignore_errors=True)
        out.rename(trash)
        stage.rename(out)
        shutil.rmtree(trash)
    else:
        stage.rename(out)
    (out / LOCK_NAME).unlink(missing_ok=True)


def disk_error(exc: OSError, stage: Path) -> UserError:
    """A one-line message for a disk fault during a build; the staging folder is kept."""
    where = exc.filename or stage
    reason = exc.strerror or str(exc)
    if exc.errno in (errno.ENOSPC, errno.EDQUOT):
        return UserError(f"disk full writing {where}: the build so far is kept in {stage}; "
                         "free some space and rerun with --resume")
    return UserError(f"cannot write {where}: {reason}")
