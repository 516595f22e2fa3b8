"""simgen.pipeline.ray_reaper on real processes: which it finds, which it kills, and that a noted
process dies even where its environment no longer names the build, while a pid taken by
another process since is left alone."""

import os
import subprocess
import sys
import time

from simgen.pipeline import ray_reaper
from simgen.pipeline.ray_reaper import MARKER_VAR, marked_processes, note, start_time, sweep, to_kill


def _sleeper(token: str | None = None) -> subprocess.Popen:
    env = {k: v for k, v in os.environ.items() if k != MARKER_VAR}
    if token is not None:
        env[MARKER_VAR] = token
    return subprocess.Popen([sys.executable, "-c", "import time; time.sleep(120)"], env=env)


def _killed_by_signal(proc: subprocess.Popen) -> bool:
    return proc.wait(timeout=30) == -9


def test_start_time_of_a_live_process_a_zombie_and_a_gone_one():
    proc = _sleeper()
    try:
        assert start_time(proc.pid) is not None and start_time(proc.pid).isdigit()
        assert start_time(proc.pid) == start_time(proc.pid)
        proc.kill()
        deadline = time.monotonic() + 30
        while start_time(proc.pid) is not None and time.monotonic() < deadline:
            time.sleep(0.02)  # a zombie until waited for
        assert os.path.exists(f"/proc/{proc.pid}")
        assert start_time(proc.pid) is None
    finally:
        proc.wait()
    assert start_time(proc.pid) is None


def test_marked_processes_are_noted_and_swept():
    token = f"{os.getpid()}-test-marked"
    marked, other = _sleeper(token), _sleeper("another-build")
    try:
        assert marked_processes(token) == [marked.pid]
        known = {}
        note(token, known)
        assert known == {marked.pid: start_time(marked.pid)}
        assert sweep(token, known, limit_s=30, quiet_s=0.2) >= 1
        assert _killed_by_signal(marked)
        assert other.poll() is None
    finally:
        for proc in (marked, other):
            proc.kill()
            proc.wait()


def test_a_noted_process_dies_without_the_token_and_a_reused_pid_does_not():
    token = f"{os.getpid()}-test-noted"
    noted, reused = _sleeper(), _sleeper()  # neither carries the token any more
    try:
        known = {noted.pid: start_time(noted.pid), reused.pid: "0"}
        assert to_kill(token, known) == {noted.pid}
        sweep(token, known, limit_s=30, quiet_s=0.2)
        assert _killed_by_signal(noted)
        assert reused.poll() is None
    finally:
        for proc in (noted, reused):
            proc.kill()
            proc.wait()


def test_the_reaper_process_kills_the_marked_processes_when_the_pipe_ends():
    """The real reaper process: what was started inside `marking()` is killed once the pipe
    ends, and the reaper exits."""
    reaper = ray_reaper.RayReaper()
    with reaper.marking():
        child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(120)"])
    try:
        deadline = time.monotonic() + 30
        while not marked_processes(reaper.token) and time.monotonic() < deadline:
            time.sleep(0.05)
        reaper.close(wait_s=60)
        assert _killed_by_signal(child)
        assert reaper.process.poll() == 0
    finally:
        child.kill()
        child.wait()
