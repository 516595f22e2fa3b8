"""Ctrl-C as a terminal sends it, for the interrupt tests: SIGINT to a command's whole process
group, then wait for the command and for every process it started to be gone."""

from __future__ import annotations

import os
import signal
import subprocess
import time
from collections.abc import Callable

import pytest

END_S = 120  # an interrupted command ends in a moment; one that ignored the Ctrl-C goes on
GROUP_GONE_S = 30  # its processes that may outlive it a moment (the resource tracker)


def default_sigint() -> None:
    """preexec_fn: SIGINT handled as in a terminal's foreground job (a shell's background job
    starts with SIGINT ignored)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def group_alive(pgid: int) -> list[int]:
    """[pgid] while any process of the group lives, else []."""
    try:
        os.killpg(pgid, 0)
    except ProcessLookupError:
        return []
    return [pgid]


def interrupt(proc: subprocess.Popen, leftovers: Callable[[int], list[int]] = group_alive,
              what: str = "build") -> str:
    """SIGINT to proc's process group; its stderr, once it has ended and `leftovers(proc.pid)`
    (the processes it started that still live) is empty."""
    os.killpg(proc.pid, signal.SIGINT)
    try:
        _, err = proc.communicate(timeout=END_S)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.communicate()
        pytest.fail(f"an interrupted {what} did not end within {END_S} s")
    deadline = time.monotonic() + GROUP_GONE_S
    while left := leftovers(proc.pid):
        if time.monotonic() > deadline:
            os.killpg(proc.pid, signal.SIGKILL)
            pytest.fail(f"processes of the interrupted {what} outlived it: {left}")
        time.sleep(0.05)
    return err
