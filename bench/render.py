"""Rendering benchmark: simgen's renderer as the default build draws (colour + metric depth +
instance mask in one pass, procedural textures) against pyrender's own pipeline (a colour pass and
a segmentation pass, on the same meshes) and pybullet's TinyRenderer and EGL plugin (each returns
colour, depth and a segmentation mask; the EGL plugin with flat colours and textured, each in its
own process: bench.pybullet_scenes), every pybullet renderer checked to draw the scene (its
depth against simgen's); beside them what materials and sensor models cost: simgen
with flat colours (`--no-textures`), with shadows (`--shadows`), and the default render followed by
each sensor model's per-frame work (`--sensor NAME`, the build's sensor stage; `ideal` has none).
All on the same scene and poses, interleaved frame by frame so that load from other processes hits
all of them alike; then `simgen build --rooms 4` end to end in a fresh process, as the command
line runs it and with `--workers 2`, interleaved `--build-runs` times: the median run's frame rate
against simgen's render rate of the same run, its seconds per phase and step, and the CPU
seconds of its processes with the floor they set (that CPU spread over every core: the shortest
the build could take). Writes OUT/render.{json,md} (--out, default out/bench_results;
--out bench/results for the tracked figures).

    python -m bench.render [--frames 40] [--size 640x480] [--rooms 4] [--skip-build]
                           [--build-runs 3] [--out DIR]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import numpy as np

from bench import common, pybullet_scenes
from simgen import api
from simgen.api import with_sensor
from simgen.config import parse_size
from simgen.geometry import CV_TO_GL
from simgen.pipeline.build import frame_time, make_renderer
from simgen.pipeline.generate import scene_to_dict
from simgen.pipeline.light import frame_lighting
from simgen.render.renderer import _coloured_mesh, instance_mesh, room_structure_mesh
from simgen.sensors import list_sensors
from simgen.sensors.stream import SensorStream, sensor_of_scene
from simgen.threads import available_cpus

# simgen beside its default (the preset's [materials]: textures on, no shadows): the flags' looks
LOOKS = {"simgen_flat": {"textures": False}, "simgen_shadows": {"shadows": True}}


def variant_scene(gen, preset, opts, sensor: str | None = None, **looks) -> dict:
    """scene.json as `simgen build` records it with `--sensor sensor` and the [materials] fields
    `looks` (textures=False: --no-textures, shadows=True: --shadows); the generated scene is the
    same (materials and sensor change no generation stage)."""
    preset = with_sensor(preset, sensor)
    if looks:
        preset = replace(preset, materials=replace(preset.materials, **looks))
    return scene_to_dict(gen, preset, opts)


def simgen_renderer(scene: dict, camera, profile, lights, n: int, latest: dict | None = None
                    ) -> Callable:
    """simgen's renderer as a build of `scene` makes it (simgen.pipeline.build.make_renderer); the frame it
    drew last goes into `latest["frame"]` when given, for the sensor stages."""
    r = make_renderer(scene, camera)

    def render(i, pose):
        frame = r.render(pose, frame_lighting(profile, lights, i, n))
        if latest is not None:
            latest["frame"] = frame
        return frame

    return render


def sensor_stage(scene: dict, camera, poses, latest: dict) -> Callable:
    """The sensor stage of a build of `scene` (simgen.sensors.stream.SensorStream, as
    simgen.pipeline.build.render_sequence runs it on sequence 0) applied to the frame the default renderer
    drew just before: its per-frame work alone."""
    stream = SensorStream(sensor_of_scene(scene), scene["seed"], 0, camera.k,
                          frame_time(scene["sequences"][0], 1))
    return lambda i, pose: stream.apply(i, latest["frame"].rgb, latest["frame"].depth, poses)


def pyrender_stock_renderer(gen, scene: dict, camera) -> Callable:
    """pyrender's own pipeline on the same meshes and lights: one node per instance and room
    structure, its PBR colour pass (its default 4x MSAA) and its segmentation pass for the ids
    and depth (the colour pass's depth is not sampled at pixel centres under MSAA)."""
    import pyrender

    material = pyrender.MetallicRoughnessMaterial(metallicFactor=0.0, roughnessFactor=0.85,
                                                  alphaMode="OPAQUE")
    sc = pyrender.Scene(bg_color=[0.0, 0.0, 0.0, 0.0], ambient_light=[0.3] * 3)
    seg = {}
    for room in gen.plan.rooms:
        fc, wc = scene["room_colours"][room.type]
        mesh = room_structure_mesh(room, list(gen.plan.walls), fc, wc)
        seg[sc.add(_coloured_mesh(pyrender, mesh, material))] = (0, 0, 0)
    for inst in gen.instances:
        node = sc.add(_coloured_mesh(pyrender, instance_mesh(inst), material), pose=inst.pose)
        seg[node] = (inst.id & 255, inst.id >> 8, 0)
    for lt in gen.lights:
        pose = np.eye(4)
        pose[:3, 3] = lt.position
        sc.add(pyrender.PointLight(color=np.ones(3), intensity=3.0), pose=pose)
    cam = sc.add(pyrender.IntrinsicsCamera(camera.fx, camera.fy, camera.cx + 0.5,
                                           camera.cy + 0.5, znear=0.05, zfar=60.0))
    r = pyrender.OffscreenRenderer(camera.width, camera.height)

    def render(i, pose):
        sc.set_pose(cam, pose @ CV_TO_GL)
        rgb, _ = r.render(sc)
        ids, depth = r.render(sc, flags=pyrender.RenderFlags.SEG, seg_node_map=seg)
        return rgb, ids, depth

    return render


def time_interleaved(renderers: dict[str, Callable], poses, alone: str | None = None,
                     block: int = 10) -> tuple[dict[str, dict], dict | None]:
    """Each renderer on each pose in turn. A renderer in another process (`self_timed`) returns
    the seconds its frame took there, which count instead of the round trip.

    alone: that renderer is also timed on its own, as a build draws its frames: after each
    block of `block` poses the same poses again with nothing between, so that both timings
    share the machine's drift; with the CPU seconds of this process's threads meanwhile
    (llvmpipe's rasteriser threads included). Returns (timings, that alone timing or None)."""
    for render in renderers.values():
        render(0, poses[0])  # warm-up: shader compilation, buffers
    spent = dict.fromkeys(renderers, 0.0)
    alone_s = alone_cpu = 0.0
    for start in range(0, len(poses), block):
        for i in range(start, min(start + block, len(poses))):
            for name, render in renderers.items():
                t = time.perf_counter()
                out = render(i, poses[i])
                elapsed = time.perf_counter() - t
                spent[name] += out if getattr(render, "self_timed", False) else elapsed
        if alone is not None:
            cpu, t = time.process_time(), time.perf_counter()
            for i in range(start, min(start + block, len(poses))):
                renderers[alone](i, poses[i])
            alone_s += time.perf_counter() - t
            alone_cpu += time.process_time() - cpu
    timed = {name: {"fps": len(poses) / s, "seconds": s} for name, s in spent.items()}
    if alone is None:
        return timed, None
    return timed, {"fps": len(poses) / alone_s, "seconds": alone_s, "cpu_seconds": alone_cpu,
                   "cores_busy": alone_cpu / alone_s}


# The command line's own parser and defaults (--workers: one render process per 4 CPUs, at most
# one per sequence), so that the build timed is the one `simgen build` runs; `extra` adds flags.
INLINE = "--scene-files-inline"  # not a simgen flag: build(second_process=False)
BUILD_SCRIPT = f"""
import json, sys
INLINE = "{INLINE}"
from pathlib import Path
from simgen.pipeline.build import build
from simgen.cli import build_request, exit_now, make_parser
flags = [a for a in sys.argv[1:] if a != INLINE]
args = make_parser("build").parse_args(["build", "--out", *flags])
preset, options = build_request(args)
summary = build(preset, options, Path(sys.argv[1]), progress=False, log=lambda s: None,
                second_process=False if INLINE in sys.argv else None)
summary["workers"] = options.workers
print(json.dumps(summary))
exit_now(0)
"""


def time_build(rooms: int, extra: tuple[str, ...] = ()) -> dict:
    """`simgen build --rooms N [extra]` with every other option at its default, in a fresh
    interpreter (imports included), timed from outside. The build's summary gives its wall-clock
    phases (generation, rendering the sequences with the renderer's set-up, preview.png; the
    rest is start-up and imports) and the per-frame steps summed over its render processes."""
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "out"
        run = common.run_timed([sys.executable, "-c", BUILD_SCRIPT, str(out), "--rooms", str(rooms),
                         *extra], f"simgen build --rooms {rooms}")
        dt = run.seconds
        summary = json.loads(run.stdout.strip().splitlines()[-1])
        scene = json.loads((out / "scene.json").read_text())
        frames = common.written_frames(out, scene)
        steps = summary["seconds_steps"]
        phases = {"generate": summary["seconds_generate"], "sequences": summary["seconds_render"],
                  "scene_files": steps["scene_files"]}
        phases["other"] = dt - sum(phases.values())
        return {"seconds": dt, "frames": frames, "fps": frames / dt, "rooms": rooms,
                "flags": list(extra),
                "instances": len(scene["instances"]), "workers": summary["workers"],
                "seconds_phases": phases, "seconds_steps": steps,
                "sequence_fps": frames / phases["sequences"],
                # the build's and every process it waited for (render, scene files)
                "cpu_seconds": run.cpu_seconds}


def cpu_floor(cpu_seconds: float, cpus: int, frames: int, render_fps: float) -> dict:
    """What a build's CPU time allows on `cpus` CPUs: it cannot take less than its CPU seconds
    spread over every CPU all the time, so its frame rate cannot exceed frames / that, whatever
    overlaps what."""
    seconds = cpu_seconds / cpus
    return {"cpus": cpus, "seconds": seconds, "fps": frames / seconds,
            "share_of_render_rate": frames / seconds / render_fps}


def median_run(runs: list[dict]) -> dict:
    """The run of median end-to-end time (the lower middle of an even count), with every run's
    seconds beside it."""
    ordered = sorted(runs, key=lambda r: r["seconds"])
    return {**ordered[(len(ordered) - 1) // 2], "runs_seconds": [r["seconds"] for r in runs]}


LABELS = {
    "simgen": "simgen as built by default (one pass: colour + depth + mask, EGL; textures)",
    "simgen_flat": "simgen, flat colours (`--no-textures`)",
    "simgen_shadows": "simgen, textures + shadows (`--shadows`)",
    "pyrender_stock": "pyrender's own pipeline (PBR colour pass + segmentation pass)",
    "pybullet_tiny": "pybullet TinyRenderer",
    "pybullet_egl": "pybullet EGL plugin, flat colours",
    "pybullet_egl_textured": "pybullet EGL plugin, textured (each kind's tile on its faces)",
}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--size", default="640x480")
    ap.add_argument("--rooms", type=int, default=4,
                    help="rooms of the rendered scene (the end-to-end build is always 4 rooms)")
    ap.add_argument("--skip-build", action="store_true")
    ap.add_argument("--build-runs", type=int, default=3,
                    help="end-to-end builds of each kind, interleaved; the median is reported")
    common.results_flag(ap)
    args = ap.parse_args(argv)
    return common.run_main("bench/render.py", lambda: measure(args))


def measure(args: argparse.Namespace) -> int:
    """The comparison; bad flags are a UserError before any work."""
    width, height = parse_size(args.size)
    generated = api.generate_scene("default", rooms=args.rooms, seed=0, sequences=1,
                                   frames=args.frames, size=(width, height))
    preset, opts, gen = generated.preset, generated.options, generated.generated
    scene, camera, poses = generated.data, generated.camera, gen.poses[0]
    profile = gen.sequences[0]["_profile"]
    latest: dict = {}
    renderers = {"simgen": simgen_renderer(scene, camera, profile, gen.lights, len(poses), latest)}
    for name in list_sensors():  # timed right after the render they work on
        sensed = variant_scene(gen, preset, opts, name)
        if not sensor_of_scene(sensed).is_ideal:
            renderers[f"sensor_{name}"] = sensor_stage(sensed, camera, poses, latest)
    for key, looks in LOOKS.items():
        renderers[key] = simgen_renderer(variant_scene(gen, preset, opts, **looks), camera,
                                         profile, gen.lights, len(poses))
    renderers["pyrender_stock"] = pyrender_stock_renderer(gen, scene, camera)
    with tempfile.TemporaryDirectory() as tmp:
        results = time_renderers(renderers, Path(tmp), gen, scene, camera, poses)
    results.update({"frames": len(poses), "size": [width, height], "rooms": args.rooms,
                    "default_materials": {k: getattr(preset.materials, k)
                                          for k in ("textures", "shadows")},
                    "instances": len(gen.instances)})
    results["sensors"] = sensor_costs(results["renderers"], list_sensors(), len(poses))
    fps = {k: v.get("fps") for k, v in results["renderers"].items()}
    if fps.get("pybullet_tiny"):
        results["speedup_vs_tiny"] = fps["simgen"] / fps["pybullet_tiny"]
    for key, theirs in EGL_RATIOS.items():
        if fps.get(theirs):
            results[key] = fps[SAME_LOOK[theirs]] / fps[theirs]
    if not args.skip_build:
        runs = {key: [] for key in BUILDS}
        for _ in range(max(args.build_runs, 1)):  # interleaved: drifting load hits every kind
            for key, extra in BUILDS.items():
                runs[key].append(time_build(4, extra))
        for key, timed in runs.items():
            results[key] = median_run(timed)
            results[key]["share_of_render_rate"] = results[key]["fps"] / fps["simgen"]
            results[key]["share_of_alone_rate"] = (results[key]["fps"]
                                                   / results["simgen_alone"]["fps"])
            results[key]["cpu_floor"] = cpu_floor(results[key]["cpu_seconds"], available_cpus(),
                                                  results[key]["frames"], fps["simgen"])
        results["machine"]["load_average_1min_after_build"] = common.load_1min()
    common.write_report(args.out, "render", results, report(results))
    return 0


# simgen's render beside pybullet's EGL plugin drawing the same look (SAME_LOOK)
EGL_RATIOS = {"ratio_vs_pybullet_egl_textured": "pybullet_egl_textured",
              "ratio_flat_vs_pybullet_egl": "pybullet_egl"}
# a pybullet renderer counts as drawing the scene when this share of simgen's drawn pixels of the
# first pose has its depth within 5 cm (99-100% at 640x480; about 80% at 64x48, where pybullet's
# image sits about half a pixel beside simgen's; 0 for one that draws nothing)
DRAWN_SHARE_MIN = 0.75


def time_renderers(renderers: dict, tmp: Path, gen, scene: dict, camera, poses) -> dict:
    """`renderers` and pybullet's beside them, interleaved (time_interleaved): TinyRenderer in
    this process, the EGL plugin with flat colours and textured, each in its own process
    (bench.pybullet_scenes). Each pybullet renderer's depth of the first pose is checked
    against simgen's (`drawn_share`); one that does not draw the scene, or whose process does
    not start, is reported with the reason instead of a frame rate."""
    import pybullet as p

    reference = renderers["simgen"](0, poses[0]).depth
    flat = json.loads(pybullet_scenes.write_scene(tmp / "flat", gen, scene, False, camera,
                                                  poses).read_text())
    tiny_client = p.connect(p.DIRECT)
    triangles = pybullet_scenes.load_scene(p, tiny_client, flat)
    tiny = pybullet_scenes.camera_render(p, tiny_client, flat, p.ER_TINY_RENDERER)
    drawn = {"pybullet_tiny": pybullet_scenes.drawn_share(tiny(poses[0]), reference)}
    renderers["pybullet_tiny"] = lambda i, pose: tiny(pose)
    failed, egl = {}, {}
    for key, textured in (("pybullet_egl", False), ("pybullet_egl_textured", True)):
        try:
            egl[key] = pybullet_scenes.EglProcess(pybullet_scenes.write_scene(
                tmp / key, gen, scene, textured, camera, poses))
        except Exception as exc:  # optional: record why it is missing
            failed[key] = str(exc)
            continue
        drawn[key] = pybullet_scenes.drawn_share(egl[key].depth_0, reference)
        renderers[key] = egl[key]
    for key, share in drawn.items():
        if share < DRAWN_SHARE_MIN:
            failed[key] = (f"does not draw the scene (depth within 5 cm of simgen's on "
                           f"{100 * share:.0f}% of its pixels)")
            renderers.pop(key, None)
    load_before = common.load_1min()
    try:
        timed, alone = time_interleaved(renderers, poses, alone="simgen")
    finally:
        for process in egl.values():
            process.close()
        p.disconnect(tiny_client)
    timed.update({key: {"error": reason} for key, reason in failed.items()})
    for key, share in drawn.items():
        timed[key]["drawn_share"] = share
    return {"machine": common.machine(load_average_1min_before=load_before,
                               load_average_1min_after_render=common.load_1min()),
            "triangles": triangles, "renderers": timed, "simgen_alone": alone}


def sensor_costs(timed: dict, sensors, frames: int) -> dict:
    """Per sensor model: its per-frame work (popped from `timed`, the interleaved timings; none
    for the models without one, ideal) and the frame rate of render + that work."""
    render = timed["simgen"]["seconds"]
    out = {}
    for name in sensors:
        work = timed.pop(f"sensor_{name}", {"seconds": 0.0})["seconds"]
        out[name] = {"sensor_seconds": work, "sensor_ms_per_frame": 1000 * work / frames,
                     "seconds": render + work, "fps": frames / (render + work)}
    return out


def cost_report(results: dict) -> list[str]:
    """The cost of materials and sensor models beside the default build's renderer."""
    fps = results["renderers"]["simgen"]["fps"]
    looks = ", ".join(f"{k} = {str(v).lower()}" for k, v in results["default_materials"].items())
    lines = ["", "| simgen, same poses, same run | fps | relative to the default | "
             "sensor ms per frame |", "|---|---:|---:|---:|",
             f"| default preset ({looks}), render only (`ideal` sensor) | {fps:.1f} | 1.00 "
             "| 0.0 |"]
    for key in LOOKS:
        r = results["renderers"][key]
        lines.append(f"| {LABELS[key].removeprefix('simgen, ')} | {r['fps']:.1f} | "
                     f"{r['fps'] / fps:.2f} | |")
    for name, s in results["sensors"].items():
        if s["sensor_seconds"] > 0:
            lines.append(f"| default render + `--sensor {name}` | {s['fps']:.1f} | "
                         f"{s['fps'] / fps:.2f} | {s['sensor_ms_per_frame']:.1f} |")
    lines.append("\nA sensor row is the default render plus that model's per-frame work as the "
                 "build's sensor stage does it (depth and colour noise, exposure and white "
                 "balance, motion blur from the poses' velocity), timed right after the render "
                 "it works on; `ideal` has no such stage (the build writes the render as is).")
    return lines


# the builds timed end to end: the command line's defaults, and two render processes
BUILDS = {"build_rooms_4": (), "build_rooms_4_scene_files_inline": (INLINE,),
          "build_rooms_4_workers_2": ("--workers", "2")}
PHASE_LABELS = {"generate": "generation (layout, furnishing, physics, trajectories)",
                "sequences": "rendering the sequences (renderer set-up, frames, writers)",
                "scene_files": "scene.glb and preview.png, what the frames left of them",
                "other": "interpreter start-up, imports, the rest"}
STEP_LABELS = {"render": "rendering: colour, ids and depth (one pass, read back)",
               "sensor": "sensor model (none in the default preset: ideal)",
               "wait": "rendering waiting for the writer threads",
               "encode": "PNG encoding (writer threads)",
               "write": "writing the files (writer threads; the frames.jsonl lines)"}


# the simgen render that draws the same look as each other renderer
SAME_LOOK = {"pyrender_stock": "simgen_flat", "pybullet_tiny": "simgen_flat",
             "pybullet_egl": "simgen_flat", "pybullet_egl_textured": "simgen"}


def report(results: dict) -> list[str]:
    fps = {k: v.get("fps") for k, v in results["renderers"].items()}
    machine = results["machine"]
    lines = ["| renderer | fps | simgen / it | simgen in the same look / it |",
             "|---|---:|---:|---:|"]
    for name, r in results["renderers"].items():
        if name in LOOKS:  # in the cost table below
            continue
        if "fps" in r:
            same = fps[SAME_LOOK.get(name, "simgen")] / r["fps"]
            lines.append(f"| {LABELS[name]} | {r['fps']:.1f} | {fps['simgen'] / r['fps']:.2f} "
                         f"| {same:.2f} |")
        else:
            lines.append(f"| {LABELS[name]} | unavailable: {r['error']} | | |")
    w, h = results["size"]
    drawn = ", ".join(f"{LABELS[k].removeprefix('pybullet ')} {100 * r['drawn_share']:.1f}%"
                      for k, r in results["renderers"].items() if "drawn_share" in r)
    lines.append(f"\n{results['frames']} frames at {w}x{h} on the default "
                 f"{results.get('rooms', 4)}-room scene "
                 f"({results['triangles']} triangles, {results['instances']} instances), "
                 f"interleaved frame by frame; {machine['cpus']} CPUs, 1-min load average "
                 f"{machine['load_average_1min_before']:.1f} before and "
                 f"{machine['load_average_1min_after_render']:.1f} after. simgen's default "
                 "render is textured; pyrender, TinyRenderer and the first EGL row draw one flat "
                 "colour per mesh, so the last column sets each beside simgen in the same look "
                 "(`--no-textures` for the flat ones). The textured EGL scene has one shape per "
                 "texture kind of each mesh, its faces' UVs and that kind's tile (pybullet "
                 "multiplies texel and colour, so its image is darker; the work per pixel is "
                 "the same). pybullet's EGL scenes render in their own processes (its plugin "
                 "serves one client per process) and count the seconds each frame took there. "
                 "Pixels of simgen's first frame where each pybullet renderer's depth lies "
                 f"within 5 cm: {drawn}.")
    if "simgen_alone" in results:
        alone = results["simgen_alone"]
        lines.append(f"\nsimgen's default render alone on the same poses (after each block "
                     f"of 10 interleaved poses the same 10 again with nothing between, as a "
                     f"build draws): {alone['fps']:.1f} fps, keeping "
                     f"{alone['cores_busy']:.2f} cores busy ({alone['cpu_seconds']:.2f} s of CPU "
                     f"in {alone['seconds']:.2f} s); interleaved, the other renderers take its "
                     "caches.")
    if "sensors" in results:
        lines += cost_report(results)
    for key in BUILDS:
        if key in results:
            lines += build_report(results[key], results["machine"])
    return lines


def build_report(b: dict, machine: dict) -> list[str]:
    inline = INLINE in b["flags"]
    flags = " ".join([f"--rooms {b['rooms']}", *(f for f in b["flags"] if f != INLINE)])
    runs = ", ".join(f"{sec:.1f}" for sec in b["runs_seconds"])
    files = ("; scene.glb and preview.png made in the build's own process, "
             "`build(second_process=False)`" if inline else "")
    lines = [f"\n`simgen build {flags}` (otherwise the defaults: {b['workers']} render "
             f"process{'es' if b['workers'] > 1 else ''}{files}), fresh process, the median of "
             f"interleaved runs of {runs} s: {b['seconds']:.1f} s "
             f"for {b['frames']} frames = {b['fps']:.1f} frames/s end to end, "
             f"{100 * b['share_of_render_rate']:.0f}% of simgen's render rate above"
             + (f" ({100 * b['share_of_alone_rate']:.0f}% of its rate alone)"
                if "share_of_alone_rate" in b else "") + "; the "
             f"sequences alone (renderer set-up and writing included) {b['sequence_fps']:.1f} "
             f"frames/s (1-min load average after the builds "
             f"{machine['load_average_1min_after_build']:.1f})."]
    if "cpu_floor" in b:
        floor = b["cpu_floor"]
        lines[-1] += (f" Its processes used {b['cpu_seconds']:.1f} s of CPU (user + system), "
                      f"{b['cpu_seconds'] / b['seconds']:.2f} cores busy on average: on "
                      f"{floor['cpus']} CPUs it cannot take less than {floor['seconds']:.1f} s, "
                      f"at most {floor['fps']:.1f} frames/s = "
                      f"{100 * floor['share_of_render_rate']:.0f}% of the render rate, "
                      "whatever runs beside what.")
    lines += ["", "| build phase (wall clock) | seconds | share of the build |", "|---|---:|---:|"]
    for phase, sec in b["seconds_phases"].items():
        lines.append(f"| {PHASE_LABELS[phase]} | {sec:.2f} | {100 * sec / b['seconds']:.0f}% |")
    over = f"summed over the {b['workers']} render processes" if b["workers"] > 1 else \
        "in the render process"
    lines += ["", f"| per-frame step ({over}) | seconds |", "|---|---:|"]
    for step, label in STEP_LABELS.items():
        lines.append(f"| {label} | {b['seconds_steps'][step]:.2f} |")
    lines.append("\nThe writer threads' seconds are wall time inside their work: they overlap the "
                 "rendering and one another (2 threads per render process). The writers run at "
                 "the lowest CPU priority (nice 19), so these seconds include the time they "
                 "waited for a core that the renderer's threads held.")
    return lines


if __name__ == "__main__":
    sys.exit(main())
