"""What `simgen reid` may replace or delete, and what it refuses: --overwrite of folders that are
not simgen's sets, look-alike hidden folders, a second writer of the same output, and a source
rebuilt while it is read ("Nothing lost, part 2": defects 2, 3, 6 and 7)."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from test_faults_reid import dead_pid, one_error_line, simgen
from test_reid_export import TEST_CONFIG, all_files, make_scene

import simgen.export.reid_extract as reid_extract
from simgen.errors import UserError
from simgen.export.reid import clean_stale, export_reid
from simgen.export.reid_folders import REID_MARKER, REID_MARKER_TEXT
from simgen.io.staging import BUILD_MARKER, BUILD_MARKER_TEXT, StageLock

ROOT = Path(__file__).resolve().parents[1]
FLAGS = ("--min-pixels", "50", "--quiet")


@pytest.fixture(scope="module")
def scene(tmp_path_factory) -> Path:
    return make_scene(tmp_path_factory.mktemp("own") / "scene")


def names(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir())


def mark(folder: Path, text: str = REID_MARKER_TEXT) -> Path:
    folder.mkdir(parents=True)
    (folder / REID_MARKER).write_text(text)
    return folder


# --- defect 2: --overwrite replaces only a set simgen wrote --------------------------------


def test_overwrite_refuses_an_app_folder_with_a_meta_json(scene, tmp_path):
    app = tmp_path / "app"
    (app / "src").mkdir(parents=True)
    (app / "src" / "main.py").write_text("print('hi')\n")
    (app / "meta.json").write_text('{"name":"app"}\n')
    before = all_files(app)
    result = simgen("reid", str(scene), "--out", "app", "--overwrite", *FLAGS, cwd=tmp_path)
    line = one_error_line(result, "refusing to overwrite app: it is not a ReID set simgen wrote")
    assert "simgen-reid" in line
    assert all_files(app) == before and names(tmp_path) == ["app"]


@pytest.mark.parametrize("meta", [
    "", "not json", "[]", '{"format": "simgen-reid"}', '{"format": "simgen-reid-x", '
    '"format_version": 2}', '{"format": "simgen-reid", "format_version": true}',
    '{"format": "simgen-reid", "format_version": 0}', b"\xff\xfe",
])
def test_overwrite_needs_meta_json_in_simgens_format(scene, tmp_path, meta):
    out = tmp_path / "R"
    out.mkdir()
    (out / "meta.json").write_bytes(meta if isinstance(meta, bytes) else meta.encode())
    (out / "keep.txt").write_text("x")
    before = all_files(out)
    with pytest.raises(UserError, match="not a ReID set simgen wrote"):
        export_reid([scene], out, TEST_CONFIG, overwrite=True, progress=False)
    assert all_files(out) == before and names(tmp_path) == ["R"]


def test_overwrite_replaces_a_set_simgen_wrote(scene, tmp_path):
    out = tmp_path / "R"
    export_reid([scene], out, TEST_CONFIG, progress=False)
    (out / "extra.txt").write_text("old")
    export_reid([scene], out, TEST_CONFIG, overwrite=True, progress=False)
    assert not (out / "extra.txt").exists() and (out / REID_MARKER).read_text() == REID_MARKER_TEXT
    assert names(tmp_path) == ["R"]  # no backup, staging folder or lock left


# --- defect 3: only folders simgen made are deleted ---------------------------------------


def test_lookalike_hidden_folders_are_kept(scene, tmp_path):
    lookalikes = [tmp_path / ".R9.old-999999", tmp_path / ".R9.partial-999998-mine",
                  tmp_path / f".R9.old-{dead_pid()}-abcd1234",  # simgen's name, no marker
                  mark(tmp_path / f".R9.old-{dead_pid()}-wxyz0000", "someone else's\n")]
    for folder in lookalikes:
        folder.mkdir(exist_ok=True)
        (folder / "precious.txt").write_text("keep me")
    result = simgen("reid", str(scene), "--out", "R9", *FLAGS, cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    for folder in lookalikes:
        assert (folder / "precious.txt").read_text() == "keep me"
    assert names(tmp_path) == sorted(["R9", *(f.name for f in lookalikes)])


def test_marked_backups_of_dead_exports_are_restored_or_removed(scene, tmp_path):
    out = tmp_path / "R"
    export_reid([scene], out, TEST_CONFIG, progress=False)
    before = all_files(out)
    killed_mid_swap = mark(tmp_path / f".R.old-{dead_pid()}-a1b2c3d4")
    out.rename(killed_mid_swap / "R")
    running = mark(tmp_path / f".R.old-{os.getpid()}-e5f6g7h8")  # a live export's: left alone
    assert clean_stale(out) == [killed_mid_swap]
    assert all_files(out) == before and running.is_dir()
    leftover = mark(tmp_path / f".R.old-{dead_pid()}-i9j0k1l2")  # killed after the swap
    (leftover / "R").mkdir()
    assert clean_stale(out) == [leftover] and not leftover.exists()
    assert names(tmp_path) == sorted(["R", running.name])


def test_foreign_or_build_staging_folder_is_refused_and_kept(scene, tmp_path):
    stage = tmp_path / ".R.partial"
    stage.mkdir()
    (stage / "notes.txt").write_text("mine")
    result = simgen("reid", str(scene), "--out", "R", *FLAGS, cwd=tmp_path)
    one_error_line(result, "is not a staging folder of simgen reid")
    assert names(stage) == ["notes.txt"] and names(tmp_path) == [".R.partial"]  # no lock added
    (stage / "notes.txt").unlink()
    (stage / BUILD_MARKER).write_text(BUILD_MARKER_TEXT)  # a killed build of R
    (stage / "scene.json").write_text("{}")
    result = simgen("reid", str(scene), "--out", "R", *FLAGS, cwd=tmp_path)
    one_error_line(result, "is not a staging folder of simgen reid")
    assert names(stage) == [BUILD_MARKER, "scene.json"] and names(tmp_path) == [".R.partial"]


# --- defect 6: one writer of an output at a time --------------------------------------------


def test_second_writer_is_refused_naming_the_lock_holder(scene, tmp_path):
    stage = mark(tmp_path / ".RR.partial")
    lock = StageLock.acquire(stage)
    try:
        result = simgen("reid", str(scene), "--out", "RR", *FLAGS, cwd=tmp_path)
    finally:
        lock.release()
    one_error_line(result, f"another simgen reid export (pid {os.getpid()}) is writing "
                           ".RR.partial")
    assert names(tmp_path) == [".RR.partial"] and names(stage) == [".lock", REID_MARKER]


def big_scene(scene: Path, folder: Path) -> Path:
    """The scene with four more sequences: an export of every frame takes a while."""
    shutil.copytree(scene, folder)
    for n in range(2, 6):
        shutil.copytree(folder / "seq_00", folder / f"seq_{n:02d}")
    return folder


def test_two_exports_at_once_one_wins_and_the_other_exits_2(scene, tmp_path):
    big = big_scene(scene, tmp_path / "big")
    env = {**os.environ, "PYTHONPATH": str(ROOT)}

    def args(out: str) -> list[str]:
        return [sys.executable, "-m", "simgen.cli", "reid", big.name, "--out", out,
                "--frame-step", "1", *FLAGS]

    procs = [subprocess.Popen(args("RR"), cwd=tmp_path, env=env, stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True) for _ in range(2)]
    results = [(proc, *proc.communicate(timeout=300)) for proc in procs]
    assert sorted(proc.returncode for proc in procs) == [0, 2], [r[2] for r in results]
    winner = next(proc for proc in procs if proc.returncode == 0)
    loser_err = next(err for proc, _, err in results if proc.returncode == 2).strip()
    assert loser_err.count("\n") == 0 and loser_err.startswith("simgen reid: error: "), loser_err
    assert (f"another simgen reid export (pid {winner.pid}) is writing .RR.partial" in loser_err
            or "output exists: RR" in loser_err or "output folder exists: RR" in loser_err), loser_err
    assert names(tmp_path) == ["RR", "big"]  # no staging folder, lock or backup left
    alone = subprocess.run(args("ALONE"), cwd=tmp_path, env=env, capture_output=True, text=True)
    assert alone.returncode == 0, alone.stderr
    assert all_files(tmp_path / "RR") == all_files(tmp_path / "ALONE")  # a whole set, not a mix


# --- defect 7: a source rebuilt while it is read --------------------------------------------


def swap_on_first_read(monkeypatch, source: Path, replacement: Path | None) -> None:
    """Make the export's first frame read replace `source` as a build's publish does (the old
    folder renamed away, the new one renamed in; `replacement` None: nothing renamed in yet)."""
    real, calls = reid_extract.read_image, []

    def read_image(path, flags, dtype):
        if not calls:
            source.rename(source.with_name(source.name + ".trash"))
            if replacement is not None:
                shutil.copytree(replacement, source)
        calls.append(path)
        return real(path, flags, dtype)

    monkeypatch.setattr(reid_extract, "read_image", read_image)


@pytest.mark.parametrize("mid_publish", [False, True])
def test_a_source_rebuilt_during_the_read_is_an_error(scene, tmp_path, monkeypatch, mid_publish):
    source = shutil.copytree(scene, tmp_path / "big")
    rebuilt = make_scene(tmp_path / "other" / "big", seed=1)
    swap_on_first_read(monkeypatch, source, None if mid_publish else rebuilt)
    out = tmp_path / "R"
    with pytest.raises(UserError, match=r"dataset .*big changed while it was read") as info:
        export_reid([source], out, TEST_CONFIG, progress=False)
    assert "\n" not in str(info.value)
    assert not out.exists() and not (tmp_path / ".R.partial").exists()


def test_a_scene_json_rewritten_during_the_read_is_an_error(scene, tmp_path, monkeypatch):
    source = shutil.copytree(scene, tmp_path / "big")
    existing = tmp_path / "R"
    export_reid([scene], existing, TEST_CONFIG, progress=False)
    before = all_files(existing)
    real, calls = reid_extract.read_image, []

    def read_image(path, flags, dtype):
        if not calls:
            text = (source / "scene.json").read_text()
            (source / "scene.json").write_text(text.replace('"seed": 0', '"seed": 7'))
        calls.append(path)
        return real(path, flags, dtype)

    monkeypatch.setattr(reid_extract, "read_image", read_image)
    with pytest.raises(UserError, match="changed while it was read"):
        export_reid([source], existing, TEST_CONFIG, overwrite=True, progress=False)
    assert all_files(existing) == before and names(tmp_path) == ["R", "big"]


def test_an_export_killed_while_writing_its_marker_leaves_a_stage_the_next_one_takes(tmp_path):
    """The marker is written atomically: an export SIGKILLed mid-write leaves its lock and the
    marker's temporary, which the next export clears and takes over; anything else unmarked is
    still refused."""
    from simgen.export.reid_folders import REID_MARKER, _check_ours
    from simgen.io.staging import LOCK_NAME

    stage = tmp_path / ".R.partial"
    stage.mkdir()
    (stage / LOCK_NAME).write_text("99999\n")
    (stage / f".{REID_MARKER}.tmp99999").write_text("simgen-")
    assert [p.name for p in _check_ours(stage)] == [f".{REID_MARKER}.tmp99999"]
    (stage / "mine.txt").write_text("a user's file")
    with pytest.raises(UserError, match="not a staging folder of simgen reid"):
        _check_ours(stage)
