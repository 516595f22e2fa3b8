"""`simgen build`: generate a scene (simgen.pipeline.generate), render its sequences and write
them into a staging folder that is published when complete (simgen.io.staging: its lock,
--resume and an --overwrite that only replaces folders simgen built)."""

from __future__ import annotations

import os
import shutil
import sys
import time
from collections import Counter
from contextlib import nullcontext
from pathlib import Path

import numpy as np

from simgen.config import BuildOptions, Preset
from simgen.errors import UserError
from simgen.io.dataset import FRAME_RATE_HZ, CameraModel, SequenceWriter, frame_timestamp
from simgen.io.staging import (
    COMPLETE_MARKER,
    StageLock,
    check_output,
    disk_error,
    prepare_stage,
    publish,
    stage_in_use,
    staging_dir,
)
from simgen.pipeline.child_processes import (
    SigintBlockedContext,
    die_with_parent,
    main_module_hidden,
    sigint_blocked,
)
from simgen.pipeline.generate import (
    GeneratedScene,
    camera_for,
    generate_scene,
    lights_from_dict,
    scene_to_dict,
    validate_options,
)
from simgen.scene import instances_from_dict, plan_from_dict
from simgen.threads import available_cpus, one_library_thread, single_thread_blas

FRAME_STEPS = ("render", "sensor", "encode", "write", "wait")  # per-frame seconds, summed
WRITER_THREADS = 2  # frames encoded and written at once, beside the rendering
WRITER_BACKLOG = 4  # rendered frames held in memory before the renderer waits for the writer


def make_renderer(scene: dict, camera: CameraModel, antialias: bool | None = None,
                  surface_ids: bool = False):
    from simgen.catalog.assets import activate_recorded
    from simgen.render.renderer import SceneRenderer

    activate_recorded(scene)  # a render worker registers the scene's user assets itself
    if antialias is None:
        antialias = scene["config"]["options"].get("antialias", False)
    colours = {t: (tuple(fc), tuple(wc)) for t, (fc, wc) in scene["room_colours"].items()}
    # [materials] (absent from scenes built before it: flat colours, as they were drawn)
    looks = scene["config"]["preset"].get("materials") or {}
    return SceneRenderer(plan_from_dict(scene), instances_from_dict(scene), colours,
                         lights_from_dict(scene), camera, antialias=antialias,
                         textured=bool(looks.get("textures", False)),
                         wear=float(looks.get("wear", 0.0)),
                         texture_size=int(looks.get("texture_size", 128)),
                         shadows=bool(looks.get("shadows", False)), surface_ids=surface_ids)


class RendererCache:
    """One renderer for the sequences a process renders in turn (same scene, same camera): the
    scene's meshes are built and uploaded once, not once per sequence. Frames do not depend on
    it (a renderer keeps no state between frames)."""

    def __init__(self):
        self.key, self.renderer = None, None

    def get(self, scene: dict, camera: CameraModel, surface_ids: bool = False):
        key = (id(scene), camera, surface_ids)
        if self.key != key:
            self.close()
            self.renderer = make_renderer(scene, camera, surface_ids=surface_ids)
            self.key = key
        return self.renderer

    def close(self) -> None:
        if self.renderer is not None:
            self.renderer.close()
        self.key, self.renderer = None, None


def lower_thread_priority() -> None:
    """Give the calling thread the lowest CPU priority (Linux: nice 19 for this thread alone),
    so that the work beside the rendering takes a core only when the renderer's threads leave it
    idle: a frame's rasterisation waits on its slowest tile thread, and a writer holding that
    core stalls all of it (the default build takes about 15% less time). Elsewhere,
    or where a sandbox forbids it, it does nothing: the outputs are the same either way."""
    if sys.platform.startswith("linux"):
        import threading

        try:
            os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), 19)
        except OSError:
            pass


class ThreadedFrameWriter:
    """A SequenceWriter's frames written on a thread pool while the next frames render: a thread
    encodes and writes one frame's PNGs, and frames.jsonl gets each frame's record in frame order
    once its images are on disk, so after an interruption it still lists exactly the complete
    frames, in order (--resume). At most `backlog` frames wait; a writing error (a full disk)
    comes up in the rendering thread at a later write_frame or at close. Adds to `seconds`:
    encode and write (thread time), wait (the renderer blocked on the writer)."""

    def __init__(self, writer: SequenceWriter, seconds: dict, threads: int = WRITER_THREADS,
                 backlog: int = WRITER_BACKLOG):
        from collections import deque
        from concurrent.futures import ThreadPoolExecutor

        self.writer, self.seconds, self.backlog = writer, seconds, backlog
        self.pool = ThreadPoolExecutor(threads, thread_name_prefix="simgen-writer",
                                       initializer=lower_thread_priority)
        self.pending: deque = deque()

    def write_frame(self, index: int, timestamp: float, rgb: np.ndarray, depth_m: np.ndarray,
                    instance: np.ndarray, pose: np.ndarray, info: dict,
                    depth_gt: np.ndarray | None = None, extras: dict | None = None) -> None:
        future = self.pool.submit(self.writer.write_frame, index, timestamp, rgb, depth_m,
                                  instance, pose, info, depth_gt=depth_gt, record=False,
                                  extras=extras)
        self.pending.append((future, index, timestamp, pose, info))
        while self.pending and (len(self.pending) > self.backlog or self.pending[0][0].done()):
            self._record_first()

    def _record_first(self) -> None:
        future, index, timestamp, pose, info = self.pending[0]
        t = time.perf_counter()
        spent = future.result()
        self.seconds["wait"] += time.perf_counter() - t
        self.pending.popleft()
        for step, sec in spent.items():
            self.seconds[step] += sec
        t = time.perf_counter()
        self.writer.append_record(index, timestamp, pose, info)
        self.seconds["write"] += time.perf_counter() - t

    def close(self) -> None:
        """Wait for every frame and record it."""
        while self.pending:
            self._record_first()
        self.pool.shutdown()

    def abort(self) -> None:
        """After an error or an interrupt: drop the frames not started, let the running ones
        finish, record none of them (a --resume renders them again)."""
        self.pool.shutdown(wait=True, cancel_futures=True)
        self.pending.clear()


def render_sequence(scene: dict, seq_index: int, poses: np.ndarray, profile,
                    camera: CameraModel, folder: Path, progress: bool = True,
                    position: int = 0, timings: dict | None = None,
                    renderers: RendererCache | None = None, streams: tuple[str, ...] = ()) -> int:
    """Render and write the frames of one sequence that are not on disk yet; returns how many
    were rendered, and adds the seconds per FRAME_STEPS to `timings`. Runs in a worker process
    when --workers > 1. `renderers`: the process's RendererCache (None: a renderer of its own);
    `streams`: optional simgen.render.streams to write beside the default ones."""
    from simgen.io.progress import progress_bar
    from simgen.pipeline.light import frame_lighting
    from simgen.render.streams import stream_needs
    from simgen.sensors.stream import SensorStream, sensor_of_scene

    lights = lights_from_dict(scene)
    needs = stream_needs(streams)
    steps = dict.fromkeys(FRAME_STEPS, 0.0)
    sensor = sensor_of_scene(scene)
    writer = SequenceWriter(folder, camera, None if sensor.is_ideal else sensor.to_dict(),
                            depth_gt=not sensor.is_ideal, streams=streams, scene=scene)
    records = writer.completed_frames(limit=len(poses))
    done = len(records)
    todo = range(done, len(poses))
    if todo:
        # the sensor stage after rendering (not for ideal: its output is the renderer's, byte for
        # byte); depth_gt/ keeps the exact depth, the masks stay exact. Saved frames are
        # frame_time(seq, 1) apart on the sensor clock (stride / fps): the blur velocity's and
        # the exposure controller's time step.
        stream = None if sensor.is_ideal else SensorStream(
            sensor, scene["seed"], seq_index, camera.k, frame_time(scene["sequences"][seq_index], 1))
        if stream is not None:
            stream.resume_from(records[-1] if records else None, str(folder / "frames.jsonl"))
        # ideal: the renderer's own small calls on this thread, OpenBLAS's (the meshes' placement
        # at set-up, a frame's camera matrices) and OpenCV's (one RGBA -> RGB a frame). On two,
        # each library's worker spin-waits after every call at normal priority beside the
        # nice-19 writer threads and the scene-files process: OpenCV's was 2% of a default
        # build's CPU, numpy's and scipy's OpenBLAS 1.5% (perf); on one the calls take a few
        # microseconds more.
        with one_library_thread() if stream is None else nullcontext():
            surface_ids = "surface" in needs
            renderer = make_renderer(scene, camera, surface_ids=surface_ids) \
                if renderers is None else renderers.get(scene, camera, surface_ids)
            boxes = object_boxes(scene) if "boxes" in needs else None
            queued = ThreadedFrameWriter(writer, steps)
            try:
                bar = progress_bar(todo, desc=folder.name, unit="frame", position=position, leave=True,
                           disable=not progress, initial=done, total=len(poses))
                for i in bar:
                    lighting = frame_lighting(profile, lights, i, len(poses))
                    t = time.perf_counter()
                    frame = renderer.render(poses[i], lighting, amodal="amodal" in needs)
                    steps["render"] += time.perf_counter() - t
                    rgb, depth, sensed = frame.rgb, frame.depth, {}
                    if stream is not None:
                        t = time.perf_counter()
                        rgb, depth, sensed = stream.apply(i, frame.rgb, frame.depth, poses)
                        steps["sensor"] += time.perf_counter() - t
                    info = {"lighting": lighting,
                            "visible": {str(k): v for k, v in frame.visible.items()},
                            "rooms_drawn": list(frame.rooms_drawn), **sensed}
                    extras = frame_extras(frame, poses, i, boxes)
                    info.update(writer.frame_record(writer.frame_data(
                        rgb, depth, frame.instance, poses[i], extras=extras)))
                    queued.write_frame(i, frame_time(scene["sequences"][seq_index], i), rgb,
                                       depth, frame.instance, poses[i], info,
                                       depth_gt=None if stream is None else frame.depth,
                                       extras=extras)
                queued.close()
            finally:
                queued.abort()  # nothing left to do after close
                writer.close()
                if renderers is None:
                    renderer.close()
    writer.finish(limit=len(poses))
    (folder / COMPLETE_MARKER).write_text("")
    if timings is not None:
        for step, sec in steps.items():
            timings[step] = timings.get(step, 0.0) + sec
    return len(todo)


def object_boxes(scene: dict) -> dict:
    """id -> (lo, hi): each instance mesh's bounds in its own frame (the boxes stream)."""
    from simgen.render.meshes import object_box

    return {inst.id: object_box(inst) for inst in instances_from_dict(scene)}


def frame_extras(frame, poses: np.ndarray, i: int, boxes: dict | None) -> dict:
    """The FrameData fields of frame i that optional streams read (None where not made)."""
    return {"surface": frame.surface, "next_pose": poses[i + 1] if i + 1 < len(poses) else None,
            "amodal": frame.amodal, "object_boxes": boxes}


def frame_time(sequence: dict, i: int) -> float:
    """Timestamp of saved frame i of a scene.json sequence on its sensor clock."""
    return frame_timestamp(i, sequence.get("fps", FRAME_RATE_HZ), sequence.get("stride", 1))


def frames_on_disk(folder: Path, camera: CameraModel, total: int, sensor=None,
                   streams: tuple[str, ...] = ()) -> int:
    """How many leading frames of a staged sequence are complete. Repairs the folder to that
    prefix (frames.jsonl truncated, the TUM lists and the complete marker rewritten or
    removed), so a sequence another writer or an interruption left inconsistent is finished
    from where it is consistent. `sensor`: the scene's simgen.sensors.SensorModel (None: ideal);
    `streams`: the optional streams every complete frame must have too."""
    if not folder.is_dir():
        return 0
    noisy = sensor is not None and not sensor.is_ideal
    writer = SequenceWriter(folder, camera, sensor.to_dict() if noisy else None, depth_gt=noisy,
                            streams=streams)
    done = len(writer.completed_frames(limit=total))
    marker = folder / COMPLETE_MARKER
    if done == total:
        writer.finish(limit=total)
        marker.write_text("")
    else:
        marker.unlink(missing_ok=True)
    return done


def _render_job(job: tuple[tuple, tuple[str, ...]], renderers: RendererCache | None = None
                ) -> tuple[int, dict]:
    """One sequence: (render_sequence's positional arguments, the optional streams)."""
    args, streams = job
    timings: dict = {}
    return render_sequence(*args, timings=timings, renderers=renderers, streams=streams), timings


def _init_worker(parent_pid: int) -> None:
    import threading

    from tqdm import tqdm

    die_with_parent(parent_pid)
    # tqdm's default lock is a multiprocessing semaphore that a pool worker never releases,
    # which the resource tracker reports as leaked at exit; a thread lock is all a worker needs.
    tqdm.set_lock(threading.RLock())


def finished_build(out: Path, preset: Preset, options: BuildOptions,
                   streams: tuple[str, ...] = ()) -> bool:
    """True when `out` is a complete simgen build of these options (the same scene.json config
    and user assets, every sequence marked complete, the optional streams written) and no build
    of it is staged: what a --resume has nothing to do for."""
    import json

    from simgen.catalog.assets import scene_record
    from simgen.config import same_scene_config, scene_config
    from simgen.io.staging import is_simgen_build, recorded_scene

    if out.is_symlink() or not out.is_dir() or not is_simgen_build(out) \
            or stage_in_use(staging_dir(out)):
        return False
    scene = recorded_scene(out)
    want = json.loads(json.dumps({"config": scene_config(preset, options),
                                  "assets": scene_record(preset).get("assets")}))
    if scene is None or scene.get("assets") != want["assets"] \
            or not same_scene_config(scene.get("config"), want["config"]):
        return False
    from simgen.render.streams import frame_streams

    wanted = [s.folder for s in frame_streams(False, streams) if s.has_files]
    folders = [out / str(seq.get("name")) for seq in scene.get("sequences", [])]
    return all((f / COMPLETE_MARKER).is_file() and all((f / name).is_dir() for name in wanted)
               for f in folders)


def build(preset: Preset, options: BuildOptions, out: Path, *, resume: bool = False,
          overwrite: bool = False, progress: bool = True, log=print,
          second_process: bool | None = None, streams: tuple[str, ...] = ()) -> dict:
    """Generate the scene and render its sequences into `out`. `second_process`: make scene.glb
    and preview.png in a second process beside the frames (simgen.io.scene_files; by default when
    this process may use two CPUs or more); the files are the same either way.

    `streams`: optional per-frame streams to write beside rgb, depth and instance (and depth_gt,
    written whenever the sensor is not ideal), by their simgen.render.streams names, e.g.
    ("normals",): each a folder of the sequence (seq_XX/normals/000000.png, ...), read back by
    simgen.io.dataset.Sequence.stream(name, i). Off by default; naming a default stream changes
    nothing, an unknown name is a UserError naming the known ones."""
    from simgen.io.scene_files import SceneFiles, wants_second_process
    from simgen.render.streams import check_streams

    out = Path(out)
    streams = check_streams(streams)
    validate_options(options)
    if resume and not overwrite and finished_build(out, preset, options, streams):
        log(f"nothing to resume: {out} is complete")
        return {"out": str(out), "frames_rendered": 0, "complete": True}
    check_output(out, resume, overwrite)
    t0 = time.perf_counter()
    if second_process is None:  # before generation: without --frames, 100 a sequence is assumed
        second_process = wants_second_process(available_cpus(),
                                              options.sequences * (options.frames or 100),
                                              options.width, options.height)
    # its process leaves a Ctrl-C to this one (child_processes)
    with sigint_blocked() if second_process else nullcontext():
        files = SceneFiles(second_process)
    try:
        # Generation's matrix products are small: on two threads OpenBLAS's second thread
        # spin-waits after each one, at normal priority, on the core where the scene-files
        # process (at nice 19) imports meanwhile: about 2% of a default build's CPU.
        with single_thread_blas():
            gen = generate_scene(preset, options)
        scene = scene_to_dict(gen, preset, options)
        stage = staging_dir(out)
        try:
            existed = stage_in_use(stage)
            stage.mkdir(parents=True, exist_ok=True)
            lock = StageLock.acquire(stage)
        except OSError as exc:
            raise disk_error(exc, stage) from None
        try:
            try:
                check_output(out, resume, overwrite, stage_exists=existed)
                prepare_stage(stage, scene, resume, existed)
            except UserError as exc:
                # leave nothing behind: this build made the folder a moment ago (a disk error
                # keeps it, and disk_error below says where)
                if not existed and not isinstance(exc, OSError):
                    shutil.rmtree(stage, ignore_errors=True)
                raise
            summary = _build_in_stage(gen, scene, preset, options, stage, out, progress, t0,
                                      files, streams)
        except OSError as exc:
            raise disk_error(exc, stage) from None
        finally:
            files.close()  # nothing is left writing in the stage
            lock.release()
    finally:
        files.close()
    log(format_summary(summary))
    return summary


def _build_in_stage(gen: GeneratedScene, scene: dict, preset: Preset, options: BuildOptions,
                    stage: Path, out: Path, progress: bool, t0: float, files,
                    streams: tuple[str, ...] = ()) -> dict:
    for torn in stage.glob(".scene.tmp*"):  # half-written by an interrupted build
        torn.unlink()
    for torn in ("scene.tmp.glb", "scene.json.tmp"):  # the temporary names of earlier versions
        (stage / torn).unlink(missing_ok=True)
    if not (stage / "scene.glb").exists():
        files.export_glb(scene, stage / "scene.glb")
    t_gen = time.perf_counter() - t0
    camera = camera_for(options, preset.trajectory.hfov_deg)
    sensor = preset.sensor.model()
    jobs = []
    for k, seq in enumerate(gen.sequences):
        folder = stage / seq["name"]
        if frames_on_disk(folder, camera, len(gen.poses[k]), sensor, streams) == len(gen.poses[k]):
            continue
        jobs.append(((scene, k, gen.poses[k], seq["_profile"], camera, folder, progress, k),
                     streams))
    files.preview(stage, scene, gen.paths, stage / "preview.png")
    t1 = time.perf_counter()
    rendered, steps = _run_jobs(jobs, options.workers)
    t_render = time.perf_counter() - t1
    t2 = time.perf_counter()
    files.frames_ready()
    files.wait()
    steps = {"generate": t_gen, **steps, "scene_files": time.perf_counter() - t2}
    publish(stage, out)
    per_class = Counter(i.cls for i in gen.instances)
    return {
        "out": str(out), "rooms": len(gen.plan.rooms), "doors": len(gen.plan.doors),
        "instances": len(gen.instances), "instances_per_class": dict(sorted(per_class.items())),
        "sequences": len(gen.sequences), "frames": sum(len(p) for p in gen.poses),
        "frames_rendered": rendered, "seconds_generate": round(t_gen, 2),
        "seconds_render": round(t_render, 2),
        # per step; with --workers > 1 the frame steps are summed over the workers, and encode
        # and write are writer-thread time beside the rendering; scene_files is the time after
        # the frames until scene.glb and preview.png were done
        "seconds_steps": {step: round(sec, 3) for step, sec in steps.items()},
        "seconds_total": round(time.perf_counter() - t0, 2),
        "shortfalls": [short.to_dict() | {"message": short.message()} for short in gen.shortfalls],
    }


def _sum_jobs(results: list[tuple[int, dict]]) -> tuple[int, dict]:
    """Frames rendered and seconds per FRAME_STEPS over the sequences."""
    timings = dict.fromkeys(FRAME_STEPS, 0.0)
    for _, t in results:
        for step, sec in t.items():
            timings[step] += sec
    return sum(n for n, _ in results), timings


def _run_jobs(jobs: list[tuple], workers: int) -> tuple[int, dict]:
    if workers <= 1 or len(jobs) <= 1:
        renderers = RendererCache()
        try:
            return _sum_jobs([_render_job(j, renderers) for j in jobs])
        finally:
            renderers.close()
    # spawn, not fork: an EGL context must not be shared with a forked child. The workers start
    # with SIGINT blocked: a Ctrl-C interrupts this process, which terminates them.
    with main_module_hidden():
        pool = SigintBlockedContext().Pool(min(workers, len(jobs)), initializer=_init_worker,
                                           initargs=(os.getpid(),))
    try:
        rendered = _sum_jobs(pool.map(_render_job, jobs))
        pool.close()
    except BaseException:
        pool.terminate()
        raise
    finally:
        pool.join()
    return rendered


def _count(n: int, noun: str) -> str:
    return f"{n} {noun}" if n == 1 else f"{n} {noun}s"


def format_summary(s: dict) -> str:
    classes = ", ".join(f"{k} {v}" for k, v in s["instances_per_class"].items())
    fps = s["frames_rendered"] / s["seconds_render"] if s["seconds_render"] > 0 else 0.0
    text = (f"built {s['out']}: {_count(s['rooms'], 'room')}, {_count(s['doors'], 'door')}, "
            f"{_count(s['instances'], 'instance')} ({classes}); "
            f"{_count(s['sequences'], 'sequence')}, {s['frames']} frames "
            f"({s['frames_rendered']} rendered at {fps:.1f} fps); {s['seconds_total']:.1f} s")
    if "seconds_generate" in s:  # where the time went (bench/render.py has the details)
        text += (f" (generation {s['seconds_generate']:.1f} s, frames {s['seconds_render']:.1f} s, "
                 f"scene.glb and preview.png after the frames "
                 f"{s['seconds_steps']['scene_files']:.1f} s)")
    if s.get("shortfalls"):  # the preset asks for more than fits (the summary has the reasons)
        text += (f"\nnote: {_count(len(s['shortfalls']), 'furnishing rule')} placed fewer than "
                 "the preset's minimum: " + ", ".join(
                     f"{x['class']} {x['placed']}/{x['minimum']} (room {x['room']})"
                     for x in s["shortfalls"]))
    if s["instances"] == 0:
        text += ("\nwarning: the scene has 0 instances: every instance mask is 0, and "
                 "`simgen reid` and `simgen localize` have nothing to work with")
    return text
