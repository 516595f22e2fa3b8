"""simgen.io.atomic: a file is replaced whole or not at all, and no temporary is left behind."""

from __future__ import annotations

import json
import os

import pytest

from simgen.io.atomic import (
    atomic_path,
    temporary_name,
    write_bytes_atomic,
    write_json_atomic,
    write_text_atomic,
)


def test_temporary_name_is_hidden_per_process_and_keeps_the_extension(tmp_path):
    tmp = temporary_name(tmp_path / "scene.glb")
    assert tmp.parent == tmp_path
    assert tmp.name == f".scene.tmp{os.getpid()}.glb"
    assert temporary_name(tmp_path / "last.pt", keep_extension=False).name == \
        f".last.pt.tmp{os.getpid()}"


def test_writers_replace_the_file_and_leave_nothing_else(tmp_path):
    path = tmp_path / "a.json"
    path.write_text("old")
    write_json_atomic(path, {"b": 1, "a": [1.5]}, sort_keys=True)
    assert path.read_text() == '{"a": [1.5], "b": 1}\n'
    write_text_atomic(tmp_path / "t.txt", "text")
    write_bytes_atomic(tmp_path / "b.bin", b"\x00\xff")
    assert (tmp_path / "t.txt").read_text() == "text"
    assert (tmp_path / "b.bin").read_bytes() == b"\x00\xff"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.json", "b.bin", "t.txt"]


def test_a_failing_writer_keeps_the_old_file_and_removes_its_temporary(tmp_path):
    path = tmp_path / "keep.txt"
    path.write_text("old")
    with pytest.raises(RuntimeError, match="disk"), atomic_path(path) as tmp:
        tmp.write_text("half")
        raise RuntimeError("disk full")
    assert path.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["keep.txt"]


def test_non_finite_json_is_refused_before_anything_is_written(tmp_path):
    path = tmp_path / "figures.json"
    with pytest.raises(ValueError):
        write_json_atomic(path, {"x": float("nan")}, allow_nan=False)
    assert list(tmp_path.iterdir()) == []


def test_files_get_the_usual_mode_not_mkstemps_0600(tmp_path):
    old = os.umask(0o022)
    try:
        write_text_atomic(tmp_path / "coco.json", json.dumps({}))
    finally:
        os.umask(old)
    assert (tmp_path / "coco.json").stat().st_mode & 0o777 == 0o644
