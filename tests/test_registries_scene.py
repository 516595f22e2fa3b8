"""The registries finish the job: a furniture class and a room type registered from outside the
package (here, this module) are known to preset validation, reach the generated scene, its
floor textures and the preview's floor plan, and are gone again once unregistered."""

from __future__ import annotations

import matplotlib.colors
import pytest
from matplotlib.figure import Figure

from simgen import catalog
from simgen.catalog import palette, registry
from simgen.catalog.palette import mat
from simgen.catalog.shapes import Assembly, box
from simgen.config import BuildOptions, FurnitureRule, Preset, RoomProgram, load_options
from simgen.errors import UserError
from simgen.io.preview import _draw_plan
from simgen.pipeline.generate import generate_scene, scene_to_dict
from simgen.pipeline.rooms import RoomType, register_room_type, room_type_names, unregister_room_type

TOY_MODEL = "toy_crate/plain"
TOY_ROOM = RoomType("toy_room", floor_kind="tiles", preview_fill="#123456", lengthwise=True)


def _toy_crate() -> Assembly:
    return Assembly((box("body", (0.5, 0.4, 0.3), (0.0, 0.0, 0.15)),), {})


@pytest.fixture()
def toys():
    catalog.model(TOY_MODEL, placement="free", mass=3.0, stickers=(), accessories=(),
                  materials=(mat("pine", body=(0.8, 0.7, 0.5)),))(_toy_crate)
    register_room_type(TOY_ROOM)
    yield
    registry.unregister(TOY_MODEL)
    unregister_room_type(TOY_ROOM.name)


def _toy_preset() -> Preset:
    # x 4 m by y 7 m (large enough for two waypoints): a lengthwise room type has its 7 m along x.
    room = RoomProgram(TOY_ROOM.name, size=((4.0, 4.0), (7.0, 7.0)),
                       furniture=(FurnitureRule("toy_crate", count=(2, 2)),))
    return Preset(name="toys", rooms=1, sequences=1, room_programs=(room,))


def _error(data: dict) -> str:
    with pytest.raises(UserError) as info:
        load_options(Preset, {"name": "bad", **data}, where="preset 'bad'")
    return str(info.value)


def test_unknown_class_and_room_type_errors_list_the_registered_toys(toys):
    room = _error({"room_programs": [{"type": "dungeon"}]})
    assert "\n" not in room and "unknown room type 'dungeon'" in room
    assert room.endswith(f"(known: {', '.join(room_type_names())})") and "toy_room" in room
    cls = _error({"room_programs": [{"type": "office", "furniture": [{"cls": "piano"}]}]})
    assert "\n" not in cls and "unknown class 'piano'" in cls
    assert cls.endswith(f"(known: {', '.join(catalog.classes())})") and "toy_crate" in cls


def test_toys_are_unknown_again_once_unregistered(toys):
    registry.unregister(TOY_MODEL)
    unregister_room_type(TOY_ROOM.name)
    try:
        assert "unknown room type 'toy_room'" in _error({"room_programs": [{"type": "toy_room"}]})
        assert "unknown class 'toy_crate'" in _error(
            {"room_programs": [{"type": "office", "furniture": [{"cls": "toy_crate"}]}]})
    finally:  # the fixture unregisters them again
        catalog.model(TOY_MODEL, placement="free", mass=3.0, stickers=(), accessories=(),
                      materials=(mat("pine", body=(0.8, 0.7, 0.5)),))(_toy_crate)
        register_room_type(TOY_ROOM)


def test_toy_room_and_class_reach_the_scene_its_floor_and_the_preview(toys):
    preset, options = _toy_preset(), BuildOptions(rooms=1, sequences=1, frames=2)
    gen = generate_scene(preset, options)
    scene = scene_to_dict(gen, preset, options)
    (room,) = scene["rooms"]
    assert room["type"] == "toy_room"
    assert gen.plan.rooms[0].rect.width == 7.0 and gen.plan.rooms[0].rect.depth == 4.0
    assert palette.floor_kind("toy_room") == "tiles"
    crates = [i for i in scene["instances"] if i["class"] == "toy_crate"]
    assert len(crates) == 2 and {i["model"] for i in crates} == {TOY_MODEL}

    ax = Figure().add_subplot()
    _draw_plan(ax, scene, gen.paths)
    labels = [text.get_text() for text in ax.get_legend().get_texts()]
    assert "toy_crate (2)" in labels
    fills = [p.get_facecolor()[:3] for p in ax.patches if p.get_zorder() == 0]
    assert fills == [pytest.approx(matplotlib.colors.to_rgb(TOY_ROOM.preview_fill))]


def test_the_default_intrinsic_is_one_constant_in_one_file(tmp_path):
    """Changing the default camera is one edit of simgen/config.py: a copy of the package with
    TUM_FOCAL_PX = 600 builds frames whose camera.json has fx = fy = 600 at the default width."""
    import json
    import os
    import shutil
    import subprocess
    import sys
    from pathlib import Path

    package = Path(__file__).resolve().parents[1] / "simgen"
    copy = tmp_path / "src" / "simgen"
    shutil.copytree(package, copy, ignore=shutil.ignore_patterns("__pycache__"))
    config = copy / "config.py"
    text = config.read_text()
    assert text.count("TUM_FOCAL_PX = 525\n") == 1
    config.write_text(text.replace("TUM_FOCAL_PX = 525\n", "TUM_FOCAL_PX = 600\n"))
    env = {**os.environ, "PYTHONPATH": str(copy.parent), "PYOPENGL_PLATFORM": "egl"}
    out = tmp_path / "scene"
    proc = subprocess.run([sys.executable, "-m", "simgen.cli", "build", "--rooms", "1",
                           "--sequences", "1", "--frames", "2", "--out", str(out), "--quiet"],
                          env=env, cwd=tmp_path, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    camera = json.loads((out / "seq_00" / "camera.json").read_text())
    assert (camera["width"], camera["height"]) == (640, 480)
    assert abs(camera["fx"] - 600) < 1e-6 and abs(camera["fy"] - 600) < 1e-6
