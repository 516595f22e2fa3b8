"""bench.reid_randomise: its presets, counts and summary (the study itself runs for an hour)."""

from __future__ import annotations

import json

import pytest

from bench import reid_randomise as rr
from simgen.config import RandomiseConfig, load_preset


@pytest.mark.parametrize("variant", tuple(rr.VARIANTS))
def test_each_variants_preset_is_reid_with_its_knobs(tmp_path, variant):
    path = tmp_path / f"reid_{variant}.toml"
    path.write_text(rr.preset_text(variant))
    preset, shipped = load_preset(str(path)), load_preset("reid")
    assert preset.randomise == RandomiseConfig(**rr.VARIANTS[variant])
    assert preset.randomise.active() == (variant != "none")
    assert preset.room_programs == shipped.room_programs
    assert preset.lighting == shipped.lighting


def test_counts_of_a_validation_split_are_its_own(tmp_path):
    source = {"counts": {"splits": {"bounding_box_train": {"identities": 66, "crops": 911},
                                    "query": {"identities": 0, "crops": 0},
                                    "bounding_box_test": {"identities": 0, "crops": 0}}}}
    (tmp_path / "meta.json").write_text(json.dumps(source))
    assert rr.set_counts(tmp_path) == {"bounding_box_train": 911, "query": 0,
                                       "bounding_box_test": 0}
    split = {**source, "validation": {"counts": {"bounding_box_train": 650, "query": 64,
                                                 "bounding_box_test": 197}}}
    (tmp_path / "meta.json").write_text(json.dumps(split))
    assert rr.set_counts(tmp_path) == {"bounding_box_train": 650, "query": 64,
                                       "bounding_box_test": 197}


def _run(seed: int, val: float, held: float, other: int) -> dict:
    def modes(full: float) -> dict:
        return {"full": {"mAP": full, "confusions": {"other class": other, "queries": 40}},
                "rgb": {"mAP": full - 10}, "depth": {"mAP": full - 5}}

    return {"seed": seed, "train_seconds": 90.0 + 30 * seed, "metrics": modes(val),
            "heldout": {"H": modes(held)}}


def test_summary_is_the_mean_and_range_over_seeds():
    s = rr.summary([_run(1, 50.0, 30.0, 4), _run(0, 40.0, 33.0, 8)], "H")
    assert s["seeds"] == [0, 1]
    assert s["validation"] == {"full": 45.0, "rgb": 35.0, "depth": 40.0}
    assert s["heldout"]["full"] == 31.5 and s["heldout_spread"] == [30.0, 33.0]
    assert s["heldout_other_class_first"] == pytest.approx(15.0)  # (10% + 20%) / 2
    assert s["train_minutes"] == pytest.approx(1.75)


def test_bad_budget_is_a_one_line_error(capsys):
    with pytest.raises(SystemExit) as exit_info:
        rr.main(["--steps", "0", "--work", "unused"])
    assert exit_info.value.code == 2
    assert "--steps and --scenes must be at least 1" in capsys.readouterr().err


def test_report_has_one_row_per_variant_and_number_of_scenes():
    import argparse

    def row(variant, n, held):
        run = {**_run(0, 50.0, held, 4), "date": "2026-12-25 15:00 UTC",
               "started": "2026-12-25 14:50 UTC", "load_start": "1.0", "load_end": "2.0"}
        return {"variant": variant, "scenes": n, "runs": [run],
                "train_counts": {"bounding_box_train": 100 * n, "query": 10, "bounding_box_test": 20},
                "summary": rr.summary([run], "H")}

    results = {rr.row_name(v, n): row(v, n, held)
               for v, n, held in (("none", 2, 30.0), ("all", 2, 33.0), ("none", 6, 31.0))}
    args = argparse.Namespace(variants=["none", "all"], scenes=[2, 6], steps=400, seeds=[0],
                              argv=["--scenes", "2", "6"])
    lines = rr.report_lines(results, args, {"appearance-oracle": 29.7},
                            {"query": 10, "bounding_box_test": 20})
    text = "\n".join(lines)
    assert "seeds 0 .. N - 1 for N = 2, 6" in text
    rows = [line for line in lines if line.startswith("| none, ") or line.startswith("| all, ")]
    assert [r.split(" | ")[0] for r in rows] == ["| none, 2 scenes", "| all, 2 scenes",
                                                "| none, 6 scenes"]
    assert rows[2].split(" | ")[1] == "600 / 10 / 20" and "31.0 (31.0-31.0)" in rows[2]
