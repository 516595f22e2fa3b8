"""The bench/*.py scripts as commands: bad flags are one line and exit 2 before any work, a failed
step is its own one line (no traceback), and --quiet leaves only the result."""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
from pathlib import Path

import pytest
from test_reid_export import make_scene

ROOT = Path(__file__).resolve().parents[1]


def load_script(name: str, monkeypatch, results: Path):
    spec = importlib.util.spec_from_file_location(f"bench_{name}", ROOT / "bench" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    monkeypatch.setitem(sys.modules, spec.name, module)  # dataclasses look their module up there
    spec.loader.exec_module(module)
    if hasattr(module, "RESULTS"):
        monkeypatch.setattr(module, "RESULTS", results)  # nothing may land in bench/results
    return module


def error_line(capsys, prog: str) -> str:
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"{prog}: error: "), captured.err
    return lines[0]


@pytest.mark.parametrize(("script", "argv", "match"), [
    ("render", ["--size", "abc"], "--size: 'abc' is not WIDTHxHEIGHT"),
    ("render", ["--frames", "0"], "--frames: 0 is outside 2..100000"),
    ("render", ["--frames", "10000000000"], "--frames: 10000000000 is outside 2..100000"),
    ("render", ["--rooms", "0"], "--rooms: 0 is outside 1..32"),
    ("textures", ["--rooms", "0"], "--rooms: 0 is outside 1..32"),
    ("textures", ["--size", "10x10"], "--size: 10x10 is outside 64x48"),
    ("scale", ["--rooms", "1,x"], "--rooms: '1,x' is not a comma-separated list of integers"),
    ("scale", ["--rooms", "4,33"], "--rooms: 33 is outside 1..32"),
    ("scale", ["--frames", "1"], "--frames: 1 is outside 2..100000"),
    ("scale", ["--seed", "-1"], "--seed: -1 is outside 0..4294967295"),
    ("scale", ["--size", "big"], "--size: 'big' is not WIDTHxHEIGHT"),
    ("scale", ["--name", "../x"], "--name: '../x' is not a file stem"),
    ("scale", ["--rooms", "1", "--current", "no-such-rev-xyz"], "no-such-rev-xyz"),
    ("reid_set", ["--scenes", "0"], "--scenes: 0 is outside 1.."),
    ("reid_set", ["--frames", "1"], "--frames: 1 is outside 2..100000"),
    ("reid_set", ["--size", "64x"], "--size: '64x' is not WIDTHxHEIGHT"),
    ("reid_baselines", ["R", "--out", "x.md", "--threads", "100000"],
     "--threads: 100000 is outside 1..256"),
    ("reid_baselines", ["R", "--out", "x.md", "--seed", "-1"],
     "--seed: -1 is outside 0..4294967295"),
])
def test_bad_flags_are_one_line_before_any_work(script, argv, match, tmp_path, monkeypatch,
                                               capsys):
    monkeypatch.chdir(tmp_path)
    module = load_script(script, monkeypatch, tmp_path / "results")
    extra = ["--work", str(tmp_path / "work")] if script == "reid_set" else []
    assert module.main([*argv, *extra]) == 2
    prog = script if script == "reid_baselines" else f"bench/{script}.py"
    line = error_line(capsys, prog)
    assert match in line, line
    assert list(tmp_path.iterdir()) == []


def test_a_failed_step_is_its_own_one_line(tmp_path):
    """A torn scene.json: `simgen reid` says so, and reid_set passes its line and exit code on,
    without a traceback of its own."""
    (tmp_path / "work" / "scene_00").mkdir(parents=True)
    (tmp_path / "work" / "scene_00" / "scene.json").write_text('{"instances": [')
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.run([sys.executable, str(ROOT / "bench" / "reid_set.py"), "--scenes", "1",
                           "--work", str(tmp_path / "work"), "--out", str(tmp_path / "t.md"),
                           "--quiet"], cwd=tmp_path, env=env, capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("simgen reid: error: "), proc.stderr
    assert proc.stdout == "" and not (tmp_path / "t.md").exists()
    assert "scene.json" in lines[0], lines[0]
    assert sorted(p.name for p in (tmp_path / "work").iterdir()) == ["scene_00"]


def test_reid_baselines_quiet_prints_only_the_table(tmp_path, monkeypatch, capsys):
    from simgen.reid_export import ReidExportConfig, export_reid

    scene = make_scene(tmp_path / "scene")
    export_reid([scene], tmp_path / "R", ReidExportConfig(min_pixels=50, frame_step=2),
                progress=False)
    module = load_script("reid_baselines", monkeypatch, tmp_path / "results")
    for quiet in (False, True):
        out = tmp_path / f"table_{quiet}.md"
        argv = [str(tmp_path / "R"), "--out", str(out), "--embedders", "colorhist"]
        assert module.main(argv + (["--quiet"] if quiet else [])) == 0
        captured = capsys.readouterr()
        assert captured.out == out.read_text()
        assert ("colorhist: mAP" in captured.err) is not quiet, captured.err
        assert captured.err == "" if quiet else captured.err.count("\n") == 1


@pytest.mark.slow
def test_scale_quiet_prints_only_the_table(tmp_path, monkeypatch, capsys):
    module = load_script("scale", monkeypatch, tmp_path / "results")
    assert module.main(["--rooms", "1", "--frames", "2", "--size", "64x48", "--quiet",
                        "--name", "q"]) == 0
    out = capsys.readouterr().out
    assert out == (tmp_path / "results" / "q.md").read_text() + "\n"
    assert out.startswith("| rooms |") and '"code"' not in out


def test_render_bench_reports_materials_and_sensor_models(tmp_path, monkeypatch, capsys):
    """bench/render.py on a tiny scene: the flat, shadowed and sensor rows sit beside the
    renderers of the same run, finite, a sensor row being the default render plus that model's
    own work; the variants draw the same poses (same depth and masks, other colours) and the
    sensor stage is the build's (depth changed, exact masks untouched)."""
    import json
    import math

    import numpy as np

    module = load_script("render", monkeypatch, tmp_path / "results")
    assert module.main(["--rooms", "1", "--frames", "2", "--size", "64x48", "--skip-build"]) == 0
    results = json.loads((tmp_path / "results" / "render.json").read_text())
    timed = results["renderers"]
    assert {"simgen", "simgen_flat", "simgen_shadows", "pyrender_stock",
            "pybullet_tiny"} <= set(timed)
    assert not any(key.startswith("sensor_") for key in timed)
    for row in timed.values():
        if "fps" in row:
            assert math.isfinite(row["fps"]) and row["fps"] > 0
            assert math.isclose(row["fps"], 2 / row["seconds"])
    sensors = results["sensors"]
    assert list(sensors) == ["ideal", "kinect_v1", "realsense_d435"]
    assert sensors["ideal"]["sensor_seconds"] == 0
    assert sensors["ideal"]["fps"] == timed["simgen"]["fps"]
    for name in ("kinect_v1", "realsense_d435"):
        s = sensors[name]
        assert math.isfinite(s["sensor_seconds"]) and s["sensor_seconds"] > 0
        assert math.isclose(s["fps"], 2 / (timed["simgen"]["seconds"] + s["sensor_seconds"]))
        assert math.isclose(s["sensor_ms_per_frame"], 500 * s["sensor_seconds"])
    assert results["default_materials"] == {"textures": True, "shadows": False}
    report = (tmp_path / "results" / "render.md").read_text()
    for row in ("| flat colours (`--no-textures`) |", "| textures + shadows (`--shadows`) |",
                "| default render + `--sensor kinect_v1` |",
                "| default render + `--sensor realsense_d435` |"):
        assert row in report
    capsys.readouterr()

    from simgen.build import camera_for, generate_scene
    from simgen.config import load_preset

    preset = load_preset("default")
    opts = module.build_options(preset, rooms=1, seed=0, sequences=1, frames=2, size=(64, 48))
    gen = generate_scene(preset, opts)
    camera = camera_for(opts, preset.trajectory.hfov_deg)
    poses, profile = gen.poses[0], gen.sequences[0]["_profile"]
    scenes = {key: module.variant_scene(gen, preset, opts, **looks)
              for key, looks in module.LOOKS.items()}
    assert scenes["simgen_flat"]["config"]["preset"]["materials"]["textures"] is False
    assert scenes["simgen_shadows"]["config"]["preset"]["materials"]["shadows"] is True
    assert scenes["simgen_flat"]["instances"] == module.scene_to_dict(gen, preset, opts)["instances"]
    latest: dict = {}
    default = module.simgen_renderer(module.scene_to_dict(gen, preset, opts), camera, profile,
                                     gen.lights, 2, latest)(1, poses[1])
    flat = module.simgen_renderer(scenes["simgen_flat"], camera, profile, gen.lights, 2)(1, poses[1])
    np.testing.assert_array_equal(flat.instance, default.instance)
    np.testing.assert_array_equal(flat.depth, default.depth)
    assert np.abs(flat.rgb.astype(int) - default.rgb.astype(int)).max() > 0
    kinect = module.variant_scene(gen, preset, opts, "kinect_v1")
    assert kinect["config"]["preset"]["sensor"]["name"] == "kinect_v1"
    rgb, depth, info = module.sensor_stage(kinect, camera, poses, latest)(1, poses[1])
    assert latest["frame"] is not None and depth.shape == default.depth.shape
    assert np.abs(depth - default.depth).max() > 0 and "sensor_state" in info
