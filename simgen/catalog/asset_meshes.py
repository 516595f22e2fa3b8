"""Reading a user asset's mesh file (.glb, .gltf, .obj) into triangle parts and turning them into
the catalog's model frame (z up, front +y), scaled to metres. Every file the mesh reads beside
itself goes through the assets folder's path policy (simgen.catalog.asset_paths)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from simgen.catalog.asset_paths import PathRefused, mesh_references, policy_resolver

# The axes a format means when the manifest does not say: glTF is +Y up with its front along +Z;
# OBJ has no convention, so simgen's own (z up, front +y, as URDF models use) is assumed.
DEFAULT_AXES = {".glb": ("+y", "+z"), ".gltf": ("+y", "+z"), ".obj": ("+z", "+y")}
DEFAULT_RGB = (0.6, 0.6, 0.6)  # a part whose file gives no colour
MIN_EXTENT = 0.005  # metres: a model thinner than this on any axis is refused


def _axis(text: str) -> np.ndarray:
    v = np.zeros(3)
    v["xyz".index(text[1])] = 1.0 if text[0] == "+" else -1.0
    return v


def frame_rotation(up: str, front: str) -> np.ndarray:
    """The rotation R (p_model = R p_file) that turns file axis `up` to +z and `front` to +y."""
    z, y = _axis(up), _axis(front)
    if abs(float(z @ y)) > 0.5:
        raise ValueError(f"up {up} and front {front} must be perpendicular")
    return np.stack([np.cross(y, z), y, z])


def _face_rgb(mesh) -> tuple[float, float, float]:
    """One colour for a mesh of the file: the area-weighted mean of its face colours (a texture
    is sampled at the vertices); DEFAULT_RGB when the file gives none."""
    visual = mesh.visual
    if visual is None or visual.kind is None:
        return DEFAULT_RGB
    try:
        if visual.kind == "texture":  # sampled at the vertices, averaged over each face
            vertex = np.asarray(visual.to_color().vertex_colors, dtype=np.float64)
            colours = vertex[np.asarray(mesh.faces)].mean(axis=1)
        else:
            colours = visual.face_colors
    except Exception:  # a texture trimesh cannot sample: fall back to the material's colour
        colours = None
    if colours is None or len(colours) != len(mesh.faces):
        main = getattr(getattr(visual, "material", None), "main_color", None)
        if main is None:
            return DEFAULT_RGB
        return tuple(round(float(c) / 255.0, 4) for c in np.asarray(main)[:3])  # type: ignore
    weights = np.asarray(mesh.area_faces, dtype=np.float64)
    if not weights.sum() > 0:
        weights = np.ones(len(colours))
    rgb = (np.asarray(colours, dtype=np.float64)[:, :3] * weights[:, None]).sum(0) / weights.sum()
    return tuple(round(float(c) / 255.0, 4) for c in rgb)  # type: ignore[return-value]


def check_obj_text(data: bytes) -> None:
    """ValueError unless an OBJ file's bytes are UTF-8 text (ASCII is): what trimesh reads an OBJ
    as. Checked before trimesh, which otherwise guesses another encoding with chardet, an
    optional package, and reports its absence instead of the file's fault."""
    try:
        data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ValueError(f"it is not a readable OBJ file (not UTF-8 text: byte {exc.start})"
                         ) from None


def _load_scene(path: Path, folder: Path, companions: dict[str, str] | None):
    """The trimesh scene of `path`, its references checked first and every file it reads beside
    it through the policy resolver. PathRefused for a reference the policy refuses."""
    import trimesh

    mesh_references(folder, path)
    if path.suffix.lower() == ".obj":
        check_obj_text(path.read_bytes())
    resolver = policy_resolver(folder, path.parent)
    try:
        scene = trimesh.load(str(path), force="scene", process=False, resolver=resolver)
    except Exception as exc:  # trimesh raises many kinds for a broken file
        if resolver.refused:
            raise PathRefused(resolver.refused) from None
        raise ValueError(f"{type(exc).__name__}: {exc}".splitlines()[0]) from None
    if resolver.refused:
        raise PathRefused(resolver.refused)
    if companions is not None:
        companions.update(sorted(resolver.read.items()))
    return scene


def read_mesh(path: Path, companions: dict[str, str] | None = None, folder: Path | None = None
              ) -> list[tuple[np.ndarray, np.ndarray, tuple[float, float, float]]]:
    """(vertices, faces, rgb) of every triangle mesh in the file, node transforms applied (file
    frame). ValueError, with the reason, when the file holds no readable triangles; PathRefused
    when it names a file outside `folder` (default: the file's own folder) or one the path policy
    refuses. `companions`, when given, receives name -> sha256 of the other files the mesh read."""
    import trimesh

    scene = _load_scene(path, Path(folder or path.parent), companions)
    parts = []
    for node in sorted(scene.graph.nodes_geometry):  # by name: the same part order every run
        transform, geometry = scene.graph[node]
        mesh = scene.geometry[geometry]
        if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
            continue
        vertices = np.asarray(mesh.vertices, dtype=np.float64)
        vertices = vertices @ np.asarray(transform)[:3, :3].T + np.asarray(transform)[:3, 3]
        faces = np.asarray(mesh.faces, dtype=np.int64)
        if not np.isfinite(vertices).all():
            raise ValueError("it has non-finite vertex coordinates")
        if faces.min() < 0 or faces.max() >= len(vertices):
            raise ValueError("a face refers to a vertex that does not exist")
        parts.append((vertices, faces, _face_rgb(mesh)))
    if not parts:
        raise ValueError("it holds no triangles")
    return parts


def to_model_frame(parts, entry, suffix: str):
    """The parts rotated into the model frame (z up, front +y) and scaled: by `entry.scale`, or
    per axis to exactly `entry.size`. ValueError when the result is thinner than MIN_EXTENT on an
    axis."""
    up_default, front_default = DEFAULT_AXES[suffix]
    rotation = frame_rotation(entry.up or up_default, entry.front or front_default)
    turned = [(v @ rotation.T, f, rgb) for v, f, rgb in parts]
    stacked = np.concatenate([v for v, _, _ in turned])
    extent = stacked.max(0) - stacked.min(0)
    if entry.size is not None:
        if (extent <= 0).any():
            raise ValueError(f"it is flat (extent {extent.round(6).tolist()} after up/front)")
        gain = np.asarray(entry.size) / extent
    else:
        gain = np.full(3, entry.scale if entry.scale is not None else 1.0)
    out = [(v * gain, f, rgb) for v, f, rgb in turned]
    size = extent * gain
    if (size < MIN_EXTENT).any():
        raise ValueError(f"its size is {np.round(size, 4).tolist()} m: under {MIN_EXTENT} m on an "
                         "axis (give scale or size)")
    return tuple(out)
