"""Sensor-model cost per frame: each model of simgen.sensors on rendered 640x480 frames of a small
default scene, beside the cost of rendering those frames, interleaved frame by frame so that load
from other processes hits all of them alike. Writes bench/results/<name>.{json,md}.

    python bench/sensors.py [--scene BUILT_SCENE] [--repeats 5] [--name sensors]

Without --scene it builds `simgen build --rooms 2 --frames 8 --sequences 1 --size 640x480` into a
temporary folder. "Moving" cases blur with the camera at robot speed (0.5 m/s forward, yawing
at 45 deg/s); "still" cases have no motion blur.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

from simgen.build import make_renderer  # noqa: E402
from simgen.dataset import open_scene  # noqa: E402
from simgen.sensors import SensorModel, apply_sensor, frame_rng, get_sensor, list_sensors  # noqa: E402
from simgen.sensors.colour import motion_blur, pixel_flow, srgb_to_linear  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results"
ROBOT_VELOCITY = (np.array([0.0, 0.0, 0.5]), np.array([0.0, np.radians(45.0), 0.0]))  # camera axes


def build_scene(out: Path) -> None:
    cmd = [sys.executable, "-m", "simgen.cli", "build", "--rooms", "2", "--frames", "8",
           "--sequences", "1", "--size", "640x480", "--out", str(out)]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise SystemExit(f"scene build failed: {proc.stderr.strip().splitlines()[-1:]}")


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


def blur_length_px(depth: np.ndarray, k: np.ndarray, exposure_s: float) -> float:
    du, dv = pixel_flow(depth, k, *ROBOT_VELOCITY)
    return float(np.median(np.hypot(du, dv)) * exposure_s)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", type=Path, help="a built scene (default: build a small one)")
    ap.add_argument("--repeats", type=int, default=5, help="passes over the frames")
    ap.add_argument("--name", default="sensors", help="results file stem under bench/results/")
    args = ap.parse_args()
    load_start = os.getloadavg()[0]
    with tempfile.TemporaryDirectory() as tmp:
        folder = args.scene
        if folder is None:
            folder = Path(tmp) / "scene"
            build_scene(folder)
        scene = open_scene(folder)
        seq = scene.sequence(scene.sequence_names[0])
        scene_dict = json.loads((folder / "scene.json").read_text())
        frames = [(seq.rgb(i), seq.depth(i)) for i in range(len(seq))]
        k = seq.camera.k
        renderer = make_renderer(scene_dict, seq.camera)
        run = cases(k)
        times: dict[str, list[float]] = {"render (colour + depth + mask)": []}
        times.update({name: [] for name in run})
        cpu: dict[str, list[float]] = {name: [] for name in times}
        lighting = [f["lighting"] for f in seq.frames]  # as the build rendered each frame
        for i, (rgb, depth) in enumerate(frames):  # warm up every path once
            renderer.render(seq.poses[i], lighting[i])
            for fn in run.values():
                fn(rgb, depth, i)
        for _ in range(args.repeats):
            for i, (rgb, depth) in enumerate(frames):
                t, c = time.perf_counter(), time.process_time()
                renderer.render(seq.poses[i], lighting[i])
                times["render (colour + depth + mask)"].append(time.perf_counter() - t)
                cpu["render (colour + depth + mask)"].append(time.process_time() - c)
                for name, fn in run.items():
                    t, c = time.perf_counter(), time.process_time()
                    fn(rgb, depth, i)
                    times[name].append(time.perf_counter() - t)
                    cpu[name].append(time.process_time() - c)
        renderer.close()
        blur_px = {n: blur_length_px(frames[0][1], k, get_sensor(n).colour.exposure_time_s)
                   for n in ("kinect_v1", "realsense_d435")}
    results = {
        "machine": {"cpus": os.cpu_count(), "python": platform.python_version(),
                    "load_average_1min_start": load_start, "load_average_1min_end": os.getloadavg()[0],
                    "note": "shared machine: other jobs ran during the measurement"},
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
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / f"{args.name}.json").write_text(json.dumps(results, indent=2) + "\n")
    (RESULTS / f"{args.name}.md").write_text(to_markdown(results))
    print(to_markdown(results))
    return 0


def to_markdown(r: dict) -> str:
    w, h = r["size"]
    lines = ["| case | wall ms per frame (median) | p90 ms | frames/s | CPU ms per frame (median) |",
             "|---|---:|---:|---:|---:|"]
    lines += [f"| {name} | {c['ms_median']:.1f} | {c['ms_p90']:.1f} | {c['fps']:.1f} | "
              f"{c['cpu_ms_median']:.1f} |" for name, c in r["cases"].items()]
    m = r["machine"]
    blur = ", ".join(f"{n} {v:.1f} px" for n, v in r["median_blur_length_px"].items())
    lines += ["", f"{w}x{h}, {r['frames']} rendered frames of a 2-room default scene x {r['repeats']} "
              f"passes, every case interleaved frame by frame; one process, {m['cpus']} CPUs, "
              f"Python {m['python']}. The machine was shared with other jobs (1-min load average "
              f"{m['load_average_1min_start']:.1f} at the start, {m['load_average_1min_end']:.1f} at "
              "the end), so the wall-clock figures are upper bounds; CPU time (all threads of this "
              "process) is less sensitive to the other jobs.",
              f"Moving: 0.5 m/s forward and 45 deg/s yaw; median blur length {blur}.", ""]
    return "\n".join(lines)


if __name__ == "__main__":
    raise SystemExit(main())
