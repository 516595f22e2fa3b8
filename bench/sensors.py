"""Sensor-model cost per frame: each model of simgen.sensors on rendered 640x480 frames of a small
default scene, beside the cost of rendering those frames, interleaved frame by frame so that load
from other processes hits all of them alike. Writes OUT/NAME.{json,md} (--out, default
out/bench_results; --out bench/results for the tracked figures).

    python -m bench.sensors [--scene BUILT_SCENE] [--repeats 5] [--name sensors] [--out DIR]
    python -m bench.sensors --walls        # only the depth statistics on rendered walls

--walls renders a flat wall head-on at 1 to 4 m (640x480, the real renderer), runs each depth model
over it with several seeds and compares the standard deviation of the depth error, and the
spacing of the depth values it reports, with the model's own curves; the figures join the
results file beside the cost table.

Without --scene it builds `simgen build --rooms 2 --frames 8 --sequences 1 --size 640x480` into a
temporary folder. "Moving" cases blur with the camera at robot speed (0.5 m/s forward, yawing
at 45 deg/s); "still" cases have no motion blur.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from bench import common
from simgen.io.dataset import open_scene
from simgen.pipeline.build import make_renderer
from simgen.sensors import SensorModel, apply_sensor, frame_rng, get_sensor, list_sensors
from simgen.sensors.colour import motion_blur, pixel_flow, srgb_to_linear

ROBOT_VELOCITY = (np.array([0.0, 0.0, 0.5]), np.array([0.0, np.radians(45.0), 0.0]))  # camera axes


def build_scene(out: Path) -> None:
    common.run_build(out, "--rooms", "2", "--frames", "8", "--sequences", "1", "--size", "640x480")


def cases(k: np.ndarray) -> dict[str, Callable]:
    """name -> f(rgb, depth, index) running one frame through that case."""
    kinect, d435 = get_sensor("kinect_v1"), get_sensor("realsense_d435")

    def through(model: SensorModel, velocity=None) -> Callable:
        return lambda rgb, d, i: apply_sensor(model, rgb, d, k, frame_rng(0, 0, i), velocity=velocity)

    out: dict[str, Callable] = {}
    for name in list_sensors():
        model = get_sensor(name)
        out[f"{name} (still)"] = through(model)
        if not model.is_ideal:
            out[f"{name} (moving)"] = through(model, ROBOT_VELOCITY)
    for name, model in (("kinect_v1", kinect), ("realsense_d435", d435)):
        out[f"{name} depth only"] = through(SensorModel(name, model.depth, None))
    out["kinect_v1 colour only (still)"] = through(SensorModel("kinect_v1", None, kinect.colour))

    def blur(rgb, d, i):
        du, dv = pixel_flow(d, k, *ROBOT_VELOCITY)
        return motion_blur(srgb_to_linear(rgb), du, dv, kinect.colour.exposure_time_s)

    out["motion blur alone (kinect_v1 exposure, moving)"] = blur
    return out


WALL_DISTANCES = (1.0, 1.5, 2.0, 2.5, 3.0, 4.0)


def render_wall(z: float, size=(640, 480)):
    """A camera head-on to a rendered wall z metres away: (exact depth, rgb, K)."""
    from simgen.geometry import camera_pose_look
    from simgen.io.dataset import CameraModel
    from simgen.pipeline.layout import make_walls
    from simgen.pipeline.light import CeilingLight
    from simgen.render.renderer import SceneRenderer
    from simgen.scene import FloorPlan, Rect, Room

    rooms = [Room(0, "office", Rect(0, 0, 6, 6), 3.0)]
    plan = FloorPlan(tuple(rooms), (), tuple(make_walls(rooms, [], 0.1)), 0.1)
    camera = CameraModel.from_fov(*size, 40.0)
    renderer = SceneRenderer(plan, [], {"office": ((0.5, 0.5, 0.5), (0.8, 0.8, 0.8))},
                             [CeilingLight(0, 0, (3.0, 3.0, 2.85))], camera)
    try:  # the west wall's inner face is at x = 0.05
        pose = camera_pose_look(np.array([0.05 + z, 3.0, 1.5]), yaw=np.pi, pitch=0.0)
        frame = renderer.render(pose, {"profile": "bright", "ambient": 0.4, "colour": [1, 1, 1],
                                       "lights": {0: 5.0}})
    finally:
        renderer.close()
    return frame.depth, frame.rgb, camera.k


def wall_statistics(seeds: int = 4) -> list[dict]:
    """Per depth model and distance: measured std of (sensor - exact) depth over the central
    half of the wall, the model's sigma, the median spacing of the reported depth levels and the
    model's quantization step, the share of pixels with a reading."""
    from simgen.sensors.depth import quantization_step_m

    rows = []
    for z in WALL_DISTANCES:
        exact, rgb, k = render_wall(z)
        h, w = exact.shape
        crop = (slice(h // 4, 3 * h // 4), slice(w // 4, 3 * w // 4))
        for name in ("kinect_v1", "realsense_d435"):
            depth_model = get_sensor(name).depth
            model = SensorModel(name, depth_model, None)
            errors, gaps, valid = [], [], []
            for seed in range(seeds):
                _, depth, _ = apply_sensor(model, rgb, exact, k, frame_rng(seed, 0, 0))
                reading = depth[crop]
                valid.append(float((reading > 0).mean()))
                errors.append((reading - exact[crop])[reading > 0])
                gaps.append(float(np.median(np.diff(np.unique(reading[reading > 0])))))
            fb = depth_model.focal_px * depth_model.baseline_m
            if name == "kinect_v1":
                sigma, step = float(depth_model.axial_sigma_m(z)), float(
                    quantization_step_m(z, fb, depth_model.subpixel_steps))
            else:
                sigma, step = float(depth_model.sigma_m(z)), depth_model.depth_unit_m
            std = float(np.std(np.concatenate(errors)))
            rows.append({"sensor": name, "z_m": z, "exact_depth_m": float(np.median(exact[crop])),
                         "std_mm": 1000 * std, "model_sigma_mm": 1000 * sigma,
                         "std_over_model": std / sigma,
                         "level_spacing_mm": 1000 * float(np.median(gaps)),
                         "model_step_mm": 1000 * step, "valid_fraction": float(np.mean(valid)),
                         "pixels": int(sum(e.size for e in errors))})
    return rows


def walls_markdown(rows: list[dict], load: tuple[float, float]) -> list[str]:
    lines = ["## Depth noise on a rendered wall, head-on", "",
             "| sensor | z (m) | std of error (mm) | model sigma (mm) | std / model | "
             "level spacing (mm) | model step (mm) | with a reading |",
             "|---|---:|---:|---:|---:|---:|---:|---:|"]
    lines += [f"| {r['sensor']} | {r['z_m']:.1f} | {r['std_mm']:.2f} | {r['model_sigma_mm']:.2f} | "
              f"{r['std_over_model']:.3f} | {r['level_spacing_mm']:.2f} | {r['model_step_mm']:.2f} | "
              f"{100 * r['valid_fraction']:.1f}% |"
              for r in sorted(rows, key=lambda r: (r['sensor'], r['z_m']))]
    lines += ["", "640x480, 40 degree field of view, the central half of the image (a flat "
              "wall only), 4 noise seeds per distance, error against the renderer's exact depth. "
              "Model sigma: kinect_v1 0.0012 + 0.0019 (z - 0.4)^2 m (Nguyen et al. 2012), "
              "realsense_d435 z^2 0.08 / (f b). Model step: kinect_v1 the depth between two "
              "1/8-px disparities, z^2 / (8 f b); realsense_d435 its 1 mm depth unit. Target "
              "(issue 13): kinect_v1 std within 25% of the model at 1, 2 and 3 m. Timing-free, so "
              f"the machine load ({load[0]:.1f} / {load[1]:.1f}) does not matter here.", ""]
    return lines


def earlier_results(args: argparse.Namespace) -> dict:
    """The figures already in OUT/NAME.json: each mode keeps the other's (walls and timings)."""
    path = args.out / f"{args.name}.json"
    return json.loads(path.read_text()) if path.is_file() else {}


def publish(args: argparse.Namespace, results: dict) -> int:
    """OUT/NAME.json and NAME.md of `results`, the Markdown printed."""
    text = to_markdown(results)
    common.write_result_files(args.out, args.name, results, text)
    print(text)
    return 0


def run_walls(args: argparse.Namespace) -> int:
    load_start = common.load_1min()
    rows = wall_statistics()
    results = earlier_results(args)
    results["walls"] = {"rows": rows, "load_average_1min": [load_start, common.load_1min()]}
    return publish(args, results)


def blur_length_px(depth: np.ndarray, k: np.ndarray, exposure_s: float) -> float:
    du, dv = pixel_flow(depth, k, *ROBOT_VELOCITY)
    return float(np.median(np.hypot(du, dv)) * exposure_s)


RENDER = "render (colour + depth + mask)"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", type=Path, help="a built scene (default: build a small one)")
    ap.add_argument("--repeats", type=int, default=5, help="passes over the frames")
    ap.add_argument("--name", default="sensors", help="results file stem (default sensors)")
    ap.add_argument("--walls", action="store_true",
                    help="only the depth statistics on rendered walls (kept beside the timings)")
    common.results_flag(ap)
    args = ap.parse_args(argv)
    return common.run_main("bench/sensors.py", lambda: measure(args))


def measure(args: argparse.Namespace) -> int:
    common.check_stem("--name", args.name)
    if args.walls:
        return run_walls(args)
    load_start = common.load_1min()
    with tempfile.TemporaryDirectory() as tmp:
        folder = args.scene
        if folder is None:
            folder = Path(tmp) / "scene"
            build_scene(folder)
        scene = open_scene(folder)
        seq = scene.sequence(scene.sequence_names[0])
        frames = [(seq.rgb(i), seq.depth(i)) for i in range(len(seq))]
        renderer = make_renderer(json.loads((folder / "scene.json").read_text()), seq.camera)
        times, cpu = time_cases(renderer, seq, frames, cases(seq.camera.k), args.repeats)
        renderer.close()
        blur_px = {n: blur_length_px(frames[0][1], seq.camera.k,
                                     get_sensor(n).colour.exposure_time_s)
                   for n in ("kinect_v1", "realsense_d435")}
    results = {
        "machine": common.machine(load_average_1min_start=load_start,
                                  load_average_1min_end=common.load_1min(),
                                  note="shared machine: other jobs ran during the measurement"),
        "size": [int(seq.camera.width), int(seq.camera.height)], "frames": len(frames),
        "repeats": args.repeats, "scene": "generated" if args.scene is None else str(args.scene),
        "robot_velocity": {"linear_m_s": ROBOT_VELOCITY[0].tolist(),
                           "angular_rad_s": ROBOT_VELOCITY[1].tolist()},
        "median_blur_length_px": blur_px,
        "cases": {name: {"ms_median": 1000 * float(np.median(ts)),
                         "ms_p90": 1000 * float(np.percentile(ts, 90)),
                         "fps": 1.0 / float(np.median(ts)),
                         "cpu_ms_median": 1000 * float(np.median(cpu[name]))}
                  for name, ts in times.items()},
    }
    earlier = earlier_results(args)
    if "walls" in earlier:  # measured by --walls
        results["walls"] = earlier["walls"]
    return publish(args, results)


def time_cases(renderer, seq, frames: list, run: dict[str, Callable], repeats: int
               ) -> tuple[dict[str, list[float]], dict[str, list[float]]]:
    """Wall and CPU seconds of the render and of every case on every frame, `repeats` passes
    after one warm-up pass, interleaved frame by frame."""
    times: dict[str, list[float]] = {RENDER: []}
    times.update({name: [] for name in run})
    cpu: dict[str, list[float]] = {name: [] for name in times}
    lighting = [f["lighting"] for f in seq.frames]  # as the build rendered each frame
    for i, (rgb, depth) in enumerate(frames):  # warm up every path once
        renderer.render(seq.poses[i], lighting[i])
        for fn in run.values():
            fn(rgb, depth, i)
    for _ in range(repeats):
        for i, (rgb, depth) in enumerate(frames):
            t, c = time.perf_counter(), time.process_time()
            renderer.render(seq.poses[i], lighting[i])
            times[RENDER].append(time.perf_counter() - t)
            cpu[RENDER].append(time.process_time() - c)
            for name, fn in run.items():
                t, c = time.perf_counter(), time.process_time()
                fn(rgb, depth, i)
                times[name].append(time.perf_counter() - t)
                cpu[name].append(time.process_time() - c)
    return times, cpu


def to_markdown(r: dict) -> str:
    lines = cost_markdown(r) if "cases" in r else []
    if "walls" in r:
        lines += walls_markdown(r["walls"]["rows"], tuple(r["walls"]["load_average_1min"]))
    return "\n".join(lines)


def cost_markdown(r: dict) -> list[str]:
    w, h = r["size"]
    lines = ["## Cost per frame", "",
             "| case | wall ms per frame (median) | p90 ms | frames/s | CPU ms per frame (median) |",
             "|---|---:|---:|---:|---:|"]
    lines += [f"| {name} | {c['ms_median']:.1f} | {c['ms_p90']:.1f} | {c['fps']:.1f} | "
              + (f"{c['cpu_ms_median']:.1f} |" if "cpu_ms_median" in c else "- |")
              for name, c in r["cases"].items()]
    m = r["machine"]
    blur = ", ".join(f"{n} {v:.1f} px" for n, v in r["median_blur_length_px"].items())
    lines += ["", f"{w}x{h}, {r['frames']} rendered frames of a 2-room default scene x {r['repeats']} "
              f"passes, every case interleaved frame by frame; one process, {m['cpus']} CPUs, "
              f"Python {m['python']}. The machine was shared with other jobs (1-min load average "
              f"{m['load_average_1min_start']:.1f} at the start, {m['load_average_1min_end']:.1f} at "
              "the end), so the wall-clock figures are upper bounds; CPU time (all threads of this "
              "process) is less sensitive to the other jobs.",
              f"Moving: 0.5 m/s forward and 45 deg/s yaw; median blur length {blur}.", ""]
    return lines


if __name__ == "__main__":
    raise SystemExit(main())
