"""pybullet's renderers on simgen's scene, for bench.render.

The scene goes to pybullet as Wavefront OBJ files, one visual shape per room structure and
instance (flat: its faces' mean colour, as pybullet's visual shapes take one rgba), or one per
texture kind of each (textured: the kind's tile as the shape's texture, the faces' UVs and
normals, the mean colour of those faces). Files and not vertex lists: pybullet's EGL plugin cannot
draw a shape made from vertex lists (it looks for a file and, loaded before the shape, crashes;
loaded after, it draws nothing: every depth pixel at the near plane). The plugin must be loaded
before the shapes are made, and it serves one client per process (a second client's plugin leaves
the first drawing nothing), so each EGL scene renders in its own process (`EglProcess`), answering
one frame index at a time with the seconds that frame took there.

    python -m bench.pybullet_scenes MANIFEST   # the EGL process (EglProcess starts it)

(An EGL process's own log, what pybullet prints, is egl.log beside its manifest.)
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from bench import common

NEAR, FAR = 0.05, 60.0  # metres: pybullet's clip planes here (simgen's own: 0.05 .. 60)


def obj_text(positions: np.ndarray, faces: np.ndarray | None = None,
             uv: np.ndarray | None = None, normals: np.ndarray | None = None) -> str:
    """A Wavefront OBJ mesh: `faces` index `positions` (flat); without them every three
    positions are one triangle, each corner with its own texture coordinate and normal."""
    lines = [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in positions]
    if faces is not None:
        lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in faces]
        return "\n".join(lines) + "\n"
    lines += [f"vt {u:.6f} {v:.6f}" for u, v in uv]
    lines += [f"vn {x:.6f} {y:.6f} {z:.6f}" for x, y, z in normals]
    lines += [" ".join(["f", *(f"{k}/{k}/{k}" for k in range(i + 1, i + 4))])
              for i in range(0, len(positions), 3)]
    return "\n".join(lines) + "\n"


def write_scene(folder: Path, gen, scene: dict, textured: bool, camera, poses) -> Path:
    """The scene's meshes in world coordinates as OBJ files under `folder` (textured: with the
    texture tiles as PNGs), the camera and the poses; returns the manifest that load_scene and
    the EGL process read."""
    import cv2

    from simgen.render.renderer import instance_mesh, room_structure_mesh
    from simgen.render.textures import instance_surface, structure_surface, texture, texture_kinds

    folder.mkdir(parents=True, exist_ok=True)
    colours = scene["room_colours"]
    walls = list(gen.plan.walls)
    shapes = []
    if textured:
        size = scene["config"]["preset"]["materials"]["texture_size"]
        textures = {}
        for kind in texture_kinds():
            textures[kind] = str(folder / f"{kind}.png")
            cv2.imwrite(textures[kind], np.ascontiguousarray(texture(kind, 0, size)[..., 2::-1]))
        surfaces = [structure_surface(r, walls, *colours[r.type]) for r in gen.plan.rooms]
        surfaces += [instance_surface(i).transformed(i.pose) for i in gen.instances]
        for surf in surfaces:
            for kind, part in surf.by_kind().items():
                shapes.append({"text": obj_text(part.positions, uv=part.uv, normals=part.normals),
                               "rgba": (part.colours.mean(axis=0) / 255).tolist(),
                               "texture": textures[kind], "triangles": len(part)})
    else:
        meshes = [(room_structure_mesh(r, walls, *colours[r.type]), np.eye(4))
                  for r in gen.plan.rooms]
        meshes += [(instance_mesh(i), i.pose) for i in gen.instances]
        for mesh, pose in meshes:
            v = np.asarray(mesh.vertices) @ pose[:3, :3].T + pose[:3, 3]
            shapes.append({"text": obj_text(v, np.asarray(mesh.faces)),
                           "rgba": (mesh.visual.face_colors[:, :4].mean(axis=0) / 255).tolist(),
                           "texture": None, "triangles": len(mesh.faces)})
    for k, shape in enumerate(shapes):
        path = folder / f"shape_{k:04d}.obj"
        path.write_text(shape.pop("text"))
        shape["obj"] = str(path)
    np.save(folder / "poses.npy", np.asarray(poses, dtype=np.float64))
    manifest = folder / "scene.json"
    manifest.write_text(json.dumps({"shapes": shapes, "width": camera.width,
                                    "height": camera.height, "fy": camera.fy}))
    return manifest


def load_scene(p, client: int, manifest: dict) -> int:
    """The manifest's shapes as static bodies of `client`; returns their triangles."""
    textures = {}
    for shape in manifest["shapes"]:
        vis = p.createVisualShape(p.GEOM_MESH, fileName=shape["obj"], rgbaColor=shape["rgba"],
                                  physicsClientId=client)
        body = p.createMultiBody(0, -1, vis, physicsClientId=client)
        if shape["texture"]:
            if shape["texture"] not in textures:
                textures[shape["texture"]] = p.loadTexture(shape["texture"],
                                                           physicsClientId=client)
            p.changeVisualShape(body, -1, textureUniqueId=textures[shape["texture"]],
                                physicsClientId=client)
    return sum(s["triangles"] for s in manifest["shapes"])


def camera_render(p, client: int, manifest: dict, renderer_flag):
    """render(pose) -> depth in metres (as simgen returns it; the far plane where nothing was
    drawn); pybullet also returns the colour and the segmentation mask. No shadows, as simgen's
    default render has none."""
    from simgen.geometry import CV_TO_GL

    w, h = manifest["width"], manifest["height"]
    fov_y = float(np.degrees(2 * np.arctan(h / 2 / manifest["fy"])))
    proj = p.computeProjectionMatrixFOV(fov_y, w / h, NEAR, FAR)

    def render(pose):
        view = np.linalg.inv(pose @ CV_TO_GL).T.ravel().tolist()  # column-major world-to-camera
        _, _, rgb, zbuf, seg = p.getCameraImage(w, h, view, proj, renderer=renderer_flag,
                                                shadow=0, physicsClientId=client)
        zbuf = np.asarray(zbuf, dtype=np.float32).reshape(h, w)
        return FAR * NEAR / (FAR - (FAR - NEAR) * zbuf)

    return render


def egl_client(p) -> int:
    """A pybullet client with the EGL plugin loaded (before any shape: see the module doc)."""
    import pkgutil

    client = p.connect(p.DIRECT)
    plugin = p.loadPlugin(pkgutil.get_loader("eglRenderer").get_filename(), "_eglRendererPlugin",
                          physicsClientId=client)
    if plugin < 0:
        raise RuntimeError("the EGL plugin did not load")
    return client


def serve(manifest_path: Path) -> None:
    """The EGL process: load the scene, save the first pose's depth beside the manifest
    (depth_0.npy, for the caller's check that the scene is drawn), answer "ready", then for
    each frame index read from stdin render that pose and answer the seconds it took."""
    import pybullet as p

    manifest = json.loads(manifest_path.read_text())
    poses = np.load(manifest_path.parent / "poses.npy")
    client = egl_client(p)
    load_scene(p, client, manifest)
    render = camera_render(p, client, manifest, p.ER_BULLET_HARDWARE_OPENGL)
    render(poses[0])  # warm-up: shader compilation, buffers
    np.save(manifest_path.parent / "depth_0.npy", render(poses[0]))
    out = sys.__stdout__
    out.write("ready\n")
    out.flush()
    for line in sys.stdin:
        t = time.perf_counter()
        render(poses[int(line)])
        out.write(f"{time.perf_counter() - t!r}\n")
        out.flush()
    p.disconnect(client)


class EglProcess:
    """pybullet's EGL plugin on one scene (write_scene's manifest) in its own process. Calling
    it with (i, pose) renders poses[i] there and returns the seconds it took there (`self_timed`:
    the pipe's round trip is not the renderer's). `depth_0`: its depth of the first pose."""

    self_timed = True

    def __init__(self, manifest: Path):
        log = manifest.parent / "egl.log"
        with log.open("w") as err:
            self._proc = subprocess.Popen([sys.executable, "-m", "bench.pybullet_scenes",
                                           str(manifest)], stdin=subprocess.PIPE,
                                          stdout=subprocess.PIPE, stderr=err, text=True,
                                          env=common.module_env())
        if self._proc.stdout.readline().strip() != "ready":
            self._proc.kill()
            self._proc.wait()
            lines = log.read_text(errors="replace").strip().splitlines()
            raise RuntimeError("the EGL process did not start: "
                               f"{lines[-1] if lines else 'no output'}")
        self.depth_0 = np.load(manifest.parent / "depth_0.npy")

    def __call__(self, i: int, pose) -> float:
        self._proc.stdin.write(f"{i}\n")
        self._proc.stdin.flush()
        return float(self._proc.stdout.readline())

    def close(self) -> None:
        self._proc.stdin.close()
        self._proc.wait(timeout=60)
        self._proc.stdout.close()


def drawn_share(depth: np.ndarray, reference: np.ndarray, tolerance: float = 0.05) -> float:
    """The share of `reference`'s drawn pixels (depth > 0) where `depth` lies within
    `tolerance` metres of it: near 1 for a renderer that draws the same scene from the same
    pose, 0 for one that draws nothing."""
    drawn = reference > 0
    if not drawn.any():
        return 0.0
    return float(np.mean(np.abs(depth[drawn] - reference[drawn]) < tolerance))


def main(argv: list[str] | None = None) -> int:
    """The EGL process on the manifest named by its one argument."""
    manifest = Path((sys.argv[1:] if argv is None else argv)[0])
    # Answers go to the stdout we were given; what pybullet and its plugin print (to the C
    # stdout) goes to stderr, the process's log.
    sys.__stdout__ = os.fdopen(os.dup(1), "w")
    os.dup2(2, 1)
    serve(manifest)
    return 0


if __name__ == "__main__":
    sys.exit(main())
