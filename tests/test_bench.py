"""`simgen bench` (the simgen_eval.regression package): suite files, figure files, the comparison and its exit
codes, the stage cache, and a deliberately broken localizer (a wrong fx) that the comparison must
flag."""

import argparse
import json
import re
import tomllib
from pathlib import Path

import pytest

from simgen.errors import UserError
from simgen_eval import regression
from simgen_eval.regression import (
    HIGHER,
    IMPROVEMENT,
    LOWER,
    MISSING,
    NEW,
    OK,
    REGRESSION,
    Fault,
    LocalizeOptions,
    StageCache,
    Tolerances,
    compare,
    judge,
    load_suite,
    parse_suite,
)

SUITE_TOML = """
description = "test suite"
[scenes]
preset = "default"
rooms = 1
seeds = [0]
sequences = 2
frames = 40
size = "160x120"
[localize]
embedders = ["oracle", "colorhist"]
protocols = ["same", "cross"]
map_every = 10
query_every = 10
query_offset = 5
[tolerance]
success_rate = 10.0
median_te = 0.05
median_re = 0.03
mAP = 3.0
[tolerance.figures]
"localize.cross.colorhist.median_te" = 1.0
"""

FIGURES = {
    "localize.same.oracle.success_rate": 100.0,
    "localize.same.oracle.median_te": 0.01,
    "localize.same.oracle.median_re": 0.005,
    "localize.cross.colorhist.success_rate": 50.0,
    "localize.cross.colorhist.median_te": 2.0,
    "localize.cross.colorhist.median_re": None,  # no query got a pose
}


@pytest.fixture()
def suite_file(tmp_path):
    path = tmp_path / "suites" / "t.toml"
    path.parent.mkdir()
    path.write_text(SUITE_TOML)
    return path


def _write(path: Path, figures: dict, suite: str = "t") -> Path:
    path.write_text(json.dumps({"suite": suite, "figures": figures}))
    return path


def _args(*argv) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    regression.add_bench_arguments(parser)
    return parser.parse_args([str(a) for a in argv])


def _bench_on_files(suite_file, tmp_path, baseline: dict, current: dict, *extra):
    base = _write(tmp_path / "base.json", baseline)
    cur = _write(tmp_path / "cur.json", current)
    return regression.run_bench(_args("--suite", suite_file, "--baseline", base, "--results", cur,
                                 *extra))


def _one_line(exc: pytest.ExceptionInfo) -> str:
    message = str(exc.value)
    assert "\n" not in message
    return message


# ---------------------------------------------------------------------------- the comparison


def test_judge_directions_and_tolerance_edges():
    assert judge(50.0, 45.0, 5.0, HIGHER) == OK  # exactly the tolerance
    assert judge(50.0, 44.9, 5.0, HIGHER) == REGRESSION
    assert judge(50.0, 55.1, 5.0, HIGHER) == IMPROVEMENT
    assert judge(0.10, 0.16, 0.05, LOWER) == REGRESSION
    assert judge(0.10, 0.04, 0.05, LOWER) == IMPROVEMENT
    assert judge(0.10, 0.15, 0.05, LOWER) == OK
    # None = no value = the worst value there is
    assert judge(None, None, 0.05, LOWER) == OK
    assert judge(0.1, None, 0.05, LOWER) == REGRESSION
    assert judge(None, 0.1, 0.05, LOWER) == IMPROVEMENT
    assert judge(40.0, None, 5.0, HIGHER) == REGRESSION


def test_compare_statuses_and_per_figure_tolerance():
    tol = Tolerances(by_metric=(("success_rate", 10.0), ("median_te", 0.05),
                                ("median_re", 0.03), ("mAP", 3.0)),
                     by_figure=(("localize.cross.colorhist.median_te", 1.0),))
    current = dict(FIGURES)
    current["localize.same.oracle.success_rate"] = 80.0  # -20: regression
    current["localize.same.oracle.median_te"] = 0.001  # within 0.05
    current["localize.cross.colorhist.median_te"] = 2.9  # within its own tolerance of 1.0
    current["localize.cross.colorhist.success_rate"] = 70.0  # +20: improvement
    del current["localize.same.oracle.median_re"]
    current["reid.dator.mAP"] = 20.0
    rows = {r.figure: r for r in compare(FIGURES, current, tol)}
    assert rows["localize.same.oracle.success_rate"].status == REGRESSION
    assert rows["localize.same.oracle.success_rate"].delta == pytest.approx(-20.0)
    assert rows["localize.same.oracle.median_te"].status == OK
    assert rows["localize.cross.colorhist.median_te"].status == OK
    assert rows["localize.cross.colorhist.median_te"].tolerance == 1.0
    assert rows["localize.cross.colorhist.success_rate"].status == IMPROVEMENT
    assert rows["localize.same.oracle.median_re"].status == MISSING
    assert rows["reid.dator.mAP"].status == NEW
    assert rows["localize.cross.colorhist.median_re"].status == OK  # None and None
    assert [r.figure for r in compare(FIGURES, current, tol)] == sorted(rows)


def test_within_tolerance_passes(suite_file, tmp_path, capsys):
    current = {k: (v + 0.01 if v is not None else None) for k, v in FIGURES.items()}
    assert _bench_on_files(suite_file, tmp_path, FIGURES, current) == 0
    out = capsys.readouterr().out
    assert f"OK: {len(FIGURES)} of {len(FIGURES)} figures within tolerance" in out


def test_regression_exits_1_with_a_table_of_what_moved(suite_file, tmp_path, capsys):
    current = {**FIGURES, "localize.same.oracle.success_rate": 70.0,
               "localize.same.oracle.median_te": 0.31}
    assert _bench_on_files(suite_file, tmp_path, FIGURES, current) == 1
    out = capsys.readouterr().out
    header = next(line for line in out.splitlines() if line.startswith("figure"))
    assert header.split() == ["figure", "baseline", "current", "delta", "tolerance", "better",
                              "status"]
    line = next(line for line in out.splitlines()
                if line.startswith("localize.same.oracle.success_rate "))
    assert line.split() == ["localize.same.oracle.success_rate", "100.0", "70.0", "-30.0", "10.0",
                            "higher", "REGRESSION"]
    line = next(line for line in out.splitlines()
                if line.startswith("localize.same.oracle.median_te "))
    assert line.split() == ["localize.same.oracle.median_te", "0.010", "0.310", "+0.300",
                            "0.050", "lower", "REGRESSION"]
    assert "FAIL: 4 of 6 figures within tolerance; 2 regressed" in out


def test_improvement_passes_and_is_reported(suite_file, tmp_path, capsys):
    current = {**FIGURES, "localize.cross.colorhist.success_rate": 75.0,
               "localize.cross.colorhist.median_re": 0.2}
    assert _bench_on_files(suite_file, tmp_path, FIGURES, current) == 0
    out = capsys.readouterr().out
    assert re.search(r"localize\.cross\.colorhist\.success_rate +50\.0 +75\.0 +\+25\.0 .*"
                     r"IMPROVEMENT", out)
    assert re.search(r"localize\.cross\.colorhist\.median_re +- +0\.200 +- .*IMPROVEMENT", out)
    assert "2 improved" in out and "--update-baseline" in out


def test_missing_figure_fails_naming_it(suite_file, tmp_path, capsys):
    current = {k: v for k, v in FIGURES.items() if k != "localize.same.oracle.median_re"}
    assert _bench_on_files(suite_file, tmp_path, FIGURES, current) == 1
    out = capsys.readouterr().out
    assert re.search(r"localize\.same\.oracle\.median_re +0\.005 +\(not produced\) .*MISSING", out)
    assert "1 missing" in out


def test_new_figure_is_reported_not_a_failure(suite_file, tmp_path, capsys):
    current = {**FIGURES, "reid.colorhist.mAP": 12.5}
    assert _bench_on_files(suite_file, tmp_path, FIGURES, current) == 0
    out = capsys.readouterr().out
    assert re.search(r"reid\.colorhist\.mAP +\(none\) +12\.5 .*NEW", out)
    assert "1 new" in out


def test_update_baseline_is_deterministic(suite_file, tmp_path, capsys):
    results = _write(tmp_path / "cur.json", {**FIGURES, "reid.dator.mAP": 24.456789123,
                                             "localize.same.oracle.median_te": -0.0})
    baseline = tmp_path / "baselines" / "t.json"
    argv = ["--suite", suite_file, "--baseline", baseline, "--results", results,
            "--update-baseline"]
    assert regression.run_bench(_args(*argv)) == 0  # no baseline yet: every figure new
    first = baseline.read_bytes()
    assert regression.run_bench(_args(*argv)) == 0
    assert baseline.read_bytes() == first
    doc = json.loads(first)
    assert list(doc) == sorted(doc) and list(doc["figures"]) == sorted(doc["figures"])
    assert doc["suite"] == "t" and doc["suite_digest"] == load_suite(str(suite_file)).digest()
    assert doc["figures"]["reid.dator.mAP"] == 24.4568
    assert str(doc["figures"]["localize.same.oracle.median_te"]) == "0.0"
    assert doc["figures"]["localize.cross.colorhist.median_re"] is None
    assert {"python", "packages"} <= set(doc["environment"])
    assert not re.search(rb"20\d\d-\d\d-\d\d|\d\d:\d\d:\d\d", first)  # no dates, no times
    assert first.endswith(b"\n")
    # the written file is a valid baseline, and matches its own figures
    assert regression.run_bench(_args("--suite", suite_file, "--baseline", baseline,
                                 "--results", results)) == 0
    # a malformed baseline may be replaced by --update-baseline
    baseline.write_text("{not json")
    assert regression.run_bench(_args(*argv)) == 0
    assert baseline.read_bytes() == first


# ---------------------------------------------------------------------------- bad input


def test_unknown_suite_is_a_one_line_user_error():
    with pytest.raises(UserError, match=r"unknown suite 'nope' \(available: .*ci.*full") as exc:
        regression.run_bench(_args("--suite", "nope"))
    _one_line(exc)


@pytest.mark.parametrize("content, message", [
    ("{not json", "not JSON"),
    ("[1, 2]", "expected a JSON object"),
    ('{"suite": "t"}', 'no "figures" object'),
    ('{"suite": "t", "figures": {"localize.same.oracle.success_rate": "high"}}',
     "is not a number"),
    ('{"suite": "t", "figures": {"localize.same.oracle.speed": 1.0}}', "unknown metric 'speed'"),
    ('{"figures": {}}', 'no "suite" name'),
    ('{"suite": "ci", "figures": {}}', "is for suite 'ci', not 't'"),
])
def test_malformed_baseline_is_a_one_line_user_error(suite_file, tmp_path, content, message):
    baseline = tmp_path / "base.json"
    baseline.write_text(content)
    results = _write(tmp_path / "cur.json", FIGURES)
    with pytest.raises(UserError, match=re.escape(message)) as exc:
        regression.run_bench(_args("--suite", suite_file, "--baseline", baseline, "--results",
                              results))
    assert str(baseline) in _one_line(exc)


def test_missing_baseline_says_how_to_make_one(suite_file, tmp_path):
    with pytest.raises(UserError, match="does not exist.*--update-baseline"):
        regression.run_bench(_args("--suite", suite_file, "--baseline", tmp_path / "none.json",
                              "--results", _write(tmp_path / "cur.json", FIGURES)))


def test_existing_output_needs_overwrite(suite_file, tmp_path, monkeypatch):
    out = tmp_path / "out"
    out.mkdir()
    (out / "report.md").write_text("old report\n")
    baseline = _write(tmp_path / "base.json", FIGURES)

    def must_not_run(*args, **kwargs):
        raise AssertionError("the suite ran")

    monkeypatch.setattr(regression.stages, "run_suite", must_not_run)
    with pytest.raises(UserError, match="already exists.*--overwrite") as exc:
        regression.run_bench(_args("--suite", suite_file, "--baseline", baseline, "--out", out))
    _one_line(exc)
    assert (out / "report.md").read_text() == "old report\n"


def test_output_defaults_to_runs_and_is_refused_inside_a_build(suite_file, tmp_path,
                                                                  monkeypatch):
    """Default runs/bench/SUITE under the current folder; an --out in a simgen build folder
    (which `simgen build --overwrite` deletes, the stage cache with it) fails in one line
    before the suite runs."""
    from simgen.io.staging import BUILD_MARKER, BUILD_MARKER_TEXT

    ran = []

    def stop(suite, cache_root, **kwargs):
        ran.append(cache_root)
        raise UserError("stop here")

    monkeypatch.setattr(regression.stages, "run_suite", stop)
    monkeypatch.chdir(tmp_path)
    baseline = _write(tmp_path / "base.json", FIGURES)
    with pytest.raises(UserError, match="stop here"):
        regression.run_bench(_args("--suite", suite_file, "--baseline", baseline))
    assert ran == [Path("runs") / "bench" / "t" / "cache"]
    build = tmp_path / "scene"
    build.mkdir()
    (build / BUILD_MARKER).write_text(BUILD_MARKER_TEXT)
    for out in (build, build / "bench", build / "seq_00" / "bench"):
        with pytest.raises(UserError, match=f"--out: {re.escape(str(out))} is .*the simgen "
                                            "build .*simgen build --overwrite") as exc:
            regression.run_bench(_args("--suite", suite_file, "--baseline", baseline,
                                       "--out", out))
        _one_line(exc)
    assert len(ran) == 1 and sorted(p.name for p in build.iterdir()) == [BUILD_MARKER]
    parser = argparse.ArgumentParser()
    regression.add_bench_arguments(parser)
    assert "runs/bench/SUITE" in " ".join(parser.format_help().split())


def test_cli_exit_codes(suite_file, tmp_path):
    from simgen import cli

    base = _write(tmp_path / "base.json", FIGURES)
    worse = _write(tmp_path / "worse.json", {**FIGURES, "localize.same.oracle.success_rate": 0.0})
    common = ["bench", "--suite", str(suite_file), "--baseline", str(base)]
    assert cli.main([*common, "--results", str(base)]) == 0
    assert cli.main([*common, "--results", str(worse)]) == 1
    assert cli.main(["bench", "--suite", "nope"]) == 2


@pytest.mark.parametrize("edit, message", [
    (("rooms = 1", "rooms = 0"), r"scenes\.rooms: 0 is outside \[1, 32\]"),
    (('size = "160x120"', 'size = "big"'), r"scenes\.size: --size: 'big'"),
    (("frames = 40", 'frames = "many"'), r"scenes\.frames: expected an integer, got 'many'"),
    (('preset = "default"', 'preset = "castle"'), "unknown preset 'castle'"),
    (("query_every = 10", "query_every = 0"), r"localize\.query_every: 0 is outside \[1, 1000000\]"),
    (('embedders = ["oracle", "colorhist"]', 'embedders = ["sift"]'),
     r"localize\.embedders: unknown embedder 'sift' \(known: oracle, random, colorhist"),
    (('embedders = ["oracle", "colorhist"]', 'embedders = ["dator"]'), r"needs a \[dator\]"),
    (('protocols = ["same", "cross"]', 'protocols = ["other"]'), "protocols"),
    (("sequences = 2", "sequences = 1"), "cross needs"),
    (("mAP = 3.0", "speed = 3.0"), "unknown metric 'speed'"),
    (("mAP = 3.0", ""), "missing 'mAP'"),
    (("mAP = 3.0", "mAP = -1.0"), "must be a finite number in \\[0, "),
    (('"localize.cross.colorhist.median_te"', '"reid.dator.mAP"'),
     "'reid.dator.mAP' is not a figure of this suite"),
    (("[localize]", "colour = 1\n[localize]"), "unknown key 'colour'"),
    (("map_every = 10", "map_every = 10\nwhatever = 1"), r"localize: unknown key 'whatever'"),
    (('description = "test suite"', 'fault = "fy_scale=2"'), "fault: bad item 'fy_scale=2'"),
    (("[scenes]", "[scenes\n"), "malformed suite"),
])
def test_bad_suite_files_are_one_line_user_errors(tmp_path, edit, message):
    path = tmp_path / "bad.toml"
    path.write_text(SUITE_TOML.replace(*edit))
    with pytest.raises(UserError, match=message) as exc:
        load_suite(str(path))
    _one_line(exc)


def test_fault_parsing():
    assert Fault.parse("") == Fault() and not Fault.parse("").active
    assert Fault.parse("fx_scale=1.3") == Fault(fx_scale=1.3)
    assert str(Fault(fx_scale=1.3)) == "fx_scale=1.3"
    for bad in ("fx_scale", "fx_scale=abc", "fx_scale=0", "k=1"):
        with pytest.raises(UserError, match="fault"):
            Fault.parse(bad)


# ---------------------------------------------------------------------------- shipped suites


def test_shipped_suites_load_and_ci_baseline_matches_the_ci_suite():
    for name in ("ci", "full"):
        suite = load_suite(name)
        assert not suite.fault.active
        assert {"oracle", "colorhist", "dator"} <= set(suite.localize.embedders)
        assert set(suite.localize.protocols) == {"same", "cross"}
        assert "reid.dator.mAP" in suite.expected_figures()
    ci = load_suite("ci")
    baseline = regression.read_figure_file(regression.BASELINE_DIR / "ci.json", "ci")
    assert sorted(baseline.figures) == list(ci.expected_figures())
    assert baseline.suite_digest == ci.digest(), "ci.toml changed: rerun --update-baseline"
    # sanity of the committed figures: the oracle is the upper bound of every embedder
    for protocol in ("same", "cross"):
        oracle = baseline.figures[f"localize.{protocol}.oracle.success_rate"]
        assert oracle >= 75.0
        for embedder in ci.localize.embedders:
            assert oracle >= baseline.figures[f"localize.{protocol}.{embedder}.success_rate"]


def test_suite_digest_covers_what_makes_the_figures():
    data = tomllib.loads(SUITE_TOML)
    digest = parse_suite(data, "t").digest()
    assert parse_suite({**data, "description": "other words"}, "t").digest() == digest
    looser = {**data, "tolerance": {**data["tolerance"], "success_rate": 20.0}}
    assert parse_suite(looser, "t").digest() == digest
    assert parse_suite({**data, "fault": "fx_scale=1.3"}, "t").digest() != digest
    fewer = {**data, "scenes": {**data["scenes"], "frames": 30}}
    assert parse_suite(fewer, "t").digest() != digest
    # the localizer's feature threads change no figure (the features are the same on any count)
    one = {**data, "localize": {**data["localize"], "feature_threads": 1}}
    assert parse_suite(one, "t").localize.feature_threads == 1
    assert parse_suite(one, "t").digest() == digest


# ---------------------------------------------------------------------------- the stage cache


def test_stage_cache_runs_independent_stages_in_processes(tmp_path):
    """run_parallel: the uncached stages' work in processes of their own, folders and records
    in stage order, the cached ones reused; a failure is raised and leaves no marker."""
    import functools
    import os

    from stage_makers import fail, write_pid

    from simgen_eval.regression.cache import Stage

    def stages(texts):
        return [Stage(f"train-t{i}", {"text": t}, "code", functools.partial(write_pid, t))
                for i, t in enumerate(texts)]

    cache = StageCache(tmp_path, log=lambda message: None)
    folders = cache.run_parallel(stages(["a", "b", "c"]), slots=2)
    outputs = [(f / "out.txt").read_text().split() for f in folders]
    assert [text for text, _ in outputs] == ["a", "b", "c"]
    assert all(int(pid) != os.getpid() for _, pid in outputs)
    assert [r.name for r in cache.records] == ["train-t0", "train-t1", "train-t2"]
    assert all((f / regression.STAGE_MARKER).is_file() for f in folders)
    # the second stage's config changes: only it runs again, here (one stage to run)
    again = cache.run_parallel(stages(["a", "B", "c"]), slots=2)
    assert [r.cached for r in cache.records[3:]] == [True, False, True]
    assert (again[1] / "out.txt").read_text().split() == ["B", str(os.getpid())]
    assert not folders[1].exists()  # the stale folder of that stage is gone
    failing = [*stages(["a", "x", "y"])[1:],
               Stage("train-t9", {}, "code", functools.partial(fail, "no good"))]
    with pytest.raises(ValueError, match="no good"):
        cache.run_parallel(failing, slots=2)
    assert not (tmp_path / "train-t9").exists() and not list(tmp_path.glob("train-t9-*/"
                                                                          + regression.STAGE_MARKER))


def test_stage_cache_reuses_keyed_folders_and_drops_stale_ones(tmp_path):
    calls = []

    def make(folder: Path) -> None:
        calls.append(folder.name)
        folder.mkdir()
        (folder / "data.txt").write_text("x")

    cache = StageCache(tmp_path, log=lambda message: None)
    first = cache.run("scene-s0", {"frames": 40}, "code1", make)
    assert cache.run("scene-s0", {"frames": 40}, "code1", make) == first
    assert len(calls) == 1 and [r.cached for r in cache.records] == [False, True]
    second = cache.run("scene-s0", {"frames": 40}, "code2", make)  # the code changed
    third = cache.run("scene-s0", {"frames": 41}, "code2", make)  # the config changed
    assert len({first, second, third}) == 3 and len(calls) == 3
    assert sorted(p.name for p in tmp_path.iterdir()) == [third.name]
    # a folder without its marker (an interrupted stage) is redone
    (third / regression.STAGE_MARKER).unlink()
    cache.run("scene-s0", {"frames": 41}, "code2", make)
    assert len(calls) == 4


# ---------------------------------------------------------------------------- broken localizer


@pytest.fixture(scope="module")
def box_scene(tmp_path_factory):
    from simgen.io.dataset import CameraModel
    from simgen_eval.synthetic import write_box_dataset

    return write_box_dataset(tmp_path_factory.mktemp("bench_boxes") / "scene", frames=24,
                             camera=CameraModel.from_fov(160, 120, 70.0))


def test_faulted_view_scales_fx_and_links_the_rest(box_scene, tmp_path):
    from simgen.io.dataset import open_scene

    view = regression.faulted_view(box_scene, Fault(fx_scale=1.3), tmp_path / "view")
    for seq in ("seq_00", "seq_01"):
        good = json.loads((box_scene / seq / "camera.json").read_text())
        bad = json.loads((view / seq / "camera.json").read_text())
        assert bad == {**good, "fx": pytest.approx(good["fx"] * 1.3)}
        frame = view / seq / "rgb" / "000000.png"  # a hard link: the same file, inside the view
        assert not frame.is_symlink() and frame.samefile(box_scene / seq / "rgb" / "000000.png")
    assert open_scene(view).sequence_names == ["seq_00", "seq_01"]
    assert open_scene(view).sequence("seq_00").camera.fx == pytest.approx(good["fx"] * 1.3)


def test_wrong_intrinsic_makes_the_comparison_fail(box_scene, tmp_path):
    """The bench's own localization stage, run healthy and with fx off by 30 %: the faulted
    figures, compared with the healthy ones as the baseline, are a regression."""
    spec = LocalizeOptions(embedders=("oracle",), protocols=("same",), map_every=4,
                           query_every=8, query_offset=2, k_best=2)
    figures = {}
    for name, fault in (("healthy", Fault()), ("broken", Fault(fx_scale=1.3))):
        results = regression.localize_stage(box_scene, spec, fault, None, tmp_path / name, False)
        figures[name] = regression.localize_figures(results["queries"], spec)
    assert figures["healthy"]["localize.same.oracle.success_rate"] == 100.0
    tol = load_suite("ci").tolerance
    rows = {r.figure: r for r in compare(figures["healthy"], figures["broken"], tol)}
    assert rows["localize.same.oracle.median_te"].status == REGRESSION
    assert any(r.failing for r in rows.values())


@pytest.mark.slow
def test_suite_with_wrong_intrinsic_fails_end_to_end(tmp_path, capsys):
    """The ci suite's scene through `simgen bench` with the oracle only: record a baseline, then
    the same suite with fault fx_scale=1.3 (reusing the cached scene) exits 1, naming the
    oracle's figures. About a minute on two cores."""
    suite_toml = (SUITE_TOML.replace('preset = "default"', 'preset = "reid"')
                  .replace("rooms = 1", "rooms = 3").replace("frames = 40", "frames = 200")
                  .replace('"160x120"', '"320x240"').replace("map_every = 10", "map_every = 30")
                  .replace('["oracle", "colorhist"]', '["oracle"]')
                  .replace('"localize.cross.colorhist.median_te" = 1.0', ""))
    healthy = tmp_path / "healthy" / "tiny.toml"
    broken = tmp_path / "broken" / "tiny.toml"
    for path, extra in ((healthy, ""), (broken, 'fault = "fx_scale=1.3"\n')):
        path.parent.mkdir()
        path.write_text(extra + suite_toml)
    baseline, out = tmp_path / "tiny.json", tmp_path / "out"
    common = ["--baseline", baseline, "--out", out, "--quiet"]
    assert regression.run_bench(_args("--suite", healthy, "--update-baseline", *common)) == 0
    # The oracle localizes most of these queries; the rate itself moves with the CPU's float
    # kernels (registration's nearest features and RANSAC draws): 70 on one machine, above 80 on
    # another. What the test claims is that the fault is caught against a healthy baseline.
    healthy_rate = json.loads(baseline.read_text())["figures"]["localize.same.oracle.success_rate"]
    assert healthy_rate >= 60
    assert (out / "report.md").is_file() and (out / "cdf.png").is_file()
    capsys.readouterr()
    assert regression.run_bench(_args("--suite", broken, "--overwrite", *common)) == 1
    out_text = capsys.readouterr().out
    assert "scene-s0: cached" in out_text
    assert re.search(r"localize\.\w+\.oracle\.\w+ .*REGRESSION", out_text)
    report = (out / "report.md").read_text()
    assert "fx_scale=1.3" in report and "REGRESSION" in report


def test_environment_names_every_package_version_and_the_processor():
    import platform

    import deflate
    import open3d
    import torch

    from simgen_eval.regression.report import environment, installed_version

    env = environment()
    assert env["packages"]["open3d"] == open3d.__version__  # installed as open3d-cpu
    assert env["packages"]["torch"] == torch.__version__
    assert env["packages"]["deflate"] == deflate.__version__  # the frame PNGs' bytes
    assert all(v is not None for v in env["packages"].values()), env["packages"]
    assert installed_version(("no-such-distribution", "numpy")) == env["packages"]["numpy"]
    assert installed_version(("no-such-distribution",)) is None
    assert isinstance(env["cpu"], str)
    if platform.system() == "Linux":
        assert env["cpu"] and env["cpu"] in open("/proc/cpuinfo").read()


def test_fresh_and_stale_cleaning_delete_only_stage_folders(tmp_path):
    """`--fresh` once deleted OUT/cache whole, a user's files in it too; a stale key's cleaning
    matched any name NAME-<letters>."""
    from simgen_eval.regression.cache import StageCache, clear_cache

    cache = tmp_path / "cache"
    (cache / "scene-s0-3ca762ed9d78").mkdir(parents=True)
    (cache / "kinect_v1-scene-s0-0123456789ab").mkdir()
    (cache / "scene-s0-backup").mkdir()
    (cache / "important.txt").write_text("x")
    StageCache(cache, log=lambda _line: None).run(
        "scene-s0", {"a": 1}, "code", lambda folder: folder.mkdir())
    assert sorted(p.name for p in cache.iterdir() if not p.name.startswith("scene-s0-")) == [
        "important.txt", "kinect_v1-scene-s0-0123456789ab"]
    kept = sorted(p.name for p in cache.iterdir() if p.name.startswith("scene-s0-"))
    assert "scene-s0-backup" in kept and "scene-s0-3ca762ed9d78" not in kept and len(kept) == 2
    clear_cache(cache)
    assert sorted(p.name for p in cache.iterdir()) == ["important.txt", "scene-s0-backup"]
    (cache / "important.txt").unlink()
    (cache / "scene-s0-backup").rmdir()
    clear_cache(cache)
    assert not cache.exists()


def test_update_baseline_says_what_it_records(suite_file, tmp_path, capsys):
    results = _write(tmp_path / "cur.json", FIGURES)
    baseline = tmp_path / "baselines" / "t.json"
    argv = ["--suite", suite_file, "--baseline", baseline, "--results", results,
            "--update-baseline"]
    assert regression.run_bench(_args(*argv)) == 0
    last = capsys.readouterr().out.strip().splitlines()
    assert last[-2] == (f"baseline: {len(FIGURES)} figures recorded ({len(FIGURES)} new, "
                        "0 changed beyond tolerance, 0 within tolerance)")
    assert "OK:" not in "\n".join(last)


def test_a_suite_file_keeps_its_baseline_beside_it(suite_file):
    from simgen_eval.regression.cli import BASELINE_DIR, default_baseline

    suite = load_suite(str(suite_file))
    assert default_baseline(str(suite_file), suite) == suite_file.with_name(
        f"{suite_file.stem}.baseline.json")
    assert default_baseline("ci", load_suite("ci")) == BASELINE_DIR / "ci.json"
