"""Camera motion targets, measured on built scenes. Writes OUT/NAME.{json,md} (--out, default
out/bench_results; --out bench/results for the tracked figures).

    python -m bench.motion [--seeds 0 1 2 3] [--name motion] [--skip-default-build]
                           [--skip-odometry] [--out DIR]

1. Kinematics: `simgen build --rooms 4 --seed S --size 64x48` for each seed (default stride, whole
   tours; the poses do not depend on the image size): speed and angular rate between consecutive
   groundtruth.txt rows (distance and rotation angle over the timestamp difference). Targets:
   median speed <= 1.0 m/s, 99th-percentile angular rate <= 90 deg/s.
2. Trackability: `simgen build --rooms 4 --fps 30 --stride 1 --frames 60`, then open3d's
   `compute_rgbd_odometry` with its default OdometryOption (and default hybrid Jacobian) between
   consecutive frames of each sequence; error = the relative pose it returns against the ground
   truth one. Targets: median error < 2 cm and < 1 deg.
3. Speed: wall time of the default `simgen build --rooms 4` (target: under 60 s on 2 cores), with
   the 1-minute load average before and after (the machine is shared).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

import numpy as np

from bench import common
from simgen.io.dataset import open_sequence, read_groundtruth


def rates_of(groundtruth: Path) -> tuple[np.ndarray, np.ndarray]:
    """Speed (m/s) and angular rate (deg/s) between consecutive rows of a groundtruth.txt."""
    from scipy.spatial.transform import Rotation

    rows = read_groundtruth(groundtruth)
    t = np.array([r[0] for r in rows])
    poses = np.stack([r[1] for r in rows])
    dt = np.diff(t)
    speed = np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1) / dt
    rel = np.einsum("nji,njk->nik", poses[:-1, :3, :3], poses[1:, :3, :3])
    return speed, np.degrees(Rotation.from_matrix(rel).magnitude()) / dt


def kinematics(seeds: list[int], work: Path) -> dict:
    per_seed, all_speed, all_rate = {}, [], []
    for seed in seeds:
        out = work / f"seed{seed}"
        common.run_build(out, "--rooms", "4", "--seed", str(seed), "--size", "64x48")
        speeds, rates, frames = [], [], 0
        for gt in sorted(out.glob("seq_*/groundtruth.txt")):
            s, r = rates_of(gt)
            speeds.append(s)
            rates.append(r)
            frames += len(s) + 1
        s, r = np.concatenate(speeds), np.concatenate(rates)
        all_speed.append(s)
        all_rate.append(r)
        scene = json.loads((out / "scene.json").read_text())
        per_seed[seed] = {"frames": frames,
                          "stride": scene["sequences"][0]["stride"],
                          "tour_seconds": [q["tour_seconds"] for q in scene["sequences"]],
                          **_stats(s, r)}
    return {"per_seed": per_seed,
            "pooled": _stats(np.concatenate(all_speed), np.concatenate(all_rate))}


def _stats(speed: np.ndarray, rate: np.ndarray) -> dict:
    return {"median_speed": float(np.median(speed)), "max_speed": float(speed.max()),
            "median_rate": float(np.median(rate)), "p99_rate": float(np.quantile(rate, 0.99)),
            "max_rate": float(rate.max())}


def odometry(work: Path, frames: int = 60, first: int = 0, sequences: int = 2) -> dict:
    """open3d's RGB-D odometry between consecutive frames `first`.. of each sequence of
    `simgen build --rooms 4 --fps 30 --stride 1 --frames FRAMES`."""
    import open3d as o3d

    out = work / f"odometry_{frames}"
    common.run_build(out, "--rooms", "4", "--fps", "30", "--stride", "1", "--frames", str(frames),
              "--sequences", str(sequences))
    te, re, ok, step_t, step_r = [], [], 0, [], []
    for folder in sorted(out.glob("seq_*")):
        seq = open_sequence(folder)
        cam = seq.camera
        intr = o3d.camera.PinholeCameraIntrinsic(cam.width, cam.height, cam.fx, cam.fy, cam.cx,
                                                 cam.cy)

        def rgbd(i: int, seq=seq, cam=cam):
            colour = o3d.io.read_image(str(seq.folder / seq.rgb_files[i]))
            depth = o3d.io.read_image(str(seq.folder / seq.depth_files[i]))
            return o3d.geometry.RGBDImage.create_from_color_and_depth(
                colour, depth, depth_scale=cam.depth_scale, depth_trunc=10.0,
                convert_rgb_to_intensity=True)

        prev = rgbd(first)
        for i in range(first + 1, len(seq)):
            cur = rgbd(i)
            success, est, _ = o3d.pipelines.odometry.compute_rgbd_odometry(
                prev, cur, intr, np.eye(4), o3d.pipelines.odometry.RGBDOdometryJacobianFromHybridTerm(),
                o3d.pipelines.odometry.OdometryOption())
            gt = np.linalg.inv(seq.poses[i]) @ seq.poses[i - 1]  # frame i-1 -> frame i
            err = np.linalg.inv(gt) @ est
            te.append(float(np.linalg.norm(err[:3, 3])))
            re.append(_angle_deg(err[:3, :3]))
            step_t.append(float(np.linalg.norm(gt[:3, 3])))
            step_r.append(_angle_deg(gt[:3, :3]))
            ok += bool(success)
            prev = cur
    return {"frames": frames, "first": first, "sequences": sequences, "pairs": len(te),
            "converged": ok, "median_te_cm": 100 * float(np.median(te)),
            "median_re_deg": float(np.median(re)), "p90_te_cm": 100 * float(np.quantile(te, 0.9)),
            "p90_re_deg": float(np.quantile(re, 0.9)), "max_te_cm": 100 * float(max(te)),
            "median_step_cm": 100 * float(np.median(step_t)),
            "median_step_deg": float(np.median(step_r))}


def _angle_deg(r: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip((np.trace(r) - 1) / 2, -1.0, 1.0))))


def default_build(work: Path) -> dict:
    load0 = common.load_1min()
    out = work / "default"
    run = common.run_build(out, "--rooms", "4")
    load1 = common.load_1min()
    scene = json.loads((out / "scene.json").read_text())
    return {"seconds": run.seconds, "cpu_seconds": run.cpu_seconds, "load_before": load0,
            "load_after": load1,
            "frames": sum(q["frames"] for q in scene["sequences"]),
            "rooms_visited": [q["rooms_visited"] for q in scene["sequences"]],
            "rooms": len(scene["rooms"])}


def report(res: dict) -> str:
    lines = ["# Camera motion", "",
             "Written by `python -m bench.motion`; "
             f"{res['machine']}; {res['date']}.", ""]
    k = res["kinematics"]
    lines += ["## Kinematics (groundtruth.txt of `simgen build --rooms 4 --seed S --size 64x48`)",
              "",
              "| seed | saved frames | stride | tour s (per sequence) | median speed m/s | max speed m/s "
              "| median deg/s | p99 deg/s | max deg/s |",
              "|---:|---:|---:|---|---:|---:|---:|---:|---:|"]
    for seed, r in k["per_seed"].items():
        lines.append(f"| {seed} | {r['frames']} | {r['stride']} | "
                     f"{', '.join(f'{x:.1f}' for x in r['tour_seconds'])} | {r['median_speed']:.3f} | "
                     f"{r['max_speed']:.3f} | {r['median_rate']:.1f} | {r['p99_rate']:.1f} | "
                     f"{r['max_rate']:.1f} |")
    p = k["pooled"]
    lines += [f"| all | | | | {p['median_speed']:.3f} | {p['max_speed']:.3f} | "
              f"{p['median_rate']:.1f} | {p['p99_rate']:.1f} | {p['max_rate']:.1f} |", "",
              f"Targets: median speed <= 1.0 m/s ({_verdict(p['median_speed'] <= 1.0)}), "
              f"99th-percentile angular rate <= 90 deg/s ({_verdict(p['p99_rate'] <= 90)}).", ""]
    if "odometry" in res:
        o = res["odometry"]
        lines += ["## Trackability (`simgen build --rooms 4 --fps 30 --stride 1 --frames 60`)", "",
                  "open3d `compute_rgbd_odometry`, default `OdometryOption` and hybrid Jacobian, "
                  "between consecutive frames (depth_scale 5000, depth_trunc 10 m). The target's "
                  "60 frames are the tour's first 2 s (the camera starts at rest); the second row "
                  "is 2 s in the middle of a tour (frames 300-359 of `--frames 360 --sequences 1`).",
                  "", "| frames | pairs | converged | median error cm | median error deg | p90 cm "
                  "| p90 deg | max cm | median true step cm | median true step deg |",
                  "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
        for o in [res["odometry"], *([res["odometry_mid"]] if "odometry_mid" in res else [])]:
            lines.append(
                f"| {o['first']}-{o['frames'] - 1} x {o['sequences']} | {o['pairs']} | "
                f"{o['converged']} | {o['median_te_cm']:.2f} | "
                f"{o['median_re_deg']:.3f} | {o['p90_te_cm']:.2f} | {o['p90_re_deg']:.3f} | "
                f"{o['max_te_cm']:.2f} | {o['median_step_cm']:.2f} | {o['median_step_deg']:.3f} |")
        t = res["odometry"]
        lines += ["", f"Targets, on the target's frames (first row): median < 2 cm "
                  f"({_verdict(t['median_te_cm'] < 2)}) and < 1 deg ({_verdict(t['median_re_deg'] < 1)}).",
                  ""]
    if "default_build" in res:
        d = res["default_build"]
        lines += ["## Default build (`simgen build --rooms 4`)", "",
                  f"{d['seconds']:.1f} s wall for {d['frames']} frames (640x480, 2 sequences), "
                  f"every room visited: {d['rooms_visited']} of {d['rooms']}; 1-minute load "
                  f"average {d['load_before']:.1f} before, {d['load_after']:.1f} after, on a 2-core "
                  "machine shared with other jobs (a load above 2 means waiting for a core). "
                  f"Target: under 60 s ({_verdict(d['seconds'] < 60)} at this load). "
                  f"CPU time {d['cpu_seconds']:.1f} s (user + system, the build and its two "
                  f"render workers): {d['cpu_seconds'] / 2:.1f} s of two idle cores' time, a "
                  "lower bound of the wall time there.", ""]
    return "\n".join(lines)


def _verdict(ok: bool) -> str:
    return "met" if ok else "NOT met"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3])
    p.add_argument("--name", default="motion", help="results file stem (default motion)")
    p.add_argument("--skip-default-build", action="store_true")
    p.add_argument("--skip-odometry", action="store_true")
    common.results_flag(p)
    args = p.parse_args(argv)
    return common.run_main("bench/motion.py", lambda: measure(args))


def measure(args: argparse.Namespace) -> int:
    """The three measurements, each on scenes built for it in a temporary folder."""
    common.check_stem("--name", args.name)
    here = common.machine()
    res = {"machine": f"{here['cpus']} CPUs, Python {here['python']}", "date": common.utc_now()}
    with tempfile.TemporaryDirectory(prefix="simgen-motion-") as tmp:
        work = Path(tmp)
        res["kinematics"] = kinematics(args.seeds, work)
        if not args.skip_odometry:
            res["odometry"] = odometry(work)
            res["odometry_mid"] = odometry(work, frames=360, first=300, sequences=1)
        if not args.skip_default_build:
            res["default_build"] = default_build(work)
    text = report(res)
    common.write_result_files(args.out, args.name, res, text + "\n", indent=1)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
