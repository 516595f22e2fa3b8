"""The path policy of an assets folder (simgen.catalog.asset_paths): every file a manifest names,
or a mesh names from inside (an OBJ's mtllib, a .mtl's texture maps, a glTF's buffer and image
uris), stays inside the folder, is a regular file and is under the size bound, else the build is
refused in one line before anything is written. And what furnishing could not place: an asset
that fits no room is refused before any work; a rule that falls short of its count warns."""

import dataclasses
import json
import os
import struct
from pathlib import Path

import numpy as np
import pytest
import trimesh
from PIL import Image

from simgen import catalog
from simgen.catalog import asset_paths, assets
from simgen.cli import main
from simgen.config import BuildOptions, load_preset
from simgen.errors import UserError
from simgen.pipeline.build import build
from simgen.pipeline.furnish import furnish_with_shortfalls
from simgen.pipeline.generate import generate_scene, stage_rngs
from simgen.pipeline.layout import make_floor_plan

TINY = BuildOptions(rooms=1, seed=0, sequences=1, frames=4, width=64, height=48, workers=1)
MANIFEST = '''
[[models]]
cls = "crate"
model = "red"
file = "{file}"
rooms = ["office"]
count = [1, 1]
'''
ETC_PASSWD = "../" * 24 + "etc/passwd"  # deeper than any temporary folder


@pytest.fixture(autouse=True)
def no_assets_left():
    yield
    assets.deactivate()


@pytest.fixture()
def folder(tmp_path):
    """tmp/work/assets with box.obj (a 0.3 x 0.2 x 0.1 m box) and assets.toml naming it; beside
    the folder's parent, tmp/secret.obj and tmp/secret.png: files the folder must not reach."""
    d = tmp_path / "work" / "assets"
    d.mkdir(parents=True)
    box = trimesh.creation.box(extents=(0.3, 0.2, 0.1))
    box.export(d / "box.obj")
    box.export(tmp_path / "secret.obj")
    (tmp_path / "secret.png").write_bytes(b"\x89PNG not really")
    write_manifest(d, "box.obj")
    return d


def write_manifest(folder: Path, file: str) -> None:
    (folder / "assets.toml").write_text(MANIFEST.format(file=file))


def refusal(folder: Path) -> str:
    """The one-line UserError loading the folder raises (nothing registered)."""
    with pytest.raises(UserError) as info:
        assets.load_library(folder)
    text = str(info.value)
    assert "\n" not in text, text
    assert text.startswith(f"{folder / 'assets.toml'}: models[0].file: "), text
    assert "crate" not in catalog.classes()
    return text


def cli_build(folder: Path, out: Path, capsys) -> tuple[int, list[str]]:
    code = main(["build", "--rooms", "1", "--frames", "4", "--size", "64x48", "--assets",
                 str(folder), "--out", str(out), "--quiet"])
    return code, capsys.readouterr().err.strip().splitlines()


def files_under(path: Path) -> set[Path]:
    return {p for p in path.rglob("*")}


def obj_with(folder: Path, name: str, header: str) -> None:
    """An OBJ box whose text starts with `header` (an mtllib line, say)."""
    text = trimesh.creation.box(extents=(0.3, 0.2, 0.1)).export(file_type="obj")
    (folder / name).write_text(header + "\n" + text)


def gltf_with(folder: Path, edit) -> None:
    """model.gltf (a box, its buffer in a .bin beside it) with `edit` applied to its JSON."""
    box = trimesh.creation.box(extents=(0.2, 0.3, 0.4))
    for name, data in trimesh.Scene(box).export(file_type="gltf").items():
        (folder / name).write_bytes(data)
    tree = json.loads((folder / "model.gltf").read_text())
    edit(tree)
    (folder / "model.gltf").write_text(json.dumps(tree))


def glb_with(folder: Path, edit) -> None:
    """model.glb (a box) with `edit` applied to the JSON chunk, repacked."""
    data = trimesh.Scene(trimesh.creation.box(extents=(0.2, 0.3, 0.4))).export(file_type="glb")
    length = struct.unpack_from("<I", data, 12)[0]
    tree = json.loads(data[20:20 + length])
    rest = data[20 + length:]
    edit(tree)
    text = json.dumps(tree).encode()
    text += b" " * (-len(text) % 4)
    body = struct.pack("<II", len(text), 0x4E4F534A) + text + rest
    (folder / "model.glb").write_bytes(b"glTF" + struct.pack("<II", 2, 12 + len(body)) + body)


def set_buffer_uri(uri):
    def edit(tree):
        tree["buffers"][0]["uri"] = uri
    return edit


def add_image_uri(uri):
    def edit(tree):
        tree["images"] = [{"uri": uri}]
        tree["textures"] = [{"source": 0}]
        tree["materials"] = [{"pbrMetallicRoughness": {"baseColorTexture": {"index": 0}}}]
        tree["meshes"][0]["primitives"][0]["material"] = 0
    return edit


# --- escapes: each one line naming the model's file, the reference and why -----------------------


def escape_relative(folder):
    write_manifest(folder, "../../secret.obj")
    return "'../../secret.obj' resolves to", "outside the assets folder"


def escape_absolute(folder):
    write_manifest(folder, str(folder.parent.parent / "secret.obj"))
    return "secret.obj' is an absolute path", "relative to the assets folder"


def escape_symlink(folder):
    (folder / "link.obj").symlink_to(folder.parent.parent / "secret.obj")
    write_manifest(folder, "link.obj")
    return "'link.obj' resolves to", "secret.obj', outside the assets folder"


def escape_mtllib(folder):
    obj_with(folder, "box.obj", f"mtllib {ETC_PASSWD}")
    return f"'box.obj': its mtllib '{ETC_PASSWD}' resolves to '/etc/passwd'", \
        "outside the assets folder"


def escape_mtllib_in_a_comment(folder):  # trimesh reads the first "mtllib" wherever it stands
    obj_with(folder, "box.obj", "# see mtllib ../../secret.obj")
    return "'box.obj': its mtllib '../../secret.obj' resolves to", "outside the assets folder"


def escape_mtl_texture(folder):
    obj_with(folder, "box.obj", "mtllib box.mtl\nusemtl skin")
    (folder / "box.mtl").write_text("newmtl skin\nKd 1 1 1\nmap_Kd ../../secret.png\n")
    return "'box.obj': its map_Kd (in box.mtl) '../../secret.png' resolves to", \
        "outside the assets folder"


def escape_mtl_bump_with_options(folder):
    obj_with(folder, "box.obj", "mtllib box.mtl")
    (folder / "box.mtl").write_text("newmtl skin\nbump -bm 0.5 /etc/passwd\n")
    return "its bump (in box.mtl) '/etc/passwd' is an absolute path", "relative"


def escape_gltf_buffer(folder):
    gltf_with(folder, set_buffer_uri(ETC_PASSWD))
    write_manifest(folder, "model.gltf")
    return f"'model.gltf': its buffers[0].uri '{ETC_PASSWD}' resolves to '/etc/passwd'", \
        "outside the assets folder"


def escape_gltf_buffer_percent_encoded(folder):
    gltf_with(folder, set_buffer_uri("%2E%2E/%2E%2E/secret.obj"))
    write_manifest(folder, "model.gltf")
    return "its buffers[0].uri '../../secret.obj' resolves to", "outside the assets folder"


def escape_gltf_buffer_url(folder):
    gltf_with(folder, set_buffer_uri("file:///etc/passwd"))
    write_manifest(folder, "model.gltf")
    return "its buffers[0].uri 'file:///etc/passwd' is a URL", "data: URIs"


def escape_gltf_image(folder):
    gltf_with(folder, add_image_uri("../../secret.png"))
    write_manifest(folder, "model.gltf")
    return "'model.gltf': its images[0].uri '../../secret.png' resolves to", \
        "outside the assets folder"


def escape_glb_image(folder):
    glb_with(folder, add_image_uri("/etc/passwd"))
    write_manifest(folder, "model.glb")
    return "'model.glb': its images[0].uri '/etc/passwd' is an absolute path", "relative"


ESCAPES = [escape_relative, escape_absolute, escape_symlink, escape_mtllib,
           escape_mtllib_in_a_comment, escape_mtl_texture, escape_mtl_bump_with_options,
           escape_gltf_buffer, escape_gltf_buffer_percent_encoded, escape_gltf_buffer_url,
           escape_gltf_image, escape_glb_image]


@pytest.mark.parametrize("make", ESCAPES, ids=lambda f: f.__name__)
def test_an_escape_is_refused_in_one_line(folder, make):
    first, second = make(folder)
    text = refusal(folder)
    assert first in text and second in text, text


@pytest.mark.parametrize("make", [escape_relative, escape_mtllib, escape_gltf_image],
                         ids=lambda f: f.__name__)
def test_the_cli_refuses_an_escape_with_exit_2_and_writes_nothing(folder, tmp_path, make, capsys):
    first, _ = make(folder)
    before = files_under(tmp_path)
    code, lines = cli_build(folder, tmp_path / "out", capsys)
    assert code == 2 and len(lines) == 1 and first in lines[0], lines
    assert lines[0].startswith("simgen build: error: ")
    assert files_under(tmp_path) == before


def test_the_loader_reads_nothing_outside_what_the_listing_missed(folder):
    # the resolver is the mesh loader's only way to other files: it refuses by itself, too
    resolver = asset_paths.policy_resolver(folder, folder)
    with pytest.raises(OSError):
        resolver.get("../../secret.obj")
    assert "secret.obj" in resolver.refused and "outside the assets folder" in resolver.refused
    assert resolver.read == {}
    assert resolver.get("box.obj") == (folder / "box.obj").read_bytes()


def test_a_symlink_that_stays_inside_the_folder_is_fine(folder):
    (folder / "sub").mkdir()
    (folder / "sub" / "alias.obj").symlink_to(folder / "box.obj")
    write_manifest(folder, "sub/alias.obj")
    assets.use_assets(folder)
    assert catalog.get_model("crate/red").size == (0.3, 0.2, 0.1)


# --- what a file is, and how large --------------------------------------------------------------


def test_a_directory_given_as_the_mesh_says_so(folder):
    (folder / "dir.obj").mkdir()
    write_manifest(folder, "dir.obj")
    assert "'dir.obj' is a directory, not a regular file" in refusal(folder)


def test_a_fifo_given_as_the_mesh_says_so_without_blocking(folder):
    os.mkfifo(folder / "pipe.obj")
    write_manifest(folder, "pipe.obj")
    assert "'pipe.obj' is a FIFO, not a regular file" in refusal(folder)


def test_a_fifo_named_by_mtllib_says_so_without_blocking(folder):
    os.mkfifo(folder / "pipe.mtl")
    obj_with(folder, "box.obj", "mtllib pipe.mtl")
    assert "its mtllib 'pipe.mtl' is a FIFO, not a regular file" in refusal(folder)


def test_a_manifest_that_is_a_directory_says_so(tmp_path):
    (tmp_path / "assets.toml").mkdir()
    with pytest.raises(UserError, match="assets.toml: is a directory, not a regular file"):
        assets.load_library(tmp_path)


@pytest.fixture()
def reads(monkeypatch):
    """Every path Path.read_bytes is called on (the call goes through)."""
    seen: list[Path] = []
    real = Path.read_bytes

    def spy(self):
        seen.append(Path(self).resolve())
        return real(self)

    monkeypatch.setattr(Path, "read_bytes", spy)
    return seen


def test_an_oversize_mesh_is_refused_before_it_is_read(folder, reads):
    big = folder / "big.obj"
    with open(big, "wb") as f:
        f.truncate(asset_paths.MAX_ASSET_FILE_BYTES + 1)  # sparse: no disk used
    write_manifest(folder, "big.obj")
    text = refusal(folder)
    assert f"'big.obj' is {asset_paths.MAX_ASSET_FILE_BYTES + 1:,} bytes, over the" in text
    assert "(256 MiB) bound" in text
    assert big.resolve() not in reads


def test_an_oversize_mtl_is_refused_before_it_is_read(folder, reads):
    with open(folder / "big.mtl", "wb") as f:
        f.truncate(asset_paths.MAX_ASSET_FILE_BYTES + 1)
    obj_with(folder, "box.obj", "mtllib big.mtl")
    assert "its mtllib 'big.mtl' is 268,435,457 bytes, over the" in refusal(folder)
    assert (folder / "big.mtl").resolve() not in reads


def test_a_file_at_the_bound_is_not_refused_for_its_size(folder):
    with open(folder / "edge.obj", "wb") as f:
        f.truncate(1024)
    path = asset_paths.checked_file(folder, folder, "edge.obj")
    assert path == (folder / "edge.obj").resolve()


# --- a legitimate folder still builds ------------------------------------------------------------


def with_assets(folder: Path):
    return dataclasses.replace(load_preset("default"), assets=str(folder))


def test_an_obj_with_its_mtl_and_texture_inside_the_folder_builds(folder, tmp_path):
    (folder / "textures").mkdir()
    Image.new("RGB", (4, 4), (220, 30, 30)).save(folder / "textures" / "red.png")
    box = trimesh.creation.box(extents=(0.3, 0.2, 0.1))
    box.visual = trimesh.visual.TextureVisuals(uv=np.full((len(box.vertices), 2), 0.5),
                                               image=Image.new("RGB", (4, 4)))
    obj, _ = trimesh.exchange.obj.export_obj(box, include_texture=True, return_texture=True)
    (folder / "box.obj").write_text(obj.replace("mtllib material.mtl", "mtllib box.mtl"))
    (folder / "box.mtl").write_text("newmtl material_0\nKd 1 1 1\nmap_Kd textures/red.png\n")
    out = tmp_path / "out"
    build(with_assets(folder), TINY, out, progress=False, log=lambda s: None)
    scene = json.loads((out / "scene.json").read_text())
    companions = scene["assets"]["models"]["crate/red"]["companions"]
    assert sorted(companions) == ["box.mtl", "textures/red.png"]
    r, g, b = catalog.get_model("crate/red").materials[0].colours["part0"]
    assert r > 0.8 and g < 0.2 and b < 0.2  # the texture was read
    assert any(i["model"] == "crate/red" for i in scene["instances"])


# --- defect 15: what furnishing could not place ---------------------------------------------------


def test_an_asset_that_fits_no_room_is_one_line_before_any_work(folder, tmp_path, capsys):
    (folder / "assets.toml").write_text(MANIFEST.format(file="box.obj") + "scale = 1e6\n")
    before = files_under(tmp_path)
    code, lines = cli_build(folder, tmp_path / "out", capsys)
    assert code == 2 and len(lines) == 1, lines
    assert "assets.toml: models[0].scale: crate/red is 3e+05 x 2e+05 x 1e+05 m: it fits in no " \
           "room that places 'crate' (the largest is" in lines[0], lines
    assert files_under(tmp_path) == before


def test_an_asset_taller_than_every_wall_is_refused(folder):
    (folder / "assets.toml").write_text(MANIFEST.format(file="box.obj")
                                        + "size = [0.5, 0.5, 6.0]\n")
    preset = with_assets(folder)
    with pytest.raises(UserError, match=r"models\[0\].size: crate/red is 0.5 x 0.5 x 6 m: it fits "
                                        r"in no room that places 'crate'"):
        assets.furnishing_preset(preset)


def test_an_asset_of_a_class_no_room_places_is_not_refused(folder):
    (folder / "assets.toml").write_text(MANIFEST.format(file="box.obj").replace(
        'rooms = ["office"]\n', 'rooms = ["storage"]\n') + "scale = 1e6\n")
    preset = with_assets(folder)
    assert "storage" not in {rp.type for rp in preset.room_programs}
    assets.furnishing_preset(preset)  # nothing asks for it: no error


TIGHT = '''rooms = 1

[[room_programs]]
type = "office"
size = [[5.0, 5.0], [5.0, 5.0]]
furniture = [{ cls = "desk", count = [64, 64] }]
'''


def test_a_rule_that_does_not_fit_reports_its_shortfall(tmp_path, capsys):
    (tmp_path / "tight.toml").write_text(TIGHT)
    preset = load_preset(str(tmp_path / "tight.toml"))
    rngs = stage_rngs(0)
    plan = make_floor_plan(preset, 1, rngs["layout"])
    instances, shortfalls = furnish_with_shortfalls(plan, preset, rngs["furnish"])
    desks = sum(i.cls == "desk" for i in instances)
    assert 0 < desks < 64
    (short,) = shortfalls
    assert (short.cls, short.asked, short.minimum, short.room_type) == ("desk", 64, 64, "office")
    assert short.placed >= desks  # door clearance may take some away afterwards
    assert short.to_dict()["placed"] == short.placed
    gen = generate_scene(preset, TINY)
    assert [s.message() for s in gen.shortfalls] == [
        f"placed {short.placed} of 64 desk in room 0 (office): no more free floor"]
    assert capsys.readouterr().err == ""  # reported by the build's summary, not on stderr
    assert sum(i.cls == "desk" for i in gen.instances) == desks


def test_a_model_larger_than_its_room_names_itself_in_the_shortfall(folder, tmp_path):
    # 7 m long: longer than the 5 x 5 m office's diagonal, not than the 8 x 8 m living room's
    (folder / "assets.toml").write_text(MANIFEST.format(file="box.obj").replace(
        'rooms = ["office"]', 'rooms = ["office", "living_room"]') + "size = [7.0, 0.5, 0.5]\n")
    (tmp_path / "p.toml").write_text(f'assets = "{folder.as_posix()}"\nfirst_rooms = ["office"]\n'
                                     + TIGHT.replace("[64, 64]", "[0, 0]") + """
[[room_programs]]
type = "living_room"
size = [[8.0, 8.0], [8.0, 8.0]]
""")
    gen = generate_scene(load_preset(str(tmp_path / "p.toml")), TINY)
    assert [r.type for r in gen.plan.rooms] == ["office"]
    assert not any(i.cls == "crate" for i in gen.instances)
    assert [s.message() for s in gen.shortfalls] == [
        "placed 0 of 1 crate in room 0 (office): crate/red (7 x 0.5 m) is larger than the room's "
        "free floor (4.84 x 4.84 m)"]


def test_a_rule_without_a_support_reports_its_minimum(tmp_path):
    (tmp_path / "p.toml").write_text(TIGHT.replace(
        'furniture = [{ cls = "desk", count = [64, 64] }]',
        'furniture = [{ cls = "desk", count = [0, 0] }]\n'
        'clutter = [{ cls = "mug", count = [2, 3], on = "desk" }]'))
    preset = load_preset(str(tmp_path / "p.toml"))
    gen = generate_scene(preset, TINY)
    assert [s.message() for s in gen.shortfalls] == [
        "placed 0 of at least 2 mug in room 0 (office): no desk stands in the room"]


def test_the_build_summary_lists_the_shortfalls_in_one_note(tmp_path, capsys):
    from simgen.cli import main

    (tmp_path / "tight.toml").write_text(TIGHT)
    out = tmp_path / "scene"
    assert main(["build", "--preset", str(tmp_path / "tight.toml"), "--rooms", "1", "--sequences",
                 "1", "--frames", "2", "--size", "64x48", "--out", str(out), "--quiet"]) == 0
    captured = capsys.readouterr()
    notes = [line for line in captured.out.splitlines() if line.startswith("note:")]
    assert len(notes) == 1 and notes[0].startswith("note: 1 furnishing rule placed fewer than "
                                                   "the preset's minimum: desk ")
    assert notes[0].endswith("/64 (room 0)") and captured.err == ""
