"""[dator] seeds: one checkpoint per training seed, figures their mean, tolerances from the
baseline seeds' spread (simgen_eval.regression.seeds)."""

from __future__ import annotations

import json
import math

import pytest
from suite_runs import bench_args

from simgen.errors import UserError
from simgen_eval.regression.figures import IMPROVEMENT, OK, REGRESSION, compare, read_figure_file
from simgen_eval.regression.seeds import (
    SeedTolerances,
    expand,
    mean_over_seeds,
    seed_allowance,
    split_seeded,
    training_seeds,
)
from simgen_eval.regression.suite import DatorSpec, Tolerances, parse_suite

TOLERANCES = Tolerances(by_metric=(("mAP", 3.0), ("median_re", 0.03), ("median_te", 0.05),
                                   ("success_rate", 10.0)))


def test_training_seeds_are_the_list_or_the_one_seed():
    assert training_seeds(DatorSpec(seed=4)) == (4,)
    assert training_seeds(DatorSpec(seeds=(0, 1))) == (0, 1)
    assert training_seeds(None) == ()


def test_each_trained_embedder_runs_once_per_seed():
    names = ("oracle", "dator", "colorhist", "dator-family")
    assert expand(names, (0,)) == names
    assert expand(names, (0, 1)) == ("oracle", "dator@0", "dator@1", "colorhist",
                                     "dator-family@0", "dator-family@1")


@pytest.mark.parametrize("figure, expected", [
    ("reid.dator@1.mAP", ("reid.dator.mAP", 1)),
    ("localize.cross.dator-family@12.success_rate", ("localize.cross.dator-family.success_rate", 12)),
    ("family.kinect_v1.localize.same.dator@0.median_te",
     ("family.kinect_v1.localize.same.dator.median_te", 0)),
    ("reid.dator.mAP", None),
    ("reid.colorhist@1.mAP", None),  # not a trained embedder
])
def test_seeded_figure_names(figure, expected):
    assert split_seeded(figure) == expected


def test_the_figure_is_the_mean_of_its_seeds_and_none_when_one_has_none():
    means, per_seed = mean_over_seeds({
        "reid.dator@0.mAP": 30.0, "reid.dator@1.mAP": 36.0, "reid.colorhist.mAP": 20.0,
        "localize.same.dator@0.median_te": 0.01, "localize.same.dator@1.median_te": None})
    assert means == {"reid.dator.mAP": 33.0, "reid.colorhist.mAP": 20.0,
                     "localize.same.dator.median_te": None}
    assert per_seed == {"reid.dator.mAP": {0: 30.0, 1: 36.0},
                        "localize.same.dator.median_te": {0: 0.01, 1: None}}


def test_the_allowance_is_three_sigmas_of_a_difference_of_two_means():
    # two seeds 30 and 36: s = 6 / sqrt 2, the difference of two 2-seed means has
    # s * sqrt(2 / 2) = 4.243 standard deviation, three of them 12.73
    assert seed_allowance([30.0, 36.0]) == pytest.approx(3 * 6 / math.sqrt(2))
    # four seeds 1, 2, 3, 4: s = 1.291, sqrt(2 / 4) -> 3 * 1.291 * 0.7071 = 2.739
    assert seed_allowance([1.0, 2.0, 3.0, 4.0]) == pytest.approx(3 * 1.2909944 * math.sqrt(0.5))
    assert seed_allowance([5.0]) == 0.0
    assert seed_allowance([5.0, None]) == 0.0


def test_a_move_within_the_seeds_spread_is_ok_and_beyond_it_a_regression():
    seed_figures = {"reid.dator.mAP": {0: 30.0, 1: 36.0}}  # allowance 12.73
    tolerances = SeedTolerances(TOLERANCES, seed_figures)
    assert tolerances.of("reid.dator.mAP") == pytest.approx(12.7279, abs=1e-4)
    assert tolerances.of("reid.colorhist.mAP") == 3.0  # no seeds: the suite's own
    assert SeedTolerances(TOLERANCES, {"reid.dator.mAP": {0: 33.0, 1: 33.2}}).of(
        "reid.dator.mAP") == 3.0  # seeds that agree: never below the suite's
    base = {"reid.dator.mAP": 33.0}
    status = {r.figure: r.status for r in compare(base, {"reid.dator.mAP": 22.0}, tolerances)}
    assert status == {"reid.dator.mAP": OK}
    status = {r.figure: r.status for r in compare(base, {"reid.dator.mAP": 20.0}, tolerances)}
    assert status == {"reid.dator.mAP": REGRESSION}
    status = {r.figure: r.status for r in compare(base, {"reid.dator.mAP": 46.0}, tolerances)}
    assert status == {"reid.dator.mAP": IMPROVEMENT}


SUITE = """
[scenes]
preset = "reid"
rooms = 1
[reid]
evaluate = ["dator"]
[dator]
{dator}
[localize]
embedders = ["oracle"]
protocols = ["same"]
[tolerance]
success_rate = 10.0
median_te = 0.05
median_re = 0.03
mAP = 3.0
"""


def suite_of(dator: str):
    import tomllib

    return parse_suite(tomllib.loads(SUITE.format(dator=dator)), "t")


def test_seeds_are_checked_and_an_empty_list_keeps_the_digest():
    assert suite_of("seeds = [0, 1]").dator.seeds == (0, 1)
    with pytest.raises(UserError, match=r"dator.seeds: \[1, 1\] has duplicates"):
        suite_of("seeds = [1, 1]")
    with pytest.raises(UserError, match=r"dator.seeds: \[3\] is one seed: give it as seed"):
        suite_of("seeds = [3]")
    with pytest.raises(UserError, match="dator.seeds"):
        suite_of("seeds = [-1, 2]")
    assert suite_of("").digest() == suite_of("seeds = []").digest()
    assert suite_of("").digest() != suite_of("seeds = [0, 1]").digest()


def test_a_baselines_seed_figures_are_read_and_checked(tmp_path):
    path = tmp_path / "b.json"
    doc = {"suite": "t", "figures": {"reid.dator.mAP": 33.0},
           "seed_figures": {"reid.dator.mAP": {"0": 30.0, "1": 36.0}}}
    path.write_text(json.dumps(doc))
    assert read_figure_file(path, "t").seed_figures == {"reid.dator.mAP": {0: 30.0, 1: 36.0}}
    doc["seed_figures"] = {"reid.dator.mAP": {"0": "x"}}
    path.write_text(json.dumps(doc))
    with pytest.raises(UserError, match=r"seed_figures.*'reid.dator.mAP'.*not a number"):
        read_figure_file(path, "t")
    doc["seed_figures"] = {"reid.dator.mAP": {"zero": 1.0}}
    path.write_text(json.dumps(doc))
    with pytest.raises(UserError, match="seed 'zero' is not a seed"):
        read_figure_file(path, "t")


E2E = """
[scenes]
preset = "reid"
rooms = 1
seeds = [0]
sequences = 2
frames = 40
size = "160x120"
[reid]
frame_step = 4
evaluate = ["colorhist", "dator"]
[dator]
config = "tiny"
max_steps = 2
seeds = [0, 1]
[localize]
embedders = ["oracle", "dator"]
protocols = ["same"]
map_every = 10
query_every = 10
query_offset = 5
[[heldout]]
name = "unseen"
seeds = [5]
evaluate = ["dator", "appearance-oracle"]
[tolerance]
success_rate = 10.0
median_te = 0.05
median_re = 0.03
mAP = 3.0
"""


def test_a_suite_trains_once_per_seed_and_reports_the_mean(tmp_path):
    """Two seeds and a held-out set (simgen_eval.regression.stages._run_heldout)."""

    from simgen_eval.regression import run_bench

    args = bench_args(tmp_path, E2E, "seeds")
    out, baseline = args.out, args.baseline
    assert run_bench(args) == 0
    doc = json.loads(baseline.read_text())
    figures, seed_figures = doc["figures"], doc["seed_figures"]
    assert set(figures) == set(parse_suite(__import__("tomllib").loads(E2E), "seeds")
                               .expected_figures())
    assert set(seed_figures) == {"reid.dator.mAP", "localize.same.dator.success_rate",
                                 "localize.same.dator.median_te", "localize.same.dator.median_re",
                                 "heldout.unseen.reid.dator.mAP"}
    assert figures["heldout.unseen.reid.appearance-oracle.mAP"] is not None
    values = seed_figures["reid.dator.mAP"]
    assert set(values) == {"0", "1"}
    assert figures["reid.dator.mAP"] == pytest.approx((values["0"] + values["1"]) / 2, abs=1e-4)
    # two trainings, each with its seed: two checkpoints of different weights
    folders = {p.name.rsplit("-", 1)[0]: p for p in (out / "cache").iterdir()}
    assert {"dator-t0", "dator-t1"} <= set(folders) and "dator" not in folders
    import torch

    weights = [torch.load(folders[f"dator-t{s}"] / "last.pt", weights_only=True)["model"]
               for s in (0, 1)]
    assert any(not torch.equal(weights[0][k], weights[1][k]) for k in weights[0])
    report = (out / "report.md").read_text()
    assert "## Trained figures over seeds" in report and "reid.dator.mAP" in report
    results = json.loads((out / "results.json").read_text())
    assert results["seed_figures"] == seed_figures
    assert {r["embedder"] for r in results["reid"]} == {"colorhist", "dator@0", "dator@1"}
    assert [r["embedder"] for r in results["heldout"]["unseen"]] == \
        ["dator@0", "dator@1", "appearance-oracle"]
    # the held-out scene is seed 5's, of the suite's preset and size, exported for testing only
    held = next((out / "cache").glob("heldout-unseen-reid-*"))
    assert not list((held / "bounding_box_train").glob("*_rgb.png"))
    assert list((held / "query").glob("*_rgb.png")) and (out / "heldout.png").is_file()
    scene = next((out / "cache").glob("heldout-unseen-scene-s5-*"))
    assert json.loads((scene / "scene.json").read_text())["seed"] == 5
    # the seeds' spread is the tolerance of their mean when compared against this baseline
    args.update_baseline, args.results = False, out / "results.json"
    assert run_bench(args) == 0


HELDOUT = SUITE.replace("[localize]", """[[heldout]]
name = "other"
seeds = [3]
{heldout}
[localize]""")


def heldout_suite(dator: str, heldout: str = "", reid: str = ""):
    import tomllib

    text = HELDOUT.format(dator=dator, heldout=heldout).replace(
        "[reid]\n", f"[reid]\n{reid}\n")
    return parse_suite(tomllib.loads(text), "t")


def test_heldout_figures_and_their_scenes():
    suite = heldout_suite("", 'preset = "default"\nrooms = 2')
    assert {f for f in suite.expected_figures() if f.startswith("heldout.")} == {
        f"heldout.other.reid.{e}.mAP" for e in ("colorhist", "dator", "class-oracle",
                                                "model-oracle", "appearance-oracle")}
    (spec,) = suite.heldout
    scenes = spec.scenes(suite.scenes)
    assert (scenes.preset, scenes.rooms, scenes.seeds, scenes.size) == ("default", 2, (3,),
                                                                        suite.scenes.size)
    assert suite_of("").digest() != suite.digest()


@pytest.mark.parametrize("old, new, message", [
    ("seeds = [3]", "seeds = [0]", r"heldout\[0\]\.seeds: seed 0 is a scene the suite trains on"),
    ("seeds = [3]", 'seeds = [3]\nevaluate = ["dator-family"]', r"unknown embedder 'dator-family'"),
    ('name = "other"', 'name = "Other"', r"name: 'Other' is not lower-case letters"),
    ("seeds = [3]", 'seeds = [3]\nsensor = "nope"', r"unknown sensor 'nope'"),
    ("seeds = [3]", 'seeds = [3]\n[[heldout]]\nname = "other"\nseeds = [4]',
     r"heldout\[1\]\.name: 'other' is used twice"),
    ("[reid]\n", "[reid]\ntest_fraction = 0.0\n", r"reid.evaluate: test_fraction 0 leaves no query"),
])
def test_bad_heldout_sets_are_one_line_errors(old, new, message):
    import tomllib

    text = HELDOUT.format(dator="", heldout="")
    assert old in text
    with pytest.raises(UserError, match=message) as info:
        parse_suite(tomllib.loads(text.replace(old, new, 1)), "t")
    assert "\n" not in str(info.value)


def test_the_shipped_generalize_suite_holds_out_what_it_tests():
    from simgen_eval.regression import load_suite

    suite = load_suite("generalize")
    assert suite.reid.test_fraction == 0.0 and suite.reid.evaluate == ()
    assert {h.name for h in suite.heldout} == {"same_preset", "default_preset", "kinect_v1"}
    for heldout in suite.heldout:
        assert not set(heldout.scenes(suite.scenes).seeds) & set(suite.scenes.seeds)
    assert training_seeds(suite.dator) == (0, 1)
