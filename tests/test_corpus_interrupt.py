"""Ctrl-C of a corpus build (`simgen build --scenes N`): SIGINT to its whole process group, as a
terminal sends it, at moments found by polling (its manifest appears; its first scene's process
has started, its staging folder there) and at a fixed early moment (the build still starting
up). Each time the build ends with exit 130 and the one line "interrupted", no process prints a
traceback (a pool's thread included), none outlives it, and --resume finishes the corpus.

And simgen.pipeline.child_processes.sigint_deferred, which those rely on, in real processes."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from interrupt_helpers import END_S, GROUP_GONE_S, default_sigint
from interrupt_helpers import interrupt as interrupt_group
from test_corpus import _session_pids as session_pids  # live ones: zombies have exited

import simgen
from simgen.pipeline.corpus import MANIFEST, read_manifest

BUILD = ["build", "--size", "160x120", "--frames", "12", "--rooms", "1", "--stride", "15",
         "--scenes", "2", "--quiet", "--out", "corpus"]
# after the start: the build still imports its modules (those of its meshes among them, whose
# own imports catch BaseException: a KeyboardInterrupt there would be lost)
EARLY_S = (0.3, 0.5, 0.7)


def start(root: Path, *extra: str) -> subprocess.Popen:
    """The corpus build in a session (and process group) of its own, as a terminal runs it."""
    env = {**os.environ, "PYOPENGL_PLATFORM": "egl"}
    return subprocess.Popen([sys.executable, "-m", "simgen.cli", *BUILD, *extra], cwd=root,
                            env=env, start_new_session=True, preexec_fn=default_sigint,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def wait_until(condition, proc: subprocess.Popen, what: str) -> None:
    deadline = time.monotonic() + END_S
    while not condition():
        assert proc.poll() is None, f"the build ended (exit {proc.returncode}) before {what}"
        assert time.monotonic() < deadline, f"no {what} in {END_S} s"
        time.sleep(0.002)


def interrupt(proc: subprocess.Popen) -> str:
    return interrupt_group(proc, session_pids, "corpus build")


def ended_in_python_start_up(proc: subprocess.Popen, err: str) -> bool:
    """On a slow or loaded machine the Ctrl-C can come while the interpreter itself starts,
    before any of simgen runs: before Python has installed its SIGINT handler (the signal's
    default action ends it, silently), or in Python's own start-up code (`site` reading the
    .pth files, an editable install's among them; runpy finding the module), where Python prints
    the KeyboardInterrupt, with none of simgen's frames, and exits 1 or by the signal."""
    if proc.returncode not in (1, -signal.SIGINT):
        return False
    if not err:
        return proc.returncode == -signal.SIGINT
    lines = err.strip().splitlines()
    simgen_code = f"{Path(simgen.__file__).parent}{os.sep}"
    return lines[0].startswith(("Traceback", "Fatal Python error: init_import_site")) and \
        lines[-1] == "KeyboardInterrupt" and simgen_code not in err


def check_interrupted(proc: subprocess.Popen, err: str) -> None:
    for sign in ("Traceback", "Exception in thread", "Exception ignored"):
        assert sign not in err, err
    assert proc.returncode == 130, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].endswith(": interrupted"), err


def check_resumes(root: Path) -> None:
    resumed = start(root, "--resume")
    out, err = resumed.communicate(timeout=600)
    assert resumed.returncode == 0, err
    assert "built corpus" in out
    entries = read_manifest(root / "corpus" / MANIFEST)
    assert [e["scene"] for e in entries] == ["scene_0000", "scene_0001"]
    assert all((root / "corpus" / e["scene"] / "scene.json").is_file() for e in entries)


def test_ctrl_c_once_the_manifest_appears(tmp_path):
    proc = start(tmp_path)
    wait_until((tmp_path / "corpus" / MANIFEST).is_file, proc, "manifest")
    err = interrupt(proc)
    check_interrupted(proc, err)
    check_resumes(tmp_path)


def test_ctrl_c_once_the_first_scene_process_started(tmp_path):
    proc = start(tmp_path)
    wait_until((tmp_path / "corpus" / ".scene_0000.partial").is_dir, proc, "scene staging folder")
    err = interrupt(proc)
    check_interrupted(proc, err)
    check_resumes(tmp_path)


@pytest.mark.parametrize("early_s", EARLY_S)
def test_ctrl_c_while_the_build_starts_up(tmp_path, early_s):
    proc = start(tmp_path)
    time.sleep(early_s)
    err = interrupt(proc)
    if ended_in_python_start_up(proc, err):
        assert not (tmp_path / "corpus").exists()
        return
    check_interrupted(proc, err)
    if (tmp_path / "corpus").exists():
        check_resumes(tmp_path)


# ---------------------------------------------------------------------------- sigint_deferred

DEFERRED = """
import os, signal, sys, threading
from simgen.pipeline.child_processes import sigint_deferred
how = sys.argv[1]
if how == "ignored":
    signal.signal(signal.SIGINT, signal.SIG_IGN)
def to_this_thread():  # the signal is taken by the thread it is sent to, before this returns
    signal.pthread_kill(threading.get_ident(), signal.SIGINT)
try:
    with sigint_deferred():
        with sigint_deferred():  # nested: the outer one still defers it
            if how == "thread":  # the kernel may hand it to any thread: to another one here
                other = threading.Thread(target=to_this_thread)
                other.start()
                other.join()
            else:
                os.kill(os.getpid(), signal.SIGINT)
            for _ in range(1000):  # bytecodes, where Python would run its handler
                pass
        print("inside", flush=True)
    print("after", flush=True)
except KeyboardInterrupt:
    print("KeyboardInterrupt", flush=True)
print(signal.getsignal(signal.SIGINT) in (signal.default_int_handler, signal.SIG_IGN), flush=True)
"""


@pytest.mark.parametrize("how", ["process", "thread"])
def test_a_sigint_inside_the_block_is_raised_once_it_ends(how):
    run = subprocess.run([sys.executable, "-c", DEFERRED, how], capture_output=True, text=True,
                         timeout=60, preexec_fn=default_sigint)
    assert run.returncode == 0, run.stderr
    assert run.stdout.split() == ["inside", "KeyboardInterrupt", "True"]


def test_an_ignored_sigint_stays_ignored():
    run = subprocess.run([sys.executable, "-c", DEFERRED, "ignored"], capture_output=True,
                         text=True, timeout=60)
    assert run.returncode == 0, run.stderr
    assert run.stdout.split() == ["inside", "after", "True"]


# ---------------------------------------------------------------------------- the local pool

POOL_STARTING = """
import os, signal, sys
from simgen.pipeline import child_processes, executors

started = child_processes.SigintBlockedProcess.start


def start_then_ctrl_c(self):  # a Ctrl-C that comes while the pool starts a process
    with child_processes.sigint_blocked():
        started(self)
        os.kill(os.getpid(), signal.SIGINT)


child_processes.SigintBlockedProcess.start = start_then_ctrl_c
try:
    executors.run_local(abs, [-1, -2], cpus_per_task=1, on_start=lambda: None,
                        on_done=lambda job, result: print("done", job, flush=True))
except KeyboardInterrupt:
    print("interrupted", flush=True)
"""


def test_a_ctrl_c_while_the_pool_starts_a_process_stops_every_one(tmp_path):
    """The pool records a process only once it started: a KeyboardInterrupt between the two
    left one the pool neither stopped nor knew (its manager thread then failed on its pid)."""
    env = {**os.environ, "PYOPENGL_PLATFORM": "egl"}
    proc = subprocess.Popen([sys.executable, "-c", POOL_STARTING], cwd=tmp_path, env=env,
                            start_new_session=True, preexec_fn=default_sigint,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    out, err = proc.communicate(timeout=END_S)
    deadline = time.monotonic() + GROUP_GONE_S
    while session_pids(proc.pid) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert session_pids(proc.pid) == []
    assert proc.returncode == 0, err
    assert out.split() == ["interrupted"], out
    assert err == "", err
