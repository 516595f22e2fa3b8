"""Process ids for the tests of what killed writers leave: one of a process that has ended."""

from __future__ import annotations

import subprocess
import sys


def dead_pid() -> int:
    """The pid of a Python process that has run and ended (a pid that no process holds now)."""
    child = subprocess.Popen([sys.executable, "-c", "pass"])
    child.wait()
    return child.pid
