"""simgen.io.progress: a Ctrl-C that lands inside tqdm's constructor is raised once the bar is
whole, so that no half-made bar prints its finalizer's traceback after "interrupted"."""

import subprocess
import sys

# The Ctrl-C lands in tqdm.__new__ (as it did in the sweep, in the import its lock makes), before
# __init__ sets the attributes that tqdm.__del__ reads.
SCRIPT = """
import gc, signal, sys
import tqdm.std
signal.signal(signal.SIGINT, signal.default_int_handler)  # also where the test runs SIGINT-ignored
get_lock = tqdm.std.tqdm.get_lock.__func__
def interrupted_get_lock(cls):
    signal.raise_signal(signal.SIGINT)
    return get_lock(cls)
tqdm.std.tqdm.get_lock = classmethod(interrupted_get_lock)
if sys.argv[1] == "progress_bar":
    from simgen.io.progress import progress_bar as make
else:
    make = tqdm.std.tqdm
try:
    make(range(3), disable=True)
    print("no interrupt")
except KeyboardInterrupt:
    print("interrupted")
gc.collect()
"""


def _run(maker: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", SCRIPT, maker], capture_output=True, text=True,
                          timeout=120)


def test_a_ctrl_c_inside_the_constructor_comes_after_it_without_a_traceback():
    proc = _run("progress_bar")
    assert (proc.returncode, proc.stdout, proc.stderr) == (0, "interrupted\n", "")


def test_plain_tqdm_prints_its_finalizers_traceback():
    proc = _run("tqdm")
    assert proc.stdout == "interrupted\n"
    assert "Exception ignored" in proc.stderr and "AttributeError" in proc.stderr
