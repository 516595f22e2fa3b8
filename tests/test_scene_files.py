"""scene.glb and preview.png made in a second process beside the frames (simgen.io.scene_files): the
same bytes as made inline, errors raised in the build, nothing left running after a failure."""

import json
import threading
from dataclasses import replace

import numpy as np
import pytest

from simgen.config import BuildOptions, load_preset
from simgen.io.scene_files import SceneFiles, wants_second_process
from simgen.pipeline.build import build

OPTS = BuildOptions(rooms=2, seed=4, sequences=2, frames=5, width=96, height=72, workers=1)
HANG_S = 900  # longer than any wait of a working close, however loaded the machine


@pytest.fixture(scope="module")
def both_ways(tmp_path_factory):
    """The same build with its scene files made inline and in a second process."""
    root = tmp_path_factory.mktemp("scene_files")
    summaries = {}
    for second in (False, True):
        out = root / f"second_{second}"
        summaries[second] = build(load_preset("default"), OPTS, out, progress=False,
                                  log=lambda s: None, second_process=second)
    return root, summaries


def test_a_second_process_makes_the_same_bytes(both_ways):
    root, summaries = both_ways
    for name in ("scene.glb", "preview.png", "scene.json", "seq_00/rgb/000002.png"):
        inline = (root / "second_False" / name).read_bytes()
        assert inline == (root / "second_True" / name).read_bytes(), name
    for summary in summaries.values():
        assert summary["seconds_steps"]["scene_files"] >= 0.0
        assert not list((root / "second_True").glob("*.tmp*"))


def test_a_failing_file_raises_in_the_caller(both_ways, tmp_path):
    root, _ = both_ways
    scene = json.loads((root / "second_True" / "scene.json").read_text())
    for second in (False, True):
        files = SceneFiles(second)
        try:
            # inline: at once; one line naming the file (simgen.io.atomic.WriteError, an OSError)
            with pytest.raises(OSError, match="cannot write .*missing/scene.glb: No such file"):
                files.export_glb(scene, tmp_path / "missing" / "scene.glb")
                files.wait()
        finally:
            files.close()


def test_closing_gives_up_a_preview_still_waiting_for_frames(both_ways, tmp_path):
    """After a failed build: the preview's process is waiting for seq_00, which never comes."""
    root, _ = both_ways
    scene = json.loads((root / "second_True" / "scene.json").read_text())
    files = SceneFiles(True)
    files.preview(tmp_path, scene, [np.zeros((2, 2))], tmp_path / "preview.png")
    closing = threading.Thread(target=files.close)
    closing.start()
    # A guard against a hang, not a time limit: the process runs at nice 19, so beside other
    # work (two busy loops on two cores) it may take minutes of wall time to wake and stop.
    closing.join(timeout=HANG_S)
    assert not closing.is_alive()  # the process was told to give up, and has stopped
    assert not (tmp_path / "preview.png").exists()


def test_inline_preview_is_drawn_when_waited_for(both_ways, tmp_path):
    root, _ = both_ways
    folder = root / "second_False"
    scene = json.loads((folder / "scene.json").read_text())
    out = tmp_path / "preview.png"
    files = SceneFiles(False)
    files.preview(folder, scene, [np.zeros((2, 2))], out)
    files.frames_ready()
    assert not out.exists()  # not inside the frames' time
    files.wait()
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize(("cpus", "frames", "size", "expected"), [
    (2, 672, (640, 480), True),
    (2, 100, (640, 480), True),
    (2, 99, (640, 480), False),
    (1, 672, (640, 480), False),
    (16, 400, (160, 120), False),
    (16, 1600, (320, 240), True),
])
def test_a_second_process_only_where_it_pays(cpus, frames, size, expected):
    assert wants_second_process(cpus, frames, *size) is expected


def test_small_builds_make_their_files_inline(monkeypatch, tmp_path):
    """The default decides by the build's size: a tiny build starts no process."""
    import simgen.io.scene_files as scene_files

    made = []
    real = scene_files.SceneFiles.__init__

    def record(self, second_process):
        made.append(second_process)
        real(self, second_process)

    monkeypatch.setattr(scene_files.SceneFiles, "__init__", record)
    build(load_preset("default"), replace(OPTS, sequences=1, frames=2), tmp_path / "b",
          progress=False, log=lambda s: None)
    assert made == [False]


def test_a_killed_second_process_leaves_the_files_to_the_build(both_ways, tmp_path, capsys):
    """Killed (by the OOM killer, say) before or after the files were asked for: the build makes
    them itself, the same bytes, and says so once."""
    import os
    import signal

    root, _ = both_ways
    built = root / "second_False"
    scene = json.loads((built / "scene.json").read_text())
    paths = [np.array([[0.5, 0.5], [2.0, 1.5]])]
    reference = tmp_path / "reference.png"
    inline = SceneFiles(False)
    inline.preview(built, scene, paths, reference)
    inline.wait()
    for kill_first in (True, False):
        out = tmp_path / f"kill_first_{kill_first}"
        out.mkdir()
        files = SceneFiles(True)
        try:
            pid = files.pool.submit(os.getpid).result()
            if kill_first:
                os.kill(pid, signal.SIGKILL)
            files.export_glb(scene, out / "scene.glb")
            files.preview(built, scene, paths, out / "preview.png")
            if not kill_first:
                os.kill(pid, signal.SIGKILL)
            files.frames_ready()
            files.wait()
        finally:
            files.close()
        assert (out / "scene.glb").read_bytes() == (built / "scene.glb").read_bytes()
        assert (out / "preview.png").read_bytes() == reference.read_bytes()
        err = capsys.readouterr().err
        assert err.count("making them here") == 1, err


def test_a_script_without_a_main_guard_runs_once(tmp_path):
    """Python's spawn runs the parent's main script again in each child: a user's script that
    builds at its top level, with no `if __name__ == "__main__":`, must not build again in the
    scene-file process or in the render processes (it failed there, a child starting processes
    while it starts)."""
    import subprocess
    import sys

    script = tmp_path / "unguarded.py"
    script.write_text(
        "import os\n"
        "from simgen.io.scene_files import SceneFiles\n"
        "import simgen\n"
        "print('top level', flush=True)\n"
        "files = SceneFiles(True)\n"
        "assert files.pool.submit(os.getpid).result() != os.getpid()\n"
        "files.close()\n"
        "simgen.build_dataset('default', 'out', seed=2, rooms=2, sequences=2, frames=3,\n"
        "                     size=(64, 48), workers=2, progress=False)\n"
        "print('built', flush=True)\n")
    proc = subprocess.run([sys.executable, str(script)], cwd=tmp_path, capture_output=True,
                          text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.split() == ["top", "level", "built"], proc.stdout
    assert "Traceback" not in proc.stderr and "warning" not in proc.stderr, proc.stderr
    assert (tmp_path / "out" / "seq_01" / "rgb.txt").is_file()


def _scheduling() -> tuple[int, int]:
    import os

    return os.sched_getscheduler(0), os.nice(0)


def test_the_second_process_is_nice_not_idle_class():
    """At SCHED_IDLE the scene-files process got no CPU while other processes kept both cores
    busy, and a build waited on it for as long as they ran; at nice 19 it still progresses."""
    import os

    files = SceneFiles(True)
    try:
        policy, niceness = files.pool.submit(_scheduling).result(timeout=120)
    finally:
        files.close()
    assert policy == os.SCHED_OTHER
    assert niceness == 19
