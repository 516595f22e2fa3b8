"""Domain randomisation per scene (the preset's [randomise]): the scene's look of the catalog and
its light levels.

A `SceneLook` is drawn from the scene's "randomise" generator, once per scene. Each of its
draws comes from a generator keyed by the scene's look seed and the names it applies to (a
model, a model and a material), so a draw does not depend on the order in which furnishing asks
for it, and every instance of a model and material in the scene gets the same one: twins stay
twins. The draws enter each instance's `Variation` (its colour shift and scale), so scene.json,
the renderer and every export rebuild the randomised geometry as they rebuild any other.
"""

from __future__ import annotations

import dataclasses
import math
import zlib
from dataclasses import dataclass

import numpy as np

from simgen.catalog.model import ModelSpec, Variation
from simgen.catalog.variation import sample_variation
from simgen.config import LightingConfig, RandomiseConfig

# Rounded as sample_variation rounds, so scene.json carries the exact values the meshes use.
DECIMALS = 4


def _key(name: str) -> int:
    return zlib.crc32(name.encode("utf-8"))


@dataclass(frozen=True)
class SceneLook:
    config: RandomiseConfig
    seed: int

    def _rng(self, *names: str) -> np.random.Generator:
        return np.random.default_rng([self.seed, *(_key(n) for n in names)])

    def colour_shift(self, model: str, material: str) -> np.ndarray:
        """The scene's RGB shift of `model` in `material`: U(-palette, palette) per channel."""
        p = self.config.palette
        return self._rng("palette", model, material).uniform(-p, p, size=3) if p > 0 \
            else np.zeros(3)

    def scale(self, model: str) -> np.ndarray:
        """The scene's scale of `model` per axis (width, depth, height): exp(U(-shape, shape))."""
        s = self.config.shape
        return np.exp(self._rng("shape", model).uniform(-s, s, size=3)) if s > 0 else np.ones(3)

    def vary(self, model: ModelSpec, material: str, variation: Variation) -> Variation:
        """An instance's variation with the scene's look of its model and material on top."""
        shift = np.asarray(variation.colour_shift) + self.colour_shift(model.name, material)
        scale = np.asarray(variation.scale) * self.scale(model.name)
        return dataclasses.replace(
            variation, colour_shift=tuple(float(round(c, DECIMALS)) for c in shift),
            scale=tuple(float(round(s, DECIMALS)) for s in scale))

    def lighting(self, config: LightingConfig) -> LightingConfig:
        """The preset's lighting with the scene's intensity and ambient level."""
        amount = self.config.lighting
        if amount <= 0:
            return config
        gain = self._rng("lighting").uniform(-amount, amount, size=2)
        return dataclasses.replace(config, intensity=config.intensity * math.exp(gain[0]),
                                   ambient=config.ambient * math.exp(gain[1]))


def scene_look(config: RandomiseConfig, rng: np.random.Generator) -> SceneLook | None:
    """The scene's look, or None when [randomise] is off (nothing is drawn from `rng`)."""
    if not config.active():
        return None
    return SceneLook(config, int(rng.integers(0, 2**63 - 1)))


def instance_variation(look: SceneLook | None, rng: np.random.Generator, twin_variation: float,
                       model: ModelSpec, material: str) -> Variation:
    """A new instance's variation: its own twin variation, with the scene's look (if any) on
    top."""
    variation = sample_variation(rng, twin_variation, model)
    return variation if look is None else look.vary(model, material, variation)
