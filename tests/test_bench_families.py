"""Scene families in `simgen bench` suites: the suite's scenes through another sensor model, their
figures named family.<name>.<figure> beside the ideal ones."""

import json
import tomllib

import pytest
from suite_runs import bench_args

from simgen.errors import UserError
from simgen_eval.regression import run_bench
from simgen_eval.regression.cli import load_suite
from simgen_eval.regression.report import family_rows
from simgen_eval.regression.stages import suite_embedder_names
from simgen_eval.regression.suite import parse_suite

SUITE = """
[scenes]
preset = "default"
rooms = 1
seeds = [0]
sequences = 2
frames = 40
size = "160x120"
[[families]]
name = "kinect_v1"
sensor = "kinect_v1"
[localize]
embedders = ["oracle"]
protocols = ["same", "cross"]
map_every = 10
query_every = 10
query_offset = 5
[tolerance]
success_rate = 10.0
median_te = 0.05
median_re = 0.03
mAP = 3.0
"""

WITH_DATOR = SUITE.replace('embedders = ["oracle"]', 'embedders = ["oracle", "dator"]') + """
[reid]
frame_step = 4
evaluate = ["colorhist", "dator"]
[dator]
config = "tiny"
max_steps = 2
"""


def suite_of(text: str, name: str = "t"):
    return parse_suite(tomllib.loads(text), name)


def test_family_figures_sit_beside_the_suites_under_their_prefix():
    suite = suite_of(SUITE)
    figures = set(suite.expected_figures())
    ideal = {f for f in figures if not f.startswith("family.")}
    assert {f"family.kinect_v1.{f}" for f in ideal} == figures - ideal
    assert "family.kinect_v1.localize.cross.oracle.success_rate" in figures


def test_a_family_that_trains_dator_adds_dator_family_to_localization_and_reid():
    trains = WITH_DATOR.replace('sensor = "kinect_v1"', 'sensor = "kinect_v1"\ntrain_dator = true')
    plain, trained = suite_of(WITH_DATOR), suite_of(trains)
    extra = set(trained.expected_figures()) - set(plain.expected_figures())
    assert extra == {f"family.kinect_v1.localize.{p}.dator-family.{m}" for p in ("same", "cross")
                     for m in ("success_rate", "median_te", "median_re")} | \
        {"family.kinect_v1.reid.dator-family.mAP"}
    assert "family.kinect_v1.reid.colorhist.mAP" in plain.expected_figures()


def test_the_digest_covers_families_and_is_unchanged_without_them():
    no_family = SUITE.replace('[[families]]\nname = "kinect_v1"\nsensor = "kinect_v1"\n', "")
    with_family, without = suite_of(SUITE), suite_of(no_family)
    assert with_family.digest() != without.digest()
    other = suite_of(SUITE.replace('sensor = "kinect_v1"', 'sensor = "realsense_d435"'))
    assert other.digest() != with_family.digest()
    assert without.families == ()


@pytest.mark.parametrize("edit, message", [
    (('sensor = "kinect_v1"', 'sensor = "kinect"'),
     "families[0].sensor: unknown sensor 'kinect' (known: ideal, kinect_v1, realsense_d435)"),
    (('name = "kinect_v1"', 'name = "Kinect V1"'), "families[0].name: 'Kinect V1' is not lower-case"),
    (('name = "kinect_v1"', 'name = ""'), "families[0].name: '' is not lower-case"),
    (('sensor = "kinect_v1"', 'sensor = "kinect_v1"\ntrain_dator = true'),
     "families[0].train_dator: the suite uses no 'dator' embedder"),
    (('sensor = "kinect_v1"', 'sensor = "kinect_v1"\ntrain_dator = 1'),
     "families[0].train_dator: expected true or false, got 1"),
    (('sensor = "kinect_v1"', 'sensor = "kinect_v1"\nshots = 3'), "families[0]: unknown key 'shots'"),
    (('[[families]]\nname = "kinect_v1"\nsensor = "kinect_v1"\n',
      '[[families]]\nname = "k"\nsensor = "kinect_v1"\n[[families]]\nname = "k"\n'
      'sensor = "realsense_d435"\n'), "families[1].name: 'k' is used twice"),
])
def test_bad_families_are_one_line_errors(tmp_path, edit, message):
    path = tmp_path / "bad.toml"
    path.write_text(SUITE.replace(*edit))
    with pytest.raises(UserError) as exc:
        load_suite(str(path))
    text = str(exc.value)
    assert message in text and "\n" not in text, text


def test_family_rows_put_each_figure_beside_the_ideal_one():
    suite = suite_of(WITH_DATOR.replace('sensor = "kinect_v1"',
                                        'sensor = "kinect_v1"\ntrain_dator = true'))
    figures = {"reid.dator.mAP": 60.0, "family.kinect_v1.reid.dator.mAP": 45.5,
               "family.kinect_v1.reid.dator-family.mAP": 52.25,
               "localize.same.oracle.success_rate": 90.0,
               "family.kinect_v1.localize.same.oracle.success_rate": 80.0,
               "family.kinect_v1.localize.same.oracle.median_te": None}
    rows = {r[0]: r[1:] for r in family_rows(suite, figures)}
    assert rows["kinect_v1: reid.dator.mAP"] == ["60.0", "45.5", "-14.5"]
    assert rows["kinect_v1: reid.dator-family.mAP"] == ["60.0", "52.2", "-7.8"]  # vs ideal dator
    assert rows["kinect_v1: localize.same.oracle.success_rate"] == ["90.0", "80.0", "-10.0"]
    assert rows["kinect_v1: localize.same.oracle.median_te"] == ["-", "-", "-"]


def test_embedder_specs_map_back_to_the_suites_names():
    results = {"summaries": [{"embedder": "dator:/a/dator-1/last.pt"},
                             {"embedder": "dator:/a/kinect_v1-dator-2/last.pt"},
                             {"embedder": "oracle"}], "queries": []}
    names = {"dator:/a/dator-1/last.pt": "dator",
             "dator:/a/kinect_v1-dator-2/last.pt": "dator-family"}
    fixed = suite_embedder_names(results, names)
    assert [s["embedder"] for s in fixed["summaries"]] == ["dator", "dator-family", "oracle"]
    old = suite_embedder_names(results)  # a stage cached before the names were recorded
    assert [s["embedder"] for s in old["summaries"]] == ["dator", "dator", "oracle"]


def test_the_release_suite_has_the_kinect_family_with_its_own_dator():
    suite = load_suite("full")
    (family,) = suite.families
    assert (family.name, family.sensor, family.train_dator) == ("kinect_v1", "kinect_v1", True)
    figures = suite.expected_figures()
    for embedder in ("oracle", "colorhist", "dator", "dator-family"):
        assert f"family.kinect_v1.localize.cross.{embedder}.success_rate" in figures
    for embedder in ("colorhist", "dator", "dator-family"):
        assert f"family.kinect_v1.reid.{embedder}.mAP" in figures


@pytest.mark.slow
def test_a_family_runs_end_to_end_on_the_sensors_scenes(tmp_path, capsys):
    """One 1-room scene, oracle only, ideal and kinect_v1: the family's scene is the same scene
    through the sensor (depth_gt equal to the ideal depth), and its figures are reported."""
    args = bench_args(tmp_path, SUITE, "fam")
    out, baseline = args.out, args.baseline
    assert run_bench(args) == 0
    figures = json.loads(baseline.read_text())["figures"]
    assert set(figures) == set(suite_of(SUITE).expected_figures())
    assert figures["family.kinect_v1.localize.same.oracle.success_rate"] is not None
    ideal = next((out / "cache").glob("scene-s0-*"))
    noisy = next((out / "cache").glob("kinect_v1-scene-s0-*"))
    assert json.loads((noisy / "seq_00" / "camera.json").read_text())["sensor"]["name"] == "kinect_v1"
    for f in sorted((ideal / "seq_00" / "depth").glob("*.png")):
        assert (noisy / "seq_00" / "depth_gt" / f.name).read_bytes() == f.read_bytes()
    assert "Scene families" in (out / "report.md").read_text()
