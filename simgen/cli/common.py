"""What every command line of the project shares: the parser whose usage error is one line, integer
flag types with bounds, the one-line report of bad input and disk problems with the project's exit
codes, and the exit that skips the interpreter's last collections.

`simgen` (simgen.cli), `python -m simgen_dator.cli` and the benchmark scripts (simgen_eval.entry) all
use these, so a bad flag or a full disk reads the same from every entry point:

    exit codes: 0 done, 2 bad input or a disk problem (one line on stderr), 130 interrupted
"""

from __future__ import annotations

import argparse
import gc
import sys
from collections.abc import Callable

from simgen.errors import UserError


class OneLineParser(argparse.ArgumentParser):
    """argparse, but a usage error is one line naming the problem (exit 2)."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message}\n")


def check_utf8_arguments(argv: list[str]) -> None:
    """UserError for an argument that is not UTF-8 text: the OS hands such bytes to Python as
    surrogate escapes, and OpenCV's readers and writers crash on those paths. simgen's own names
    are ASCII, so a dataset path of UTF-8 names (café/) works; undecodable bytes are refused."""
    for arg in argv:
        try:
            arg.encode("utf-8")
        except UnicodeEncodeError:
            raise UserError(f"argument {ascii(arg)} is not UTF-8 text: give paths whose names "
                            "are UTF-8") from None


def integer(text: str) -> int:
    """An argparse type: an integer ("invalid integer 'x'" otherwise)."""
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"invalid integer {text!r}") from None


def bounded_int(lo: int, hi: int, name: str = "integer") -> Callable[[str], int]:
    """An argparse type: an integer in lo..hi, both allowed, checked as the flag is read.
    `name` is what argparse calls the type in some of its messages."""

    def parse(text: str) -> int:
        value = integer(text)
        if not lo <= value <= hi:
            raise argparse.ArgumentTypeError(f"{value} is outside {lo}..{hi}")
        return value

    parse.__name__ = name
    return parse


def at_least(lo: int) -> Callable[[str], int]:
    """An argparse type: an integer of at least `lo`, with no upper bound."""

    def parse(text: str) -> int:
        value = integer(text)
        if value < lo:
            raise argparse.ArgumentTypeError(f"{value} must be at least {lo}")
        return value

    return parse


def describe_os_error(exc: OSError) -> str:
    """An OSError as one line: the reason and the path(s) it concerns."""
    reason = exc.strerror or str(exc) or type(exc).__name__
    paths = [p for p in (exc.filename, exc.filename2) if p is not None]
    return f"{reason}: {' -> '.join(map(str, paths))}" if paths else reason


def report_errors(prog: str, body: Callable[[], int | None]) -> int:
    """Run `body` with the project's exit codes: a UserError becomes `PROG: error: MESSAGE` on
    stderr and its exit code (2), a disk or permission problem (OSError) one line naming the path
    and 2, Ctrl-C `PROG: interrupted` and 130."""
    try:
        return int(body() or 0)
    except UserError as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return 130
    except OSError as exc:  # a disk or permission problem, not a bug: one line naming the path
        print(f"{prog}: error: {describe_os_error(exc)}", file=sys.stderr)
        return 2


def exit_now(code: int) -> None:
    """Exit with `code`, the heap frozen first (gc.freeze) so that the interpreter's last
    collections skip it (after a build they would walk its scene, meshes and geometries
    once more). Objects still referenced are freed as before, atexit handlers run and
    the standard streams are flushed; every file of ours is closed by then. A Ctrl-C from
    here on is ignored (simgen.cli.sigint.ignore_from_now): the exit code is decided."""
    from simgen.cli.sigint import ignore_from_now

    ignore_from_now()
    gc.freeze()
    sys.exit(code)
