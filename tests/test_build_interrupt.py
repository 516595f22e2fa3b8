"""Ctrl-C in a terminal sends SIGINT to the whole process group: to a single-scene `simgen build`
and to every process it started (its render workers, its scene-files process, multiprocessing's
resource tracker). Whenever it comes, the build ends with the one line "interrupted" and exit
130 (or had finished: exit 0), no process prints a traceback, none outlives the build, and the
staging folder it leaves is finished by --resume."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
from interrupt_helpers import default_sigint, interrupt

# The render workers (--workers 2: one process per sequence) and the scene-files process
# (simgen.io.scene_files): a build this small would make scene.glb and preview.png inline, so the
# decision is overridden; the process it then starts is the real one.
ARGS = ["build", "--rooms", "1", "--seed", "5", "--size", "160x120", "--frames", "12",
        "--sequences", "2", "--workers", "2", "--quiet"]
WITH_SCENE_PROCESS = ("import sys; import simgen.io.scene_files as files; "
                      "files.wants_second_process = lambda *args: True; "
                      "from simgen.cli import run; sys.argv[0] = 'simgen'; run()")


def start_build(out: Path, *extra: str) -> subprocess.Popen:
    """`simgen build` of `out` in a session (and process group) of its own, as a terminal runs it."""
    env = {**os.environ, "PYOPENGL_PLATFORM": "egl"}
    return subprocess.Popen([sys.executable, "-c", WITH_SCENE_PROCESS, *ARGS, "--out", str(out),
                             *extra], cwd=out.parent, env=env, start_new_session=True,
                            preexec_fn=default_sigint, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def check_interrupted(proc: subprocess.Popen, err: str) -> None:
    assert "Traceback" not in err, err
    assert proc.returncode in (0, 130), err
    if proc.returncode == 130:
        lines = err.strip().splitlines()
        assert len(lines) == 1 and lines[0].endswith(": interrupted"), err


def check_resumes(out: Path, proc: subprocess.Popen) -> None:
    """What the interrupted build left: no published folder, and a --resume that finishes it;
    or, where the Ctrl-C came before it staged anything (how soon that is depends on the
    machine and its load), nothing to resume: one line, exit 2."""
    if proc.returncode == 130:
        assert not out.exists()
    staged = (out.parent / f".{out.name}.partial").exists()
    resumed = start_build(out, "--resume")
    _, err = resumed.communicate(timeout=600)
    if proc.returncode == 130 and not staged:
        assert resumed.returncode == 2 and "nothing to resume" in err, err
        assert not out.exists()
        return
    assert resumed.returncode == 0, err
    for seq in ("seq_00", "seq_01"):
        assert (out / seq / ".complete").is_file()
        rows = [ln for ln in (out / seq / "rgb.txt").read_text().splitlines()
                if not ln.startswith("#")]
        assert len(rows) == 12


def wait_for_first_frame(stage: Path, proc: subprocess.Popen) -> None:
    deadline = time.monotonic() + 300
    while not any(stage.glob("seq_0*/rgb/*.png")):
        assert proc.poll() is None, "the build ended before its first frame was seen"
        assert time.monotonic() < deadline, "no frame written in 300 s"
        time.sleep(0.01)


def test_ctrl_c_once_frames_are_written_ends_the_build_in_one_line(tmp_path):
    out = tmp_path / "out"
    proc = start_build(out)
    wait_for_first_frame(tmp_path / ".out.partial", proc)
    err = interrupt(proc)
    assert proc.returncode == 130, err
    check_interrupted(proc, err)
    assert err.strip() == "simgen build: interrupted"
    check_resumes(out, proc)


@pytest.mark.slow
@pytest.mark.parametrize("delay_s", [0.5, 1.5, 3.0])
def test_ctrl_c_at_any_moment_ends_the_build_in_one_line(tmp_path, delay_s):
    out = tmp_path / "out"
    proc = start_build(out)
    time.sleep(delay_s)
    err = interrupt(proc)
    check_interrupted(proc, err)
    check_resumes(out, proc)
