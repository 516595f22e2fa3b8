"""bench.reid_context: margins read from their runs folders, paired by seed against the smallest,
held-out figures from the one held-out set each run was evaluated on."""

import json

import pytest

from bench import reid_context
from simgen.errors import UserError


def _metrics(full: float) -> dict:
    confusions = {"right": 3, "twin": 1, "same model": 0, "same class": 0, "other class": 0,
                  "queries": 4}
    return {mode: {"mAP": full - k, "rank1": 50.0, "confusions": confusions}
            for k, mode in enumerate(("full", "rgb", "depth"))}


def _run(folder, seed: int, full: float, heldout: dict | None = None) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    doc = {"variant": "baseline", "overrides": {}, "seed": seed, "steps": 400, "epochs": 25,
           "global_step": 400, "train_seconds": 120.0, "started": f"2026-12-25 0{seed}:00 UTC",
           "date": f"2026-12-25 0{seed}:02 UTC", "load_start": "1 1 1", "load_end": "2 2 2",
           "metrics": _metrics(full)}
    if heldout:
        doc["heldout"] = heldout
    (folder / f"baseline_s{seed}.json").write_text(json.dumps(doc))


def test_margins_are_paired_by_seed_against_the_smallest(tmp_path):
    for seed, (small, wide) in enumerate([(48.0, 45.5), (46.0, 47.0)]):
        _run(tmp_path / "runs_m0.1", seed, small)
        _run(tmp_path / "runs_m1", seed, wide, {"H_m1": _metrics(30.0)})
    (tmp_path / "runs_mx").mkdir()  # not a margin: ignored
    groups = reid_context.margin_runs(tmp_path)
    assert [m for m, _ in groups] == [0.1, 1.0]
    assert reid_context.paired_differences(groups, lambda d: d["metrics"]) == [
        "- margin 1 against 0.1: -2.5, +1.0 (mean -0.8)"]
    lines = reid_context.report_lines(groups, tmp_path, "")
    assert "| **margin 0.1** | mean | **47.0** | 46.0 | 45.0 | 50.0 | 25.0 | | |" in lines
    assert "| **margin 1** | mean | **30.0** | 29.0 | 28.0 | 50.0 | 25.0 | | |" in lines
    assert (f"python -m bench.reid_twins train R_m1_val --variant baseline --seed 1 --steps 400 "
            f"--runs {tmp_path}/runs_m1") in lines


def test_a_run_evaluated_on_two_heldout_sets_is_refused(tmp_path):
    _run(tmp_path / "runs_m0.5", 0, 40.0, {"A": _metrics(1.0), "B": _metrics(2.0)})
    doc = reid_context.margin_runs(tmp_path)[0][1][0]
    with pytest.raises(UserError, match="several held-out sets"):
        reid_context.heldout_metrics(doc)


def test_a_root_without_runs_is_refused(tmp_path):
    with pytest.raises(UserError, match="no runs_mM folder"):
        reid_context.margin_runs(tmp_path)
