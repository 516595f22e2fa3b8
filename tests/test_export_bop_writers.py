"""`simgen export bop` as one writer among others: the lock beside its folder (a second writer
exits 2 naming the first), what killed writers left (removed, or put back, and nothing of another
name), and bad amodal frames refused in one line."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from pids import dead_pid
from test_export_bop import tiny_build
from test_reid_export import all_files
from writer_race import one_line, second_while_first_holds, two_at_once

from simgen.export.bop import (
    MAPPING_FILE,
    MAPPING_FORMAT,
    STAGE_MARKER,
    STAGE_MARKER_TEXT,
    clean_leftovers,
    export_bop,
)

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def built(tmp_path_factory) -> Path:
    return tiny_build(tmp_path_factory.mktemp("bopw") / "scene", ("amodal",), sequences=1,
                      frames=3)


def export(built: Path, out: Path, *extra: str) -> list[str]:
    return [sys.executable, "-m", "simgen.cli", "export", "bop", str(built), "--out", str(out),
            "--quiet", *extra]


def hidden_names(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if p.name.startswith("."))


def test_a_second_writer_exits_2_naming_the_one_writing(built, tmp_path):
    out = tmp_path / "B"
    first, _, err, second = second_while_first_holds(export(built, out), export(built, out),
                                                     tmp_path / ".B.lock")
    assert first.returncode == 0, err
    assert second.returncode == 2
    line = one_line(second.stderr)
    assert f"another simgen bop export (pid {first.pid}) is writing {out}" in line, line
    assert (out / MAPPING_FILE).is_file()
    assert hidden_names(tmp_path) == []  # the lock and the staging went with the first


def test_two_writers_at_once_one_wins_the_other_exits_2(built, tmp_path):
    out = tmp_path / "B"
    winner, won, lost, line = two_at_once(export(built, out))
    assert (f"(pid {winner.pid}) is writing" in line
            or f"output exists: {out} (use --overwrite" in line), line
    assert (out / MAPPING_FILE).is_file() and not lost
    assert hidden_names(tmp_path) == []


def _marked_stage(path: Path, marker_text: str = STAGE_MARKER_TEXT) -> Path:
    path.mkdir()
    (path / STAGE_MARKER).write_text(marker_text)
    (path / "camera.json").write_text("{}")
    return path


def _old_export(path: Path, text: str = "old export") -> Path:
    path.mkdir()
    (path / MAPPING_FILE).write_text(json.dumps({"format": MAPPING_FORMAT}))
    (path / "note.txt").write_text(text)
    return path


def test_what_dead_writers_left_is_removed_or_put_back_and_nothing_else(tmp_path):
    out = tmp_path / "B"
    dead, dead2, dead3, dead4 = (dead_pid() for _ in range(4))
    live = subprocess.Popen([sys.executable, "-c", "import sys; sys.stdin.read()"],
                            stdin=subprocess.PIPE)
    try:
        stage = _marked_stage(tmp_path / f".B.partial{dead}")
        unmarked = tmp_path / f".B.partial{dead2}"
        unmarked.mkdir()
        (unmarked / "mine.txt").write_text("mine")
        wrong_mark = _marked_stage(tmp_path / f".B.partial{dead3}", "something else\n")
        running = _marked_stage(tmp_path / f".B.partial{live.pid}")
        foreign = _marked_stage(tmp_path / ".B.partial-mine")
        old = _old_export(tmp_path / f".B.old{dead}")
        kept = {p: all_files(p) for p in (unmarked, wrong_mark, running, foreign)}
        assert clean_leftovers(out) == sorted([old, stage])
        assert not stage.exists() and not old.exists()
        assert (out / "note.txt").read_text() == "old export"  # put back: B was missing
        assert {p: all_files(p) for p in kept} == kept
        second = _old_export(tmp_path / f".B.old{dead4}", "older")
        assert clean_leftovers(out) == [second] and not second.exists()
        assert (out / "note.txt").read_text() == "old export"  # B there: the older one goes
    finally:
        live.stdin.close()
        live.wait()


def test_the_next_export_deals_with_a_killed_ones_leftovers(built, tmp_path):
    out = tmp_path / "B"
    export_bop(built, out, progress=False)
    before = all_files(out)
    dead = dead_pid()
    out.rename(tmp_path / f".B.old{dead}")  # killed between its two renames
    _marked_stage(tmp_path / f".B.partial{dead}")
    result = subprocess.run(export(built, out, "--overwrite"), capture_output=True, text=True,
                            cwd=ROOT)
    assert result.returncode == 0, result.stderr
    assert all_files(out) == before
    assert hidden_names(tmp_path) == []


@pytest.mark.parametrize("kind", ["zero", "truncated", "garbage"])
def test_a_bad_amodal_frame_is_one_line_naming_it(built, tmp_path, kind):
    copy = tmp_path / "scene"
    shutil.copytree(built, copy)
    frame = sorted((copy / "seq_00" / "amodal").iterdir())[0]
    data = frame.read_bytes()
    frame.write_bytes({"zero": b"", "truncated": data[: len(data) // 2],
                       "garbage": data[:16] + bytes(range(256)) * 4}[kind])
    result = subprocess.run(export(copy, tmp_path / "B"), capture_output=True, text=True,
                            cwd=ROOT)
    assert result.returncode == 2
    line = one_line(result.stderr)
    assert "amodal" in line and str(frame) in line, line
    assert not (tmp_path / "B").exists() and hidden_names(tmp_path) == []
