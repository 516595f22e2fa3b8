"""`simgen build`: the pipeline layout -> furnish -> settle -> light -> trajectory -> render ->
write, with atomic output (a hidden staging folder renamed when complete) and --resume."""

from __future__ import annotations

import json
import shutil
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from simgen import __version__
from simgen.config import BuildOptions, Preset, to_dict
from simgen.dataset import FRAME_RATE_HZ, CameraModel, SequenceWriter
from simgen.errors import UserError
from simgen.scene import Door, FloorPlan, Instance, Room, WallBox

STAGES = ("layout", "furnish", "light", "trajectory", "lighting")
COMPLETE_MARKER = ".complete"


@dataclass
class GeneratedScene:
    plan: FloorPlan
    instances: list[Instance]
    lights: list  # CeilingLight
    sequences: list[dict]  # name, start_room, profile, rooms_visited, min_clearance
    poses: list[np.ndarray]  # per sequence (N, 4, 4)
    paths: list[np.ndarray]  # per sequence, smoothed path xy for the preview
    settle_report: dict


def stage_rngs(seed: int) -> dict[str, np.random.Generator]:
    """One generator per stage, so changing one stage leaves the others' draws unchanged."""
    children = np.random.SeedSequence(seed).spawn(len(STAGES))
    return {name: np.random.default_rng(s) for name, s in zip(STAGES, children, strict=False)}


def camera_for(options: BuildOptions, hfov_deg: float) -> CameraModel:
    return CameraModel.from_fov(options.width, options.height, hfov_deg)


def generate_scene(preset: Preset, options: BuildOptions) -> GeneratedScene:
    from simgen.furnish import furnish
    from simgen.layout import make_floor_plan
    from simgen.light import make_profile, place_lights
    from simgen.settle import settle
    from simgen.trajectory import clearance_grid, plan_trajectory

    rngs = stage_rngs(options.seed)
    plan = make_floor_plan(preset, options.rooms, rngs["layout"])
    placed = furnish(plan, preset, rngs["furnish"])
    instances, report = settle(placed)
    lights = place_lights(plan, preset.lighting)
    grid = clearance_grid(plan, instances)
    sequences, poses, paths = [], [], []
    profiles = list(preset.lighting.profiles)
    first = int(rngs["lighting"].integers(len(profiles)))
    for k in range(options.sequences):
        # Sequences start in different rooms and cycle through the profiles, so two sequences
        # always differ in path and lighting.
        start_room = (k * max(1, len(plan.rooms) // max(options.sequences, 1))) % len(plan.rooms)
        traj = plan_trajectory(plan, instances, preset.trajectory, options.frames, start_room,
                               rngs["trajectory"], grid=grid)
        profile = make_profile(profiles[(first + k) % len(profiles)], plan, lights,
                               preset.lighting, rngs["lighting"])
        sequences.append({"name": f"seq_{k:02d}", "start_room": start_room,
                          "rooms_visited": list(traj.rooms_visited),
                          "min_clearance": round(traj.min_clearance, 4),
                          "profile": profile.to_dict(), "_profile": profile})
        poses.append(traj.poses)
        paths.append(traj.path_xy)
    return GeneratedScene(plan, instances, lights, sequences, poses, paths,
                          {"steps": report.steps, "settled": report.settled,
                           "dropped": list(report.dropped)})


def scene_to_dict(gen: GeneratedScene, preset: Preset, options: BuildOptions) -> dict:
    room_colours = {rp.type: [list(rp.floor_colour), list(rp.wall_colour)]
                    for rp in preset.room_programs}
    return {
        "format": "simgen-scene/1",
        "version": __version__,
        "seed": options.seed,
        # --workers changes how the frames are made, not what they are: left out so that
        # scene.json and --resume do not depend on it.
        "config": {"preset": to_dict(preset),
                   "options": {k: v for k, v in to_dict(options).items() if k != "workers"}},
        "rooms": [r.to_dict() for r in gen.plan.rooms],
        "doors": [d.to_dict() for d in gen.plan.doors],
        "walls": [w.to_dict() for w in gen.plan.walls],
        "wall_thickness": gen.plan.wall_thickness,
        "room_colours": room_colours,
        "lights": [lt.to_dict() for lt in gen.lights],
        "instances": [i.to_dict() for i in gen.instances],
        "sequences": [{k: v for k, v in s.items() if not k.startswith("_")}
                      for s in gen.sequences],
        "settle": gen.settle_report,
    }


def plan_from_dict(scene: dict) -> FloorPlan:
    return FloorPlan(tuple(Room.from_dict(r) for r in scene["rooms"]),
                     tuple(Door.from_dict(d) for d in scene["doors"]),
                     tuple(WallBox.from_dict(w) for w in scene["walls"]),
                     scene["wall_thickness"])


def instances_from_dict(scene: dict) -> list[Instance]:
    return [Instance.from_dict(d) for d in scene["instances"]]


def lights_from_dict(scene: dict) -> list:
    from simgen.light import CeilingLight

    return [CeilingLight(d["id"], d["room"], tuple(d["position"])) for d in scene["lights"]]


def make_renderer(scene: dict, camera: CameraModel, antialias: bool | None = None):
    from simgen.render import SceneRenderer

    if antialias is None:
        antialias = scene["config"]["options"].get("antialias", False)
    colours = {t: (tuple(fc), tuple(wc)) for t, (fc, wc) in scene["room_colours"].items()}
    return SceneRenderer(plan_from_dict(scene), instances_from_dict(scene), colours,
                         lights_from_dict(scene), camera, antialias=antialias)


def render_sequence(scene: dict, seq_index: int, poses: np.ndarray, profile,
                    camera: CameraModel, folder: Path, progress: bool = True,
                    position: int = 0) -> int:
    """Render and write the frames of one sequence that are not on disk yet; returns how many
    were rendered. Runs in a worker process when --workers > 1."""
    from tqdm import tqdm

    from simgen.light import frame_lighting

    lights = lights_from_dict(scene)
    writer = SequenceWriter(folder, camera)
    done = len(writer.completed_frames())
    todo = range(done, len(poses))
    if todo:
        renderer = make_renderer(scene, camera)
        try:
            bar = tqdm(todo, desc=folder.name, unit="frame", position=position, leave=True,
                       disable=not progress, initial=done, total=len(poses))
            for i in bar:
                lighting = frame_lighting(profile, lights, i, len(poses))
                frame = renderer.render(poses[i], lighting)
                writer.write_frame(i, i / FRAME_RATE_HZ, frame.rgb, frame.depth, frame.instance,
                                   poses[i], {"lighting": lighting,
                                              "visible": {str(k): v for k, v in
                                                          frame.visible.items()},
                                              "rooms_drawn": list(frame.rooms_drawn)})
        finally:
            renderer.close()
    writer.finish()
    (folder / COMPLETE_MARKER).write_text("")
    return len(todo)


def _render_job(args) -> int:
    return render_sequence(*args)


def _init_worker() -> None:
    import threading

    from tqdm import tqdm

    # tqdm's default lock is a multiprocessing semaphore that a pool worker never releases,
    # which the resource tracker reports as leaked at exit; a thread lock is all a worker needs.
    tqdm.set_lock(threading.RLock())


def export_glb(gen: GeneratedScene, scene: dict, path: Path) -> None:
    import trimesh

    from simgen.render import instance_mesh, room_structure_mesh

    tm = trimesh.Scene()
    colours = scene["room_colours"]
    for room in gen.plan.rooms:
        fc, wc = colours[room.type]
        tm.add_geometry(room_structure_mesh(room, list(gen.plan.walls), fc, wc),
                        node_name=f"room_{room.id}")
    for inst in gen.instances:
        tm.add_geometry(instance_mesh(inst), node_name=f"instance_{inst.id}_{inst.cls}",
                        transform=inst.pose)
    tmp = path.with_suffix(".tmp.glb")
    tm.export(tmp)
    tmp.rename(path)


def staging_dir(out: Path) -> Path:
    return out.parent / f".{out.name}.partial"


def check_output(out: Path, resume: bool, overwrite: bool) -> None:
    """Refuse to touch existing output unless asked; raises before anything is written."""
    stage = staging_dir(out)
    if out.exists() and not overwrite:
        raise UserError(f"output folder exists: {out} (pass --overwrite to replace it)")
    if stage.exists() and not (resume or overwrite):
        raise UserError(f"an interrupted build exists at {stage}: pass --resume to finish it "
                        "or --overwrite to start over")
    if resume and not stage.exists() and not out.exists():
        raise UserError(f"nothing to resume: no interrupted build at {stage}")
    if out.exists() and not out.is_dir():
        raise UserError(f"output path exists and is not a folder: {out}")


def write_json_atomic(path: Path, data: dict) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(data, indent=1) + "\n")
    tmp.rename(path)


def build(preset: Preset, options: BuildOptions, out: Path, *, resume: bool = False,
          overwrite: bool = False, progress: bool = True, log=print) -> dict:
    out = Path(out)
    check_output(out, resume, overwrite)
    t0 = time.perf_counter()
    gen = generate_scene(preset, options)
    scene = scene_to_dict(gen, preset, options)
    stage = staging_dir(out)
    if stage.exists() and resume:
        old = stage / "scene.json"
        if old.is_file() and json.loads(old.read_text()).get("config") != scene["config"]:
            raise UserError(f"the interrupted build at {stage} used other options or another "
                            "preset: rerun with the same flags, or pass --overwrite")
    elif stage.exists():
        shutil.rmtree(stage)  # --overwrite without --resume: start over
    stage.mkdir(parents=True, exist_ok=True)
    write_json_atomic(stage / "scene.json", scene)
    if not (stage / "scene.glb").exists():
        export_glb(gen, scene, stage / "scene.glb")
    t_gen = time.perf_counter() - t0
    camera = camera_for(options, preset.trajectory.hfov_deg)
    jobs = []
    for k, seq in enumerate(gen.sequences):
        folder = stage / seq["name"]
        if (folder / COMPLETE_MARKER).exists():
            continue
        jobs.append((scene, k, gen.poses[k], seq["_profile"], camera, folder, progress, k))
    t1 = time.perf_counter()
    rendered = _run_jobs(jobs, options.workers)
    t_render = time.perf_counter() - t1
    from simgen.preview import make_preview

    make_preview(stage, scene, gen.paths, stage / "preview.png")
    if out.exists():  # --overwrite: swap only now that the new build is complete
        trash = out.parent / f".{out.name}.old"
        shutil.rmtree(trash, ignore_errors=True)
        out.rename(trash)
        stage.rename(out)
        shutil.rmtree(trash)
    else:
        stage.rename(out)
    per_class = Counter(i.cls for i in gen.instances)
    summary = {
        "out": str(out), "rooms": len(gen.plan.rooms), "doors": len(gen.plan.doors),
        "instances": len(gen.instances), "instances_per_class": dict(sorted(per_class.items())),
        "sequences": len(gen.sequences), "frames": options.frames * len(gen.sequences),
        "frames_rendered": rendered, "seconds_generate": round(t_gen, 2),
        "seconds_render": round(t_render, 2),
        "seconds_total": round(time.perf_counter() - t0, 2),
    }
    log(format_summary(summary))
    return summary


def _run_jobs(jobs: list[tuple], workers: int) -> int:
    if workers <= 1 or len(jobs) <= 1:
        return sum(_render_job(j) for j in jobs)
    import multiprocessing as mp

    # spawn, not fork: an EGL context must not be shared with a forked child.
    pool = mp.get_context("spawn").Pool(min(workers, len(jobs)), initializer=_init_worker)
    try:
        rendered = sum(pool.map(_render_job, jobs))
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
    return (f"built {s['out']}: {_count(s['rooms'], 'room')}, {_count(s['doors'], 'door')}, "
            f"{_count(s['instances'], 'instance')} ({classes}); "
            f"{_count(s['sequences'], 'sequence')}, {s['frames']} frames "
            f"({s['frames_rendered']} rendered at {fps:.1f} fps); {s['seconds_total']:.1f} s")
