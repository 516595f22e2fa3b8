"""scene.glb's materials (simgen.io.scene_gltf): one atlas material per mesh whose texture times
COLOR_0 gives the renderer's base colour, a glTF document that passes the checks the Khronos
validator makes, trimesh reading it with its texture, and (where node and the npm package
gltf-validator are installed, $GLTF_VALIDATOR) the validator itself."""

import copy
import io
import json
import struct

import numpy as np
import pytest

from simgen import api
from simgen.catalog.assets import activate_recorded
from simgen.io.scene_files import export_glb
from simgen.render import textures
from simgen.render.meshes import instance_mesh
from simgen.scene import instances_from_dict, plan_from_dict

COMPONENTS = {5120: np.int8, 5121: np.uint8, 5122: np.int16, 5123: np.uint16,
              5125: np.uint32, 5126: np.float32}
WIDTH = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT4": 16}
# The frame shader's wear blend (shaders/mesh_lambert.frag)
SCUFF_GREY, SCUFF_MIX, SCUFF_DARKEN, SCUFF_EDGE = 0.5, 0.45, 0.9, 16.0


@pytest.fixture(scope="module")
def scene() -> dict:
    data = api.generate_scene("default", rooms=2, seed=3, sequences=1, frames=2).data
    return json.loads(json.dumps(data))  # what the second process reads: scene.json's values


@pytest.fixture(scope="module")
def glb(scene, tmp_path_factory):
    path = tmp_path_factory.mktemp("glb") / "scene.glb"
    export_glb(scene, path)
    return path


@pytest.fixture(scope="module")
def flat_glb(scene, tmp_path_factory):
    flat = copy.deepcopy(scene)
    flat["config"]["preset"]["materials"]["textures"] = False
    path = tmp_path_factory.mktemp("glb_flat") / "scene.glb"
    export_glb(flat, path)
    return path


def read_glb(path):
    """(glTF JSON, BIN chunk bytes), the container's header and chunks checked."""
    data = path.read_bytes()
    magic, version, length = struct.unpack_from("<4sII", data, 0)
    assert (magic, version, length) == (b"glTF", 2, len(data))
    json_length, json_type = struct.unpack_from("<I4s", data, 12)
    assert json_type == b"JSON" and json_length % 4 == 0
    bin_offset = 20 + json_length
    bin_length, bin_type = struct.unpack_from("<I4s", data, bin_offset)
    assert bin_type == b"BIN\0" and bin_offset + 8 + bin_length == len(data)
    return json.loads(data[20:bin_offset]), data[bin_offset + 8:]


def accessor(doc, binary, index) -> np.ndarray:
    acc = doc["accessors"][index]
    view = doc["bufferViews"][acc["bufferView"]]
    dtype = np.dtype(COMPONENTS[acc["componentType"]]).newbyteorder("<")
    start = view.get("byteOffset", 0) + acc.get("byteOffset", 0)
    count = acc["count"] * WIDTH[acc["type"]]
    return np.frombuffer(binary, dtype, count, start).reshape(acc["count"], -1)


def atlas(doc, binary) -> np.ndarray:
    import cv2

    view = doc["bufferViews"][doc["images"][0]["bufferView"]]
    png = binary[view["byteOffset"]:view["byteOffset"] + view["byteLength"]]
    image = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_UNCHANGED)
    return image[..., ::-1] if image.ndim == 3 else image  # BGR -> RGB


def srgb_to_linear(x: np.ndarray) -> np.ndarray:
    return np.where(x <= 0.04045, x / 12.92, ((x + 0.055) / 1.055) ** 2.4)


def node_meshes(doc, binary) -> dict[str, tuple]:
    """node name -> (positions, COLOR_0, TEXCOORD_0, triangles) of its mesh."""
    out = {}
    for node in doc["nodes"]:
        if "mesh" in node:
            (prim,) = doc["meshes"][node["mesh"]]["primitives"]
            attrs = prim["attributes"]
            out[node["name"]] = (accessor(doc, binary, attrs["POSITION"]),
                                 accessor(doc, binary, attrs["COLOR_0"]),
                                 accessor(doc, binary, attrs["TEXCOORD_0"]),
                                 accessor(doc, binary, prim["indices"]).reshape(-1, 3))
    return out


def test_document_passes_the_validators_structural_checks(glb):
    doc, binary = read_glb(glb)
    assert doc["asset"]["version"] == "2.0" and doc["buffers"] == [{"byteLength": len(binary)}]
    for view in doc["bufferViews"]:
        assert view["byteOffset"] % 4 == 0
        assert view["byteOffset"] + view["byteLength"] <= len(binary)
        assert view.get("target", 34962) in (34962, 34963)
    for acc in doc["accessors"]:
        view = doc["bufferViews"][acc["bufferView"]]
        size = np.dtype(COMPONENTS[acc["componentType"]]).itemsize * WIDTH[acc["type"]]
        assert acc["count"] * size <= view["byteLength"]
    assert [i["mimeType"] for i in doc["images"]] == ["image/png"]
    view = doc["bufferViews"][doc["images"][0]["bufferView"]]
    assert binary[view["byteOffset"]:view["byteOffset"] + 8] == b"\x89PNG\r\n\x1a\n"
    assert "target" not in view
    for sampler in doc["samplers"]:
        assert sampler["magFilter"] in (9728, 9729)
        assert sampler["minFilter"] in (9728, 9729, 9984, 9985, 9986, 9987)
        assert sampler["wrapS"] in (33071, 33648, 10497) and sampler["wrapT"] in (33071, 33648, 10497)
    for material in doc["materials"]:
        pbr = material["pbrMetallicRoughness"]
        assert all(0 <= f <= 1 for f in pbr.get("baseColorFactor", [1, 1, 1, 1]))
        assert 0 <= pbr["metallicFactor"] <= 1 and 0 <= pbr["roughnessFactor"] <= 1
        assert pbr["baseColorTexture"]["index"] < len(doc["textures"])
    for mesh in doc["meshes"]:
        for prim in mesh["primitives"]:
            attrs = prim["attributes"]
            position = doc["accessors"][attrs["POSITION"]]
            values = accessor(doc, binary, attrs["POSITION"])
            assert position["min"] == values.min(axis=0).tolist()
            assert position["max"] == values.max(axis=0).tolist()
            colour = doc["accessors"][attrs["COLOR_0"]]
            assert colour["normalized"] and colour["componentType"] == 5121
            assert doc["accessors"][attrs["TEXCOORD_0"]]["count"] == position["count"]
            triangles = accessor(doc, binary, prim["indices"]).reshape(-1, 3)
            assert triangles.max() < position["count"]
            assert np.all((triangles[:, 0] != triangles[:, 1]) & (triangles[:, 1] != triangles[:, 2])
                          & (triangles[:, 0] != triangles[:, 2]))  # no degenerate triangles
            assert prim["material"] < len(doc["materials"])


def test_nodes_keep_their_names_under_the_y_up_root(glb, scene):
    doc, _ = read_glb(glb)
    assert doc["nodes"][0] == {"name": "world", "children": [1]}
    assert doc["nodes"][1]["name"] == "z_up_world"
    names = [doc["nodes"][i]["name"] for i in doc["nodes"][1]["children"]]
    assert names == ([f"room_{r['id']}" for r in scene["rooms"]]
                     + [f"instance_{i['id']}_{i['class']}" for i in scene["instances"]])


def test_trimesh_reads_every_mesh_with_the_atlas_texture(glb):
    import trimesh

    doc, binary = read_glb(glb)
    image = atlas(doc, binary)
    loaded = trimesh.load(glb, force="scene")
    assert len(loaded.geometry) == len(doc["meshes"])
    for name, mesh in loaded.geometry.items():
        material = mesh.visual.material
        assert material.baseColorTexture is not None, name
        assert material.baseColorTexture.size == (image.shape[1], image.shape[0])
        uv = mesh.visual.uv
        assert uv.shape == (len(mesh.vertices), 2)
        assert uv.min() >= 0 and uv.max() <= 1


def renderer_base_colour(surf, faces, uv, size: int) -> np.ndarray:
    """(K, 3) linear base colour that the frame shader gives faces `faces` of a Surface at
    texture coordinates `uv` before lighting: face colour x base colour factor (255 / NEUTRAL,
    textures.pyrender_material) x texel / 255, the texel of the kind's tile at fract(uv), read
    as pyrender uploads it (first row last), worn texels blended towards grey."""
    names = textures.texture_kinds()
    out = np.empty((len(faces), 3))
    frac = uv - np.floor(uv)
    col = np.minimum((frac[:, 0] * size).astype(int), size - 1)
    row = size - 1 - np.minimum((frac[:, 1] * size).astype(int), size - 1)
    for k, (f, r, c) in enumerate(zip(faces, row, col, strict=True)):
        texel = textures.texture(names[surf.kinds[f]], 0, size)[r, c].astype(float)
        base = surf.colours[3 * f, :3] / 255.0 * texel[:3] / textures.NEUTRAL
        wear = surf.wear[3 * f]
        worn = np.clip((wear - texel[3] / 255.0) * SCUFF_EDGE, 0, 1) if wear > 0 else 0.0
        base = base * (1 - worn) + (base * (1 - SCUFF_MIX) + SCUFF_GREY * SCUFF_MIX) * SCUFF_DARKEN * worn
        out[k] = np.clip(base, 0, 1)
    return out


def containing_faces(surf, points: np.ndarray):
    """For each point, the faces of `surf` whose triangle holds it: (point index, face index,
    barycentric weights) of every pair."""
    tri = surf.positions.reshape(-1, 3, 3)
    a, e1, e2 = tri[:, 0], tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    normal = np.cross(e1, e2)
    area2 = np.einsum("ij,ij->i", normal, normal)
    d = points[:, None, :] - a[None]
    off_plane = np.abs(np.einsum("kfj,fj->kf", d, normal)) / np.sqrt(np.maximum(area2, 1e-30))
    w1 = np.einsum("kfj,fj->kf", np.cross(d, e2[None]), normal) / np.maximum(area2, 1e-30)
    w2 = np.einsum("kfj,fj->kf", np.cross(e1[None], d), normal) / np.maximum(area2, 1e-30)
    inside = (off_plane < 1e-5) & (w1 >= -1e-4) & (w2 >= -1e-4) & (w1 + w2 <= 1 + 1e-4)
    inside &= area2[None] > 1e-18
    k, f = np.nonzero(inside)
    weights = np.stack([1 - w1[k, f] - w2[k, f], w1[k, f], w2[k, f]], axis=1)
    return k, f, weights


def glb_base_colour(mesh, tris: np.ndarray, image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(centroids, (K, 3) linear base colour a viewer gives them: COLOR_0 x sRGB-decoded texel
    nearest to the centroid's TEXCOORD_0)."""
    positions, colours, uv, triangles = mesh
    corners = triangles[tris]
    centre_uv = uv[corners].mean(axis=1)
    h, w = image.shape[:2]
    texel = image[np.minimum((centre_uv[:, 1] * h).astype(int), h - 1),
                  np.minimum((centre_uv[:, 0] * w).astype(int), w - 1)][:, :3]
    decoded = srgb_to_linear(texel / 255.0)
    colour = colours[corners[:, 0], :3] / 255.0
    assert np.all(colours[corners[:, 0]] == colours[corners[:, 1]])  # one colour per triangle
    return positions[corners].mean(axis=1), colour * decoded


def compare_with_renderer(mesh, surf, image, size, samples: int, rng) -> tuple[int, int]:
    """(samples matched, samples taken): a triangle of the glb matches when its viewer colour
    is, within the 8-bit roundings, the renderer's base colour at its centroid on one of the
    Surface's faces that hold the centroid."""
    tris = rng.choice(len(mesh[3]), size=min(samples, len(mesh[3])), replace=False)
    centroids, seen = glb_base_colour(mesh, tris, image)
    k, f, weights = containing_faces(surf, centroids.astype(np.float64))
    assert set(k.tolist()) == set(range(len(tris)))  # every glb triangle lies on the surface
    uv = np.einsum("kc,kcj->kj", weights, surf.uv.reshape(-1, 3, 2)[f])
    expected = renderer_base_colour(surf, f, uv, size)
    close = np.abs(seen[k] - expected).max(axis=1) <= 0.012
    matched = np.zeros(len(tris), bool)
    np.logical_or.at(matched, k, close)
    return int(matched.sum()), len(tris)


def test_texture_times_colour_is_the_renderers_base_colour(glb, scene):
    doc, binary = read_glb(glb)
    image, meshes = atlas(doc, binary), node_meshes(doc, binary)
    looks = scene["config"]["preset"]["materials"]
    activate_recorded(scene)
    plan, size, rng = plan_from_dict(scene), looks["texture_size"], np.random.default_rng(0)
    surfaces = {}
    for room in plan.rooms:
        fc, wc = scene["room_colours"][room.type]
        surfaces[f"room_{room.id}"] = textures.structure_surface(room, list(plan.walls), fc, wc)
    for inst in instances_from_dict(scene):
        surfaces[f"instance_{inst.id}_{inst.cls}"] = textures.instance_surface(inst, looks["wear"])
    worn = [n for n, s in surfaces.items() if s.wear.max() > 0]
    textured = [n for n, s in surfaces.items() if s.kinds.max() > 0 and n not in worn]
    assert worn and textured
    checked = [n for n in surfaces if n.startswith("room_")] + worn[:4] + textured[:8]
    matched = taken = 0
    for name in dict.fromkeys(checked):
        m, t = compare_with_renderer(meshes[name], surfaces[name], image, size, 150, rng)
        assert m >= 0.97 * t, (name, m, t)
        matched, taken = matched + m, taken + t
    assert matched >= 0.99 * taken


def test_flat_scene_has_the_renderers_face_colours(flat_glb, scene):
    doc, binary = read_glb(flat_glb)
    image, meshes = atlas(doc, binary), node_meshes(doc, binary)
    activate_recorded(scene)
    rng = np.random.default_rng(1)
    for inst in instances_from_dict(scene)[:20]:
        mesh = instance_mesh(inst)
        positions, colours, uv, triangles = meshes[f"instance_{inst.id}_{inst.cls}"]
        assert len(triangles) == len(mesh.faces)  # nothing cut: every face is plain
        # the faces in their order (none cut, none left out)
        tris = rng.choice(len(triangles), size=min(40, len(triangles)), replace=False)
        _, seen = glb_base_colour(meshes[f"instance_{inst.id}_{inst.cls}"], tris, image)
        expected = np.asarray(mesh.visual.face_colors)[tris, :3] / 255.0
        np.testing.assert_allclose(seen, expected, atol=1e-9)


def test_exact_twins_share_one_mesh_and_corners_are_shared(scene, glb, tmp_path):
    twinned = copy.deepcopy(scene)
    twin = copy.deepcopy(twinned["instances"][0])
    twin["id"] = max(i["id"] for i in twinned["instances"]) + 1
    twin["pose"][0][3] += 0.5  # elsewhere, the same model, material and variation
    twinned["instances"].append(twin)
    export_glb(twinned, tmp_path / "scene.glb")
    doc, binary = read_glb(tmp_path / "scene.glb")
    mesh_of = {n["name"]: n.get("mesh") for n in doc["nodes"]}
    first = twinned["instances"][0]
    assert mesh_of[f"instance_{first['id']}_{first['class']}"] == mesh_of[
        f"instance_{twin['id']}_{twin['class']}"]
    assert len(doc["meshes"]) == len(read_glb(glb)[0]["meshes"])  # the twin adds no mesh
    positions, _, _, triangles = node_meshes(doc, binary)[f"instance_{first['id']}_{first['class']}"]
    assert len(positions) < 3 * len(triangles)  # corners of a face's two triangles indexed once


def test_the_khronos_validator_finds_no_errors(glb, flat_glb):
    from bench.gltf_validate import find_validator, validate

    validator = find_validator()
    if validator is None:
        pytest.skip("no glTF validator: needs node and the npm package gltf-validator in "
                    "$GLTF_VALIDATOR (npm install --prefix DIR gltf-validator)")
    for path in (glb, flat_glb):
        issues = validate(path, validator)
        assert issues["numErrors"] == 0 and issues["numWarnings"] == 0, issues["messages"][:5]


def test_glb_bytes_are_a_function_of_the_scene(glb, scene, tmp_path):
    again = tmp_path / "scene.glb"
    export_glb(copy.deepcopy(scene), again)
    assert again.read_bytes() == glb.read_bytes()


def test_atlas_is_a_png_of_power_of_two_sides(glb):
    from PIL import Image

    doc, binary = read_glb(glb)
    view = doc["bufferViews"][doc["images"][0]["bufferView"]]
    with Image.open(io.BytesIO(binary[view["byteOffset"]:view["byteOffset"] + view["byteLength"]])) as im:
        w, h = im.size
        assert im.mode == "RGB"
    assert w & (w - 1) == 0 and h & (h - 1) == 0
