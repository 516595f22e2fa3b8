"""Sensor models wired into `simgen build`: depth_gt is the ideal build's depth byte for byte, masks
stay exact, camera.json records the model, noise is deterministic per seed and independent of
--workers and of --resume, kinect_v1 on a rendered wall follows its noise curve, and bad sensor
names and parameters are one-line errors with nothing written."""

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from simgen.cli import main
from simgen.config import BuildOptions, SensorConfig, load_preset
from simgen.io.dataset import CameraModel, open_scene
from simgen.pipeline import build as build_mod
from simgen.pipeline.build import build
from simgen.sensors import get_sensor, sensor_from_dict
from simgen.sensors.depth import quantization_step_m

TINY = BuildOptions(rooms=1, seed=2, sequences=2, frames=4, width=64, height=48, workers=1)
STREAMS = ("rgb", "depth", "instance")


def with_sensor(name: str, **overrides):
    return replace(load_preset("default"), sensor=SensorConfig(name=name, **overrides))


def run_build(out: Path, sensor: str = "ideal", options: BuildOptions = TINY, **kw) -> Path:
    build(with_sensor(sensor), options, out, progress=False, log=lambda s: None, **kw)
    return out


@pytest.fixture(scope="module")
def builds(tmp_path_factory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("sensor_builds")
    return {name: run_build(root / name, name) for name in ("ideal", "kinect_v1", "realsense_d435")}


def files(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*"))
            if p.is_file()}


@pytest.mark.parametrize("name", ["kinect_v1", "realsense_d435"])
def test_exact_depth_and_masks_are_the_ideal_builds_byte_for_byte(builds, name):
    ideal, noisy = builds["ideal"], builds[name]
    for seq in ("seq_00", "seq_01"):
        frames = sorted((ideal / seq / "depth").glob("*.png"))
        assert len(frames) >= 3  # --frames 4 at the preset's stride: as many as the tour holds
        for f in frames:
            assert (noisy / seq / "depth_gt" / f.name).read_bytes() == f.read_bytes()
            assert (noisy / seq / "instance" / f.name).read_bytes() == \
                (ideal / seq / "instance" / f.name).read_bytes()
        for listing in ("groundtruth.txt", "rgb.txt", "depth.txt"):
            assert (noisy / seq / listing).read_bytes() == (ideal / seq / listing).read_bytes()
        exact = (noisy / seq / "depth_gt.txt").read_text()
        assert exact == (ideal / seq / "depth.txt").read_text().replace(" depth/", " depth_gt/")
        assert not (ideal / seq / "depth_gt").exists()
        seq_ideal, seq_noisy = open_scene(ideal).sequence(seq), open_scene(noisy).sequence(seq)
        for i in range(len(seq_ideal)):
            np.testing.assert_array_equal(seq_noisy.depth_gt(i), seq_ideal.depth(i))
            assert not np.array_equal(seq_noisy.depth(i), seq_ideal.depth(i))
            assert not np.array_equal(seq_noisy.rgb(i), seq_ideal.rgb(i))


def test_sensor_depth_is_the_exact_depth_plus_the_models_noise(tmp_path):
    """kinect_v1's depth differs from the exact depth by about its noise curve where both read,
    and it reads nothing outside its range. At 128x96 (not the fixtures' 64x48, where a view
    holds a few hundred pixels away from depth edges, too few for the claim on some scenes)."""
    from scipy.ndimage import maximum_filter, minimum_filter

    larger = replace(TINY, width=128, height=96)
    seq = open_scene(run_build(tmp_path / "kinect", "kinect_v1", larger)).sequence("seq_00")
    model = get_sensor("kinect_v1").depth
    errors, z_all = [], []
    for i in range(len(seq)):
        exact, noisy = seq.depth_gt(i), seq.depth(i)
        # lateral jitter at edges moves pixels to another surface: judge the axial noise away
        # from depth edges (no jump over 5 cm within a pixel, no missing reading next to it)
        filled = np.where(exact > 0, exact, np.inf)
        smooth = (maximum_filter(filled, size=3) - minimum_filter(filled, size=3)) < 0.05
        both = (exact > 0) & (noisy > 0) & smooth
        errors.append((noisy - exact)[both])
        z_all.append(exact[both])
        assert np.all((noisy[noisy > 0] >= model.min_range_m) & (noisy[noisy > 0] <= model.max_range_m))
    err, z = np.concatenate(errors), np.concatenate(z_all)
    assert len(err) > 5000  # thousands of pixels of many surfaces and depths
    # and the bulk by the MAD (a few pixels still jump)
    mad_sigma = 1.4826 * np.median(np.abs(err - np.median(err)))
    expected = np.median(model.axial_sigma_m(z))
    assert 0.5 * expected < mad_sigma < 2.0 * expected


def test_camera_json_records_the_model_and_ideal_keeps_todays_file(builds):
    for name in ("kinect_v1", "realsense_d435"):
        doc = json.loads((builds[name] / "seq_00" / "camera.json").read_text())
        assert sensor_from_dict(doc["sensor"]) == get_sensor(name)
        assert CameraModel.from_dict(doc).width == TINY.width
        assert open_scene(builds[name]).sequence("seq_00").sensor == get_sensor(name).to_dict()
    ideal = json.loads((builds["ideal"] / "seq_00" / "camera.json").read_text())
    assert "sensor" not in ideal
    scene = json.loads((builds["kinect_v1"] / "scene.json").read_text())
    assert scene["config"]["preset"]["sensor"] == {"name": "kinect_v1", "depth": {}, "colour": {}}


def test_frames_record_the_exposure_state_that_follows_each_frame(builds):
    records = open_scene(builds["kinect_v1"]).sequence("seq_00").frames
    gains = [r["sensor_state"]["gain"] for r in records]
    colour = get_sensor("kinect_v1").colour
    assert all(colour.gain_min <= g <= colour.gain_max for g in gains)
    assert all(len(r["sensor_state"]["wb"]) == 3 for r in records)
    ideal = open_scene(builds["ideal"]).sequence("seq_00").frames
    assert all("sensor_state" not in r for r in ideal)


def test_noise_is_deterministic_by_seed_and_independent_of_workers(builds, tmp_path):
    two = run_build(tmp_path / "two", "kinect_v1", replace(TINY, workers=2))
    assert files(two) == files(builds["kinect_v1"])
    other = run_build(tmp_path / "seed3", "kinect_v1", replace(TINY, seed=3, sequences=1))
    ref = open_scene(builds["kinect_v1"]).sequence("seq_00")
    assert not np.array_equal(open_scene(other).sequence("seq_00").depth(0), ref.depth(0))


def test_resume_continues_the_noise_and_the_exposure_state(builds, tmp_path, monkeypatch):
    out = tmp_path / "scene"
    real_write = build_mod.SequenceWriter.write_frame

    def crash_at_frame_2(self, index, *a, **k):
        if index == 2:
            raise KeyboardInterrupt
        return real_write(self, index, *a, **k)

    monkeypatch.setattr(build_mod.SequenceWriter, "write_frame", crash_at_frame_2)
    with pytest.raises(KeyboardInterrupt):
        run_build(out, "kinect_v1", replace(TINY, sequences=1))
    monkeypatch.setattr(build_mod.SequenceWriter, "write_frame", real_write)
    run_build(out, "kinect_v1", replace(TINY, sequences=1), resume=True)
    ref = builds["kinect_v1"] / "seq_00"
    for sub in (*STREAMS, "depth_gt"):
        for f in sorted((ref / sub).glob("*.png")):
            assert (out / "seq_00" / sub / f.name).read_bytes() == f.read_bytes(), (sub, f.name)
    assert (out / "seq_00" / "frames.jsonl").read_bytes() == (ref / "frames.jsonl").read_bytes()


def test_resume_refuses_a_frame_record_without_its_exposure_state(tmp_path, monkeypatch, capsys):
    out = tmp_path / "scene"
    opts = replace(TINY, sequences=1)
    real_write = build_mod.SequenceWriter.write_frame

    def crash_at_frame_2(self, index, *a, **k):
        if index == 2:
            raise KeyboardInterrupt
        return real_write(self, index, *a, **k)

    monkeypatch.setattr(build_mod.SequenceWriter, "write_frame", crash_at_frame_2)
    with pytest.raises(KeyboardInterrupt):
        run_build(out, "kinect_v1", opts)
    monkeypatch.setattr(build_mod.SequenceWriter, "write_frame", real_write)
    jsonl = tmp_path / ".scene.partial" / "seq_00" / "frames.jsonl"
    rows = [json.loads(line) for line in jsonl.read_text().splitlines()]
    rows[-1]["sensor_state"] = {"gain": -1.0, "wb": [1, 1, 1]}
    jsonl.write_text("".join(json.dumps(r) + "\n" for r in rows))
    before = files(tmp_path / ".scene.partial")
    code = main(["build", "--rooms", "1", "--seed", "2", "--sequences", "1", "--frames", "4",
                 "--size", "64x48", "--sensor", "kinect_v1", "--out", str(out), "--resume",
                 "--quiet"])
    err = capsys.readouterr().err
    assert code == 2 and len(err.strip().splitlines()) == 1
    assert "sensor_state" in err and "frame 1" in err
    assert files(tmp_path / ".scene.partial") == before


@pytest.mark.parametrize("flags, needle", [
    (["--sensor", "kinect"], "invalid choice: 'kinect'"),
    (["--sensor", ""], "invalid choice: ''"),
])
def test_bad_sensor_names_are_one_line_with_nothing_written(tmp_path, capsys, flags, needle):
    out = tmp_path / "scene"
    with pytest.raises(SystemExit) as exc:
        main(["build", "--rooms", "1", "--frames", "4", "--size", "64x48", "--out", str(out),
              *flags])
    err = capsys.readouterr().err
    assert exc.value.code == 2 and len(err.strip().splitlines()) == 1 and needle in err
    assert "kinect_v1" in err  # the valid names, from the registry
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("section, needle", [
    ('name = "kinect"', "sensor.name: unknown sensor 'kinect' (known: ideal, kinect_v1, "
                        "realsense_d435)"),
    ('name = "kinect_v1"\ndepth = {max_range_m = 99.0}', "sensor.depth.max_range_m: 99.0 is "
                                                         "outside 0.1..20"),
    ('name = "kinect_v1"\ndepth = {max_range_m = nan}', "sensor.depth.max_range_m: nan is not a "
                                                        "finite number"),
    ('name = "kinect_v1"\ndepth = {range = 3.0}', "sensor.depth: unknown field 'range'"),
    ('name = "realsense_d435"\ncolour = {gain_min = 9.0, gain_max = 2.0}',
     "sensor.colour.gain_min: 9 must not exceed gain_max (2)"),
    ('name = "ideal"\ndepth = {max_range_m = 4.0}', "sensor.depth: sensor 'ideal' has no depth "
                                                    "model to adjust"),
    ('name = "kinect_v1"\ndepth = {min_range_m = 3.0, max_range_m = 2.0}',
     "sensor.depth.min_range_m: 3 must be below max_range_m (2)"),
    ('name = "kinect_v1"\nflavour = 1', "sensor: unknown key 'flavour'"),
])
def test_bad_sensor_parameters_in_a_preset_are_one_line_with_nothing_written(tmp_path, capsys,
                                                                             section, needle):
    base = (Path(__file__).resolve().parent.parent / "scenes" / "default.toml").read_text()
    preset = tmp_path / "p.toml"
    preset.write_text(base + "\n[sensor]\n" + section + "\n")
    out = tmp_path / "scene"
    code = main(["build", "--preset", str(preset), "--rooms", "1", "--frames", "4", "--size",
                 "64x48", "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 2 and len(err.strip().splitlines()) == 1, err
    assert needle in err, err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["p.toml"]


def test_sensor_flag_keeps_the_presets_overrides_of_the_same_model(tmp_path):
    from simgen.cli import build_request, make_parser

    base = (Path(__file__).resolve().parent.parent / "scenes" / "default.toml").read_text()
    preset = tmp_path / "p.toml"
    preset.write_text(base + '\n[sensor]\nname = "kinect_v1"\ndepth = {max_range_m = 4.0}\n')
    args = make_parser().parse_args(["build", "--preset", str(preset)])
    assert build_request(args)[0].sensor.model().depth.max_range_m == 4.0
    args = make_parser().parse_args(["build", "--preset", str(preset), "--sensor", "kinect_v1"])
    assert build_request(args)[0].sensor.model().depth.max_range_m == 4.0
    args = make_parser().parse_args(["build", "--preset", str(preset), "--sensor", "realsense_d435"])
    assert build_request(args)[0].sensor.model() == get_sensor("realsense_d435")
    args = make_parser().parse_args(["build", "--preset", str(preset), "--sensor", "ideal"])
    assert build_request(args)[0].sensor.model().is_ideal


# --------------------------------------------------------------- kinect_v1 on a rendered wall


WALL_X = 0.05  # the west wall's inner face (half of a 0.1 m wall inside the room)


def render_wall(z: float, size=(320, 240)):
    """A camera head-on to a rendered wall at distance z: (exact depth, rgb, K)."""
    from simgen.geometry import camera_pose_look
    from simgen.pipeline.layout import make_walls
    from simgen.pipeline.light import CeilingLight
    from simgen.render.renderer import SceneRenderer
    from simgen.scene import FloorPlan, Rect, Room

    rooms = [Room(0, "office", Rect(0, 0, 6, 6), 3.0)]
    plan = FloorPlan(tuple(rooms), (), tuple(make_walls(rooms, [], 0.1)), 0.1)
    camera = CameraModel.from_fov(*size, 40.0)
    renderer = SceneRenderer(plan, [], {"office": ((0.5, 0.5, 0.5), (0.8, 0.8, 0.8))},
                             [CeilingLight(0, 0, (3.0, 3.0, 2.85))], camera)
    try:
        pose = camera_pose_look(np.array([WALL_X + z, 3.0, 1.5]), yaw=np.pi, pitch=0.0)
        frame = renderer.render(pose, {"profile": "bright", "ambient": 0.4, "colour": [1, 1, 1],
                                       "lights": {0: 5.0}})
    finally:
        renderer.close()
    return frame.depth, frame.rgb, camera.k


@pytest.mark.parametrize("z", [1.0, 2.0, 3.0])
def test_kinect_v1_on_a_rendered_wall_follows_its_noise_curve_and_disparity_steps(z):
    from simgen.sensors import apply_sensor

    exact, rgb, k = render_wall(z)
    np.testing.assert_allclose(exact[20:-20, 20:-20], z, atol=2e-3)  # the render is the truth
    model = get_sensor("kinect_v1")
    errors = []
    for seed in range(3):
        _, depth, _ = apply_sensor(model, rgb, exact, k, np.random.default_rng(seed))
        inner = depth[20:-20, 20:-20]
        assert (inner > 0).mean() > 0.99  # a flat wall head-on reads everywhere
        errors.append((inner - exact[20:-20, 20:-20]).ravel())
        # every reading is f b / (n / 8) for a whole n: the structured-light disparity steps
        fb = model.depth.focal_px * model.depth.baseline_m
        steps = fb / inner[inner > 0] * model.depth.subpixel_steps
        np.testing.assert_allclose(steps, np.round(steps), rtol=0, atol=1e-3)
        levels = np.unique(inner)
        gaps = np.diff(levels)
        step = quantization_step_m(z, fb, model.depth.subpixel_steps)
        assert np.median(gaps) == pytest.approx(step, rel=0.1)
    std = np.std(np.concatenate(errors))
    assert std == pytest.approx(model.depth.axial_sigma_m(z), rel=0.25)


def test_python_api_takes_a_sensor(builds, tmp_path):
    import simgen
    from simgen.errors import UserError

    out = tmp_path / "api"
    simgen.build_dataset("default", out, seed=TINY.seed, rooms=1, sequences=2, frames=4,
                         size=(64, 48), sensor="kinect_v1")
    assert files(out) == files(builds["kinect_v1"])
    with pytest.raises(UserError) as exc:
        simgen.build_dataset("default", tmp_path / "bad", rooms=1, frames=4, size=(64, 48),
                             sensor="kinect")
    assert str(exc.value) == "sensor: unknown sensor 'kinect'; valid: ideal, kinect_v1, realsense_d435"
    assert not (tmp_path / "bad").exists() and not (tmp_path / ".bad.partial").exists()
