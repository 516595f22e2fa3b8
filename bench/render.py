"""Rendering benchmark: simgen's renderer (colour + depth + instance mask) against pybullet's
TinyRenderer and its EGL plugin on the same scene and poses, and the end-to-end throughput of
`simgen build --rooms 4`. Writes bench/results/render.{json,md}.

    python bench/render.py [--frames 40] [--size 640x480] [--skip-build]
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
from pathlib import Path

import numpy as np

os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

from simgen.build import generate_scene, make_renderer, scene_to_dict  # noqa: E402
from simgen.config import BuildOptions, load_preset  # noqa: E402
from simgen.geometry import CV_TO_GL  # noqa: E402
from simgen.light import frame_lighting  # noqa: E402
from simgen.render import instance_mesh, room_structure_mesh  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results"


def time_simgen(scene: dict, camera, poses, profile, lights) -> dict:
    renderer = make_renderer(scene, camera)
    renderer.render(poses[0], frame_lighting(profile, lights, 0, len(poses)))  # warm-up
    t = time.perf_counter()
    for i, pose in enumerate(poses):
        renderer.render(pose, frame_lighting(profile, lights, i, len(poses)))
    dt = time.perf_counter() - t
    renderer.close()
    return {"fps": len(poses) / dt, "seconds": dt}


def pybullet_scene(gen, scene: dict):
    """The same meshes as pybullet visual shapes (one colour per mesh: pybullet's visual
    shapes take a single rgba, so per-face colours are averaged)."""
    import pybullet as p

    client = p.connect(p.DIRECT)
    tris = 0
    parts = []
    for room in gen.plan.rooms:
        fc, wc = scene["room_colours"][room.type]
        parts.append((room_structure_mesh(room, list(gen.plan.walls), fc, wc), np.eye(4)))
    for inst in gen.instances:
        parts.append((instance_mesh(inst), inst.pose))
    for mesh, pose in parts:
        v = (mesh.vertices @ pose[:3, :3].T + pose[:3, 3]).tolist()
        rgba = (mesh.visual.face_colors[:, :4].mean(axis=0) / 255).tolist()
        shape = p.createVisualShape(p.GEOM_MESH, vertices=v, indices=mesh.faces.ravel().tolist(),
                                    rgbaColor=rgba, physicsClientId=client)
        p.createMultiBody(0, -1, shape, physicsClientId=client)
        tris += len(mesh.faces)
    return p, client, tris


def time_pybullet(p, client, camera, poses, renderer_flag) -> dict:
    w, h = camera.width, camera.height
    near, far = 0.05, 60.0
    fov_y = float(np.degrees(2 * np.arctan(h / 2 / camera.fy)))
    proj = p.computeProjectionMatrixFOV(fov_y, w / h, near, far)

    def view(pose):
        gl = pose @ CV_TO_GL
        return np.linalg.inv(gl).T.ravel().tolist()  # column-major world-to-camera

    p.getCameraImage(w, h, view(poses[0]), proj, renderer=renderer_flag, physicsClientId=client)
    t = time.perf_counter()
    for pose in poses:
        _, _, rgb, zbuf, seg = p.getCameraImage(w, h, view(pose), proj, renderer=renderer_flag,
                                                physicsClientId=client)
        zbuf = np.asarray(zbuf, dtype=np.float32).reshape(h, w)
        _ = far * near / (far - (far - near) * zbuf)  # metric depth, as simgen returns
    dt = time.perf_counter() - t
    return {"fps": len(poses) / dt, "seconds": dt}


def time_build(rooms: int) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "out"
        t = time.perf_counter()
        proc = subprocess.run([sys.executable, "-m", "simgen.cli", "build", "--rooms", str(rooms),
                               "--out", str(out), "--quiet"], capture_output=True, text=True)
        dt = time.perf_counter() - t
        if proc.returncode != 0:
            raise RuntimeError(proc.stderr)
        scene = json.loads((out / "scene.json").read_text())
        frames = sum(len(list((out / s["name"] / "rgb").glob("*.png"))) for s in scene["sequences"])
        return {"seconds": dt, "frames": frames, "fps": frames / dt,
                "instances": len(scene["instances"]), "summary": proc.stdout.strip()}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--size", default="640x480")
    ap.add_argument("--skip-build", action="store_true")
    args = ap.parse_args()
    width, height = (int(v) for v in args.size.split("x"))
    preset = load_preset("default")
    opts = BuildOptions(rooms=4, seed=0, sequences=1, frames=args.frames, width=width,
                        height=height)
    gen = generate_scene(preset, opts)
    scene = scene_to_dict(gen, preset, opts)
    from simgen.build import camera_for

    camera = camera_for(opts, preset.trajectory.hfov_deg)
    poses = gen.poses[0]
    profile = gen.sequences[0]["_profile"]
    results = {"machine": {"cpus": os.cpu_count(), "python": platform.python_version()},
               "frames": len(poses), "size": [width, height], "instances": len(gen.instances)}
    results["simgen"] = time_simgen(scene, camera, poses, profile, gen.lights)
    print(f"simgen (colour+depth+mask): {results['simgen']['fps']:.1f} fps", flush=True)
    p, client, tris = pybullet_scene(gen, scene)
    results["triangles"] = tris
    results["pybullet_tiny"] = time_pybullet(p, client, camera, poses, p.ER_TINY_RENDERER)
    print(f"pybullet TinyRenderer: {results['pybullet_tiny']['fps']:.1f} fps", flush=True)
    try:
        import pkgutil

        egl = pkgutil.get_loader("eglRenderer")
        plugin = p.loadPlugin(egl.get_filename(), "_eglRendererPlugin", physicsClientId=client)
        if plugin < 0:
            raise RuntimeError("plugin did not load")
        results["pybullet_egl"] = time_pybullet(p, client, camera, poses,
                                                p.ER_BULLET_HARDWARE_OPENGL)
        print(f"pybullet EGL plugin: {results['pybullet_egl']['fps']:.1f} fps", flush=True)
    except Exception as exc:  # the plugin is optional; record why it is missing
        results["pybullet_egl"] = {"error": str(exc)}
    p.disconnect(client)
    results["speedup_vs_tiny"] = results["simgen"]["fps"] / results["pybullet_tiny"]["fps"]
    if not args.skip_build:
        results["build_rooms_4"] = time_build(4)
        print(f"simgen build --rooms 4: {results['build_rooms_4']['seconds']:.1f} s", flush=True)
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "render.json").write_text(json.dumps(results, indent=2) + "\n")
    lines = ["| renderer | fps | note |", "|---|---|---|",
             f"| simgen (pyrender EGL, colour + depth + mask) | {results['simgen']['fps']:.1f} | |",
             f"| pybullet TinyRenderer | {results['pybullet_tiny']['fps']:.1f} | |"]
    egl = results["pybullet_egl"]
    lines.append(f"| pybullet EGL plugin | {egl.get('fps', float('nan')):.1f} | "
                 f"{egl.get('error', '')} |")
    lines.append(f"\n{len(poses)} frames at {width}x{height}, {tris} triangles, "
                 f"{results['instances']} instances; simgen / TinyRenderer = "
                 f"{results['speedup_vs_tiny']:.1f}x")
    if "build_rooms_4" in results:
        b = results["build_rooms_4"]
        lines.append(f"\n`simgen build --rooms 4`: {b['seconds']:.1f} s for {b['frames']} frames "
                     f"({b['fps']:.1f} frames/s end to end, rendering and writing)")
    (RESULTS / "render.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
