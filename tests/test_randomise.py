"""Domain randomisation per scene (the preset's [randomise], simgen.pipeline.randomise)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from simgen import catalog
from simgen.config import PRESET_DIR, BuildOptions, RandomiseConfig, load_preset
from simgen.errors import UserError
from simgen.pipeline.generate import STAGES, generate_scene, scene_to_dict, stage_rngs
from simgen.pipeline.randomise import SceneLook, scene_look

OPTIONS = BuildOptions(rooms=2, seed=3, frames=3)


def _preset(twin_variation: float | None = None, **randomise: float):
    preset = load_preset("reid")
    if twin_variation is not None:
        preset = dataclasses.replace(preset, twin_variation=twin_variation)
    return dataclasses.replace(preset, randomise=RandomiseConfig(**randomise))


def _scene(preset) -> dict:
    return scene_to_dict(generate_scene(preset, OPTIONS), preset, OPTIONS)


def test_off_draws_nothing_and_the_other_stages_keep_their_generators():
    off = RandomiseConfig()
    assert not off.active()
    rng = np.random.default_rng(0)
    assert scene_look(off, rng) is None
    assert rng.random() == np.random.default_rng(0).random()
    # appending the stage leaves the generators of the stages before it as they were
    before = np.random.SeedSequence(7).spawn(len(STAGES) - 1)
    rngs = stage_rngs(7)
    for name, seq in zip(STAGES, before, strict=False):
        assert rngs[name].integers(2**62) == np.random.default_rng(seq).integers(2**62)


def test_a_scene_without_randomisation_equals_the_preset_as_shipped():
    shipped = load_preset("reid")
    ours = _scene(_preset())
    theirs = scene_to_dict(generate_scene(shipped, OPTIONS), shipped, OPTIONS)
    assert ours["instances"] == theirs["instances"]
    assert ours["sequences"] == theirs["sequences"]


def test_look_draws_are_bounded_and_do_not_depend_on_the_order_asked():
    look = SceneLook(RandomiseConfig(palette=0.2, shape=0.1, lighting=0.5), seed=11)
    first = look.colour_shift("chair/stack", "red"), look.scale("desk/pedestal")
    look.scale("chair/stack"), look.colour_shift("desk/pedestal", "grey")
    again = look.colour_shift("chair/stack", "red"), look.scale("desk/pedestal")
    np.testing.assert_array_equal(first[0], again[0])
    np.testing.assert_array_equal(first[1], again[1])
    shifts = np.array([look.colour_shift(f"m{i}", "x") for i in range(200)])
    scales = np.array([look.scale(f"m{i}") for i in range(200)])
    assert np.all(np.abs(shifts) <= 0.2) and shifts.std() > 0.05
    assert np.all(np.abs(np.log(scales)) <= 0.1) and np.log(scales).std() > 0.02
    # another material of one model: another colour, the same proportions
    assert not np.allclose(look.colour_shift("m0", "x"), look.colour_shift("m0", "y"))
    other = SceneLook(look.config, seed=12)
    assert not np.allclose(other.colour_shift("m0", "x"), look.colour_shift("m0", "x"))


def test_twins_share_their_scenes_look_in_the_built_scene():
    """Without twin variation every instance's variation is the scene's draw for its model and
    material alone: twins get the same one, other models other ones."""
    preset = _preset(twin_variation=0.0, palette=0.2, shape=0.1)
    gen = generate_scene(preset, OPTIONS)
    look = scene_look(preset.randomise, stage_rngs(OPTIONS.seed)["randomise"])
    by_key: dict[tuple[str, str], tuple] = {}
    for inst in gen.instances:
        if inst.model == "book/upright":  # shelf-row books keep the sizes their rows fix
            continue
        v = inst.variation
        expected = look.vary(catalog.get_model(inst.model), inst.material, catalog.Variation())
        assert tuple(v["colour_shift"]) == expected.colour_shift
        assert tuple(v["scale"]) == expected.scale
        by_key.setdefault((inst.model, inst.material), (tuple(v["colour_shift"]), tuple(v["scale"])))
    assert len(set(by_key.values())) == len(by_key) > 3


def test_the_built_mesh_has_the_scenes_proportions():
    preset = _preset(twin_variation=0.0, shape=0.15)
    gen = generate_scene(preset, OPTIONS)
    look = scene_look(preset.randomise, stage_rngs(OPTIONS.seed)["randomise"])
    inst = next(i for i in gen.instances if i.model.startswith("desk/"))
    model = catalog.get_model(inst.model)
    mesh = catalog.build_geometry(model, inst.material, catalog.Variation.from_dict(inst.variation))
    extent = mesh.bounds[1] - mesh.bounds[0]
    np.testing.assert_allclose(extent, np.asarray(model.size) * look.scale(model.name), rtol=1e-3)


def test_lighting_scales_intensity_and_ambient_of_every_sequence():
    base, lit = _preset(), _preset(lighting=0.5)
    a, b = generate_scene(base, OPTIONS), generate_scene(lit, OPTIONS)
    look = scene_look(lit.randomise, stage_rngs(OPTIONS.seed)["randomise"])
    cfg = look.lighting(base.lighting)
    gain_i, gain_a = cfg.intensity / base.lighting.intensity, cfg.ambient / base.lighting.ambient
    assert abs(math.log(gain_i)) <= 0.5 and abs(math.log(gain_a)) <= 0.5
    assert gain_i != 1.0 and gain_a != 1.0
    assert [i.to_dict() for i in a.instances] == [i.to_dict() for i in b.instances]
    for sa, sb in zip(a.sequences, b.sequences, strict=True):
        assert sb["profile"]["intensity"] == pytest.approx(sa["profile"]["intensity"] * gain_i)
        assert sb["profile"]["ambient"] == pytest.approx(sa["profile"]["ambient"] * gain_a)


@pytest.mark.parametrize(("text", "message"), [
    ("palette = 0.9", "randomise.palette"),
    ("shape = -0.1", "randomise.shape"),
    ("lighting = nan", "randomise.lighting"),
    ("hue = 0.1", "hue"),
])
def test_bad_randomise_values_name_the_field(tmp_path, text, message):
    path = tmp_path / "dr.toml"
    path.write_text((PRESET_DIR / "reid.toml").read_text() + f"\n[randomise]\n{text}\n")
    with pytest.raises(UserError, match=message):
        load_preset(str(path))
