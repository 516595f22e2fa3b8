"""The output folders a build owns (simgen.io.staging): an --overwrite deletes only what simgen
made (never a user's `.OUT.old`, never a staging folder without simgen's marker), a symbolic
link as --out is refused in one line before any work, and two builds racing into one --out end
with one complete folder, one one-line refusal and nothing else on disk, whichever wins."""

import hashlib
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from simgen.cli import main
from simgen.errors import UserError
from simgen.io import staging
from simgen.pipeline import build as build_mod

SMALL = ["--rooms", "1", "--frames", "3", "--size", "64x48", "--quiet"]


def tree_digest(root: Path) -> dict[str, str]:
    """Every entry under root, hidden ones too, without following links: file -> sha256,
    folder -> "dir", link -> its target."""
    digest = {}
    for folder, dirs, files in os.walk(root):
        for name in dirs + files:
            path = Path(folder) / name
            rel = str(path.relative_to(root))
            if path.is_symlink():
                digest[rel] = "link -> " + os.readlink(path)
            elif path.is_dir():
                digest[rel] = "dir"
            else:
                digest[rel] = hashlib.sha256(path.read_bytes()).hexdigest()
    return digest


def one_error_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    return err[0]


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> Path:
    """A build of SMALL, made once: what every build of SMALL must equal."""
    out = tmp_path_factory.mktemp("reference") / "ref"
    assert main(["build", *SMALL, "--out", str(out)]) == 0
    return out


@pytest.fixture
def no_generation(monkeypatch):
    """Fail the test if the build gets as far as generating the scene."""
    def refuse(*_a, **_k):
        raise AssertionError("the build generated a scene before refusing its --out")

    monkeypatch.setattr(build_mod, "generate_scene", refuse)


# --- --overwrite deletes only what simgen moved aside ----------------------------------------------


def test_overwrite_keeps_a_users_dot_old_folder(tmp_path, reference, capsys):
    out = tmp_path / "b5"
    assert main(["build", *SMALL, "--out", str(out)]) == 0
    users = tmp_path / ".b5.old"
    (users / "sub").mkdir(parents=True)
    (users / "keep.txt").write_text("data\n")
    (users / "sub" / "more.bin").write_bytes(bytes(range(256)))
    before = tree_digest(users)
    assert main(["build", *SMALL, "--out", str(out), "--overwrite"]) == 0, capsys.readouterr().err
    assert tree_digest(users) == before
    assert tree_digest(out) == tree_digest(reference)
    assert sorted(p.name for p in tmp_path.iterdir()) == [".b5.old", "b5"]


def test_a_failed_swap_puts_the_old_build_back(tmp_path, reference):
    out = tmp_path / "out"
    out.mkdir()
    (out / "old.txt").write_text("the old build\n")
    before = tree_digest(out)
    with pytest.raises(FileNotFoundError):
        staging.publish(tmp_path / ".out.partial", out)  # no staging folder to move in
    assert tree_digest(out) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]  # no folder moved aside left


def test_a_staging_folder_without_the_marker_is_not_replaced(tmp_path, capsys):
    stage = tmp_path / ".out.partial"
    (stage / "seq_00").mkdir(parents=True)
    (stage / "scene.json").write_text('{"format": "simgen-scene/1", "config": {}}\n')
    (stage / "seq_00" / "notes.txt").write_text("mine\n")
    before = tree_digest(tmp_path)
    for flag in ("--overwrite", "--resume"):
        assert main(["build", *SMALL, "--out", str(tmp_path / "out"), flag]) == 2
        assert f"{stage} is not a staging folder simgen made" in one_error_line(capsys)
        assert tree_digest(tmp_path) == before


@pytest.mark.parametrize("marker", ["linked", "no newline", "two newlines", "other text"])
def test_the_marker_must_be_a_file_of_the_exact_text(tmp_path, capsys, marker):
    stage = tmp_path / ".out.partial"
    stage.mkdir()
    if marker == "linked":  # the right text, but in the user's file elsewhere
        (tmp_path / "theirs").write_text(staging.BUILD_MARKER_TEXT)
        (stage / staging.BUILD_MARKER).symlink_to(tmp_path / "theirs")
    else:
        text = {"no newline": b"simgen-build/1", "two newlines": b"simgen-build/1\n\n",
                "other text": b"other\n"}[marker]
        (stage / staging.BUILD_MARKER).write_bytes(text)
    (stage / "data.bin").write_bytes(b"\0" * 10)
    before = tree_digest(tmp_path)
    assert main(["build", *SMALL, "--out", str(tmp_path / "out"), "--overwrite"]) == 2
    assert "is not a staging folder simgen made" in one_error_line(capsys)
    assert tree_digest(tmp_path) == before


# --- a symbolic link as --out ---------------------------------------------------------------------


@pytest.mark.parametrize("flags", [[], ["--overwrite"], ["--resume"]])
def test_a_linked_out_is_refused_before_any_work(tmp_path, reference, capsys, no_generation,
                                                  monkeypatch, flags):
    monkeypatch.chdir(tmp_path)
    Path("b3").symlink_to(reference)
    Path("linkb3").symlink_to("b3")
    before = tree_digest(tmp_path)
    ref_before = tree_digest(reference)
    assert main(["build", *SMALL, "--out", "linkb3", *flags]) == 2
    line = one_error_line(capsys)
    assert line == ("simgen build: error: --out: linkb3 is a symbolic link (to b3): give the "
                    "folder itself or another --out; simgen does not replace links")
    assert tree_digest(tmp_path) == before
    assert tree_digest(reference) == ref_before


def test_a_dangling_link_as_out_is_refused(tmp_path, capsys, no_generation):
    link = tmp_path / "out"
    link.symlink_to(tmp_path / "missing")
    assert main(["build", *SMALL, "--out", str(link), "--overwrite"]) == 2
    assert f"--out: {link} is a symbolic link" in one_error_line(capsys)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


def test_a_linked_staging_folder_is_refused(tmp_path, capsys, no_generation):
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    (elsewhere / staging.BUILD_MARKER).write_text(staging.BUILD_MARKER_TEXT)
    (elsewhere / "keep.txt").write_text("mine\n")
    (tmp_path / ".out.partial").symlink_to(elsewhere)
    before = tree_digest(tmp_path)
    assert main(["build", *SMALL, "--out", str(tmp_path / "out"), "--overwrite"]) == 2
    assert f"staging path is a symbolic link: {tmp_path / '.out.partial'}" in one_error_line(capsys)
    assert tree_digest(tmp_path) == before


# --- the lock: who holds it, and a folder published while this build waited --------------------


def _fds_open_on(path: Path) -> int:
    count = 0
    for fd in os.listdir("/proc/self/fd"):
        try:
            count += os.readlink(f"/proc/self/fd/{fd}") == str(path)
        except OSError:
            pass
    return count


def _acquire_in_thread(stage: Path) -> tuple[threading.Thread, list]:
    result: list = []

    def acquire():
        try:
            result.append(staging.StageLock.acquire(stage, attempts=400))
        except UserError as exc:
            result.append(exc)

    waiter = threading.Thread(target=acquire)
    waiter.start()
    deadline = time.monotonic() + 20
    while _fds_open_on(stage / staging.LOCK_NAME) < 2:  # the waiter has the lock file open
        assert time.monotonic() < deadline and waiter.is_alive(), result
        time.sleep(0.005)
    return waiter, result


def test_a_waiter_is_told_the_output_exists_once_the_holder_published(tmp_path):
    out, stage = tmp_path / "out", tmp_path / ".out.partial"
    stage.mkdir()
    holder = staging.StageLock.acquire(stage)
    (stage / staging.BUILD_MARKER).write_text(staging.BUILD_MARKER_TEXT)
    waiter, result = _acquire_in_thread(stage)
    staging.publish(stage, out)
    holder.release()
    waiter.join()
    assert isinstance(result[0], UserError), result
    assert str(result[0]).startswith(f"output folder exists: {out} (")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]
    assert sorted(p.name for p in out.iterdir()) == [staging.BUILD_MARKER]


def test_a_waiter_names_the_holders_pid(tmp_path):
    stage = tmp_path / ".out.partial"
    stage.mkdir()
    holder = staging.StageLock.acquire(stage)
    try:
        with pytest.raises(UserError, match=rf"another simgen build \(pid {os.getpid()}\) is "
                                            rf"writing {stage}"):
            staging.StageLock.acquire(stage, attempts=2)
    finally:
        holder.release()


def test_a_staging_folder_gone_before_its_lock_is_opened(tmp_path):
    (tmp_path / "out").mkdir()
    with pytest.raises(UserError, match=f"output folder exists: {tmp_path / 'out'} "):
        staging.StageLock.acquire(tmp_path / ".out.partial")


# --- two real builds into one --out -----------------------------------------------------------------


def _cli(args, cwd):
    env = {**os.environ, "PYOPENGL_PLATFORM": "egl"}
    return subprocess.Popen([sys.executable, "-m", "simgen.cli", *args], cwd=cwd, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def test_two_builds_racing_into_one_out(tmp_path, reference):
    """Either may win, at any machine speed: the loser sees the winner's lock (and names its
    pid) or its published folder."""
    procs = [_cli(["build", *SMALL, "--out", "out"], cwd=tmp_path) for _ in range(2)]
    results = [(p, *p.communicate(timeout=300)) for p in procs]
    assert sorted(p.returncode for p, _, _ in results) == [0, 2], \
        [(p.returncode, err) for p, _, err in results]
    (winner, _, _), = [r for r in results if r[0].returncode == 0]
    (_, _, loser_err), = [r for r in results if r[0].returncode == 2]
    lines = loser_err.strip().splitlines()
    assert len(lines) == 1, loser_err
    busy = f"simgen build: error: another simgen build (pid {winner.pid}) is writing .out.partial:"
    exists = "simgen build: error: output folder exists: out ("
    assert lines[0].startswith((busy, exists)), lines[0]
    assert tree_digest(tmp_path / "out") == tree_digest(reference)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


def test_a_stage_killed_while_writing_its_marker_is_still_simgens(tmp_path):
    """The marker is written atomically: a build killed mid-write leaves its lock and the
    marker's temporary, which is simgen's own folder (resumable), while a folder holding anything
    else without the marker is not; the next prepare_stage removes the temporary."""
    from simgen.io.staging import BUILD_MARKER, LOCK_NAME, _is_simgen_stage, prepare_stage

    stage = tmp_path / ".out.partial"
    stage.mkdir()
    (stage / LOCK_NAME).write_text("99999\n")
    (stage / f".{BUILD_MARKER}.tmp99999").write_text("simgen-")
    assert _is_simgen_stage(stage)
    prepare_stage(stage, {"config": {}}, resume=True, existed=True)
    assert sorted(p.name for p in stage.iterdir()) == sorted([BUILD_MARKER, LOCK_NAME,
                                                              "scene.json"])
    other = tmp_path / ".other.partial"
    other.mkdir()
    (other / LOCK_NAME).write_text("99999\n")
    (other / "notes.txt").write_text("mine")
    assert not _is_simgen_stage(other)


def test_dead_writers_leftovers_are_only_dead_pids_of_the_kind_named(tmp_path):
    import re

    from pids import dead_pid

    from simgen.io.staging import dead_writers_leftovers

    out, dead = tmp_path / "B", dead_pid()
    pattern = re.compile(r"\.B\.(?:partial|file|link)(?P<pid>[1-9][0-9]*)")
    for name in (f".B.partial{dead}", f".B.partial{os.getpid()}", f".C.partial{dead}",
                 f".B.partial{dead}x"):
        (tmp_path / name).mkdir()
    (tmp_path / f".B.file{dead}").write_text("a file, not a folder")
    (tmp_path / f".B.link{dead}").symlink_to(tmp_path / f".C.partial{dead}")
    found = dead_writers_leftovers(out, pattern, "folder")
    assert [(p.name, m["pid"]) for p, m in found] == [(f".B.partial{dead}", str(dead))]
    assert [p.name for p, _ in dead_writers_leftovers(out, pattern, "file")] == [f".B.file{dead}"]
    assert dead_writers_leftovers(tmp_path / "gone" / "B", pattern, "folder") == []
    with pytest.raises(ValueError, match="kind"):
        dead_writers_leftovers(out, pattern, "link")
