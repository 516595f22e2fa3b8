"""`simgen export coco --out DIR`: one writer of DIR at a time (simgen.io.staging.output_lock,
DIR/.lock holding the writer's pid). Two at once: one writes, the other exits 2 in one line
naming the live writer's pid, or, when the first had finished, saying the output exists. Real
processes."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from test_reid_export import make_scene
from writer_race import END_S, one_line, second_while_first_holds, two_at_once


@pytest.fixture(scope="module")
def scene(tmp_path_factory) -> Path:
    return make_scene(tmp_path_factory.mktemp("exporters") / "scene")


def export(scene: Path, out: Path, *extra: str) -> list[str]:
    return [sys.executable, "-m", "simgen.cli", "export", "coco", str(scene), "--out", str(out),
            "--quiet", *extra]


def exported(out: Path) -> list[str]:
    """The files of the export folder; each sequence's file is complete COCO JSON."""
    names = sorted(p.name for p in out.iterdir())
    for name in names:
        assert {"images", "annotations", "categories"} <= set(json.loads((out / name).read_text()))
    return names


def test_a_second_writer_exits_2_naming_the_one_writing(scene, tmp_path):
    out = tmp_path / "TT"
    first, _, err, second = second_while_first_holds(export(scene, out), export(scene, out),
                                                     out / ".lock")
    assert first.returncode == 0, err
    assert second.returncode == 2
    line = one_line(second.stderr)
    assert f"another simgen coco export (pid {first.pid}) is writing {out}" in line, line
    assert "COCO annotations" not in second.stdout
    assert exported(out) == ["seq_00.json", "seq_01.json"]  # the lock went with the first


def test_two_writers_at_once_one_wins_the_other_exits_2(scene, tmp_path):
    out = tmp_path / "TT"
    winner, won, lost, line = two_at_once(export(scene, out))
    # the loser met the winner's lock, or came once the winner had written its files
    assert (f"(pid {winner.pid}) is writing" in line
            or f"output exists: {out / 'seq_00.json'} (use --overwrite" in line), line
    assert f"COCO annotations {out}" in won and not lost
    assert exported(out) == ["seq_00.json", "seq_01.json"]



def test_a_refused_export_leaves_no_folder_and_overwrite_replaces(scene, tmp_path):
    out = tmp_path / "deep" / "TT"
    bad = subprocess.run(export(tmp_path / "missing", out), capture_output=True, text=True,
                         timeout=END_S)
    assert bad.returncode == 2 and not (tmp_path / "deep").exists()
    first = subprocess.run(export(scene, out), capture_output=True, text=True, timeout=END_S)
    assert first.returncode == 0, first.stderr
    again = subprocess.run(export(scene, out), capture_output=True, text=True, timeout=END_S)
    assert again.returncode == 2 and "use --overwrite" in one_line(again.stderr)
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    replaced = subprocess.run(export(scene, out, "--overwrite"), capture_output=True, text=True,
                              timeout=END_S)
    assert replaced.returncode == 0, replaced.stderr
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before  # same bytes, no lock
