"""Rendering benchmark: simgen's renderer (colour + metric depth + instance mask) against
pyrender's stock PBR shading and pybullet's TinyRenderer and EGL plugin, on the same scene and
poses, interleaved frame by frame so that load from other processes hits all of them alike;
then the end-to-end throughput of `simgen build --rooms 4`. Writes bench/results/render.{json,md}.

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
from collections.abc import Callable
from pathlib import Path

import numpy as np

os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

from simgen.build import (  # noqa: E402
    camera_for,
    generate_scene,
    instances_from_dict,
    lights_from_dict,
    plan_from_dict,
    scene_to_dict,
)
from simgen.config import BuildOptions, load_preset  # noqa: E402
from simgen.geometry import CV_TO_GL  # noqa: E402
from simgen.light import frame_lighting  # noqa: E402
from simgen.render import SceneRenderer, instance_mesh, room_structure_mesh  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results"


def simgen_renderer(scene: dict, camera, shading: str, profile, lights, n: int) -> Callable:
    colours = {t: (tuple(fc), tuple(wc)) for t, (fc, wc) in scene["room_colours"].items()}
    r = SceneRenderer(plan_from_dict(scene), instances_from_dict(scene), colours,
                      lights_from_dict(scene), camera, shading=shading)
    return lambda i, pose: r.render(pose, frame_lighting(profile, lights, i, n))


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


def pybullet_renderer(p, client, camera, renderer_flag) -> Callable:
    """Colour, depth (converted to metres, as simgen returns it) and the segmentation mask."""
    w, h = camera.width, camera.height
    near, far = 0.05, 60.0
    fov_y = float(np.degrees(2 * np.arctan(h / 2 / camera.fy)))
    proj = p.computeProjectionMatrixFOV(fov_y, w / h, near, far)

    def render(i, pose):
        view = np.linalg.inv(pose @ CV_TO_GL).T.ravel().tolist()  # column-major world-to-camera
        _, _, rgb, zbuf, seg = p.getCameraImage(w, h, view, proj, renderer=renderer_flag,
                                                physicsClientId=client)
        zbuf = np.asarray(zbuf, dtype=np.float32).reshape(h, w)
        return far * near / (far - (far - near) * zbuf)

    return render


def time_interleaved(renderers: dict[str, Callable], poses) -> dict[str, dict]:
    for render in renderers.values():
        render(0, poses[0])  # warm-up: shader compilation, buffers
    spent = dict.fromkeys(renderers, 0.0)
    for i, pose in enumerate(poses):
        for name, render in renderers.items():
            t = time.perf_counter()
            render(i, pose)
            spent[name] += time.perf_counter() - t
    return {name: {"fps": len(poses) / s, "seconds": s} for name, s in spent.items()}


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


LABELS = {
    "simgen": "simgen (pyrender EGL + Lambert shader, colour + depth + mask)",
    "simgen_pbr": "simgen with pyrender's stock PBR shader",
    "pybullet_tiny": "pybullet TinyRenderer",
    "pybullet_egl": "pybullet EGL plugin",
}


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
    camera = camera_for(opts, preset.trajectory.hfov_deg)
    poses = gen.poses[0]
    profile = gen.sequences[0]["_profile"]
    renderers = {name: simgen_renderer(scene, camera, shading, profile, gen.lights, len(poses))
                 for name, shading in (("simgen", "lambert"), ("simgen_pbr", "pbr"))}
    # Separate clients: once the EGL plugin is loaded it serves every getCameraImage call of
    # its client, TinyRenderer requests included.
    p, tiny_client, tris = pybullet_scene(gen, scene)
    renderers["pybullet_tiny"] = pybullet_renderer(p, tiny_client, camera, p.ER_TINY_RENDERER)
    _, egl_client, _ = pybullet_scene(gen, scene)
    egl_error = None
    try:
        import pkgutil

        plugin = p.loadPlugin(pkgutil.get_loader("eglRenderer").get_filename(),
                              "_eglRendererPlugin", physicsClientId=egl_client)
        if plugin < 0:
            raise RuntimeError("the EGL plugin did not load")
        renderers["pybullet_egl"] = pybullet_renderer(p, egl_client, camera,
                                                      p.ER_BULLET_HARDWARE_OPENGL)
    except Exception as exc:  # optional: record why it is missing
        egl_error = str(exc)
    results = {"machine": {"cpus": os.cpu_count(), "python": platform.python_version(),
                           "load_average_1min": os.getloadavg()[0]},
               "frames": len(poses), "size": [width, height], "instances": len(gen.instances),
               "triangles": tris, "renderers": time_interleaved(renderers, poses)}
    p.disconnect(tiny_client)
    p.disconnect(egl_client)
    if egl_error:
        results["renderers"]["pybullet_egl"] = {"error": egl_error}
    fps = {k: v.get("fps") for k, v in results["renderers"].items()}
    results["speedup_vs_tiny"] = fps["simgen"] / fps["pybullet_tiny"]
    if not args.skip_build:
        results["build_rooms_4"] = time_build(4)
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "render.json").write_text(json.dumps(results, indent=2) + "\n")
    lines = ["| renderer | fps |", "|---|---:|"]
    for name, r in results["renderers"].items():
        lines.append(f"| {LABELS[name]} | " + (f"{r['fps']:.1f} |" if "fps" in r
                                                 else f"unavailable: {r['error']} |"))
    lines.append(f"\n{len(poses)} frames at {width}x{height} on the default 4-room scene "
                 f"({tris} triangles, {results['instances']} instances), interleaved; "
                 f"simgen / TinyRenderer = {results['speedup_vs_tiny']:.2f}x; "
                 f"1-min load average at the end {os.getloadavg()[0]:.1f}")
    if "build_rooms_4" in results:
        b = results["build_rooms_4"]
        lines.append(f"\n`simgen build --rooms 4`: {b['seconds']:.1f} s for {b['frames']} frames "
                     f"({b['fps']:.1f} frames/s end to end: generation, rendering, writing, "
                     "preview)")
    (RESULTS / "render.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
