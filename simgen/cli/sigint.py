"""A Ctrl-C that lands while a module imports, or while ctypes converts a C call's arguments,
is raised once that has ended.

Extension modules turn a KeyboardInterrupt raised inside their import into an ImportError
(pybind11's "initialization failed" for open3d, numpy's "Error importing numpy"), so a Ctrl-C
at that moment became a traceback and exit 1 instead of simgen's one line and exit 130; and
every command imports its heavy libraries (torch, open3d, cv2, pyrender) lazily, at any moment
of its run. `install()` swaps Python's SIGINT handler for one that raises KeyboardInterrupt as
Python's does, unless the main thread is inside an import (a frame of importlib's bootstrap on
its stack): then a watcher thread waits for the import to end and interrupts the main thread
again (`_thread.interrupt_main`), which raises it there.

ctypes does the same to a KeyboardInterrupt raised in an argument's `from_param`, which it calls
from C: it becomes `ArgumentError("argument 3: KeyboardInterrupt: ")`. PyOpenGL converts every
array it hands a GL call that way, in Python, so a Ctrl-C during a render (pyrender) was a
traceback and exit 1. trimesh's vertex normals catch BaseException around their sparse sums,
log the Ctrl-C as a traceback and go on without it. scipy's qhull (ConvexHull, so BOP's model
diameters and trimesh's convex hulls) makes a MessageStream whose Cython constructor calls
`tempfile.mkstemp`; cut there, the half-made stream's `__dealloc__` prints a TypeError traceback
through sys.excepthook. A frame of such a function on the stack (SWALLOWING_FUNCTIONS) defers
the Ctrl-C in the same way.

Once the Ctrl-C is raised, the finalizers of objects it cut in half (a tqdm bar, scipy's qhull
MessageStream, interrupted inside their constructors) fail as they are freed, and Python would
print each failure ("Exception ignored in: ... Traceback") after simgen's "interrupted" line:
from then on such unraisable exceptions are not printed (`quiet_finalizers`).

`ignore_from_now()` is for a command that has ended, its exit code decided: the interpreter's
finalization puts Python's handlers back to the system default, so a Ctrl-C in its last
moments killed it by SIGINT (exit -2 after exit 0's work); an ignored SIGINT stays ignored.
"""

from __future__ import annotations

import signal
import sys
import threading
import time

IMPORT_FRAMES = ("<frozen importlib._bootstrap", "<frozen importlib._bootstrap_external")
# (function name, end of its file's path or "" for any file): where a KeyboardInterrupt raised
# inside becomes another exception or is caught.
SWALLOWING_FUNCTIONS = (
    ("from_param", ""),  # ctypes calls it from C on each argument of a foreign call
    ("mean_vertex_normals", "trimesh/geometry.py"),  # each holds an `except BaseException`
    ("weighted_vertex_normals", "trimesh/geometry.py"),
    ("mkstemp", "tempfile.py"),  # scipy's MessageStream constructor calls it from Cython
)
POLL_S = 0.01


def in_import(frame) -> bool:
    """True when `frame` or a frame below it runs importlib's bootstrap: an import under way."""
    while frame is not None:
        if frame.f_code.co_filename.startswith(IMPORT_FRAMES):
            return True
        frame = frame.f_back
    return False


def in_swallowing_function(frame) -> bool:
    """True when `frame` or a frame below it runs one of SWALLOWING_FUNCTIONS."""
    while frame is not None:
        code = frame.f_code
        if any(code.co_name == name and code.co_filename.replace("\\", "/").endswith(path)
               for name, path in SWALLOWING_FUNCTIONS):
            return True
        frame = frame.f_back
    return False


def swallows_interrupts(frame) -> bool:
    """True where a KeyboardInterrupt raised now would become another exception (docstring)."""
    return in_import(frame) or in_swallowing_function(frame)


def _interrupt_when_safe(main_id: int) -> None:
    while True:
        frame = sys._current_frames().get(main_id)
        if frame is None:  # the main thread has ended
            return
        if not swallows_interrupts(frame):
            import _thread

            _thread.interrupt_main(signal.SIGINT)
            return
        time.sleep(POLL_S)


def handle_sigint(signum, frame) -> None:
    """The SIGINT handler `install` sets (module docstring)."""
    if swallows_interrupts(frame):
        watcher = threading.Thread(target=_interrupt_when_safe,
                                   args=(threading.main_thread().ident,), daemon=True)
        watcher.start()
        return
    sys.unraisablehook = quiet_finalizers
    raise KeyboardInterrupt


def quiet_finalizers(unraisable) -> None:
    """sys.unraisablehook once the process is interrupted (module docstring): nothing printed."""


def install() -> None:
    """handle_sigint for SIGINT where Python's own handler has it (not where SIGINT is ignored,
    as in a background job, or handled by the embedding program)."""
    if signal.getsignal(signal.SIGINT) is signal.default_int_handler:
        signal.signal(signal.SIGINT, handle_sigint)


def ignore_from_now() -> None:
    """SIGINT ignored for the rest of the process (module docstring), from the main thread."""
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, signal.SIG_IGN)
