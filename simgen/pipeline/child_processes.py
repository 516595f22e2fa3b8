"""A build's child processes: started without the caller's main module, dying with their parent."""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager


@contextmanager
def main_module_hidden() -> Iterator[None]:
    """Spawned children started inside this block do not run the caller's __main__. Python's
    spawn runs the parent's main script in each child, so a user's script that calls
    simgen.build_dataset without an `if __name__ == "__main__":` guard would build again in
    every child (and fail there: a child may not start processes while it starts). Everything
    a build's child runs lives in simgen's own modules."""
    import types

    main = sys.modules["__main__"]
    sys.modules["__main__"] = types.ModuleType("__main__")
    try:
        yield
    finally:
        sys.modules["__main__"] = main


def die_with_parent(parent_pid: int) -> None:
    """A build's child process (a render worker, the scene-file process, a corpus scene) must not
    outlive the build that started it: after a SIGKILL of the main process it would go on
    writing into a folder that a --resume is also writing."""
    import signal

    if sys.platform.startswith("linux"):
        import ctypes

        pr_set_pdeathsig = 1
        ctypes.CDLL(None, use_errno=True).prctl(pr_set_pdeathsig, int(signal.SIGKILL), 0, 0, 0)
    else:
        import threading

        def watch() -> None:
            while os.getppid() == parent_pid:
                time.sleep(0.5)
            os._exit(1)

        threading.Thread(target=watch, daemon=True).start()
    if os.getppid() != parent_pid:  # the parent died before the death signal was armed
        os._exit(1)
