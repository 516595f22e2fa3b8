"""A build's scene-wide files, scene.glb and preview.png, made beside the frames.

Generation and the renderer's set-up run on one thread, so on a machine with a second CPU these
files are made in a second process: it imports trimesh and matplotlib while the main process
generates the scene, then exports scene.glb and draws preview.png's first pass (the floor plan,
the figure) while the renderer is set up. Only the preview's sample frames wait for the frames:
they are drawn over the first pass once the last frame is written, so that nothing competes with
the frames for the CPUs (their rasteriser threads and writer threads hold both cores of a 2-CPU
machine, and a process at the lowest priority beside them still slowed them by about as much as
it saved). The process runs at nice 19, not SCHED_IDLE: an idle-class process gets no CPU at
all while other processes keep both cores busy, and the build then waits on it for as long as
they do. The files are the same bytes either way: the same functions make them from the same
scene.json, in either process.
"""

from __future__ import annotations

import gc
import os
import sys
from collections.abc import Callable
from concurrent.futures import Future
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from simgen.io.atomic import write_bytes_atomic

# glTF is +Y-up; the world frame is z-up: (x, y, z) -> (x, z, -y), a -90 degree turn about x.
Z_UP_TO_Y_UP = np.array([[1.0, 0, 0, 0], [0, 0, 1, 0], [0, -1, 0, 0], [0, 0, 0, 1]])


def export_glb(scene: dict, path: Path) -> None:
    """scene.glb in glTF's +Y-up frame, with the frames' materials (simgen.io.scene_gltf):
    every node hangs under a root node `z_up_world` that turns the z-up world into y-up, so
    viewers show the building upright and a reader recovers world coordinates by undoing that
    one rotation."""
    from simgen.catalog.assets import activate_recorded
    from simgen.io.scene_gltf import scene_glb

    activate_recorded(scene)  # the second process registers the scene's user assets itself
    write_bytes_atomic(Path(path), scene_glb(scene, Z_UP_TO_Y_UP))


SECOND_PROCESS_MIN_PIXELS = 100 * 640 * 480  # frames x width x height


def wants_second_process(cpus: int, frames: int, width: int, height: int) -> bool:
    """Whether a build makes its scene files in a second process: where it may use two CPUs and
    renders enough to hide the process's start (about a second of imports; 100 VGA frames take
    1-2 s). A small build makes them inline, sooner than a second process would start."""
    return cpus >= 2 and frames * width * height >= SECOND_PROCESS_MIN_PIXELS


_FRAMES_READY = None  # in the second process: (the frames are on disk, the build gave up)


def _init_process(parent_pid: int, frames_ready, abandoned) -> None:
    global _FRAMES_READY
    from simgen.pipeline.child_processes import die_with_parent

    die_with_parent(parent_pid)
    _FRAMES_READY = (frames_ready, abandoned)
    _lowest_priority()
    # What the files need, imported now, while the main process generates the scene
    import matplotlib.backends.backend_agg  # noqa: F401
    import matplotlib.figure  # noqa: F401
    import trimesh  # noqa: F401

    import simgen.io.preview  # noqa: F401
    import simgen.io.scene_gltf  # noqa: F401
    import simgen.render.meshes  # noqa: F401
    import simgen.render.textures  # noqa: F401

    # The process's exit would otherwise walk those modules' objects in its last collections
    # (about 0.3 s, which the build waits for); frozen, they are skipped (cf. simgen.cli.exit_now)
    gc.freeze()


def _lowest_priority() -> None:
    """The lowest normal priority (nice 19): the frames' threads come first, and the process
    still progresses on a machine that other work keeps busy."""
    try:
        os.nice(19)
    except OSError:  # a sandbox may forbid it: the files are the same either way
        pass


def _ready() -> None:
    """The first call: it starts the process, whose initializer imports what the files need."""


def _preview_when_ready(folder: Path, scene: dict, paths: list, out_path: Path) -> None:
    """preview.png, its first pass drawn at once, its sample frames once they are on disk."""
    from simgen.io.preview import make_preview

    frames_ready, abandoned = _FRAMES_READY

    def wait() -> bool:
        frames_ready.wait()
        return not abandoned.is_set()

    make_preview(folder, scene, paths, out_path, before_frames=wait)


@dataclass
class _Job:
    inline: Callable  # what makes the file in the calling process
    args: tuple
    future: Future | None = None  # in the second process
    done: bool = False


class SceneFiles:
    """Makes scene.glb and preview.png in a second process (started now: it imports while the
    caller generates the scene), or in the calling thread when `second_process` is false, where
    no CPU is to spare. Call export_glb and preview, then frames_ready once the frames are on
    disk, then wait; close in any case. If the second process cannot start or dies (killed, out
    of memory), the files are made in the calling thread instead: they are the same bytes."""

    def __init__(self, second_process: bool):
        self.pool = None
        self.jobs: list[_Job] = []
        self.warned = False
        if second_process:
            self._start()

    def _start(self) -> None:
        from concurrent.futures import ProcessPoolExecutor

        from simgen.pipeline.child_processes import SigintBlockedContext, main_module_hidden

        # spawn, not fork (the caller may hold threads, later EGL), and SIGINT blocked in the
        # child: a Ctrl-C to the process group is the build's to handle
        ctx = SigintBlockedContext()
        try:
            self._on_disk, self._abandoned = ctx.Event(), ctx.Event()
            self.pool = ProcessPoolExecutor(1, mp_context=ctx, initializer=_init_process,
                                            initargs=(os.getpid(), self._on_disk,
                                                      self._abandoned))
            with main_module_hidden():  # the first call starts the process
                self.pool.submit(_ready)
        except OSError as exc:  # no process to be had (a limit): the files are made here
            _warn(f"cannot start a process for scene.glb and preview.png ({exc})")
            self.pool = None

    def _submit(self, job: _Job, remote: Callable) -> None:
        from concurrent.futures.process import BrokenProcessPool

        if self.pool is not None:
            try:
                job.future = self.pool.submit(remote, *job.args)
            except BrokenProcessPool:
                self._lost()  # made here, in wait()
        self.jobs.append(job)

    def _lost(self) -> None:
        if not self.warned:
            _warn("the process making scene.glb and preview.png died (killed, or out of "
                  "memory?): making them here")
            self.warned = True

    def export_glb(self, scene: dict, path: Path) -> None:
        job = _Job(export_glb, (scene, path))
        if self.pool is None:
            export_glb(scene, path)
            job.done = True
        self._submit(job, export_glb)

    def preview(self, folder: Path, scene: dict, paths: list, out_path: Path) -> None:
        """preview.png of `folder`: finished once frames_ready is called (in a second process,
        its first pass is drawn before that)."""
        from simgen.io.preview import make_preview

        self._submit(_Job(make_preview, (folder, scene, paths, out_path)), _preview_when_ready)

    def frames_ready(self) -> None:
        if self.pool is not None:
            self._on_disk.set()

    def wait(self) -> None:
        """Until the files are made (inline: the preview is drawn now); their errors are raised
        here, in the caller."""
        from concurrent.futures.process import BrokenProcessPool

        for job in self.jobs:
            if job.done:
                continue
            if job.future is not None:
                try:
                    job.future.result()
                    job.done = True
                    continue
                except BrokenProcessPool:
                    self._lost()
            job.inline(*job.args)
            job.done = True

    def close(self) -> None:
        """Stop the second process; a preview not yet drawn is given up (after an error)."""
        if self.pool is not None:
            self._abandoned.set()
            self._on_disk.set()
            self.pool.shutdown(cancel_futures=True)


def _warn(text: str) -> None:
    print(f"warning: {text}", file=sys.stderr)
