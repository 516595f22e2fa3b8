"""[scenes.randomise] in a suite: the training scenes' domain randomisation, never the held-out
scenes', with the digest and the stage keys of a suite without it unchanged."""

from __future__ import annotations

import json
import tomllib

import pytest

from simgen.config import RandomiseConfig, load_preset
from simgen.errors import UserError
from simgen_eval.regression.cli import BASELINE_DIR, load_suite
from simgen_eval.regression.stages import build_scene, scene_preset, scene_stage_config
from simgen_eval.regression.suite import parse_suite

SUITE = """
[scenes]
preset = "reid"
rooms = 1
seeds = [0]
sequences = 2
frames = 2
size = "64x48"
[reid]
frame_step = 1
test_fraction = 0.0
evaluate = []
[localize]
embedders = ["oracle"]
protocols = ["same"]
map_every = 1
query_every = 1
query_offset = 0
max_queries = 1
[[heldout]]
name = "unseen"
seeds = [5]
evaluate = ["appearance-oracle"]
[tolerance]
success_rate = 10.0
median_te = 0.05
median_re = 0.03
mAP = 3.0
"""
RANDOMISED = SUITE.replace('size = "64x48"\n',
                           'size = "64x48"\n[scenes.randomise]\npalette = 0.2\nlighting = 0.5\n')


def suite_of(text: str):
    return parse_suite(tomllib.loads(text), "t")


def test_the_training_scenes_are_randomised_and_the_heldout_ones_are_not():
    suite = suite_of(RANDOMISED)
    want = RandomiseConfig(palette=0.2, lighting=0.5)
    assert suite.scenes.randomise == want
    assert scene_preset(suite.scenes).randomise == want
    held = suite.heldout[0].scenes(suite.scenes)
    assert held.randomise is None
    assert scene_preset(held) == load_preset("reid")
    assert scene_stage_config(suite.scenes, 0)["preset_resolved"]["randomise"] == {
        "palette": 0.2, "shape": 0.0, "lighting": 0.5}


def test_without_it_the_digest_and_stage_keys_are_as_before():
    plain, randomised = suite_of(SUITE), suite_of(RANDOMISED)
    assert plain.scenes.randomise is None
    assert "randomise" not in scene_stage_config(plain.scenes, 0)
    assert randomised.digest() != plain.digest()
    assert scene_stage_config(randomised.scenes, 0) != scene_stage_config(plain.scenes, 0)
    # randomise off, but given: other scenes' stage keys (a preset field set), the same frames
    off = suite_of(SUITE.replace('size = "64x48"\n', 'size = "64x48"\n[scenes.randomise]\n'))
    assert off.scenes.randomise == RandomiseConfig()
    assert scene_preset(off.scenes) == load_preset("reid")


def test_the_shipped_suites_digests_match_their_baselines():
    for name in ("ci", "generalize", "full"):
        baseline = json.loads((BASELINE_DIR / f"{name}.json").read_text())
        assert load_suite(name).digest() == baseline["suite_digest"], name


def test_a_randomised_scene_is_built_with_the_draws(tmp_path):
    suite = suite_of(RANDOMISED)
    build_scene(suite.scenes, 0, tmp_path / "s0", progress=False, log=lambda _: None)
    recorded = json.loads((tmp_path / "s0" / "scene.json").read_text())
    assert recorded["config"]["preset"]["randomise"] == {"palette": 0.2, "shape": 0.0,
                                                         "lighting": 0.5}


@pytest.mark.parametrize("table, message", [
    ("palette = 0.9", "scenes.randomise.palette: 0.9 is outside [0.0, 0.5]"),
    ("shape = nan", "scenes.randomise.shape: nan is not a finite number"),
    ("hue = 0.1", "scenes.randomise: unknown key 'hue'"),
])
def test_bad_values_are_one_line_errors(tmp_path, table, message):
    path = tmp_path / "bad.toml"
    path.write_text(SUITE.replace('size = "64x48"\n', f'size = "64x48"\n[scenes.randomise]\n{table}\n'))
    with pytest.raises(UserError) as exc:
        load_suite(str(path))
    assert message in str(exc.value) and "\n" not in str(exc.value)
