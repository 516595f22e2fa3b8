"""What the bench scripts share: where their results go and how they are written, the record
beside the figures (command, commit, date, the machine and its load), `simgen build` in a fresh
process, and a git revision's tree for the scripts that run older code beside this tree's.

    from bench import common

    common.results_flag(parser)                      # --out DIR, default common.RESULTS
    run = common.run_build(out, "--rooms", "4")      # run.seconds, run.cpu_seconds
    common.write_report(args.out, "name", doc, lines)
"""

from __future__ import annotations

import argparse
import io
import json
import os
import platform
import resource
import shlex
import subprocess
import sys
import tarfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from simgen.errors import UserError
from simgen_eval.entry import StepFailed, report_user_errors, tree_commit

ROOT = Path(__file__).resolve().parents[1]
# Where results go by default: under the current directory and untracked (.gitignore's /out*/),
# so that a trial run leaves the figures the docs quote alone; `--out bench/results` replaces those.
RESULTS = Path("out") / "bench_results"
TRACKED_RESULTS = Path("bench") / "results"


def results_flag(parser: argparse.ArgumentParser, flag: str = "--out") -> None:
    """The flag naming the folder of the results files (default RESULTS)."""
    parser.add_argument(flag, type=Path, default=RESULTS, metavar="DIR",
                        help=f"folder of the results files (default {RESULTS}; "
                             f"{TRACKED_RESULTS} for the figures the docs quote)")


def results_file(name: str) -> Path:
    """The default path of a results file that a script's --out names (RESULTS/NAME)."""
    return RESULTS / name


def check_stem(flag: str, name: str) -> None:
    """UserError unless `name` can be a results file's stem (no folder, not hidden)."""
    if not name or "/" in name or name.startswith("."):
        raise UserError(f"{flag}: {name!r} is not a file stem")


def write_text(path: Path, text: str) -> None:
    """`text` into `path`, its folder made."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)


def write_result_files(folder: Path, name: str, doc: dict, markdown: str, indent: int = 2) -> None:
    """FOLDER/NAME.json (`doc`, indented by `indent`) and FOLDER/NAME.md (`markdown` as it is)."""
    write_text(folder / f"{name}.json", json.dumps(doc, indent=indent) + "\n")
    (folder / f"{name}.md").write_text(markdown)


def write_report(folder: Path, name: str, doc: dict, lines: list[str]) -> None:
    """FOLDER/NAME.json (`doc`) and FOLDER/NAME.md (the report's `lines`), the report printed."""
    text = "\n".join(lines)
    write_result_files(folder, name, doc, text + "\n")
    print(text)


def run_main(prog: str, body: Callable[[], int | None]) -> int:
    """The tail of a script's main(): `body` under simgen_eval.entry.report_user_errors (bad input is
    one line `PROG: error: ...` and exit 2), a failed step, which has printed its own error,
    just its exit code."""
    def quiet_failure() -> int | None:
        try:
            return body()
        except StepFailed as exc:
            return exc.exit_code

    return report_user_errors(prog, quiet_failure)


def command_line(script: str, argv: list[str] | None = None) -> str:
    """The command that ran bench.SCRIPT with `argv` (default: this process's arguments)."""
    return " ".join([f"python -m bench.{script}",
                     *map(shlex.quote, sys.argv[1:] if argv is None else argv)])


def commit() -> str:
    """The commit of this checkout, flagged when its tracked files differ (simgen_eval.entry)."""
    return tree_commit(ROOT)


def utc_now() -> str:
    return time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())


def load_1min() -> float:
    """The 1-minute load average: the machine is shared, and its load bounds the timings."""
    return os.getloadavg()[0]


def load_averages(digits: int = 2, sep: str = " ") -> str:
    """The 1-, 5- and 15-minute load averages as text."""
    return sep.join(f"{x:.{digits}f}" for x in os.getloadavg())


def machine(**loads) -> dict:
    """The machine a result was measured on: its CPUs and Python, with the loads given."""
    return {"cpus": os.cpu_count(), "python": platform.python_version(), **loads}


@dataclass(frozen=True)
class Timed:
    """A finished process, timed from outside."""

    seconds: float
    cpu_seconds: float  # user + system of the process and every process it waited for
    stdout: str


def run_timed(cmd: list[str], what: str, **options) -> Timed:
    """`cmd` in a fresh process (subprocess.run `options`: cwd, env), its output captured.
    UserError `WHAT failed: LAST LINE OF ITS STDERR` when it fails."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, **options)
    seconds = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if proc.returncode != 0:
        lines = proc.stderr.strip().splitlines() or [f"exit code {proc.returncode}"]
        raise UserError(f"{what} failed: {lines[-1]}")
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return Timed(seconds, cpu, proc.stdout)


def build_command(out: Path, *flags: str) -> list[str]:
    """`simgen build FLAGS --out OUT --quiet` in this interpreter."""
    return [sys.executable, "-m", "simgen.cli", "build", *flags, "--out", str(out), "--quiet"]


def run_build(out: Path, *flags: str) -> Timed:
    """`simgen build FLAGS --out OUT` in a fresh process, timed (run_timed)."""
    return run_timed(build_command(out, *flags), " ".join(["simgen build", *flags]))


def written_frames(out: Path, scene: dict) -> int:
    """The colour frames a build of `scene` (its scene.json) wrote under `out`."""
    return sum(len(list((out / s["name"] / "rgb").glob("*.png"))) for s in scene["sequences"])


def module_env() -> dict[str, str]:
    """This process's environment with the checkout first on PYTHONPATH: a child started as
    `python -m bench.NAME` finds the bench package from any working directory."""
    paths = [str(ROOT), *filter(None, os.environ.get("PYTHONPATH", "").split(os.pathsep))]
    return {**os.environ, "PYTHONPATH": os.pathsep.join(paths)}


def revision_tree(rev: str, folder: Path, flag: str) -> Path:
    """The files of git revision `rev` of this checkout in a new `folder` (git archive: nothing
    in the checkout changes); UserError naming `flag` when git cannot export it."""
    archive = subprocess.run(["git", "archive", "--format=tar", rev], cwd=ROOT,
                             capture_output=True)
    if archive.returncode != 0:
        lines = archive.stderr.decode(errors="replace").strip().splitlines() or ["?"]
        raise UserError(f"{flag} {rev}: git archive failed: {lines[-1]}")
    folder.mkdir(parents=True)
    with tarfile.open(fileobj=io.BytesIO(archive.stdout)) as tar:
        tar.extractall(folder, filter="data")
    return folder


def describe_revision(rev: str) -> str:
    """`rev` with its short commit, e.g. 'HEAD (3cb95dd)'."""
    proc = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", rev],
                          capture_output=True, text=True)
    if proc.returncode != 0:
        raise UserError(f"{rev}: not a git revision here")
    short = proc.stdout.strip()
    return rev if short == rev else f"{rev} ({short})"
