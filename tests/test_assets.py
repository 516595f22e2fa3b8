"""User assets (`--assets DIR`): manifest parsing and every bad-manifest case, the conversion of
loaded meshes to the model frame, registration beside the procedural catalog, builds that place
them (recorded in scene.json with the file's sha256, same bytes for the same seed), and real
third-party meshes from pybullet_data."""

import hashlib
import json
import shutil
import subprocess
import sys
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
import trimesh

from simgen import catalog
from simgen.catalog import assets
from simgen.catalog.asset_meshes import _axis, frame_rotation
from simgen.config import BuildOptions, load_preset
from simgen.errors import UserError
from simgen.pipeline.build import build
from simgen.pipeline.generate import generate_scene

TINY = BuildOptions(rooms=1, seed=0, sequences=1, frames=4, width=64, height=48, workers=1)

BOX = '''
[[models]]
cls = "crate"
model = "red"
file = "box.obj"
mass = 2.0
rooms = ["office"]
count = [2, 2]
colours = { green = [0.1, 0.7, 0.2] }
'''
VASE = '''
[[models]]
cls = "vase"
model = "blue"
file = "vase.glb"
placement = "surface"
on = "desk"
size = [0.1, 0.1, 0.3]
mass = 0.5
rooms = ["office"]
count = [1, 1]
'''


def make_meshes(folder: Path) -> None:
    """box.obj: a 0.3 x 0.2 x 0.1 m red box, z up (OBJ default); vase.glb: a 0.1 m wide, 0.3 m
    long blue cylinder along the file's +y (glTF's up)."""
    folder.mkdir(parents=True, exist_ok=True)
    box = trimesh.creation.box(extents=(0.3, 0.2, 0.1))
    box.visual.face_colors = [204, 51, 51, 255]
    box.export(folder / "box.obj")
    vase = trimesh.creation.cylinder(radius=0.05, height=0.3, sections=12)
    vase.apply_transform(trimesh.transformations.rotation_matrix(-np.pi / 2, (1, 0, 0)))
    vase.visual.face_colors = [51, 51, 204, 255]
    vase.export(folder / "vase.glb")


@pytest.fixture(autouse=True)
def no_assets_left():
    yield
    assets.deactivate()


@pytest.fixture()
def folder(tmp_path):
    d = tmp_path / "assets"
    make_meshes(d)
    (d / "assets.toml").write_text(BOX + VASE)
    return d


def preset_with(folder: Path):
    from dataclasses import replace

    return replace(load_preset("default"), assets=str(folder))


# --- frames and conversion -----------------------------------------------------------------------


@pytest.mark.parametrize("up, front", [("+y", "+z"), ("+z", "+y"), ("-x", "+z"), ("+z", "-x")])
def test_frame_rotation_maps_up_to_z_and_front_to_y(up, front):
    r = frame_rotation(up, front)
    assert np.allclose(r @ _axis(up), (0, 0, 1))
    assert np.allclose(r @ _axis(front), (0, 1, 0))
    assert np.isclose(np.linalg.det(r), 1.0)  # a turn, never a mirror


def test_gltf_y_up_by_hand():
    # glTF: +y up, front +z. Then the file's x points left of the front: model x = -file x.
    r = frame_rotation("+y", "+z")
    assert np.allclose(r @ (1, 2, 3), (-1, 3, 2))


def test_loaded_models_take_their_file_size_and_frame(folder):
    assets.use_assets(folder)
    crate = catalog.get_model("crate/red")
    assert crate.size == (0.3, 0.2, 0.1)  # OBJ: z up as written
    vase = catalog.get_model("vase/blue")
    assert vase.size == (0.1, 0.1, 0.3)  # glTF: its +y length became the height
    assert crate.materials[0].name == "source" and [m.name for m in crate.materials] == [
        "source", "green"]
    assert np.allclose(crate.materials[0].colours["part0"], (0.8, 0.2, 0.2))
    assert not crate.wear and not crate.sticker_sites and not crate.accessories
    mesh = catalog.build_mesh(crate, "source", catalog.Variation())
    (x0, y0, z0), (x1, y1, z1) = mesh.bounds
    assert np.allclose((x0 + x1, y0 + y1, z0), 0.0) and np.allclose((x1 - x0, y1 - y0, z1 - z0),
                                                                      (0.3, 0.2, 0.1))


def test_front_and_scale_turn_and_grow_the_model(folder):
    (folder / "assets.toml").write_text(BOX.replace('mass = 2.0', 'mass = 2.0\nfront = "+x"\n'
                                                                   'scale = 2.0'))
    assets.use_assets(folder)
    # front +x: the file's 0.3 m x becomes the depth; scale 2 doubles every extent
    assert catalog.get_model("crate/red").size == (0.4, 0.6, 0.2)


def test_twin_variation_shifts_colour_and_scale_but_draws_no_wear(folder):
    assets.use_assets(folder)
    crate = catalog.get_model("crate/red")
    rng = np.random.default_rng(3)
    variations = [catalog.sample_variation(rng, 1.0, crate) for _ in range(40)]
    assert all(v.wear == 0 and v.sticker is None and v.accessory is None for v in variations)
    assert any(v.scale != (1.0, 1.0, 1.0) for v in variations)
    v = next(v for v in variations if v.colour_shift != (0.0, 0.0, 0.0))
    mesh = catalog.build_mesh(crate, "green", v)
    expected = np.clip(np.array((0.1, 0.7, 0.2)) + v.colour_shift, 0, 1)
    assert np.allclose(mesh.visual.face_colors[0, :3] / 255.0, expected, atol=1 / 255)
    assert np.allclose(mesh.extents, np.array((0.3, 0.2, 0.1)) * v.scale, atol=1e-9)


def test_another_folder_replaces_the_models_of_the_first(folder, tmp_path):
    assets.use_assets(folder)
    other = tmp_path / "other"
    make_meshes(other)
    (other / "assets.toml").write_text(BOX.replace('model = "red"', 'model = "plain"'))
    assets.use_assets(other)
    assert "crate/plain" in catalog.list_models()
    assert "crate/red" not in catalog.list_models() and "vase" not in catalog.classes()
    assets.deactivate()
    assert "crate" not in catalog.classes()


# --- bad manifests and meshes ----------------------------------------------------------------------


BAD = [
    ("", "missing required key 'models'"),
    ("[[models]]\ncls = 'x'", "models[0]: missing"),
    ("[[models]\n", "malformed TOML"),
    (BOX.replace("mass = 2.0", "mass = 2.0\nbogus = 1"), "models[0]: unknown key 'bogus'"),
    (BOX.replace("mass = 2.0", "mass = nan"), "models[0].mass: nan is not a finite number"),
    (BOX.replace("mass = 2.0", "mass = -1.0"), "models[0].mass: -1.0 is outside"),
    (BOX.replace("mass = 2.0", "mass = 2.0\nscale = inf"), "models[0].scale: inf is not a finite"),
    (BOX.replace("mass = 2.0", "mass = 2.0\nscale = 2.0\nsize = [1, 1, 1]"),
     "models[0].size: give scale or size, not both"),
    (BOX.replace("mass = 2.0", "mass = 2.0\nup = 'z'"), "models[0].up: unknown axis 'z'"),
    (BOX.replace("mass = 2.0", "mass = 2.0\nup = '+y'\nfront = '-y'"),
     "models[0].file: cannot use 'box.obj' as a mesh: up +y and front -y must be perpendicular"),
    (BOX.replace('rooms = ["office"]', 'rooms = ["dungeon"]'),
     "models[0].rooms[0]: unknown room type 'dungeon'"),
    (BOX.replace("count = [2, 2]", "count = [3, 2]"), "models[0].count: [3, 2] must satisfy"),
    (BOX.replace("mass = 2.0", "mass = 2.0\nplacement = 'ceiling'"),
     "models[0].placement: unknown placement 'ceiling'"),
    (BOX.replace("mass = 2.0", "mass = 2.0\nplacement = 'surface'"),
     "models[0].on: placement 'surface' needs the class to stand on"),
    (VASE.replace('placement = "surface"', 'placement = "free"'),
     "models[0].on: is only for placement 'surface' (placement is 'free')"),
    (VASE.replace('on = "desk"', 'on = "pedestal"'), "models[0].on: unknown class 'pedestal'"),
    (BOX.replace('file = "box.obj"', 'file = "nothere.obj"'),
     "models[0].file: 'nothere.obj' does not exist"),
    (BOX.replace('file = "box.obj"', 'file = "box.stl"'), "models[0].file: 'box.stl' is not one of"),
    (BOX.replace('file = "box.obj"', 'file = "broken.glb"'),
     "models[0].file: cannot use 'broken.glb' as a mesh"),
    (BOX.replace('file = "box.obj"', 'file = "empty.obj"'),
     "models[0].file: cannot use 'empty.obj' as a mesh: it holds no triangles"),
    (BOX.replace("mass = 2.0", "mass = 2.0\nscale = 0.01"),
     "models[0].file: cannot use 'box.obj' as a mesh: its size is [0.003, 0.002, 0.001] m"),
    (BOX + BOX, "models[1].model: 'crate/red' is given twice"),
    (BOX + BOX.replace('model = "red"', 'model = "b"').replace("[2, 2]", "[1, 2]"),
     "models[1].count: differs from models[0] of the same class 'crate'"),
    (BOX.replace('cls = "crate"\nmodel = "red"', 'cls = "chair"\nmodel = "four_leg"'),
     "models[0].model: 'chair/four_leg' is a procedural catalog model"),
    (BOX.replace('cls = "crate"', 'cls = "chair"'),
     "models[0].rooms: 'chair' is a catalog class: its models join it wherever the preset"),
    (BOX.replace('model = "red"', 'model = "a/b"'), "models[0].model: 'a/b' must be a non-empty"),
]


@pytest.mark.parametrize("text, message", BAD)
def test_bad_manifest_is_one_line_naming_file_and_field(folder, text, message):
    (folder / "broken.glb").write_bytes(b"glTF\x02\x00\x00\x00 certainly not a mesh")
    (folder / "empty.obj").write_text("# no faces\nv 0 0 0\n")
    (folder / "assets.toml").write_text(text)
    with pytest.raises(UserError) as info:
        assets.load_library(folder)
    text = str(info.value)
    assert "\n" not in text and message in text, text
    assert text.startswith(str(folder / "assets.toml")), text
    assert "crate" not in catalog.classes()  # nothing registered


def test_missing_folder_and_manifest(tmp_path):
    with pytest.raises(UserError, match="does not exist or is not a folder"):
        assets.load_library(tmp_path / "nothere")
    with pytest.raises(UserError, match="has no assets.toml"):
        assets.load_library(tmp_path)


def test_cli_bad_manifest_exits_2_and_writes_nothing(folder, tmp_path):
    (folder / "assets.toml").write_text(BOX.replace("mass = 2.0", "mass = 0"))
    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, "-m", "simgen.cli", "build", "--rooms", "1",
                           "--frames", "4", "--size", "64x48", "--assets", str(folder),
                           "--out", str(out), "--quiet"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "assets.toml: models[0].mass: 0.0 is outside" in lines[0], lines
    assert sorted(p.name for p in tmp_path.iterdir()) == ["assets"]


# --- builds --------------------------------------------------------------------------------------------


def test_generated_scene_places_assets_on_and_beside_furniture(folder):
    gen = generate_scene(preset_with(folder), TINY)
    by_id = {i.id: i for i in gen.instances}
    crates = [i for i in gen.instances if i.cls == "crate"]
    vases = [i for i in gen.instances if i.cls == "vase"]
    assert len(crates) == 2 and all(i.model == "crate/red" and i.support is None for i in crates)
    assert vases, "the office's desks get a vase"
    room = gen.plan.rooms[0].rect
    for vase in vases:
        desk = by_id[vase.support]
        assert desk.cls == "desk"
        top = desk.pose[2, 3] + catalog.get_model(desk.model).support_height * \
            desk.variation["scale"][2]
        assert abs(vase.aabb[0][2] - top) < 0.01  # settled onto the desk top
    for inst in crates + vases:
        (x0, y0, _), (x1, y1, _) = inst.aabb
        assert room.x0 <= x0 and x1 <= room.x1 and room.y0 <= y0 and y1 <= room.y1
        assert inst.variation["wear"] == 0


def test_build_records_assets_and_is_byte_identical(folder, tmp_path):
    outs = []
    for name in ("a", "b"):
        out = tmp_path / name
        build(preset_with(folder), TINY, out, progress=False, log=lambda s: None)
        outs.append(out)
    scene = json.loads((outs[0] / "scene.json").read_text())
    record = scene["assets"]
    assert record["folder"] == str(folder.resolve())
    assert record["models"]["crate/red"] == {
        "file": "box.obj", "sha256": hashlib.sha256((folder / "box.obj").read_bytes()).hexdigest(),
        "companions": {}}
    assert record["manifest_sha256"] == hashlib.sha256(
        (folder / "assets.toml").read_bytes()).hexdigest()
    assert scene["config"]["preset"]["assets"] == str(folder)
    assert {i["model"] for i in scene["instances"]} >= {"crate/red", "vase/blue"}
    for rel in ("scene.json", "seq_00/rgb/000000.png", "seq_00/instance/000003.png",
                "seq_00/frames.jsonl"):
        assert (outs[0] / rel).read_bytes() == (outs[1] / rel).read_bytes(), rel


def test_renderer_reloads_recorded_assets_and_refuses_changed_files(folder):
    assets.use_assets(folder)
    record = {"assets": assets.use_assets(folder).record()}
    assets.deactivate()
    assets.activate_recorded(record)  # what a spawned render worker does
    assert catalog.get_model("vase/blue").size == (0.1, 0.1, 0.3)
    assets.deactivate()
    trimesh.creation.box(extents=(0.5, 0.2, 0.1)).export(folder / "box.obj")
    with pytest.raises(UserError, match=r"assets.models.crate/red: box.obj \(or a file it reads\)"
                                        r" in .* changed since the scene was built"):
        assets.activate_recorded(record)


def test_preset_key_is_relative_to_the_preset_file(folder):
    path = folder.parent / "mine.toml"
    path.write_text('''assets = "assets"
rooms = 1

[[room_programs]]
type = "office"
size = [[5.0, 6.0], [5.0, 6.0]]
furniture = [{ cls = "desk", count = [2, 2] }]
''')
    preset = load_preset(str(path))
    assert preset.assets == str(folder.resolve())
    assert "crate" not in catalog.classes()  # loaded by the build, not by the preset loader
    placed = assets.furnishing_preset(preset)
    office = placed.room_programs[0]
    assert [(r.cls, r.count, r.on) for r in office.furniture] == [
        ("desk", (2, 2), None), ("crate", (2, 2), None), ("vase", (1, 1), "desk")]
    gen = generate_scene(preset, TINY)
    assert Counter(i.cls for i in gen.instances)["crate"] == 2


# --- pybullet_data's models ----------------------------------------------------------------------------


def test_pybullet_data_meshes(tmp_path):
    pybullet_data = pytest.importorskip("pybullet_data")
    data = Path(pybullet_data.getDataPath())
    folder = tmp_path / "pb"
    folder.mkdir()
    for name in ("objects/mug.obj", "duck.obj", "duck.mtl", "duckCM.png", "table/table.obj",
                 "table/table.mtl", "table/table.png"):
        shutil.copy(data / name, folder / Path(name).name)
    (folder / "assets.toml").write_text('''
[[models]]
cls = "pb_mug"
model = "white"
file = "mug.obj"
mass = 0.3
placement = "surface"
on = "desk"
rooms = ["office"]

[[models]]
cls = "pb_duck"
model = "yellow"
file = "duck.obj"
up = "+y"
front = "+x"
size = [0.12, 0.1, 0.1]
rooms = ["office", "living_room"]
count = [1, 1]

[[models]]
cls = "pb_table"
model = "textured"
file = "table.obj"
scale = 0.8
placement = "table"
support = true
mass = 20.0
''')
    assets.use_assets(folder)
    mug = trimesh.load(data / "objects/mug.obj", process=False)
    assert catalog.get_model("pb_mug/white").size == tuple(np.round(mug.extents, 3))
    assert catalog.get_model("pb_duck/yellow").size == (0.12, 0.1, 0.1)
    r, g, b = catalog.get_model("pb_duck/yellow").materials[0].colours["part0"]
    assert r > 0.8 and g > 0.6 and b < 0.2  # the duck's texture, sampled
    table = catalog.get_model("pb_table/textured")
    assert table.support_height == table.size[2] and table.size == (0.8, 0.8, 0.8)
    gen = generate_scene(preset_with(folder), TINY)
    assert {"pb_mug", "pb_duck"} <= {i.cls for i in gen.instances}
    # the duck's .mtl and texture are recorded with their sha256, and a changed one is refused
    record = {"assets": assets.use_assets(folder).record()}
    duck = record["assets"]["models"]["pb_duck/yellow"]["companions"]
    assert duck == {name: hashlib.sha256((folder / name).read_bytes()).hexdigest()
                    for name in ("duck.mtl", "duckCM.png")}
    (folder / "duck.mtl").write_text((folder / "duck.mtl").read_text() + "\n# edited\n")
    with pytest.raises(UserError, match="pb_duck/yellow: duck.obj \\(or a file it reads\\)"):
        assets.activate_recorded(record)


def test_a_surface_class_may_stand_on_a_user_class(folder):
    (folder / "assets.toml").write_text(
        VASE.replace('on = "desk"', 'on = "crate"').replace("size = [0.1, 0.1, 0.3]",
                                                            "size = [0.08, 0.08, 0.2]")
        + BOX.replace("mass = 2.0", "mass = 2.0\nsupport = true\nscale = 2.0"))
    library = assets.use_assets(folder)
    rules = assets.asset_rules(library, "office", {"desk"})
    assert [(r.cls, r.on) for r in rules] == [("crate", None), ("vase", "crate")]
    gen = generate_scene(preset_with(folder), TINY)
    by_id = {i.id: i for i in gen.instances}
    vases = [i for i in gen.instances if i.cls == "vase"]
    assert vases and all(by_id[v.support].cls == "crate" for v in vases)
    for v in vases:
        top = by_id[v.support].aabb[1][2]
        assert abs(v.aabb[0][2] - top) < 0.01


def test_a_model_of_a_catalog_class_joins_its_models(folder):
    (folder / "assets.toml").write_text(
        BOX.replace('cls = "crate"\nmodel = "red"', 'cls = "chair"\nmodel = "cube"')
        .replace('rooms = ["office"]\n', "").replace("mass = 2.0", 'mass = 2.0\nplacement = "seat"')
        + VASE)
    library = assets.use_assets(folder)
    assert library.new_classes == ("vase",)
    assert "chair/cube" in [m.name for m in catalog.models_of("chair")]
    assert [r.cls for r in assets.asset_rules(library, "office", {"desk"})] == ["vase"]


def test_gltf_with_external_buffers(tmp_path):
    folder = tmp_path / "gltf"
    folder.mkdir()
    box = trimesh.creation.box(extents=(0.2, 0.3, 0.4))  # glTF: +y up, so 0.3 m is the height
    box.visual.face_colors = [0, 255, 0, 255]
    for name, data in trimesh.Scene(box).export(file_type="gltf").items():
        (folder / name).write_bytes(data)
    (folder / "assets.toml").write_text(BOX.replace('file = "box.obj"', 'file = "model.gltf"'))
    assets.use_assets(folder)
    crate = catalog.get_model("crate/red")
    assert crate.size == (0.2, 0.4, 0.3)  # file z (front, +z) -> model y; file y (up) -> z
    assert np.allclose(crate.materials[0].colours["part0"], (0.0, 1.0, 0.0))
    companions = assets.use_assets(folder).record()["models"]["crate/red"]["companions"]
    assert sorted(companions) == sorted(p.name for p in folder.glob("*.bin"))
    assets.deactivate()
    next(folder.glob("*.bin")).unlink()
    with pytest.raises(UserError, match=r"models\[0\].file: cannot use 'model.gltf' as a mesh"):
        assets.load_library(folder)


def test_cli_bad_preset_assets_exit_2_and_write_nothing(folder, tmp_path):
    (folder / "vase.glb").write_bytes(b"not a mesh at all")
    preset = tmp_path / "mine.toml"
    preset.write_text('assets = "assets"\n' + (Path(__file__).resolve().parent.parent / "scenes" /
                                               "default.toml").read_text())
    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, "-m", "simgen.cli", "build", "--rooms", "1",
                           "--frames", "4", "--size", "64x48", "--preset", str(preset),
                           "--out", str(out), "--quiet"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "assets.toml: models[1].file: cannot use 'vase.glb'" in lines[0]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["assets", "mine.toml"]


def test_use_assets_parses_again_only_when_a_file_changed(folder):
    first = assets.use_assets(folder)
    assert assets.use_assets(folder) is first
    trimesh.creation.box(extents=(0.5, 0.2, 0.1)).export(folder / "box.obj")
    second = assets.use_assets(folder)
    assert second is not first and catalog.get_model("crate/red").size == (0.5, 0.2, 0.1)


def test_wall_mounted_assets_hang_on_a_wall_at_their_mount_height(folder):
    (folder / "assets.toml").write_text('''
[[models]]
cls = "poster"
model = "flat"
file = "box.obj"
size = [0.6, 0.02, 0.4]
placement = "wall_mounted"
mount_height = 1.4
rooms = ["office"]
count = [2, 2]
''')
    gen = generate_scene(preset_with(folder), TINY)
    posters = [i for i in gen.instances if i.cls == "poster"]
    assert len(posters) == 2
    room = gen.plan.rooms[0].rect
    inner = gen.plan.wall_thickness / 2
    for p in posters:
        (x0, y0, z0), (x1, y1, z1) = p.aabb
        assert 1.4 - 0.05 - 1e-9 <= z0 <= 1.4 + 0.05 + 1e-9 and z1 - z0 == pytest.approx(0.4)
        gaps = (x0 - room.x0, room.x1 - x1, y0 - room.y0, room.y1 - y1)
        assert min(gaps) < inner + 0.03  # its back against one of the walls
        assert p.support is None
