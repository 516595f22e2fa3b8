"""Two writers of one output, in real processes, for the writer-lock tests: a second writer that
surely meets the first's lock (the first is stopped while it holds it), and two started at once."""

from __future__ import annotations

import os
import signal
import subprocess
import time
from pathlib import Path

END_S = 120  # a writer of the tests' small inputs takes seconds


def start(argv: list[str]) -> subprocess.Popen:
    return subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def one_line(text: str) -> str:
    lines = text.strip().splitlines()
    assert len(lines) == 1, lines
    return lines[0]


def second_while_first_holds(first_argv: list[str], second_argv: list[str], lock: Path
                             ) -> tuple[subprocess.Popen, str, str, subprocess.CompletedProcess]:
    """Start the first writer, stop it (SIGSTOP) once `lock` holds its pid, run the second, then
    let the first go on: (first, its stdout, its stderr, the second's result)."""
    first = start(first_argv)
    deadline = time.monotonic() + END_S
    try:
        while not (lock.is_file() and lock.read_text().strip() == str(first.pid)):
            assert first.poll() is None, f"the first ended (exit {first.returncode}) unlocked"
            assert time.monotonic() < deadline, f"the first never held {lock} in {END_S} s"
            time.sleep(0.002)
        os.kill(first.pid, signal.SIGSTOP)
        second = subprocess.run(second_argv, capture_output=True, text=True, timeout=END_S)
    finally:
        if first.poll() is None:  # a stopped process has not exited
            os.kill(first.pid, signal.SIGCONT)
    out, err = first.communicate(timeout=END_S)
    return first, out, err, second


def two_at_once(argv: list[str]) -> tuple[subprocess.Popen, str, str, str]:
    """Two writers started together: one exits 0, the other 2 in one line. (the winner, its
    stdout, the loser's stdout, the loser's line)."""
    procs = [start(argv) for _ in range(2)]
    results = [(p, *p.communicate(timeout=END_S)) for p in procs]
    assert sorted(p.returncode for p in procs) == [0, 2], [r[2][-2000:] for r in results]
    (winner, won, _), = [r for r in results if r[0].returncode == 0]
    (_, lost, lost_err), = [r for r in results if r[0].returncode == 2]
    return winner, won, lost, one_line(lost_err)
