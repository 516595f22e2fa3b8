"""The frame registries end to end: a toy per-frame stream (simgen.render.streams) and a toy sensor
(simgen.sensors.registry), each registered from this module and removed after, reach everything
that lists, validates, writes and reads them."""

from dataclasses import dataclass, replace
from typing import ClassVar

import numpy as np
import pytest

from simgen.errors import UserError
from simgen.options import option

STREAM = "height_mm"
SENSOR = "toy_offset"
OFFSET_M = 0.25


def world_height(depth_m: np.ndarray, k: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """World z (metres) of every pixel's surface point, 0 where there is no reading."""
    h, w = depth_m.shape
    v, u = np.mgrid[0:h, 0:w]
    rays = np.stack([(u - k[0, 2]) / k[0, 0], (v - k[1, 2]) / k[1, 1], np.ones((h, w))], axis=-1)
    z = (rays * depth_m[..., None]) @ pose[:3, :3].T[:, 2] + pose[2, 3]
    return np.where(depth_m > 0, z, 0.0)


@pytest.fixture
def toy_stream():
    from simgen.io.png import read_uint16
    from simgen.render import streams

    stream = streams.register_stream(streams.Stream(
        STREAM, "the surface point's world height, 16-bit millimetres",
        compute=lambda f: world_height(f.exact_depth, f.camera.k, f.pose),
        read=lambda path, camera: read_uint16(path, "height image") / 1000.0,
        pixels=lambda values, camera: np.rint(np.clip(values, 0, 65.535) * 1000).astype(np.uint16)))
    yield stream
    streams.unregister_stream(STREAM)


@pytest.fixture
def toy_sensor():
    from simgen.sensors.depth import RangedDepth
    from simgen.sensors.registry import SensorModel, register_model, register_sensor, unregister

    @dataclass(frozen=True)
    class OffsetDepth(RangedDepth):
        offset_m: float = option(OFFSET_M, range=(0.0, 1.0))
        min_range_m: float = option(0.0, range=(0.0, 10.0))
        max_range_m: float = option(10.0, range=(0.1, 20.0))

        KIND: ClassVar[str] = SENSOR

        def apply(self, depth_m, k, rng):
            return np.where(depth_m > 0, depth_m + self.offset_m, 0.0).astype(np.float32)

    register_model("depth")(OffsetDepth)

    @register_sensor(SENSOR)
    def toy() -> SensorModel:
        """A toy depth camera: every reading a fixed distance too far. Exact colour."""
        return SensorModel(SENSOR, OffsetDepth())

    yield OffsetDepth
    unregister(sensor=SENSOR, model=("depth", SENSOR))


def tiny_build(out, sensor: str = "ideal", **kwargs) -> None:
    from simgen.config import BuildOptions, SensorConfig, load_preset
    from simgen.pipeline.build import build

    preset = replace(load_preset("default"), sensor=SensorConfig(name=sensor))
    options = BuildOptions(rooms=1, seed=3, sequences=1, frames=3, width=64, height=48, workers=1)
    build(preset, options, out, progress=False, log=lambda *a: None, second_process=False,
          **kwargs)


def test_an_asked_for_stream_is_written_and_reads_back_to_its_geometry(tmp_path, toy_stream):
    from simgen.io.dataset import open_scene
    from simgen.render.streams import list_streams, stream_help

    assert STREAM in list_streams() and f"{STREAM} (optional: the surface" in stream_help()
    tiny_build(tmp_path / "scene", streams=(STREAM,))
    seq = open_scene(tmp_path / "scene").sequence("seq_00")
    assert sorted(p.name for p in (seq.folder / STREAM).iterdir()) == \
        ["000000.png", "000001.png", "000002.png"]
    assert seq.has_stream(STREAM)
    for i in range(len(seq)):
        depth = seq.depth(i)  # the ideal sensor: the exact depth, to 1/5000 m
        expected = world_height(depth, seq.camera.k, seq.poses[i])
        height = seq.stream(STREAM, i)
        assert (depth > 0).sum() > 1000
        assert np.allclose(height[depth > 0], expected[depth > 0], atol=1.5e-3)
        assert (height[depth == 0] == 0).all()


def test_a_default_build_leaves_optional_streams_out(tmp_path, toy_stream):
    from simgen.io.dataset import CameraModel, SequenceWriter

    writer = SequenceWriter(tmp_path / "seq", CameraModel.from_fov(16, 12, 60.0))
    assert writer.streams == ("rgb", "depth", "instance")
    assert not (tmp_path / "seq" / STREAM).exists()


def test_an_unknown_stream_is_one_line_naming_the_known_ones(tmp_path, toy_stream):
    with pytest.raises(UserError) as exc:
        tiny_build(tmp_path / "scene", streams=("height",))
    message = str(exc.value)
    assert "\n" not in message and "'height'" in message
    assert f"rgb, depth, instance, depth_gt, normals, semantic, flow, amodal, boxes, {STREAM}" in message
    assert not (tmp_path / "scene").exists()


def test_a_registered_stream_is_a_choice_of_the_command_line(tmp_path, capsys, toy_stream):
    from simgen.cli import main, make_parser

    with pytest.raises(SystemExit):
        make_parser("build").parse_args(["build", "--help"])
    assert f"{STREAM} (the surface point's world height" in " ".join(capsys.readouterr().out.split())
    out = tmp_path / "scene"
    assert main(["build", "--rooms", "1", "--sequences", "1", "--frames", "2", "--size", "64x48",
                 "--streams", STREAM, "--out", str(out), "--quiet"]) == 0
    assert sorted(p.name for p in (out / "seq_00" / STREAM).iterdir()) == ["000000.png",
                                                                          "000001.png"]
    capsys.readouterr()
    with pytest.raises(SystemExit) as exc:
        main(["build", "--streams", "height", "--out", str(tmp_path / "other")])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "invalid choice: 'height'" in err and STREAM in err
    assert not (tmp_path / "other").exists()


def test_normals_of_a_tilted_plane_are_its_normal_facing_the_camera():
    from simgen.io.dataset import CameraModel
    from simgen.render.streams import camera_normals

    camera = CameraModel.from_fov(64, 48, 70.0)
    k = camera.k
    n = np.array([0.3, -0.4, -1.0]) / np.linalg.norm([0.3, -0.4, -1.0])  # n . P = -2
    v, u = np.mgrid[0:48, 0:64]
    rays = np.stack([(u - k[0, 2]) / k[0, 0], (v - k[1, 2]) / k[1, 1], np.ones((48, 64))], -1)
    depth = (-2.0 / (rays @ n)).astype(np.float32)
    depth[:, :5] = 0.0  # no reading: no normal there nor beside it
    normals = camera_normals(depth, k)
    assert np.allclose(normals[1:-1, 6:-1], n, atol=1e-3)
    assert (normals[:, :6] == 0).all()


def test_a_registered_sensor_is_listed_validated_and_built(tmp_path, capsys, toy_sensor):
    import json

    from simgen.cli import make_parser
    from simgen.config import SensorConfig
    from simgen.io.dataset import open_scene
    from simgen.options import load_options
    from simgen.sensors import get_sensor, sensor_from_dict

    with pytest.raises(SystemExit):
        make_parser("build").parse_args(["build", "--help"])
    help_text = " ".join(capsys.readouterr().out.split())
    assert f"{SENSOR} (A toy depth camera" in help_text

    with pytest.raises(SystemExit) as exc:
        make_parser("build").parse_args(["build", "--out", "x", "--sensor", "toy"])
    assert exc.value.code == 2 and SENSOR in capsys.readouterr().err
    with pytest.raises(UserError, match=f"known: ideal, kinect_v1, realsense_d435, {SENSOR}"):
        load_options(SensorConfig, {"name": "toy"}, where="preset 'p'")
    with pytest.raises(UserError, match="offset_m: 2.0 is outside 0..1"):
        load_options(SensorConfig, {"name": SENSOR, "depth": {"offset_m": 2.0}})

    tiny_build(tmp_path / "scene", sensor=SENSOR)
    data = open_scene(tmp_path / "scene")
    assert data.scene["config"]["preset"]["sensor"]["name"] == SENSOR
    seq = data.sequence("seq_00")
    recorded = json.loads((seq.folder / "camera.json").read_text())["sensor"]
    assert recorded["depth"]["kind"] == SENSOR
    assert sensor_from_dict(recorded) == get_sensor(SENSOR)
    for i in range(len(seq)):
        exact, sensed = seq.depth_gt(i), seq.depth(i)
        assert (exact > 0).sum() > 1000
        assert np.allclose(sensed[exact > 0], exact[exact > 0] + OFFSET_M, atol=2.5e-4)
