"""A build's child processes: started without the caller's main module, with SIGINT blocked,
dying with their parent.

A Ctrl-C in a terminal sends SIGINT to the whole process group: to the build and to every process
it started. The build owns the interruption (one "interrupted" line, exit 130, its children
stopped, the staging folder kept for --resume); a child that took the signal too would die with a
KeyboardInterrupt traceback of its own (or one logged by a pool's initializer). So every child is
started with SIGINT blocked (the mask is inherited across fork and exec, and Python never
unblocks it), and the parent stops it. In the parent, the steps a KeyboardInterrupt must not cut
in two run with it deferred to their end (sigint_deferred).
"""

from __future__ import annotations

import os
import signal
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from multiprocessing.context import SpawnContext, SpawnProcess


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


@contextmanager
def sigint_blocked() -> Iterator[None]:
    """SIGINT blocked in the calling thread inside the block, so that the processes and threads
    started inside inherit it blocked; a SIGINT that comes meanwhile is delivered once the block
    ends (the caller's KeyboardInterrupt, a moment later). Works in any thread, where
    signal.signal could not be called.

    multiprocessing's resource tracker is started first: starting it (at a process's first spawn
    or semaphore) unblocks SIGINT in the calling thread afterwards, which would undo the block
    for every child started after it."""
    from multiprocessing import resource_tracker

    resource_tracker.ensure_running()
    previous = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, previous)


@contextmanager
def sigint_deferred() -> Iterator[None]:
    """A Ctrl-C (SIGINT) that comes inside the block is raised as KeyboardInterrupt once the
    block ends, not inside it: for steps that a KeyboardInterrupt must not cut in two (a pool
    starting a process and recording it; a library whose imports catch BaseException and so
    would swallow it). The Python handler is swapped for one that notes the signal, so the
    deferral holds whichever thread the kernel hands the signal to (blocking it in this thread
    alone would not: a thread started earlier takes it instead). Python runs signal handlers
    in the main thread only, so elsewhere no KeyboardInterrupt can come and nothing changes;
    nor does it where SIGINT is not Python's to handle (ignored: a background job)."""
    import threading

    previous = signal.getsignal(signal.SIGINT)
    if threading.current_thread() is not threading.main_thread() or not callable(previous):
        yield
        return
    noted: list[int] = []
    signal.signal(signal.SIGINT, lambda signum, _frame: noted.append(signum))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
        if noted:
            signal.raise_signal(signal.SIGINT)  # to the handler it had: KeyboardInterrupt here


class SigintBlockedProcess(SpawnProcess):
    """A spawned process that starts with SIGINT blocked (module docstring): a Ctrl-C is left to
    the parent, which stops it. Blocked at start, so also a process a pool starts from its
    manager thread."""

    def start(self):
        with sigint_blocked():
            super().start()


class SigintBlockedContext(SpawnContext):
    """The spawn context of a build's children: each process starts with SIGINT blocked; its
    Pool's workers too, those a pool starts later to replace one included."""

    Process = SigintBlockedProcess


def stop_pool(pool) -> None:
    """Stop a process pool now: its running tasks are terminated (a build's scenes keep their
    staging folders, for --resume) and nothing more starts. ProcessPoolExecutor has no public
    call for it before Python 3.14 (terminate_workers), hence its process table, read under the
    lock its manager thread holds while it starts a process and records it."""
    with pool._shutdown_lock:
        for process in list((getattr(pool, "_processes", None) or {}).values()):
            process.terminate()
    pool.shutdown(wait=True, cancel_futures=True)
