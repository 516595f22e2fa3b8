"""The bench scripts (python -m bench.NAME) as commands: bad flags are one line and exit 2 before
any work, a failed step is its own one line (no traceback), and --quiet leaves only the result."""

from __future__ import annotations

import importlib
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from test_reid_export import make_scene

ROOT = Path(__file__).resolve().parents[1]


def load_script(name: str, monkeypatch, results: Path):
    from bench import common

    monkeypatch.setattr(common, "RESULTS", results)  # the scripts' default results folder
    return importlib.import_module(f"bench.{name}")


def error_line(capsys, prog: str) -> str:
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"{prog}: error: "), captured.err
    return lines[0]


@pytest.mark.parametrize(("script", "argv", "match"), [
    ("render", ["--size", "abc"], "--size: 'abc' is not WIDTHxHEIGHT"),
    ("interrupt_render", ["--tries", "0"], "--tries: 0 is outside 1..100000"),
    ("render", ["--frames", "0"], "--frames: 0 is outside 2..100000"),
    ("render", ["--frames", "10000000000"], "--frames: 10000000000 is outside 2..100000"),
    ("render", ["--rooms", "0"], "--rooms: 0 is outside 1..32"),
    ("textures", ["--rooms", "0"], "--rooms: 0 is outside 1..32"),
    ("encode", ["--frames", "0"], "--frames: 0 is outside 2..100000"),
    ("encode", ["--rounds", "0"], "--rounds: 0 is outside 1..100"),
    ("encode", ["--size", "wide"], "--size: 'wide' is not WIDTHxHEIGHT"),
    ("frame_bytes", ["--builds", "1"], "--builds: 1 is outside 2..100"),
    ("frame_bytes", ["--rooms", "40"], "--rooms: 40 is outside 1..32"),
    ("frame_bytes", ["--", "--size", "1x1"], "--size: 1x1 is outside 64x48"),
    ("frame_bytes", ["--", "--no-such-flag"], "unrecognized arguments: --no-such-flag"),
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
    prog = f"bench/{script}.py"
    line = error_line(capsys, prog)
    assert match in line, line
    assert list(tmp_path.iterdir()) == []


def test_frame_bytes_counts_other_bytes_and_other_pixels_apart(tmp_path, monkeypatch):
    """bench/frame_bytes.py's comparison of a build with the first: a PNG re-deflated (other
    bytes, the same pixels) and one with a pixel changed both differ; only the second has other
    pixels."""
    import zlib

    from simgen.io.dataset import encode_png

    module = load_script("frame_bytes", monkeypatch, tmp_path / "results")
    image = np.arange(48 * 64, dtype=np.uint16).reshape(48, 64)
    changed = image.copy()
    changed[5, 5] += 1
    first, other = tmp_path / "first", tmp_path / "other"
    for folder, b in ((first, image), (other, changed)):
        (folder / "seq_00").mkdir(parents=True)
        (folder / "scene.json").write_text("{}")
        (folder / "seq_00" / "a.png").write_bytes(encode_png(image))
        (folder / "seq_00" / "b.png").write_bytes(encode_png(b))
    (other / "seq_00" / "a.png").write_bytes(encode_png(image, lambda raw: zlib.compress(raw, 9)))
    result = module.compare(first, other, module.file_digests(first))
    assert result == {"files": 3, "differ": ["seq_00/a.png", "seq_00/b.png"], "num_differ": 2,
                      "num_other_pixels": 1}
    assert module.compare(first, first, module.file_digests(first))["num_differ"] == 0


def test_frame_bytes_builds_twice_and_reports_the_same_files(tmp_path, monkeypatch):
    """bench/frame_bytes.py end to end on a tiny scene: two builds in fresh interpreters, every
    file compared, the table written."""
    import json

    module = load_script("frame_bytes", monkeypatch, tmp_path / "results")
    monkeypatch.setattr(module, "encoders", lambda: ["simgen"])
    assert module.main(["--builds", "2", "--rooms", "1", "--", "--size", "64x48",
                        "--frames", "3", "--sequences", "1"]) == 0
    results = json.loads((tmp_path / "results" / "frame_bytes.json").read_text())
    runs = results["encoders"]["simgen"]
    assert len(runs) == 2 and runs[0]["files"] > 9  # scene files and 3 frames of 3 streams
    assert runs[1]["num_differ"] == 0 and runs[0]["bytes"] == runs[1]["bytes"]
    assert results["build_flags"] == ["--rooms", "1", "--size", "64x48", "--frames", "3",
                                      "--sequences", "1"]
    table = (tmp_path / "results" / "frame_bytes.md").read_text()
    assert "| 0 of 1 |" in table and "simgen build --rooms 1 --size 64x48" in table


def test_a_failed_step_is_its_own_one_line(tmp_path):
    """A torn scene.json: `simgen reid` says so, and reid_set passes its line and exit code on,
    without a traceback of its own."""
    (tmp_path / "work" / "scene_00").mkdir(parents=True)
    (tmp_path / "work" / "scene_00" / "scene.json").write_text('{"instances": [')
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.run([sys.executable, "-m", "bench.reid_set", "--scenes", "1",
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
    from simgen.export.reid import ReidExportConfig, export_reid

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


def test_encode_bench_checks_every_encoder_against_the_pixels(tmp_path, monkeypatch, capsys):
    """bench/encode.py on two tiny frames: every encoder's files decode to the frames' pixels,
    simgen's row is the frame writer's own encoder, and the table lists each encoder once."""
    import json
    import math

    module = load_script("encode", monkeypatch, tmp_path / "results")
    assert module.main(["--frames", "2", "--size", "64x48", "--rounds", "1"]) == 0
    results = json.loads((tmp_path / "results" / "encode.json").read_text())
    assert results["frames"] == 2 and results["size"] == [64, 48]
    assert set(results["encoders"]) == set(module.ENCODERS)
    for row in results["encoders"].values():
        for stream in ("rgb", "depth", "instance"):
            assert row[stream]["lossless"] is True
            assert math.isfinite(row[stream]["ms"]) and row[stream]["kib"] > 0
        assert math.isclose(row["frame_ms"], sum(row[s]["ms"] for s in ("rgb", "depth",
                                                                        "instance")))
    frame = np.random.default_rng(0).integers(0, 256, (6, 5, 3), dtype=np.uint8)
    from simgen.io.dataset import encode_png

    assert module.ENCODERS["simgen"][1](frame, "rgb") == encode_png(frame)
    table = (tmp_path / "results" / "encode.md").read_text()
    assert sum(line.startswith("| ") for line in table.splitlines()) == 1 + len(module.ENCODERS)


def test_render_bench_times_the_command_lines_build_by_its_phases(tmp_path, monkeypatch):
    """bench/render.py's end-to-end build: the command line's parser and defaults (plus the
    flags given), its wall-clock phases adding up to the time taken, the frames on disk counted,
    and the report naming the flags, the render processes and every phase and step."""
    import math

    module = load_script("render", monkeypatch, tmp_path / "results")
    extra = ("--frames", "3", "--sequences", "1", "--size", "64x48", "--workers", "1")
    b = module.time_build(1, extra)
    assert b["frames"] == 3 and b["workers"] == 1 and b["flags"] == list(extra)
    phases = b["seconds_phases"]
    assert list(phases) == list(module.PHASE_LABELS)
    assert all(math.isfinite(v) and v > 0 for v in phases.values()), phases
    assert math.isclose(sum(phases.values()), b["seconds"])
    assert math.isclose(b["fps"], 3 / b["seconds"])
    assert math.isclose(b["sequence_fps"], 3 / phases["sequences"])
    assert b["seconds_steps"]["render"] > 0 and b["seconds_steps"]["sensor"] == 0
    # the build's CPU (its render and scene-files processes included): at least the rendering
    # thread's seconds, at most every CPU busy for the whole run
    assert b["seconds_steps"]["render"] < b["cpu_seconds"] <= b["seconds"] * (os.cpu_count() or 1)
    runs = [{**b, "seconds": sec} for sec in (14.0, 12.5, 13.0, 20.0)]
    median = module.median_run(runs)
    assert median["seconds"] == 13.0 and median["runs_seconds"] == [14.0, 12.5, 13.0, 20.0]
    assert module.median_run(runs[:3])["seconds"] == 13.0
    b = {**median, "share_of_render_rate": 0.5, "share_of_alone_rate": 0.375}
    text = "\n".join(module.build_report(b, {"load_average_1min_after_build": 1.25}))
    assert "`simgen build --rooms 1 --frames 3 --sequences 1 --size 64x48 --workers 1`" in text
    assert "1 render process)" in text
    assert "50% of simgen's render rate above (38% of its rate alone)" in text
    assert "interleaved runs of 14.0, 12.5, 13.0, 20.0 s: 13.0 s" in text
    for label in [*module.PHASE_LABELS.values(), *module.STEP_LABELS.values()]:
        assert f"| {label} |" in text
    assert "(in the render process)" in text
    assert "Its processes used" not in text  # no CPU floor given, none reported
    floor = module.cpu_floor(24.0, 2, 600, 60.0)  # 12 s at the least: 50 frames/s, 5/6 of 60
    assert floor == {"cpus": 2, "seconds": 12.0, "fps": 50.0, "share_of_render_rate": 50 / 60}
    text = "\n".join(module.build_report({**b, "seconds": 15.0, "cpu_seconds": 24.0,
                                          "cpu_floor": floor},
                                         {"load_average_1min_after_build": 1.25}))
    assert ("Its processes used 24.0 s of CPU (user + system), 1.60 cores busy on average: on 2 "
            "CPUs it cannot take less than 12.0 s, at most 50.0 frames/s = 83% of the render "
            "rate") in text
    inline = module.time_build(1, (*extra, module.INLINE))  # the script takes the pseudo-flag
    assert inline["frames"] == 3 and inline["flags"] == [*extra, module.INLINE]
    text = "\n".join(module.build_report({**b, "flags": inline["flags"]},
                                         {"load_average_1min_after_build": 1.25}))
    assert "`simgen build --rooms 1 --frames 3 --sequences 1 --size 64x48 --workers 1`" in text
    assert "made in the build's own process, `build(second_process=False)`" in text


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
    assert {"simgen", "simgen_flat", "simgen_shadows", "pyrender_stock", "pybullet_tiny",
            "pybullet_egl", "pybullet_egl_textured"} <= set(timed)
    assert not any(key.startswith("sensor_") for key in timed)
    # every pybullet renderer timed draws the scene: its depth is simgen's on the first pose
    for key in ("pybullet_tiny", "pybullet_egl", "pybullet_egl_textured"):
        assert timed[key]["drawn_share"] >= module.DRAWN_SHARE_MIN, timed[key]
        assert "fps" in timed[key], timed[key]
    assert math.isclose(results["ratio_vs_pybullet_egl_textured"],
                        timed["simgen"]["fps"] / timed["pybullet_egl_textured"]["fps"])
    alone = results["simgen_alone"]
    assert math.isfinite(alone["fps"]) and math.isclose(alone["fps"], 2 / alone["seconds"])
    assert math.isclose(alone["cores_busy"], alone["cpu_seconds"] / alone["seconds"])
    assert alone["cpu_seconds"] > 0
    assert "simgen's default render alone on the same poses" in (
        tmp_path / "results" / "render.md").read_text()
    assert math.isclose(results["ratio_flat_vs_pybullet_egl"],
                        timed["simgen_flat"]["fps"] / timed["pybullet_egl"]["fps"])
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

    from simgen import api

    generated = api.generate_scene("default", rooms=1, seed=0, sequences=1, frames=2,
                                   size=(64, 48))
    preset, opts, gen = generated.preset, generated.options, generated.generated
    camera = generated.camera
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


@pytest.mark.parametrize(("argv", "match"), [
    (["--sizes", "0", "3"], "--sizes: every size must be >= 1"),
    (["--sizes", "1", "2", "3", "4", "5", "6", "7", "8", "9"], "--sizes: give 1 to 8"),
    (["--test-scenes", "0"], "--test-scenes: 0 is outside 1..100"),
    (["--frames", "1"], "--frames: 1 is outside 2..100000"),
    (["--steps", "0"], "--steps: 0 is outside 1..1000000"),
    (["--epochs", "0"], "--epochs: 0 is outside 1..100000"),
    (["--size", "64x"], "--size: '64x' is not WIDTHxHEIGHT"),
    (["--out", "table.txt"], "--out: table.txt must be a Markdown (.md) file"),
])
def test_data_scaling_bad_flags(argv, match, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    module = load_script("data_scaling", monkeypatch, tmp_path / "results")
    assert module.main([*argv, "--work", str(tmp_path / "work")]) == 2
    assert match in error_line(capsys, "bench/data_scaling.py")
    assert list(tmp_path.iterdir()) == []


@pytest.fixture(scope="module")
def scaling_export(tmp_path_factory) -> tuple[Path, Path, Path]:
    """One export of a 'test corpus' (1 scene) and a 'training corpus' (2 scenes), in that order,
    as bench/data_scaling.py makes it."""
    from test_reid_export import TEST_CONFIG

    from simgen.export.reid import export_reid

    root = tmp_path_factory.mktemp("scaling")
    test = [make_scene(root / "test" / "scene_0000", seed=1000)]
    train = [make_scene(root / "train" / f"scene_{k:04d}", seed=k) for k in range(2)]
    export_reid([*test, *train], root / "reid_all", TEST_CONFIG, seed=0, progress=False)
    return root / "reid_all", root / "test", root / "train"


def test_data_scaling_views_train_on_n_scenes_and_test_on_the_held_out_ones(
        scaling_export, tmp_path, monkeypatch):
    from simgen.export.reid_format import list_split, read_meta

    module = load_script("data_scaling", monkeypatch, tmp_path / "results")
    export, test_corpus, train_corpus = scaling_export
    meta = read_meta(export)
    assert module.scene_indices(meta, test_corpus) == [0]
    assert module.scene_indices(meta, train_corpus) == [1, 2]
    all_crops = [r for s in ("bounding_box_train", "query", "bounding_box_test")
                 for r in list_split(export, s)]
    for n, scenes in ((1, {1}), (2, {1, 2})):
        view = tmp_path / f"view_{n}"
        counts = module.make_view(export, view, scenes, {0})
        train = list_split(view, "bounding_box_train")
        query, gallery = list_split(view, "query"), list_split(view, "bounding_box_test")
        # every crop of the first n training scenes, whatever split the export gave it
        assert sorted(r.key.stem() for r in train) == sorted(
            r.key.stem() for r in all_crops if r.key.scene in scenes)
        assert {r.key.scene for r in query + gallery} == {0}  # only the held-out scene is tested
        assert len(query) + len(gallery) == sum(r.key.scene == 0 for r in all_crops)
        assert {r.key.seq for r in query} == {1}  # seq_01's crops are the queries
        assert counts == {"bounding_box_train": len(train), "query": len(query),
                          "bounding_box_test": len(gallery)}
        assert read_meta(view)["data_scaling"]["train_scenes"] == sorted(scenes)
    # the same step budget on more data: fewer epochs, the warm-up the same share of them
    from simgen_dator.config import get_config
    from simgen_dator.train import nominal_steps_per_epoch

    tiny = get_config("tiny").train
    for n in (1, 2):
        view = tmp_path / f"view_{n}"
        config, ids = module.budget_config(view, 60)
        pids = np.array([r.key.pid for r in list_split(view, "bounding_box_train")])
        per_epoch = nominal_steps_per_epoch(pids, tiny.ids_per_batch, tiny.views_per_id)
        assert config.train.epochs == max(1, round(60 / per_epoch))
        assert config.train.warmup_epochs == pytest.approx(
            tiny.warmup_epochs / tiny.epochs * config.train.epochs)
        assert ids == len(set(pids.tolist()))
        fixed, _ = module.budget_config(view, 60, epochs=7)  # --epochs: the same passes
        assert fixed.train.epochs == 7 and fixed.train.warmup_epochs == pytest.approx(
            tiny.warmup_epochs / tiny.epochs * 7)


def test_data_scaling_reports_the_ceilings_on_the_test_scenes(scaling_export, tmp_path,
                                                               monkeypatch):
    """A view carries its crops' labels (the export's crops.csv rows under the view's splits), so
    the ceilings have figures, ordered class <= model <= appearance, in the report's line and
    the plot."""
    from simgen_eval.reid_table import read_crop_table

    module = load_script("data_scaling", monkeypatch, tmp_path / "results")
    export = scaling_export[0]
    view = tmp_path / "view"
    module.make_view(export, view, {1}, {0})
    exported = {Path(f).name: labels for f, (labels, _) in read_crop_table(export).items()}
    table = read_crop_table(view)
    assert table and all(labels == exported[Path(f).name] for f, (labels, _) in table.items())
    for f in table:
        assert (view / f).is_symlink()  # every row names a crop of the view, under its split
    ceilings = module.ceiling_figures(view)
    assert list(ceilings) == ["class-oracle", "model-oracle", "appearance-oracle"]
    maps = [v["mAP"] for v in ceilings.values()]
    assert None not in maps and maps == sorted(maps) and 0 < maps[0] <= 100
    result = module.SizeResult(scenes=1, train_crops=10, train_ids=2, epochs=1, steps=5,
                               train_seconds=1.0, eval_seconds=1.0, images_per_s=10.0,
                               map_pct={"full": 20.0, "rgb": 15.0, "depth": 10.0},
                               rank1_pct={"full": 30.0, "rgb": 20.0, "depth": 10.0})
    setup = {"sizes": "1", "date": "today", "machine": "m", "load": "0.0", "command": "c",
             "frames": 2, "size": "64x48", "test_scenes": 1, "query": 1, "gallery": 1,
             "budget": "b", "batch": 8}
    report = module.format_report([result], (5.0, 6.0), ceilings, {"step": 1.0}, setup)
    c, m, a = (ceilings[n] for n in ("class-oracle", "model-oracle", "appearance-oracle"))
    assert (f"Ceilings (ground truth) on the same test scenes: class-oracle mAP {c['mAP']:.1f}, "
            f"rank-1 {c['rank1']:.1f}; model-oracle mAP {m['mAP']:.1f}, rank-1 {m['rank1']:.1f}; "
            f"appearance-oracle mAP {a['mAP']:.1f}, rank-1 {a['rank1']:.1f}.") in report
    module.plot_curve(tmp_path / "curve.png", [result], 5.0,
                      {name: v["mAP"] for name, v in ceilings.items()})
    assert (tmp_path / "curve.png").stat().st_size > 0


def test_data_scaling_refuses_a_view_without_queries(scaling_export, tmp_path, monkeypatch):
    from simgen.errors import UserError

    module = load_script("data_scaling", monkeypatch, tmp_path / "results")
    export = scaling_export[0]
    with pytest.raises(UserError, match="the query split of view has no crops"):
        module.make_view(export, tmp_path / "view", {1, 2}, set())


def test_localizer_fixes_bound_and_pooling(tmp_path, monkeypatch):
    from simgen.errors import UserError

    module = load_script("localizer_fixes", monkeypatch, tmp_path / "results")
    # 8 detections, 3 memory choices each, subsets of 3 to 5: C(8,3) 3^3 + C(8,4) 3^4 + C(8,5) 3^5
    assert module.enumeration_bound(8, 3, 3, 5) == 56 * 27 + 70 * 81 + 56 * 243 == 20_790
    assert module.enumeration_bound(8, 5, 3, 5) == 56 * 125 + 70 * 625 + 56 * 3125 > 50_000

    def doc(successes, pairs):
        queries = [{"embedder": "oracle", "protocol": "same", "success": s,
                    "assignment": [{}] * n, "correct_pairs": c}
                   for s, (n, c) in zip(successes, pairs, strict=True)]
        return {"summaries": [{"embedder": "oracle", "protocol": "same", "memory_objects": 10}],
                "queries": queries}

    table = module.pooled([doc([True, False], [(3, 3), (3, 1)]), doc([True], [(4, 4)])])
    assert table == {("oracle", "same"): {"queries": 3, "successes": 2, "pairs": 10,
                                          "right_pairs": 8, "memory_objects": 20}}
    (tmp_path / "cache").mkdir()
    with pytest.raises(UserError, match="expected one finished stage scene-s0-KEY, found 0"):
        module.stage_folder(tmp_path / "cache", "scene-s0")


def test_data_scaling_keeps_a_finished_corpus_of_the_same_request(tmp_path, monkeypatch):
    import argparse
    import json

    module = load_script("data_scaling", monkeypatch, tmp_path / "results")
    out = tmp_path / "train"
    out.mkdir()
    request = {"scenes": 2, "first_seed": 0, "config": {
        "preset": {"name": "reid"}, "options": {"frames": 300, "width": 640, "height": 480}}}
    (out / "corpus.json").write_text(json.dumps(request))
    lines = [{"scene": f"scene_{k:04d}", "seed": k, "status": "complete"} for k in range(2)]
    (out / "manifest.jsonl").write_text("".join(json.dumps(e) + "\n" for e in lines))
    args = argparse.Namespace(frames=300, size="640x480")
    assert module.corpus_finished(out, 2, 0, args)
    assert not module.corpus_finished(out, 3, 0, args)  # more scenes asked for
    assert not module.corpus_finished(out, 2, 5, args)  # other seeds
    assert not module.corpus_finished(out, 2, 0, argparse.Namespace(frames=60, size="640x480"))
    assert not module.corpus_finished(out, 2, 0, argparse.Namespace(frames=300, size="320x240"))
    (out / "manifest.jsonl").write_text(json.dumps(lines[0]) + "\n")  # one scene unfinished
    assert not module.corpus_finished(out, 2, 0, args)
    assert not module.corpus_finished(tmp_path / "none", 2, 0, args)


def test_tree_commit_names_the_commit_and_flags_a_changed_tree(tmp_path):
    from simgen_eval.entry import tree_commit

    assert tree_commit(tmp_path) == "unknown"  # not a checkout
    env = {**os.environ, "GIT_AUTHOR_NAME": "t", "GIT_AUTHOR_EMAIL": "t@t",
           "GIT_COMMITTER_NAME": "t", "GIT_COMMITTER_EMAIL": "t@t"}
    (tmp_path / "a.txt").write_text("1\n")
    for cmd in (["init", "-q"], ["add", "a.txt"], ["commit", "-q", "-m", "x"]):
        subprocess.run(["git", *cmd], cwd=tmp_path, env=env, check=True)
    head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=tmp_path,
                          capture_output=True, text=True).stdout.strip()
    assert tree_commit(tmp_path) == head
    (tmp_path / "new.txt").write_text("untracked files do not count\n")
    assert tree_commit(tmp_path) == head
    (tmp_path / "a.txt").write_text("2\n")
    assert tree_commit(tmp_path) == f"{head} (with uncommitted changes in the tree)"


def test_pybullet_scenes_draw_simgens_scene(tmp_path, monkeypatch):
    """bench/pybullet_scenes.py: the OBJ files hold the scene's meshes (trimesh reads back the
    same triangles), and pybullet draws them where simgen does: TinyRenderer here, the EGL
    plugin flat and textured in its own process (the EGL client the render bench had before
    drew nothing: every depth pixel at the near plane)."""
    import json

    import pybullet as p
    import trimesh

    ps = load_script("pybullet_scenes", monkeypatch, tmp_path)
    from simgen import api
    from simgen.pipeline.build import make_renderer
    from simgen.pipeline.light import frame_lighting
    from simgen.render.renderer import instance_mesh

    g = api.generate_scene("default", rooms=1, seed=0, sequences=1, frames=3, size=(80, 60))
    gen, scene, camera, poses = g.generated, g.data, g.camera, g.generated.poses[0]
    ref = make_renderer(scene, camera).render(
        poses[0], frame_lighting(gen.sequences[0]["_profile"], gen.lights, 0, 3)).depth
    flat = ps.write_scene(tmp_path / "flat", gen, scene, False, camera, poses)
    manifest = json.loads(flat.read_text())
    assert len(manifest["shapes"]) == len(gen.plan.rooms) + len(gen.instances)
    inst = gen.instances[0]
    mesh = instance_mesh(inst)
    back = trimesh.load(manifest["shapes"][len(gen.plan.rooms)]["obj"], process=False)
    np.testing.assert_allclose(back.vertices, mesh.vertices @ inst.pose[:3, :3].T
                               + inst.pose[:3, 3], atol=1e-6)
    np.testing.assert_array_equal(back.faces, mesh.faces)
    assert sum(s["triangles"] for s in manifest["shapes"]) == sum(
        len(instance_mesh(i).faces) for i in gen.instances) + sum(
        s["triangles"] for s in manifest["shapes"][:len(gen.plan.rooms)])

    client = p.connect(p.DIRECT)
    try:
        ps.load_scene(p, client, manifest)
        tiny = ps.camera_render(p, client, manifest, p.ER_TINY_RENDERER)(poses[0])
    finally:
        p.disconnect(client)
    assert ps.drawn_share(tiny, ref) > 0.75  # 80x60: pybullet is ~half a pixel off

    textured = ps.write_scene(tmp_path / "textured", gen, scene, True, camera, poses)
    shapes = json.loads(textured.read_text())["shapes"]
    assert all(Path(s["texture"]).is_file() for s in shapes)
    assert sum(s["triangles"] for s in shapes) == sum(s["triangles"]
                                                      for s in manifest["shapes"])
    for path in (flat, textured):
        egl = ps.EglProcess(path)
        try:
            assert ps.drawn_share(egl.depth_0, ref) > 0.75
            seconds = egl(2, poses[2])
            assert 0 < seconds < 60
        finally:
            egl.close()


def test_drawn_share_counts_pixels_within_five_centimetres(tmp_path, monkeypatch):
    ps = load_script("pybullet_scenes", monkeypatch, tmp_path)
    ref = np.array([[1.0, 2.0], [3.0, 0.0]])  # the last pixel: simgen drew nothing there
    assert ps.drawn_share(ref.copy(), ref) == 1.0
    assert ps.drawn_share(np.full((2, 2), 0.05), ref) == 0.0  # everything at the near plane
    assert ps.drawn_share(np.array([[1.04, 2.06], [3.0, 9.0]]), ref) == 2 / 3
    assert ps.drawn_share(ref, np.zeros((2, 2))) == 0.0


def test_egl_process_that_cannot_start_says_why(tmp_path, monkeypatch):
    ps = load_script("pybullet_scenes", monkeypatch, tmp_path)
    manifest = tmp_path / "scene.json"
    manifest.write_text("{}")  # no poses, no shapes
    with pytest.raises(RuntimeError, match="the EGL process did not start: .*"):
        ps.EglProcess(manifest)


def test_render_bench_interleaves_and_times_one_renderer_alone(tmp_path, monkeypatch):
    """time_interleaved: every renderer once per pose in turn (after one warm-up call), a
    self-timed one counted by the seconds it returns, and the `alone` one again on each block
    of poses with nothing between."""
    module = load_script("render", monkeypatch, tmp_path / "results")
    calls = []

    def plain(i, pose):
        calls.append(("plain", i))

    class Remote:
        self_timed = True

        def __call__(self, i, pose):
            calls.append(("remote", i))
            return 0.25

    poses = [None] * 5
    timed, alone = module.time_interleaved({"plain": plain, "remote": Remote()}, poses,
                                           alone="plain", block=2)
    assert calls[:2] == [("plain", 0), ("remote", 0)]  # the warm-up
    order = [("plain", 0), ("remote", 0), ("plain", 1), ("remote", 1), ("plain", 0),
             ("plain", 1), ("plain", 2), ("remote", 2), ("plain", 3), ("remote", 3),
             ("plain", 2), ("plain", 3), ("plain", 4), ("remote", 4), ("plain", 4)]
    assert calls[2:] == order
    assert timed["remote"]["seconds"] == 1.25 and timed["remote"]["fps"] == 4.0
    assert alone["fps"] == 5 / alone["seconds"]
    assert alone["cores_busy"] == alone["cpu_seconds"] / alone["seconds"]
    assert module.time_interleaved({"plain": plain}, poses)[1] is None


@pytest.mark.parametrize(("argv", "match"), [
    (["--setting", "=icp_min_overlap:0.1", "--setting", "b"], "does not start with a name"),
    (["--setting", "a=no_such_field:1", "--setting", "b"], "'no_such_field:1' is not FIELD:VALUE"),
    (["--setting", "a=icp_voxels:0.1", "--setting", "b"], "'icp_voxels:0.1' is not FIELD:VALUE"),
    (["--setting", "a=icp_min_overlap:x", "--setting", "b"], "icp_min_overlap = 'x' is not a float"),
    (["--setting", "a=icp_min_overlap:nan", "--setting", "b"], "icp_min_overlap = 'nan' is not finite"),
    (["--setting", "a=threads:0", "--setting", "b"], "--setting a: threads: 0 is outside [1, inf]"),
    (["--setting", "a=match_per_pair:maybe", "--setting", "b"],
     "match_per_pair = 'maybe' is not true or false"),
    (["--setting", "a"], "at least two differently named settings"),
    (["--name", "../x"], "--name: '../x' is not a file stem"),
    (["--scenes", "no/such/scene"], "--scenes: no/such/scene is not a built scene"),
])
def test_localize_settings_refuses_bad_flags_in_one_line(argv, match, tmp_path, monkeypatch,
                                                        capsys):
    module = load_script("localize_settings", monkeypatch, tmp_path / "results")
    assert module.main(argv) == 2
    assert match in error_line(capsys, "bench/localize_settings.py")
    assert not (tmp_path / "results").exists()


def test_localize_settings_compares_query_by_query(tmp_path, monkeypatch, capsys):
    from simgen.io.dataset import CameraModel
    from simgen_eval.synthetic import write_box_dataset

    module = load_script("localize_settings", monkeypatch, tmp_path / "results")
    monkeypatch.setattr(module, "PROTOCOL", {"map_every": 4, "query_every": 8, "query_offset": 2})
    scene = write_box_dataset(tmp_path / "scene", frames=12,
                              camera=CameraModel.from_fov(160, 120, 70.0))
    argv = ["--scenes", str(scene), "--embedders", "oracle", "--setting", "a",
            "--setting", "b=match_per_pair:false,feature_threads:1",
            "--setting", "c=icp_min_overlap:1.01", "--quiet"]
    assert module.main(argv) == 0
    doc = __import__("json").loads((tmp_path / "results" / "localize_settings.json").read_text())
    rows = {(r["protocol"], r["setting"]): r for r in doc["rows"]}
    assert doc["settings"]["b"] == {"match_per_pair": False, "feature_threads": 1}
    assert {p for p, _ in rows} == {"same", "cross"}
    for proto in ("same", "cross"):
        a, b, c = (rows[(proto, s)] for s in "abc")
        assert a["queries"] == b["queries"] == c["queries"] == 2
        assert a["same_pose"] == b["same_pose"] == 2  # the same matches: the same poses
        assert c["icp_median_s"] < a["icp_median_s"]  # an overlap no pose reaches: no ICP
        assert c["same_pose"] == 0  # so the RANSAC poses stay unrefined
    order = [r["setting"] for r in doc["records"] if r["protocol"] == "same"]
    assert order == ["a", "b", "c", "c", "b", "a"]  # the order alternates query by query
    assert "| oracle | same | a | 2 |" in capsys.readouterr().out
    assert (tmp_path / "results" / "localize_settings.md").read_text().startswith("Run: `python")


def test_interrupt_render_every_try_under_simgens_handler_is_a_keyboard_interrupt(tmp_path):
    """Ctrl-Cs at random moments of renders: under simgen.cli.sigint's handler each one ends as
    a KeyboardInterrupt, none turned into ctypes' ArgumentError nor swallowed by trimesh."""
    import json

    proc = subprocess.run([sys.executable, "-m", "bench.interrupt_render", "--tries", "8",
                           "--out", str(tmp_path)], capture_output=True, text=True, timeout=600,
                          cwd=ROOT, env={**os.environ, "PYOPENGL_PLATFORM": "egl"})
    assert proc.returncode == 0, proc.stderr
    runs = {r["handler"]: r for r in json.loads((tmp_path / "interrupt_render.json").read_text())
            ["runs"]}
    assert runs["simgen"]["outcomes"] == {"KeyboardInterrupt": 8}
    assert runs["simgen"]["trimesh_log_records"] == 0
    assert sum(runs["python"]["outcomes"].values()) == 8
