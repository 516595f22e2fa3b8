"""The `simgen` command: one subcommand per module.

    simgen/cli/build.py    simgen build    generate and render a scene (or a corpus)
    simgen/cli/reid.py     simgen reid     a ReID set from built scenes
    simgen/cli/export.py   simgen export   a built scene in other tools' formats (simgen.export)
    simgen/cli/view.py     simgen view     a rerun recording of a built scene
    simgen/cli/stats.py    simgen stats    dataset statistics

and the commands of the layers above, which register themselves: `simgen train` (dator),
`simgen localize` and `simgen bench` (eval).

Each module defines its flags and its run function, and a `COMMAND` (simgen.cli.registry.Command)
joining them; the work itself is in the stage modules (simgen.pipeline, simgen.export, ...).
simgen.cli.common holds what every command line shares (the one-line parser, bounded integer
flags, the exit codes). Running a command imports that command's module only, so heavy modules
(GL, pybullet, torch, open3d) load only for the command that needs them and `simgen --help` works
without a GL stack.

simgen names only its own commands (simgen.cli.registry.OWN_COMMANDS). The layers above it, and
any package of yours, add commands through the entry-point group `simgen.commands` in their
pyproject.toml, each naming its Command object:

    [project.entry-points."simgen.commands"]
    mycommand = "mypackage.cli:COMMAND"

    # mypackage/cli.py
    from simgen.cli.registry import Command
    COMMAND = Command(help="what it does", add_arguments=add_my_arguments, run=run_my_command)

Once the package is installed, `simgen mycommand ...` runs it and `simgen --help` lists it.

Exit codes: 0 done, 1 a regression (`simgen bench`) or an internal error, 2 bad input or a disk
problem (one line on stderr naming the flag, file or path), 130 interrupted.
"""

from __future__ import annotations

import sys

__all__ = ["OneLineParser", "describe_os_error", "exit_now", "main", "make_parser", "run"]

# Loaded on first use, not with the package: the `simgen` command imports this package first,
# and a Ctrl-C while the rest imports must reach run()'s handling (one line, exit 130), not
# the interpreter's traceback.
_LAZY = {"main": "simgen.cli.app", "make_parser": "simgen.cli.app",
         "OneLineParser": "simgen.cli.common", "describe_os_error": "simgen.cli.common",
         "exit_now": "simgen.cli.common",
         # `simgen build`'s functions, which scripts and tests import from here
         **dict.fromkeys(("add_build_arguments", "build_request", "default_workers", "run_build"),
                         "simgen.cli.build")}


def __getattr__(name: str):
    if name in _LAZY:
        from importlib import import_module

        return getattr(import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'simgen.cli' has no attribute {name!r}")


def run() -> None:
    """The `simgen` command: main(), then exit_now with its code. A Ctrl-C before a command's
    own handling starts (while its modules import) is the same one line and exit code 130, and
    one while any module imports is raised once the import ends (simgen.cli.sigint)."""
    try:
        from simgen.cli.sigint import install

        install()
        from simgen.cli import main  # through __getattr__: simgen.cli.app's, unless replaced
        from simgen.cli.common import exit_now

        code = main()
    except KeyboardInterrupt:
        from simgen.cli.sigint import ignore_from_now

        ignore_from_now()
        print("simgen: interrupted", file=sys.stderr)
        _forget_keyboard_interrupt()
        sys.exit(130)
    if code == 130:
        _forget_keyboard_interrupt()
    exit_now(code)


def _forget_keyboard_interrupt() -> None:
    """A Ctrl-C that lands in Python code run from C through PyRun_* (some extension modules'
    imports run such code) sets CPython's "unhandled KeyboardInterrupt" flag even though run()
    handles it, and the interpreter would then end itself by SIGINT instead of exiting 130.
    Cleared where this CPython keeps the flag as a global (3.11)."""
    import ctypes

    try:
        ctypes.c_int.in_dll(ctypes.pythonapi, "_Py_UnhandledKeyboardInterrupt").value = 0
    except ValueError:  # another CPython: no such symbol
        pass
