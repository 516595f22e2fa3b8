"""The objects of a BOP export (simgen.export.bop): which instances share a BOP `obj_id`, each
object's model as BOP wants it (a PLY in millimetres with vertex normals and colours, its origin
at the centre of its 3D bounding box) and models_info.json, plus the JSON layout BOP's files use.

An object is one distinct (model, material, variation) of scene.json's instances: exactly what
simgen.catalog.build_mesh builds a mesh from, so every instance of an object has that object's
mesh, vertex for vertex and colour for colour, and instances that differ in any of the three
(a scale, an accessory, a colour shift) are different objects, as BOP's obj_id is one physical
object model. Objects are numbered from 1 in the order of (model, material, variation as sorted
JSON).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import numpy as np

MM_PER_M = 1000.0


@dataclass
class BopObject:
    """One BOP object: what its mesh is built from and the scene.json instances that are it."""

    obj_id: int
    model: str
    material: str
    variation: dict
    cls: str
    instances: list[int] = field(default_factory=list)
    centre_m: np.ndarray | None = None  # its bounding-box centre in simgen's object frame, metres


def object_key(instance: dict) -> tuple[str, str, str]:
    """What makes two instances one object: model, material and variation (sorted JSON)."""
    return (str(instance["model"]), str(instance["material"]),
            json.dumps(instance.get("variation") or {}, sort_keys=True))


def scene_objects(instances: list[dict]) -> dict[tuple[str, str, str], BopObject]:
    """object_key -> BopObject of every instance of scene.json, obj_id 1.. in key order."""
    by_key: dict[tuple[str, str, str], list[dict]] = {}
    for inst in sorted(instances, key=lambda i: int(i["id"])):
        by_key.setdefault(object_key(inst), []).append(inst)
    objects = {}
    for n, key in enumerate(sorted(by_key)):
        first = by_key[key][0]
        objects[key] = BopObject(n + 1, key[0], key[1], json.loads(key[2]), str(first["class"]),
                                 [int(i["id"]) for i in by_key[key]])
    return objects


def object_mesh(instance: dict):
    """The trimesh of a scene.json instance, as the renderer draws it, in its own frame."""
    from simgen.render.meshes import instance_mesh
    from simgen.scene import Instance

    return instance_mesh(Instance.from_dict(instance))


def vertex_colours(mesh) -> np.ndarray:
    """(V, 3) uint8 colour of each vertex: the colour of a face using it. simgen's meshes are
    stacked one-colour parts with vertices of their own, so this is the part's colour exactly."""
    import numpy as np

    colours = np.full((len(mesh.vertices), 3), 255, dtype=np.uint8)
    face_rgb = np.asarray(mesh.visual.face_colors)[:, :3]
    colours[np.asarray(mesh.faces).ravel()] = np.repeat(face_rgb, 3, axis=0)
    return colours


def model_arrays(mesh) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(vertices in mm, float32, centred on the bounding box), angle-weighted vertex normals
    (float32), vertex colours (uint8), faces (int32) and the centre (metres, object frame)."""
    import numpy as np

    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    lo, hi = vertices.min(axis=0), vertices.max(axis=0)
    centre = (lo + hi) / 2
    points = ((vertices - centre) * MM_PER_M).astype(np.float32)
    normals = np.asarray(mesh.vertex_normals, dtype=np.float32)
    return points, normals, vertex_colours(mesh), np.asarray(mesh.faces, dtype=np.int32), centre


def ply_bytes(points: np.ndarray, normals: np.ndarray, colours: np.ndarray, faces: np.ndarray,
              comments: tuple[str, ...] = ()) -> bytes:
    """A binary little-endian PLY: x y z nx ny nz (float) red green blue (uchar) per vertex,
    triangles as `list uchar int vertex_indices` (what bop_toolkit's inout.load_ply reads)."""
    import numpy as np

    vertex = np.empty(len(points), dtype=[("p", "<f4", 3), ("n", "<f4", 3), ("c", "u1", 3)])
    vertex["p"], vertex["n"], vertex["c"] = points, normals, colours
    face = np.empty(len(faces), dtype=[("k", "u1"), ("i", "<i4", 3)])
    face["k"], face["i"] = 3, faces
    header = ["ply", "format binary_little_endian 1.0", *(f"comment {c}" for c in comments),
              f"element vertex {len(points)}",
              *(f"property float {a}" for a in ("x", "y", "z", "nx", "ny", "nz")),
              *(f"property uchar {c}" for c in ("red", "green", "blue")),
              f"element face {len(faces)}", "property list uchar int vertex_indices", "end_header"]
    return ("\n".join(header) + "\n").encode("ascii") + vertex.tobytes() + face.tobytes()


def read_ply(data: bytes) -> dict[str, np.ndarray]:
    """The arrays of a ply_bytes file back: pts, normals, colors (V, 3) and faces (F, 3)."""
    import numpy as np

    end = data.index(b"end_header\n") + len(b"end_header\n")
    header = data[:end].decode("ascii").splitlines()
    n_vertex = next(int(line.split()[-1]) for line in header if line.startswith("element vertex"))
    n_face = next(int(line.split()[-1]) for line in header if line.startswith("element face"))
    vertex = np.frombuffer(data, dtype=[("p", "<f4", 3), ("n", "<f4", 3), ("c", "u1", 3)],
                           count=n_vertex, offset=end)
    face = np.frombuffer(data, dtype=[("k", "u1"), ("i", "<i4", 3)], count=n_face,
                         offset=end + vertex.nbytes)
    return {"pts": vertex["p"].astype(np.float64), "normals": vertex["n"].astype(np.float64),
            "colors": vertex["c"].copy(), "faces": face["i"].copy()}


def diameter(points: np.ndarray) -> float:
    """The largest distance between two of the points (BOP's model diameter). The farthest
    pair lies on the convex hull, so only its vertices are compared (all of them when the
    points span no volume)."""
    import numpy as np
    from scipy.spatial import ConvexHull
    from scipy.spatial.distance import pdist

    pts = np.unique(np.asarray(points, dtype=np.float64), axis=0)
    if len(pts) < 2:
        return 0.0
    try:
        pts = pts[ConvexHull(pts).vertices]
    except Exception:  # flat or degenerate: scipy's QhullError; compare every pair
        pass
    return float(pdist(pts).max())


def model_info(points: np.ndarray) -> dict[str, float]:
    """models_info.json's entry of a model's vertices (mm): diameter, min_x/y/z, size_x/y/z."""
    import numpy as np

    pts = np.asarray(points, dtype=np.float64)
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    info = {"diameter": diameter(pts)}
    for axis, name in enumerate("xyz"):
        info[f"min_{name}"] = float(lo[axis])
        info[f"size_{name}"] = float(hi[axis] - lo[axis])
    return info


def bop_json_text(content: dict) -> str:
    """A dict keyed by integers as bop_toolkit's inout.save_json writes it: one key per line in
    numeric order, each value as sorted JSON."""
    rows = [f'  "{k}": {json.dumps(v, sort_keys=True)}' for k, v in
            sorted(content.items(), key=lambda kv: int(kv[0]))]
    return "{\n" + ",\n".join(rows) + ("\n}" if rows else "}") + "\n"
