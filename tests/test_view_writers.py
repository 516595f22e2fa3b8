"""`simgen view --out X.rrd`: one writer of a recording at a time (the lock `.X.rrd.lock` beside
it), and the temporaries that writers killed mid-write left (`.X.tmpPID.rrd`) removed by the next
run, only those: never a live writer's, never a name simgen did not make. Real processes."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from test_reid_export import make_scene
from writer_race import END_S, one_line, second_while_first_holds, start, two_at_once

pytest.importorskip("rerun")

@pytest.fixture(scope="module")
def scene(tmp_path_factory) -> Path:
    return make_scene(tmp_path_factory.mktemp("viewers") / "scene")


def view(scene: Path, out: Path, *extra: str) -> list[str]:
    return [sys.executable, "-m", "simgen.cli", "view", str(scene), "--out", str(out), "--quiet",
            *extra]


def lock_of(out: Path) -> Path:
    return out.with_name(f".{out.name}.lock")


def wait_for(condition, proc: subprocess.Popen, what: str) -> None:
    deadline = time.monotonic() + END_S
    while not condition():
        assert proc.poll() is None, f"the writer ended (exit {proc.returncode}) before {what}"
        assert time.monotonic() < deadline, f"no {what} in {END_S} s"
        time.sleep(0.002)


def hidden_names(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if p.name.startswith("."))


def test_a_second_writer_exits_2_naming_the_one_writing(scene, tmp_path):
    out = tmp_path / "TT.rrd"
    first, _, err, second = second_while_first_holds(view(scene, out), view(scene, out),
                                                     lock_of(out))
    assert first.returncode == 0, err
    assert second.returncode == 2
    line = one_line(second.stderr)
    assert f"another simgen view (pid {first.pid}) is writing {out}" in line, line
    assert "recording" not in second.stdout
    assert out.stat().st_size > 0
    assert hidden_names(tmp_path) == []  # the lock went with the first


def test_two_writers_at_once_one_wins_the_other_exits_2(scene, tmp_path):
    out = tmp_path / "TT.rrd"
    winner, won, lost, line = two_at_once(view(scene, out))
    # the loser met the winner's lock, or came once the winner had written the recording
    assert (f"(pid {winner.pid}) is writing" in line
            or f"output exists: {out} (use --overwrite" in line), line
    assert f"recording {out}" in won and not lost
    assert hidden_names(tmp_path) == []


KILLED_WRITER = """
import os, signal, sys
from simgen.io.atomic import atomic_path
with atomic_path(sys.argv[1]) as tmp:
    tmp.write_bytes(b"half a recording")
    os.kill(os.getpid(), signal.SIGKILL)
"""

LIVE_WRITER = """
import sys
from simgen.io.atomic import atomic_path
with atomic_path(sys.argv[1]) as tmp:
    tmp.write_bytes(b"being written")
    print(tmp.name, flush=True)
    sys.stdin.read()
"""


def dead_pid() -> int:
    proc = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True, check=True)
    return int(proc.stdout)


def test_the_next_run_removes_what_a_killed_writer_left_and_nothing_else(scene, tmp_path):
    out = tmp_path / "R.rrd"
    killed = subprocess.run([sys.executable, "-c", KILLED_WRITER, str(out)])
    assert killed.returncode == -signal.SIGKILL
    torn = tmp_path / f".R.tmp{dead_pid()}.rrd"  # another dead writer's
    torn.write_bytes(b"torn")
    left = [n for n in hidden_names(tmp_path) if n.startswith(".R.tmp")]
    assert len(left) == 2  # the killed writer's and the planted one
    live = subprocess.Popen([sys.executable, "-c", LIVE_WRITER, str(out)], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, text=True)
    try:
        live_name = live.stdout.readline().strip()
        foreign = [".R.tmp0123.rrd", ".R.tmpabc.rrd", f".R.tmp{dead_pid()}.rrd.bak",
                   f".S.tmp{dead_pid()}.rrd", f".R.tmp{dead_pid()}.png"]
        for name in foreign:
            (tmp_path / name).write_bytes(b"not simgen's")
        linked = tmp_path / f".R.tmp{dead_pid()}.rrd"
        linked.symlink_to(tmp_path / "elsewhere")
        done = subprocess.run(view(scene, out, "--overwrite"), capture_output=True, text=True,
                              timeout=END_S)
        assert done.returncode == 0, done.stderr
        assert f"recording {out}" in done.stdout
        assert hidden_names(tmp_path) == sorted([live_name, linked.name, *foreign])
    finally:
        live.communicate("", timeout=END_S)
    assert live.returncode == 0
    assert out.read_bytes() == b"being written"  # the live writer finished after the view


def test_a_view_killed_while_writing_then_rerun_leaves_nothing_hidden(scene, tmp_path):
    """SIGKILL once its temporary appears (or, when it finished first, after it): either way
    the rerun with --overwrite succeeds and nothing hidden stays beside the recording."""
    out = tmp_path / "R.rrd"
    run = start(view(scene, out))
    deadline = time.monotonic() + END_S
    while run.poll() is None and not any(n.startswith(".R.tmp") for n in hidden_names(tmp_path)):
        assert time.monotonic() < deadline
        time.sleep(0.001)
    run.kill()
    run.communicate(timeout=END_S)
    again = subprocess.run(view(scene, out, "--overwrite"), capture_output=True, text=True,
                           timeout=END_S)
    assert again.returncode == 0, again.stderr
    assert hidden_names(tmp_path) == []
    assert out.stat().st_size > 0


def test_a_lock_name_that_is_a_link_is_refused_and_its_target_untouched(scene, tmp_path):
    out, target = tmp_path / "R.rrd", tmp_path / "precious"
    target.write_bytes(b"keep me")
    lock_of(out).symlink_to(target)
    refused = subprocess.run(view(scene, out), capture_output=True, text=True, timeout=END_S)
    assert refused.returncode == 2
    assert "is a symbolic link" in one_line(refused.stderr)
    assert target.read_bytes() == b"keep me" and not out.exists()
