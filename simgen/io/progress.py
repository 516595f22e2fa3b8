"""Progress bars: tqdm's, made with a Ctrl-C deferred until the bar exists.

tqdm's constructor imports and takes locks before it sets the attributes its `__del__` reads,
so a KeyboardInterrupt raised inside it left a half-made bar whose finalizer printed
"Exception ignored in: tqdm.__del__ ... AttributeError" after simgen's "interrupted" line.
Every bar of simgen, simgen_dator and simgen_eval is made here; the Ctrl-C is raised once
the bar is whole (and the bar is then closed like any other).
"""

from __future__ import annotations


def progress_bar(*args, **kwargs):
    """tqdm(*args, **kwargs), made with SIGINT deferred (simgen.pipeline.child_processes)."""
    from tqdm import tqdm

    from simgen.pipeline.child_processes import sigint_deferred

    with sigint_deferred():
        return tqdm(*args, **kwargs)
