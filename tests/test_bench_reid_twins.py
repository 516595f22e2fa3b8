"""bench.reid_twins: its variants' configs and the report's wording."""

from __future__ import annotations

from pathlib import Path

import pytest

from bench import reid_twins
from simgen.errors import UserError
from simgen_dator.config import get_config


def test_every_variant_is_a_valid_tiny_with_only_its_fields_changed():
    tiny = get_config("tiny")
    for name, overrides in reid_twins.VARIANTS.items():
        config = reid_twins.variant_config(name)
        assert config.name == f"tiny[{name}]"
        for key, value in overrides.items():
            section, field = key.split(".") if "." in key else ("train", key)
            got = getattr(getattr(config, section), field)
            assert (list(got) if isinstance(got, tuple) else got) == (
                list(value) if isinstance(value, tuple) else value)
        changed = {f"{s}.{k}" for s in ("train", "data", "model")
                   for k, v in vars(getattr(config, s)).items() if getattr(getattr(tiny, s), k) != v}
        assert changed == {k if "." in k else f"train.{k}" for k in overrides}
    with pytest.raises(UserError, match=r"^unknown variant 'huge' \(one of baseline, twins, "):
        reid_twins.variant_config("huge")


def _doc(variant: str, seed: int) -> dict:
    confusions = {"right": 3, "twin": 1, "same model": 0, "same class": 0, "other class": 0,
                  "queries": 4}
    metrics = {mode: {"mAP": 50.0 + seed, "rank1": 75.0, "confusions": confusions}
               for mode in reid_twins.MODES}
    return {"variant": variant, "overrides": reid_twins.VARIANTS[variant], "seed": seed,
            "steps": 400, "epochs": 9, "global_step": 400, "train_seconds": 120.0,
            "started": "2026-12-25T08:00:00Z", "date": f"2026-12-25T08:0{seed + 2}:00Z",
            "load_start": [1.0, 1.0, 1.0], "load_end": [2.0, 2.0, 2.0], "metrics": metrics}


def test_report_names_only_its_own_variants_and_data_fields():
    docs = [_doc("baseline", 0), _doc("baseline", 1), _doc("scale", 0), _doc("scale", 1)]
    text = "\n".join(reid_twins.report_lines(docs, Path("/tmp/runs"), title="Augmentations"))
    assert text.startswith("# Augmentations\n")
    assert ("Variants: baseline: tiny as it is; scale: data.scale=0.25, data.resolution=3.0."
            in text)
    assert "labels" not in text and "twin_groups" not in text
    assert "| **scale** | mean | **50.5** |" in text  # seeds 0 and 1: 50.0 and 51.0
    assert ("python -m bench.reid_twins train R_val --variant scale --seed 1 --steps 400 "
            "--runs /tmp/runs") in text


def test_a_report_command_with_spaces_reads_back_as_one_argument():
    from bench import common

    assert (common.command_line("reid_twins", ["report", "--title", "DATOR: augmentations"])
            == "python -m bench.reid_twins report --title 'DATOR: augmentations'")
