"""`simgen reid` under faults: killed exports, sets with no crops, malformed meta.json, flags.

Each case checks the exit code, the one-line message and that files on disk are as before."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from test_reid_export import all_files, make_scene

from simgen.errors import UserError
from simgen.reid_export import clean_stale, process_alive
from simgen.reid_format import SPLITS, read_meta

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def scene(tmp_path_factory) -> Path:
    return make_scene(tmp_path_factory.mktemp("faults") / "scene")


def simgen(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.run([sys.executable, "-m", "simgen.cli", *args], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=300)


def one_error_line(result: subprocess.CompletedProcess, match: str) -> str:
    lines = result.stderr.strip().splitlines()
    assert result.returncode == 2, result.stderr
    assert len(lines) == 1 and lines[0].startswith("simgen reid: error: "), result.stderr
    assert match in lines[0], lines[0]
    return lines[0]


def dead_pid() -> int:
    child = subprocess.Popen([sys.executable, "-c", "pass"])
    child.wait()
    return child.pid


def test_quiet_and_hidden_no_progress(scene, tmp_path):
    quiet = simgen("reid", str(scene), "--out", "A", "--min-pixels", "50", "--quiet", cwd=tmp_path)
    assert quiet.returncode == 0 and quiet.stderr == "", quiet.stderr  # no progress bars
    old = simgen("reid", str(scene), "--out", "B", "--min-pixels", "50", "--no-progress",
                 cwd=tmp_path)
    assert old.returncode == 0 and old.stderr == ""
    assert all_files(tmp_path / "A") == all_files(tmp_path / "B")
    loud = simgen("reid", str(scene), "--out", "C", "--min-pixels", "50", cwd=tmp_path)
    assert "reid scene/seq_00" in loud.stderr  # progress is on by default
    helptext = simgen("reid", "--help", cwd=tmp_path).stdout
    assert "--quiet" in helptext and "--no-progress" not in helptext


def test_stale_partials_of_dead_processes_are_cleaned(scene, tmp_path):
    dead = tmp_path / f".R.partial-{dead_pid()}-x1y2"
    (dead / "_staging").mkdir(parents=True)
    (dead / "_staging" / "half.png").write_bytes(b"x")
    alive = tmp_path / f".R.partial-{os.getpid()}-a1b2"  # a running export: left alone
    alive.mkdir()
    other = tmp_path / f".S.partial-{dead_pid()}-c3"  # another set's: left alone
    other.mkdir()
    result = simgen("reid", str(scene), "--out", "R", "--min-pixels", "50", "--quiet",
                    cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    assert not dead.exists() and alive.is_dir() and other.is_dir()
    assert read_meta(tmp_path / "R")["format"] == "simgen-reid"


def test_interrupted_swap_puts_the_old_set_back(scene, tmp_path):
    # Killed between moving the old set aside and moving the new one in: R is missing and
    # .R.old-PID holds the complete old set.
    first = simgen("reid", str(scene), "--out", "R", "--min-pixels", "50", "--quiet", cwd=tmp_path)
    assert first.returncode == 0
    before = all_files(tmp_path / "R")
    (tmp_path / "R").rename(tmp_path / f".R.old-{dead_pid()}")
    assert clean_stale(tmp_path / "R")
    assert all_files(tmp_path / "R") == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["R"]


def test_sigkilled_export_leaves_nothing_after_the_next_run(scene, tmp_path):
    big = tmp_path / "big"
    shutil.copytree(scene, big)
    for n in range(2, 6):
        shutil.copytree(big / "seq_00", big / f"seq_{n:02d}")
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    args = [sys.executable, "-m", "simgen.cli", "reid", str(big), "--out", "R", "--quiet",
            "--frame-step", "1", "--min-pixels", "50"]
    proc = subprocess.Popen(args, cwd=tmp_path, env=env)
    deadline = time.monotonic() + 120
    partial = []
    while time.monotonic() < deadline and proc.poll() is None:
        partial = [p for p in tmp_path.glob(".R.partial-*") if any(p.rglob("*.png"))]
        if partial:
            break
        time.sleep(0.005)
    assert partial, "the export finished before it could be killed"
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert partial[0].is_dir() and not process_alive(proc.pid)
    result = subprocess.run(args, cwd=tmp_path, env=env, capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["R", "big"]


def test_no_crops_is_refused_and_writes_nothing(scene, tmp_path):
    (tmp_path / "keep").mkdir()
    result = simgen("reid", str(scene), "--out", "new/deeper/R", "--min-pixels", "100000", "--quiet",
                    cwd=tmp_path)
    one_error_line(result, "no crops: every sampled view was dropped")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["keep"]  # not even the parents


def test_no_crops_keeps_an_existing_set(scene, tmp_path):
    assert simgen("reid", str(scene), "--out", "R", "--min-pixels", "50", "--quiet",
                  cwd=tmp_path).returncode == 0
    before = all_files(tmp_path / "R")
    result = simgen("reid", str(scene), "--out", "R", "--min-pixels", "100000", "--overwrite", "--quiet",
                    cwd=tmp_path)
    one_error_line(result, "no crops")
    assert all_files(tmp_path / "R") == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["R"]


@pytest.mark.parametrize(("text", "match"), [
    ("[]", "expected an object, got list"),
    ('"set"', "expected an object, got str"),
    ('{"depth_scale": "abc"}', "depth_scale must be a number in (0, 1e6]"),
    ('{"depth_scale": 0}', "depth_scale must be a number in (0, 1e6]"),
    ('{"depth_scale": true}', "depth_scale must be a number"),
    ('{"depth_scale": NaN}', "non-finite number NaN"),
    ('{"depth_scale": 5000, "x": -Infinity}', "non-finite number -Infinity"),
    ('{"depth_scale": 1e999}', "non-finite number 1e999"),
    ('{"sources": {}}', "sources must be a list"),
    ('{"sources": [{"cameras": []}]}', "sources[0] must be an object"),
    ("{", "corrupt meta.json"),
])
def test_malformed_meta(tmp_path, text, match):
    for split in SPLITS:
        (tmp_path / split).mkdir()
    (tmp_path / "meta.json").write_text(text)
    before = all_files(tmp_path)
    with pytest.raises(UserError) as info:
        read_meta(tmp_path)
    assert match in str(info.value) and "\n" not in str(info.value)
    assert all_files(tmp_path) == before


def test_meta_not_utf8(tmp_path):
    (tmp_path / "meta.json").write_bytes(b'{"depth_scale": "\xff"}')
    with pytest.raises(UserError, match="not UTF-8"):
        read_meta(tmp_path)


def test_meta_of_a_real_set_reads(scene, tmp_path):
    assert simgen("reid", str(scene), "--out", "R", "--min-pixels", "50", "--quiet",
                  cwd=tmp_path).returncode == 0
    meta = read_meta(tmp_path / "R")
    assert meta["depth_scale"] == 5000.0 and json.loads((tmp_path / "R" / "meta.json").read_text())
