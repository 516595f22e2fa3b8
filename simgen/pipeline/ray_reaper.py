"""The reaper of a local Ray: the Ray that `simgen build --executor ray` starts for itself must not
outlive the build, whether it ends, is interrupted or is SIGKILLed.

Ray ties its GCS server and raylet to the process that started them, but not the agents the
raylet starts (DashboardAgent, RuntimeEnvAgent): after the build dies they wait on a GCS that is
gone for minutes, and a scene worker caught between may go on too. So before Ray starts, the
build starts a reaper: a small process in a session of its own (a Ctrl-C to the build's group
does not reach it) that reads a pipe only the build writes to. Every process Ray starts inherits
an environment variable with a token of this build; when the pipe ends (the build finished,
was interrupted, or was killed: the kernel closes it either way) the reaper SIGKILLs every
process of this user whose environment carries the token, until none is left, and exits.

An external cluster (--ray-address) is not the build's to stop: no reaper is started for it.
Where /proc is missing (not Linux) the reaper finds nothing and only exits.
"""

from __future__ import annotations

import os
import secrets
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

MARKER_VAR = "SIMGEN_RAY_REAPER_TOKEN"
SWEEP_S = 30.0  # the longest a reaper keeps killing (processes Ray was starting meanwhile)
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


def sweep(token: str, limit_s: float = SWEEP_S) -> int:
    """SIGKILL the processes that carry `token` until two looks in a row find none (or
    `limit_s` has passed); returns how many were killed."""
    killed, quiet, deadline = 0, 0, time.monotonic() + limit_s
    while quiet < 2 and time.monotonic() < deadline:
        pids = marked_processes(token)
        quiet = 0 if pids else quiet + 1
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
    while sys.stdin.buffer.read(4096):
        pass
    sweep(argv[0])
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
