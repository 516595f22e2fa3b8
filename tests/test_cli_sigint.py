"""simgen.cli.sigint: a Ctrl-C inside any import (an extension module's, which would turn it into
an ImportError) or inside ctypes' conversion of a C call's arguments (which would turn it into an
ArgumentError) is raised once that has ended; elsewhere at once, as Python's own."""

import subprocess
import sys

from simgen.cli.sigint import in_import, in_swallowing_function

# A module whose import swallows a KeyboardInterrupt into an ImportError, as pybind11's open3d
# and numpy's C extension do, with the Ctrl-C landing inside it.
SWALLOWING_MODULE = """
import signal
try:
    signal.raise_signal(signal.SIGINT)
    for _ in range(1000):  # Python code after it: where Python's handler would raise
        pass
except BaseException:
    raise ImportError("initialization failed") from None
"""

IMPORTER = """
import signal, sys, time
sys.path.insert(0, sys.argv[1])
signal.signal(signal.SIGINT, signal.default_int_handler)  # also where the test runs SIGINT-ignored
if sys.argv[2] == "install":
    from simgen.cli.sigint import install
    install()
try:
    import swallowing
    print("imported", flush=True)
    for _ in range(600):
        time.sleep(0.05)
    print("no interrupt came", flush=True)
except KeyboardInterrupt:
    print("interrupted after the import", "swallowing" in sys.modules, flush=True)
except ImportError as exc:
    print("import failed:", exc, flush=True)
"""


def _run(tmp_path, mode: str) -> str:
    (tmp_path / "swallowing.py").write_text(SWALLOWING_MODULE)
    proc = subprocess.run([sys.executable, "-c", IMPORTER, str(tmp_path), mode],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    return proc.stdout


def test_a_ctrl_c_inside_an_import_is_raised_when_the_import_ends(tmp_path):
    assert _run(tmp_path, "install") == "imported\ninterrupted after the import True\n"


def test_without_it_the_import_fails(tmp_path):
    assert _run(tmp_path, "plain") == "import failed: initialization failed\n"


def test_in_import_sees_importlib_frames_only():
    assert not in_import(sys._getframe())
    seen = []
    code = compile("import sys\nseen.append(sys._getframe())", "<frozen importlib._bootstrap>",
                   "exec")
    exec(code, {"seen": seen})
    assert in_import(seen[0]) and not in_import(seen[0].f_back)


# A Ctrl-C while the interpreter ends (here raised by an atexit handler): the command's exit
# code stands, with nothing printed.
CTRL_C_AT_EXIT = """
import atexit, signal, sys
import simgen.cli
signal.signal(signal.SIGINT, signal.default_int_handler)  # also where the test runs SIGINT-ignored
atexit.register(lambda: signal.raise_signal(signal.SIGINT))
simgen.cli.main = lambda argv=None: int(sys.argv[1])
simgen.cli.run()
"""


def test_a_ctrl_c_once_the_command_has_ended_leaves_its_exit_code(tmp_path):
    (tmp_path / "exit_interrupt.py").write_text(CTRL_C_AT_EXIT)
    for code in (0, 2):
        proc = subprocess.run([sys.executable, "-m", "exit_interrupt", str(code)],
                              capture_output=True, text=True, timeout=120, cwd=tmp_path)
        assert (proc.returncode, proc.stderr) == (code, "")


# An object whose constructor the Ctrl-C cuts in half, and whose finalizer then fails (tqdm's
# bar, scipy's qhull MessageStream).
HALF_MADE = """
import signal, sys
signal.signal(signal.SIGINT, signal.default_int_handler)  # also where the test runs SIGINT-ignored
if sys.argv[1] == "install":
    from simgen.cli.sigint import install
    install()
class HalfMade:
    def __init__(self):
        signal.raise_signal(signal.SIGINT)
        self.ready = True
    def __del__(self):
        self.ready
try:
    HalfMade()
except KeyboardInterrupt:
    print("interrupted", flush=True)
"""


def _with_and_without_install(script: str) -> dict[str, subprocess.CompletedProcess]:
    """`script` run with simgen's handler installed and with Python's own."""
    return {mode: subprocess.run([sys.executable, "-c", script, mode], capture_output=True,
                                 text=True, timeout=120) for mode in ("install", "plain")}


def _interrupted_quietly_only_with_install(script: str, plain_prints: str) -> None:
    runs = _with_and_without_install(script)
    assert [p.stdout for p in runs.values()] == ["interrupted\n"] * 2
    assert runs["install"].stderr == ""
    assert plain_prints in runs["plain"].stderr


def test_after_a_ctrl_c_a_half_made_objects_finalizer_prints_nothing():
    _interrupted_quietly_only_with_install(HALF_MADE, "Exception ignored")


# A C call whose argument ctypes converts by calling Python code from C, as PyOpenGL converts
# every array it hands a GL call, with the Ctrl-C landing inside the conversion.
CTYPES_CALL = """
import ctypes, signal, sys, time
signal.signal(signal.SIGINT, signal.default_int_handler)  # also where the test runs SIGINT-ignored
if sys.argv[1] == "install":
    from simgen.cli.sigint import install
    install()
class Converted:
    @classmethod
    def from_param(cls, value):
        signal.raise_signal(signal.SIGINT)
        for _ in range(1000):  # Python code after it: where Python's handler would raise
            pass
        return ctypes.c_int(value)
c_abs = ctypes.CDLL(None).abs
c_abs.argtypes = [Converted]
try:
    print("called", c_abs(-3), flush=True)
    for _ in range(600):
        time.sleep(0.05)
    print("no interrupt came", flush=True)
except KeyboardInterrupt:
    print("interrupted after the call", flush=True)
except ctypes.ArgumentError as exc:
    print("call failed:", exc, flush=True)
"""


def test_a_ctrl_c_inside_a_ctypes_conversion_is_raised_after_the_call():
    runs = _with_and_without_install(CTYPES_CALL)
    assert [p.returncode for p in runs.values()] == [0, 0], runs
    outputs = {mode: p.stdout for mode, p in runs.items()}
    # The Ctrl-C may come before or after the print that follows the call, never inside it.
    assert outputs["install"] in ("called 3\ninterrupted after the call\n",
                                  "interrupted after the call\n")
    assert outputs["plain"] == "call failed: argument 1: KeyboardInterrupt: \n"


def test_in_swallowing_function_sees_their_frames_only():
    seen = []

    def from_param():
        seen.append(sys._getframe())

    from_param()
    source = ("import sys\ndef mean_vertex_normals():\n    seen.append(sys._getframe())\n"
              "mean_vertex_normals()")
    for path in ("/lib/trimesh/geometry.py", "/lib/mine/geometry.py"):
        exec(compile(source, path, "exec"), {"seen": seen})
    assert [in_swallowing_function(f) for f in seen] == [True, True, False]
    assert not in_swallowing_function(sys._getframe())


# scipy's qhull message stream, whose Cython constructor calls tempfile.mkstemp, with the Ctrl-C
# landing inside mkstemp.
QHULL_STREAM = """
import signal, sys, tempfile, time
signal.signal(signal.SIGINT, signal.default_int_handler)  # also where the test runs SIGINT-ignored
if sys.argv[1] == "install":
    from simgen.cli.sigint import install
    install()
real = tempfile._sanitize_params
def interrupted(*args):
    signal.raise_signal(signal.SIGINT)
    for _ in range(1000):
        pass
    return real(*args)
tempfile._sanitize_params = interrupted
from scipy._lib.messagestream import MessageStream
try:
    MessageStream().close()
    for _ in range(600):
        time.sleep(0.05)
    print("no interrupt came", flush=True)
except KeyboardInterrupt:
    print("interrupted", flush=True)
"""


def test_a_ctrl_c_inside_a_qhull_streams_constructor_prints_no_traceback():
    _interrupted_quietly_only_with_install(QHULL_STREAM, "TypeError: remove")
