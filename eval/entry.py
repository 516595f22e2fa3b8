"""The tail every `main()` of a script shares: bad input is one line on stderr and its exit code;
the steps that scripts run as commands; and what a benchmark records beside its figures (the
commit it measured, its results files).

    return report_user_errors("reid_ties", lambda: run(args))
"""

from __future__ import annotations

import json
import platform
import subprocess
import time
from pathlib import Path

from simgen.cli.common import report_errors
from simgen.errors import UserError

# `PROG: error: MESSAGE` and the exit code of `simgen` for bad input, disk problems and Ctrl-C.
report_user_errors = report_errors


class StepFailed(UserError):
    """A step's command failed; it has printed its own error, so this one prints nothing."""

    def __init__(self, code: int) -> None:
        super().__init__("")
        self.exit_code = code


def run_step(cmd: list[str], quiet: bool) -> float:
    """Run one step's command (echoed unless `quiet`); its wall seconds. StepFailed with the
    command's exit code when it fails."""
    if not quiet:
        print("$", " ".join(cmd), flush=True)
    start = time.perf_counter()
    code = subprocess.run(cmd).returncode
    if code != 0:
        raise StepFailed(code)
    return time.perf_counter() - start


def cpu_model() -> str:
    """The processor's model name (Linux: /proc/cpuinfo), "" where unknown: float results of
    torch, open3d and llvmpipe may differ in their last bits between processor families."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor()


def tree_commit(root: Path) -> str:
    """The short commit of the checkout at `root`, flagged when its tracked files differ from it;
    "unknown" outside a git checkout."""
    def git(*args: str) -> str:
        return subprocess.run(["git", *args], cwd=root, capture_output=True, text=True,
                              timeout=30).stdout.strip()

    try:
        head = git("rev-parse", "--short", "HEAD")
        dirty = git("status", "--porcelain", "--untracked-files=no")
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    if not head:
        return "unknown"
    return head + (" (with uncommitted changes in the tree)" if dirty else "")


def write_results(folder: Path, name: str, results: dict, lines: list[str]) -> None:
    """A benchmark's FOLDER/NAME.json (the figures) and NAME.md (`lines`, also printed)."""
    folder.mkdir(parents=True, exist_ok=True)
    (folder / f"{name}.json").write_text(json.dumps(results, indent=2) + "\n")
    (folder / f"{name}.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
