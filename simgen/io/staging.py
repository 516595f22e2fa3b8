"""Output folders a build owns: the hidden staging folder (`.OUT.partial`) a build writes into,
its lock, the checks before anything is written, and the rename that publishes a complete build.

What these helpers delete is only what simgen made: a staging folder holding simgen's marker (or
nothing but its lock), the lock this build holds, and the folder `publish` itself creates to move
an old build aside. A symbolic link is never an output or staging folder: it is refused up front."""

from __future__ import annotations

import errno
import json
import os
import re
import shutil
import stat
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from simgen.errors import UserError
from simgen.io.atomic import write_json_atomic, write_text_atomic

COMPLETE_MARKER = ".complete"
BUILD_MARKER = ".simgen-build"  # in every staging and output folder: "simgen built this"
BUILD_MARKER_TEXT = "simgen-build/1\n"
LOCK_NAME = ".lock"  # in the staging folder, flock-ed by the build writing it; holds its pid
STAGE_SUFFIX = ".partial"
BUILD_WRITER = "simgen build"  # who writes a staging folder, as its messages name it


def staging_dir(out: Path) -> Path:
    """The hidden folder beside `out` that a build of `out` writes into: `.OUT.partial`."""
    return out.parent / f".{out.name}{STAGE_SUFFIX}"


def _output_of(stage: Path) -> Path | None:
    """The output folder a staging folder is published as (None for a folder of another name)."""
    name = stage.name
    if name.startswith(".") and name.endswith(STAGE_SUFFIX) and len(name) > len(STAGE_SUFFIX) + 1:
        return stage.parent / name[1:-len(STAGE_SUFFIX)]
    return None


def _has_marker(folder: Path) -> bool:
    """simgen's marker is there: a regular file (not a link) holding exactly the marker text."""
    marker = folder / BUILD_MARKER
    return (marker.is_file() and not marker.is_symlink()
            and marker.read_bytes() == BUILD_MARKER_TEXT.encode())


def recorded_scene(folder: Path) -> dict | None:
    """scene.json of a scene or staging folder (None when there is none to read)."""
    try:
        scene = json.loads(_scene_json_bytes(folder).decode("utf-8"))
    except (OSError, UserError, UnicodeDecodeError, json.JSONDecodeError):
        return None
    return scene if isinstance(scene, dict) else None


def _scene_json_bytes(folder: Path) -> bytes:
    """A folder's scene.json, read only as a bounded regular file (a FIFO there never blocks)."""
    from simgen.io.dataset_paths import JSON_FILE_LIMIT, read_regular_bytes

    return read_regular_bytes(folder / "scene.json", JSON_FILE_LIMIT, "scene.json")


def is_simgen_build(folder: Path) -> bool:
    """True for a folder simgen built: it holds simgen's marker file, or (builds made before the
    marker existed) a scene.json in simgen's scene format."""
    if (folder / BUILD_MARKER).is_file():
        return _has_marker(folder)
    try:
        scene = json.loads(_scene_json_bytes(folder).decode("utf-8"))
    except (OSError, UserError, UnicodeDecodeError, json.JSONDecodeError):
        return False
    return isinstance(scene, dict) and str(scene.get("format", "")).startswith("simgen-scene/")


def _is_simgen_stage(stage: Path) -> bool:
    """A staging folder simgen made: it holds simgen's marker, or nothing but its lock (a build
    killed before it wrote the marker). A scene.json alone does not make it simgen's."""
    if stage.is_symlink() or not stage.is_dir():
        return False
    return _has_marker(stage) or all(p.name == LOCK_NAME or _is_marker_temporary(p.name)
                                     for p in stage.iterdir())


def _is_marker_temporary(name: str) -> bool:
    """The temporary the marker is written under (simgen.io.atomic): a build killed while it
    wrote the marker leaves one, and nothing else of its own yet."""
    prefix = f".{BUILD_MARKER}.tmp"
    return name.startswith(prefix) and name[len(prefix):].isdigit()


def stage_in_use(stage: Path) -> bool:
    """A staging folder with anything but its lock in it. An empty one is what a build holds
    for an instant before it takes the lock, or what one killed at that instant left."""
    if not stage.is_dir():
        return stage.exists()
    return any(p.name != LOCK_NAME for p in stage.iterdir())


def process_alive(pid: int) -> bool:
    """Whether process `pid` runs (a zombie, killed but not yet reaped, counts as dead): what
    tells a leftover of a killed writer, named by its pid, from one still being written."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    except OverflowError:  # no pid is that large
        return False
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return True
    return stat.rpartition(")")[2].split()[:1] != ["Z"]


def _lock_pid(fd: int, wait_s: float = 1.0) -> str:
    """The pid the lock's holder wrote, read through an open descriptor of the lock file (so it is
    the holder's file even once that is moved). The holder writes it just after taking the lock,
    so an empty file is read again for up to wait_s."""
    deadline = time.monotonic() + wait_s
    while True:
        try:
            text = os.pread(fd, 32, 0).decode("ascii").strip()
        except (OSError, UnicodeDecodeError):
            return "unknown"
        if text.isdigit() or time.monotonic() >= deadline:
            return text if text.isdigit() else "unknown"
        time.sleep(0.02)


def lock_holder(stage: Path) -> str | None:
    """The pid of the live process holding the staging folder's lock, or None when no process
    holds it (a lock file left by a process that died holds nothing: flock dies with it)."""
    import fcntl

    try:
        fd = os.open(stage / LOCK_NAME, os.O_RDONLY)
    except FileNotFoundError:
        return None
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
    except BlockingIOError:
        return _lock_pid(fd)
    finally:
        os.close(fd)  # closing also drops the probe's shared lock
    return None


def _busy(stage: Path, pid: str, writer: str = BUILD_WRITER) -> UserError:
    return UserError(f"another {writer} (pid {pid}) is writing {stage}: wait for it to "
                     f"finish, or give this {writer.split()[-1]} another --out")


def _moved(stage: Path, writer: str = BUILD_WRITER) -> UserError:
    """The lock's folder was renamed away while this writer waited for it: the one holding it
    published it (or gave up and removed it)."""
    out = _output_of(stage)
    if out is not None and out.is_dir():
        return UserError(f"output folder exists: {out} (written by another {writer} while "
                         "this one waited: rerun with --overwrite to replace it)")
    return UserError(f"{stage} was moved away while this {writer.split()[-1]} waited for its "
                     f"lock (another {writer} finished with it): rerun")


def _same_file(path: Path, fd: int) -> bool:
    """`path` still names the file open as `fd` (not moved away, removed or replaced)."""
    try:
        here, held = os.stat(path), os.fstat(fd)
    except FileNotFoundError:
        return False
    return (here.st_dev, here.st_ino) == (held.st_dev, held.st_ino)


def _flock(fd: int, attempts: int) -> bool:
    """Take an exclusive flock, trying `attempts` times: retries ride out another build's
    momentary probe. False when another process holds it throughout."""
    import fcntl

    for _ in range(attempts):
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            return True
        except BlockingIOError:
            time.sleep(0.05)
    return False


class StageLock:
    """An exclusive flock on the staging folder's lock file, held for the whole build. The kernel
    drops it when the process dies, so a build killed by any signal leaves no stale lock."""

    def __init__(self, path: Path, fd: int):
        self.path, self.fd = path, fd

    @classmethod
    def acquire(cls, stage: Path, attempts: int = 20, writer: str = BUILD_WRITER) -> StageLock:
        """Lock `stage` (made by the caller); UserError naming the live holder's pid, or saying
        the folder was published, when another writer has it. `writer` names the command in
        those messages (the same lock guards a build's and a ReID export's output)."""
        path = stage / LOCK_NAME
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        except FileNotFoundError:  # renamed away since the caller made it
            raise _moved(stage, writer) from None
        locked = _flock(fd, attempts)
        if not _same_file(path, fd):  # the holder finished and moved its folder meanwhile
            os.close(fd)
            raise _moved(stage, writer)
        if not locked:
            pid = _lock_pid(fd)
            os.close(fd)
            raise _busy(stage, pid, writer)
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        return cls(path, fd)

    def release(self) -> None:
        os.close(self.fd)


def _missing_folders(folder: Path) -> list[Path]:
    """`folder` and each of its ancestors that does not exist yet, the deepest first."""
    missing = []
    while not folder.exists() and folder != folder.parent:
        missing.append(folder)
        folder = folder.parent
    return missing


def _lock_output(out: Path, writer: str) -> StageLock:
    """StageLock.acquire on `out`; once more when it failed because the holder finished (and
    removed its lock file) while this writer waited: the caller then finds what it wrote."""
    try:
        return StageLock.acquire(out, writer=writer)
    except UserError:
        if lock_holder(out) is not None:
            raise
    return StageLock.acquire(out, writer=writer)


@contextmanager
def output_lock(out: Path, writer: str) -> Iterator[None]:
    """Be the one writer of the output folder `out` (made here if need be) for the block:
    StageLock on OUT/.lock, which holds the writer's pid. A second writer gets a one-line
    UserError naming the live holder's pid (or, when the holder finished while it waited, takes
    the lock and finds the holder's output); a lock file left by a killed writer holds nothing
    and is taken over. When the block ends the lock file goes, and so do the folders this call
    made if nothing was written into them."""
    out = Path(out)
    made = _missing_folders(out)
    out.mkdir(parents=True, exist_ok=True)
    lock = _lock_output(out, writer)
    try:
        yield
    finally:
        (out / LOCK_NAME).unlink(missing_ok=True)
        lock.release()
        for folder in made:
            try:
                folder.rmdir()
            except OSError:  # not empty: the output, or another process's, stays
                break


# ---------------------------------------------------------------------------------------------
# One output file (a recording): its lock beside it, and what killed writers of it left


def file_lock_path(out: Path) -> Path:
    """The lock of the output file `out`: `.NAME.lock` beside it."""
    return out.with_name(f".{out.name}.lock")


def _open_lock_file(out: Path) -> int:
    """Open (or make) the lock file of `out` itself: never what a link of its name points to,
    nor anything but a regular file."""
    path = file_lock_path(out)
    try:
        fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW | os.O_NONBLOCK, 0o644)
    except OSError as exc:
        if exc.errno == errno.ELOOP:
            raise UserError(f"{path} is a symbolic link, where simgen keeps the lock of "
                            f"{out}: remove it") from None
        raise UserError(f"cannot write {path}: {exc.strerror}") from None
    if not stat.S_ISREG(os.fstat(fd).st_mode):
        os.close(fd)
        raise UserError(f"{path} is not a regular file, where simgen keeps the lock of "
                        f"{out}: remove it")
    return fd


def _lock_file_output(out: Path, writer: str, attempts: int = 20) -> StageLock:
    """An exclusive flock on file_lock_path(out), with this process's pid written in it. A
    holder removes its lock file as it finishes: one that did so while this writer waited for
    it is followed by the next lock file, the one this writer then takes."""
    path = file_lock_path(out)
    for _ in range(3):
        fd = _open_lock_file(out)
        locked = _flock(fd, attempts)
        same = _same_file(path, fd)
        if locked and same:
            os.ftruncate(fd, 0)
            os.write(fd, f"{os.getpid()}\n".encode())
            return StageLock(path, fd)
        if same:  # held throughout by a live writer
            pid = _lock_pid(fd)
            os.close(fd)
            raise _busy(out, pid, writer)
        os.close(fd)
    raise UserError(f"other {writer} runs keep taking and dropping {path} while this one "
                    f"waits for it: rerun, or give this {writer.split()[-1]} another --out")


@contextmanager
def file_output_lock(out: Path, writer: str) -> Iterator[None]:
    """Be the one writer of the output file `out` for the block: an flock on `.NAME.lock`
    beside it, which holds the writer's pid and is removed when the block ends (one that a
    killed writer left holds nothing and is taken over). A second writer gets a one-line
    UserError naming the live holder's pid, or, when the holder finished while it waited,
    takes the lock and finds the holder's output."""
    lock = _lock_file_output(Path(out), writer)
    try:
        yield
    finally:
        lock.path.unlink(missing_ok=True)
        lock.release()


def _temporary_pattern(out: Path) -> re.Pattern:
    """The names simgen.io.atomic.temporary_name gives the temporaries of the file `out`, for
    any pid: `.STEM.tmpPID.EXT` (a pid has no leading zero)."""
    stem, suffix = re.escape(out.stem), re.escape(out.suffix)
    return re.compile(rf"^\.{stem}\.tmp(?P<pid>[1-9][0-9]*){suffix}$")


def dead_writers_leftovers(out: Path, pattern: re.Pattern, kind: str
                           ) -> list[tuple[Path, re.Match]]:
    """What writers of `out` that no longer run left beside it, by name: the entries of out's
    folder whose whole name `pattern` matches (its `pid` group: the writer's pid) and that are
    of `kind` ("folder" or "file"), with their matches, sorted. A live writer's (this process's
    included), a link, another kind and any other name are never among them."""
    if kind not in ("folder", "file"):
        raise ValueError(f"kind must be 'folder' or 'file', not {kind!r}")
    if not out.parent.is_dir():
        return []
    found = []
    for path in sorted(out.parent.iterdir()):
        match = pattern.fullmatch(path.name)
        if (match is None or path.is_symlink()
                or not (path.is_dir() if kind == "folder" else path.is_file())):
            continue
        pid = int(match["pid"])
        if pid != os.getpid() and not process_alive(pid):
            found.append((path, match))
    return found


def remove_dead_temporaries(out: Path) -> list[Path]:
    """Remove the temporaries of the output file `out` that writers killed mid-write left:
    regular files beside it named as simgen.io.atomic names them (dead_writers_leftovers).
    Returns what was removed."""
    out = Path(out)
    removed = []
    for path, _ in dead_writers_leftovers(out, _temporary_pattern(out), "file"):
        path.unlink(missing_ok=True)
        removed.append(path)
    return removed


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


def _check_not_links(out: Path, stage: Path) -> None:
    """A build renames folders into place: a link as --out (or as its staging folder) would be
    replaced by a folder, not written through, so it is refused."""
    if out.is_symlink():
        raise UserError(f"--out: {out} is a symbolic link (to {os.readlink(out)}): give the "
                        "folder itself or another --out; simgen does not replace links")
    if stage.is_symlink():
        raise UserError(f"staging path is a symbolic link: {stage} (to {os.readlink(stage)}): "
                        "refusing to build into it")


def check_output(out: Path, resume: bool, overwrite: bool, stage_exists: bool | None = None) -> None:
    """Refuse to touch existing output unless asked; raises before anything is written.
    `stage_exists` overrides the look at the staging folder (once this build has made it)."""
    stage = staging_dir(out)
    check_out_location(out)
    _check_not_links(out, stage)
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


def _staged_scene(stage: Path) -> dict | None:
    """The interrupted build's scene.json (None when it never got written)."""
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
    return old


def changed_asset(recorded: dict | None, current: dict | None) -> str | None:
    """The first user asset (model name and mesh file) whose files or sha256 differ between two
    scene.json `assets` records (simgen.catalog.assets.scene_record), or the manifest when that
    changed; None when they are the same."""
    recorded, current = recorded or {}, current or {}
    if recorded == current:
        return None
    models, now = recorded.get("models", {}), current.get("models", {})
    for name in sorted(set(models) | set(now)):
        if models.get(name) != now.get(name):
            file = (models.get(name) or now.get(name) or {}).get("file", "?")
            return f"{name} ({file})"
    return f"manifest in {current.get('folder') or recorded.get('folder')}"


def _clear_stage(stage: Path) -> None:
    """--overwrite without --resume: start over, keeping the lock this build holds. Only a
    staging folder simgen made is cleared (check_output refused any other already)."""
    if not _is_simgen_stage(stage):
        raise UserError(f"{stage} is not a staging folder simgen made (no {BUILD_MARKER}): "
                        "refusing to replace it")
    for item in stage.iterdir():
        if item.name == LOCK_NAME:
            continue
        if item.is_dir() and not item.is_symlink():
            shutil.rmtree(item)
        else:
            item.unlink()


def prepare_stage(stage: Path, scene: dict, resume: bool, existed: bool) -> None:
    """Make the locked staging folder ready: check an interrupted build's options (--resume) or
    clear it (--overwrite), then write simgen's marker and scene.json."""
    if existed and resume:
        from simgen.config import same_scene_config

        old = _staged_scene(stage)
        if old is not None and not same_scene_config(old["config"], scene["config"]):
            raise UserError(f"the interrupted build at {stage} used other options or another "
                            "preset: rerun with the same flags, or pass --overwrite")
        # its frames were drawn with the meshes it recorded: finishing it with others would mix
        asset = None if old is None else changed_asset(old.get("assets"), scene.get("assets"))
        if asset is not None:
            raise UserError(f"the asset {asset} changed since the interrupted build at {stage}: "
                            "pass --overwrite")
    elif existed:
        _clear_stage(stage)
    for leftover in stage.iterdir():  # a killed build's half-written marker
        if _is_marker_temporary(leftover.name):
            leftover.unlink()
    # atomically: a build killed mid-write leaves no empty marker that reads as another's folder
    write_text_atomic(stage / BUILD_MARKER, BUILD_MARKER_TEXT)
    write_json_atomic(stage / "scene.json", scene, indent=1)


def _swap_in(stage: Path, out: Path) -> None:
    """Replace the old build at `out` by `stage`. The old one is moved into a folder this call
    creates (a fresh name, `.OUT.old-PID-XXXX`, that mkdir guarantees did not exist), and only
    that folder is deleted; if the new build cannot be moved in, the old one goes back."""
    trash = Path(tempfile.mkdtemp(prefix=f".{out.name}.old-{os.getpid()}-", dir=out.parent))
    old = trash / out.name
    try:
        out.rename(old)
    except OSError:
        trash.rmdir()
        raise
    try:
        stage.rename(out)
    except OSError:
        old.rename(out)
        trash.rmdir()
        raise
    shutil.rmtree(trash)


def publish(stage: Path, out: Path) -> None:
    """Move the complete staging folder into place; an old build is swapped out only now."""
    _check_not_links(out, stage)  # checked up front too: a link is never replaced
    if out.exists():
        _swap_in(stage, out)
    else:
        stage.rename(out)
    (out / LOCK_NAME).unlink(missing_ok=True)  # the lock this build holds, published with it


def disk_error(exc: OSError, stage: Path, path: Path | None = None) -> UserError:
    """A one-line message for a disk fault during a build; the staging folder is kept. It names
    the file the error names, else `path` (what the caller was writing), else the stage."""
    where = exc.filename or path or stage
    reason = exc.strerror or str(exc)
    if exc.errno in (errno.ENOSPC, errno.EDQUOT):
        return UserError(f"disk full writing {where}: the build so far is kept in {stage}; "
                         "free some space and rerun with --resume")
    return UserError(f"cannot write {where}: {reason}")
