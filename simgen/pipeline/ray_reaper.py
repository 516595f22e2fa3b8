"""The reaper of a local Ray: the Ray that `simgen build --executor ray` starts for itself must not
outlive the build, whether it ends, is interrupted or is SIGKILLed.

Ray ties its GCS server and raylet to the process that started them, but not the agents the
raylet starts (DashboardAgent, RuntimeEnvAgent): after the build dies they wait on a GCS that is
gone for minutes, and a scene worker caught between may go on too. So before Ray starts, the
build starts a reaper: a small process in a session of its own (a Ctrl-C to the build's group
does not reach it) that reads a pipe only the build writes to. Every process Ray starts inherits
an environment variable with a token of this build; when the pipe ends (the build finished,
was interrupted, or was killed: the kernel closes it either way) the reaper SIGKILLs every
process of this user whose environment carries the token, until none has been seen for QUIET_S,
and exits. While the build runs it also notes those processes (pid and start time) every LOOK_S:
a process whose environment can no longer be read at the end (a title written over it, an
exec under way) is killed all the same, and a pid used again by another process is not.

An external cluster (--ray-address) is not the build's to stop: no reaper is started for it.
Where /proc is missing (not Linux) the reaper finds nothing and only exits.
"""

from __future__ import annotations

import os
import secrets
import select
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

MARKER_VAR = "SIMGEN_RAY_REAPER_TOKEN"
SWEEP_S = 30.0  # the longest a reaper keeps killing (processes Ray was starting meanwhile)
QUIET_S = 1.0  # how long no marked process may be seen before the sweep ends
LOOK_S = 0.5  # how often the reaper notes the marked processes while the build runs
REAPER_EXIT_S = 10.0  # how long the build waits for its reaper after a clean shutdown


def marked_processes(token: str, proc: Path = Path("/proc")) -> list[int]:
    """The pids of this user's processes whose initial environment holds MARKER_VAR=token (the
    others' environments cannot be read, and are skipped)."""
    entry = f"{MARKER_VAR}={token}".encode()
    pids = []
    for folder in proc.glob("[0-9]*"):
        try:
            environ = (folder / "environ").read_bytes()
        except OSError:  # gone meanwhile, or not ours
            continue
        if entry in environ.split(b"\0"):
            pids.append(int(folder.name))
    return sorted(pid for pid in pids if pid != os.getpid())


def start_time(pid: int, proc: Path = Path("/proc")) -> str | None:
    """The start time of a live process (clock ticks after boot, /proc/PID/stat's 22nd field);
    None when it is gone or a zombie (dead, waiting to be reaped)."""
    try:
        stat = (proc / str(pid) / "stat").read_text()
    except OSError:
        return None
    fields = stat[stat.rindex(")") + 2:].split()  # after "pid (name) "
    return None if fields[0] in ("Z", "X") else fields[19]


def note(token: str, known: dict[int, str], proc: Path = Path("/proc")) -> None:
    """Add the marked processes running now to `known` (pid -> start time)."""
    for pid in marked_processes(token, proc):
        started = start_time(pid, proc)
        if started is not None:
            known.setdefault(pid, started)


def to_kill(token: str, known: dict[int, str], proc: Path = Path("/proc")) -> set[int]:
    """The marked processes, and the noted ones that still run (the same start time)."""
    alive = {pid for pid, started in known.items() if start_time(pid, proc) == started}
    return set(marked_processes(token, proc)) | alive


def sweep(token: str, known: dict[int, str] | None = None, limit_s: float = SWEEP_S,
          quiet_s: float = QUIET_S) -> int:
    """SIGKILL the processes `to_kill` finds until it has found none for `quiet_s` (or
    `limit_s` has passed); returns how many were killed."""
    known = dict(known or {})
    killed, quiet_since, deadline = 0, None, time.monotonic() + limit_s
    while time.monotonic() < deadline:
        pids = to_kill(token, known)
        if pids:
            quiet_since = None
        elif quiet_since is None:
            quiet_since = time.monotonic()
        elif time.monotonic() - quiet_since >= quiet_s:
            break
        for pid in pids:
            try:
                os.kill(pid, signal.SIGKILL)
                killed += 1
            except OSError:  # exited meanwhile
                pass
        time.sleep(0.1)
    return killed


class RayReaper:
    """A running reaper (module docstring): `marking()` is the block in which Ray's processes
    are started (they inherit the token); `close()` ends the pipe, so the reaper sweeps them."""

    def __init__(self):
        self.token = f"{os.getpid()}-{secrets.token_hex(8)}"
        env = {k: v for k, v in os.environ.items() if k != MARKER_VAR}
        self.process = subprocess.Popen(
            [sys.executable, "-m", "simgen.pipeline.ray_reaper", self.token], env=env,
            stdin=subprocess.PIPE, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
            start_new_session=True, close_fds=True)

    @contextmanager
    def marking(self) -> Iterator[None]:
        """Processes started inside carry the token (this process's own environment again
        without it after)."""
        before = os.environ.get(MARKER_VAR)
        os.environ[MARKER_VAR] = self.token
        try:
            yield
        finally:
            if before is None:
                os.environ.pop(MARKER_VAR, None)
            else:
                os.environ[MARKER_VAR] = before

    def close(self, wait_s: float = REAPER_EXIT_S) -> None:
        """End the pipe and give the reaper `wait_s` to sweep (it goes on alone after that)."""
        if self.process.stdin is not None and not self.process.stdin.closed:
            self.process.stdin.close()
        try:
            self.process.wait(timeout=wait_s)
        except subprocess.TimeoutExpired:
            pass


def main(argv: list[str]) -> int:
    """`python -m simgen.pipeline.ray_reaper TOKEN`: wait for stdin to end, then sweep."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # only the pipe's end stops it
    token, known, stdin = argv[0], {}, sys.stdin.fileno()
    while True:
        if select.select([stdin], [], [], LOOK_S)[0]:
            if not os.read(stdin, 4096):
                break
        else:
            note(token, known)
    sweep(token, known)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
