"""[scaling]: the data-scaling curve in a suite. DATOR trained again on the first N training
scenes, at equal steps and at equal epochs, and evaluated on every held-out set."""

from __future__ import annotations

import json
import tomllib
from collections import Counter

import pytest
from suite_runs import bench_args

from simgen.errors import UserError
from simgen_eval.regression.suite import parse_suite

SUITE = """
[scenes]
preset = "reid"
rooms = 1
seeds = [0, 1]
sequences = 2
frames = 40
size = "160x120"
[reid]
frame_step = 4
test_fraction = 0.0
evaluate = []
[dator]
config = "tiny"
max_steps = 8
[scaling]
scenes = [1]
[localize]
embedders = ["oracle"]
protocols = ["same"]
map_every = 10
query_every = 10
query_offset = 5
max_queries = 2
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


def test_each_point_is_a_figure_of_every_heldout_set():
    suite = parse_suite(tomllib.loads(SUITE), "t")
    assert suite.scaling.embedders() == ("dator-n1-steps", "dator-n1-epochs")
    assert {f for f in suite.expected_figures() if f.startswith("heldout.")} == {
        f"heldout.unseen.reid.{e}.mAP" for e in ("dator", "appearance-oracle", "dator-n1-steps",
                                                 "dator-n1-epochs")}
    without = parse_suite(tomllib.loads(SUITE.replace("[scaling]\nscenes = [1]\n", "")), "t")
    assert without.scaling is None and without.digest() != suite.digest()


@pytest.mark.parametrize("old, new, message", [
    ("max_steps = 8\n", "epochs = 2\n", r"\[scaling\]: .*give \[dator\] max_steps"),
    ("scenes = [1]", "scenes = [2]", r"scaling.scenes: 2 is not below the suite's 2 training"),
    ("scenes = [1]", "scenes = [1, 1]", r"scaling.scenes: \[1, 1\] has duplicates"),
    ("scenes = [1]", "scenes = [0]", r"scaling.scenes"),
    ("scenes = [1]", 'scenes = [1]\nschedules = ["hours"]', r"unknown schedule 'hours'"),
    ('[[heldout]]\nname = "unseen"\nseeds = [5]\nevaluate = ["dator", "appearance-oracle"]\n',
     "", r"\[scaling\]: its points are evaluated on held-out scenes"),
])
def test_bad_scaling_sections_are_one_line_errors(old, new, message):
    assert old in SUITE
    with pytest.raises(UserError, match=message) as info:
        parse_suite(tomllib.loads(SUITE.replace(old, new, 1)), "t")
    assert "\n" not in str(info.value)


def nominal_epoch(crops_csv, views_per_id: int, ids_per_batch: int) -> int:
    """PK batches per epoch of a training split, from its crops: per identity its crops cut into
    runs of K (at least one), P identities' runs a batch."""
    import csv

    with open(crops_csv, newline="") as f:
        counts = Counter(int(r["pid"]) for r in csv.DictReader(f)
                         if r["split"] == "bounding_box_train")
    return max(1, sum(max(1, c // views_per_id) for c in counts.values()) // ids_per_batch)


def test_a_suite_trains_each_point_and_reports_the_curve(tmp_path):
    from simgen_dator.config import get_config
    from simgen_eval.regression import run_bench

    args = bench_args(tmp_path, SUITE, "scaling")
    out, baseline = args.out, args.baseline
    assert run_bench(args) == 0
    figures = json.loads(baseline.read_text())["figures"]
    for name in ("dator", "dator-n1-steps", "dator-n1-epochs"):
        assert figures[f"heldout.unseen.reid.{name}.mAP"] is not None
    cache = {p.name.rsplit("-", 1)[0]: p for p in (out / "cache").iterdir()}
    # the point's ReID set holds the first scene's crops only; the suite's both scenes'
    scenes_of = {}
    for stage in ("reid", "scaling-n1-reid"):
        with open(cache[stage] / "crops.csv") as f:
            scenes_of[stage] = {line.split(",")[3] for line in list(f)[1:]}
    assert scenes_of == {"reid": {"0", "1"}, "scaling-n1-reid": {"0"}}
    # equal steps: the suite's 8; equal epochs: 8 scaled by the two splits' batches per epoch
    # and the LR schedule: at equal steps as many steps long as the suite's, at equal epochs
    # as many epochs (tiny's 60)
    train = get_config("tiny").train
    s, full = [nominal_epoch(cache[stage] / "crops.csv", train.views_per_id, train.ids_per_batch)
               for stage in ("scaling-n1-reid", "reid")]
    want = {"dator-n1-steps": 8, "dator-n1-epochs": max(1, round(8 * s / full))}
    epochs = {"dator-n1-steps": round(60 * full / s), "dator-n1-epochs": 60}
    assert want["dator-n1-epochs"] < 8 and epochs["dator-n1-steps"] > 60
    for stage, steps in want.items():
        summary = json.loads((cache[stage] / "train_summary.json").read_text())
        assert summary["global_step"] == steps, stage
        config = json.loads((cache[stage] / ".bench-stage.json").read_text())["config"]
        assert (config["dator"]["epochs"], config["dator"]["max_steps"]) == (epochs[stage], steps)
    results = json.loads((out / "results.json").read_text())
    assert results["scaling_steps"] == want
    report = (out / "report.md").read_text()
    assert "## Data scaling" in report and f"1 scene, equal epochs ({want['dator-n1-epochs']} " \
        "steps)" in report
    assert (out / "scaling.png").stat().st_size > 0
