"""What every child process of a build does first."""

from __future__ import annotations

import os
import sys
import time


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
