"""Per-instance variation: sampling it (`sample_variation`) and the decorations it adds to an
instance (wear patches, a sticker, an accessory), each seeded only by `Variation.pattern_seed`.

A variation is geometry with face colours: the same inputs give the same arrays, and the
identity variation gives the same mesh for every instance.

On textured models (simgen.render.textures) a variation also places the texture: `texture_shift` moves
it by a fraction of a tile (so twins show different grain, weave and tile joints) and
`texture_wear` sets the worn fraction of the surface from the wear count. Both are functions of
the variation alone; the identity variation gives no shift and no wear.
"""

from __future__ import annotations

import colorsys
import hashlib
import json
import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from simgen.catalog.model import RGB, Material, ModelSpec, Variation
from simgen.catalog.palette import clip_rgb
from simgen.catalog.shapes import Assembly, Panel, Shape, box

MAX_COLOUR_SHIFT = 0.12
MAX_SCALE_CHANGE = 0.04
MAX_WEAR_PATCHES = 5
# Offsets of surface decorations from their face: wear lies under stickers, both clear of the
# face by more than the depth buffer resolves at room distances.
WEAR_OFFSET = 0.0004
STICKER_OFFSET = 0.0011
STICKER_THICKNESS = 0.0008


# Per-kind probability at strength 1; at strength s each is s times this.
KIND_PROBABILITY = {"colour": 0.9, "scale": 0.7, "wear": 0.6, "sticker": 0.5, "accessory": 0.4}


def bright_colour(rng: np.random.Generator) -> RGB:
    rgb = colorsys.hsv_to_rgb(rng.uniform(0.0, 1.0), rng.uniform(0.7, 1.0), rng.uniform(0.85, 1.0))
    return tuple(round(c, 4) for c in rgb)  # type: ignore[return-value]


def sample_variation(rng: np.random.Generator, strength: float, model: ModelSpec) -> Variation:
    """A random instance variation. Each kind is drawn with probability strength * its
    KIND_PROBABILITY and a magnitude that grows with strength; at strength > 0 at least the colour
    shift is drawn, so no instance is an exact copy. Strength 0 gives the identity."""
    if not 0.0 <= strength <= 1.0 or math.isnan(strength):
        raise ValueError(f"variation strength must be in [0, 1], got {strength}")
    if strength == 0.0:
        return Variation()
    chosen = {kind for kind, p in KIND_PROBABILITY.items() if rng.random() < strength * p}
    if not model.sticker_sites:
        chosen.discard("sticker")
    if not model.accessories:
        chosen.discard("accessory")
    if not model.wear:
        chosen.discard("wear")
    if not chosen:
        chosen = {"colour"}
    fields: dict[str, Any] = {}
    if "colour" in chosen:
        shift = rng.uniform(-MAX_COLOUR_SHIFT, MAX_COLOUR_SHIFT, size=3) * strength
        fields["colour_shift"] = tuple(float(round(c, 4)) for c in shift)
    if "scale" in chosen:
        scale = 1.0 + rng.uniform(-MAX_SCALE_CHANGE, MAX_SCALE_CHANGE, size=3) * strength
        fields["scale"] = tuple(float(round(s, 4)) for s in scale)
    if "wear" in chosen:
        fields["wear"] = 1 + int(rng.integers(0, 1 + round((MAX_WEAR_PATCHES - 1) * strength)))
    if "sticker" in chosen:
        fields["sticker"] = model.sticker_sites[int(rng.integers(len(model.sticker_sites)))]
        fields["sticker_colour"] = bright_colour(rng)
    if "accessory" in chosen:
        fields["accessory"] = model.accessories[int(rng.integers(len(model.accessories)))]
    if chosen & {"wear", "sticker", "accessory"}:
        fields["pattern_seed"] = int(rng.integers(0, 2**31 - 1))
    return Variation(**fields)


def texture_seed(variation: Variation) -> int:
    """A seed from the whole variation (0 for the identity): equal variations give equal seeds,
    in every process (a hash of its JSON, not Python's salted hash)."""
    if variation.is_identity():
        return 0
    text = json.dumps(variation.to_dict(), sort_keys=True)
    return 1 + int.from_bytes(hashlib.sha256(text.encode()).digest()[:7], "big")


def texture_shift(variation: Variation) -> tuple[float, float]:
    """(du, dv) in [0, 1) tiles: where the instance's textures start (0, 0 for the identity)."""
    seed = texture_seed(variation)
    if seed == 0:
        return (0.0, 0.0)
    du, dv = np.random.default_rng(seed).uniform(0.0, 1.0, size=2)
    return (float(du), float(dv))


def texture_wear(variation: Variation, amount: float) -> float:
    """Fraction of the instance's textured surface drawn worn: `amount` (the preset's
    materials.wear, in [0, 1]) times the wear count over MAX_WEAR_PATCHES."""
    if not 0.0 <= amount <= 1.0:
        raise ValueError(f"wear amount must be in [0, 1], got {amount!r}")
    return amount * min(variation.wear, MAX_WEAR_PATCHES) / MAX_WEAR_PATCHES


# --------------------------------------------------------------------------------------------
# Decorations


def _worn(rgb: RGB, rng: np.random.Generator) -> RGB:
    """Wear darkens light surfaces and scuffs dark ones towards grey."""
    colour = np.asarray(rgb)
    if colour.mean() < 0.25:
        return clip_rgb(colour + rng.uniform(0.3, 0.5) * (0.6 - colour))
    return clip_rgb(colour * rng.uniform(0.55, 0.8) + np.array((0.02, 0.01, 0.0)))


def _wear_patch(panel: Panel, rng: np.random.Generator, rgb: RGB, layer: int) -> Shape:
    """An irregular flat blob (a triangle fan facing out of the panel)."""
    u, v, n = panel.axes()
    radius = min(rng.uniform(0.02, 0.06), panel.half[0], panel.half[1])
    cu = rng.uniform(-(panel.half[0] - radius), panel.half[0] - radius)
    cv = rng.uniform(-(panel.half[1] - radius), panel.half[1] - radius)
    centre = np.asarray(panel.centre) + cu * u + cv * v + n * (WEAR_OFFSET + 0.00005 * layer)
    corners = 7
    angles = (np.arange(corners) + rng.uniform(-0.3, 0.3, corners)) * (2 * math.pi / corners)
    radii = radius * rng.uniform(0.55, 1.0, corners)
    rim = (centre + np.outer(radii * np.cos(angles), u) + np.outer(radii * np.sin(angles), v))
    vertices = np.vstack([centre, rim])
    faces = np.array([(0, 1 + k, 1 + (k + 1) % corners) for k in range(corners)], dtype=np.int64)
    return Shape("wear", vertices, faces, rgb=rgb)


def _sticker(panel: Panel, rng: np.random.Generator, rgb: RGB) -> Shape:
    u, v, n = panel.axes()
    size_u = min(rng.uniform(0.03, 0.08), 1.6 * panel.half[0])
    size_v = min(rng.uniform(0.03, 0.07), 1.6 * panel.half[1])
    cu = rng.uniform(-1.0, 1.0) * max(panel.half[0] - size_u / 2, 0.0)
    cv = rng.uniform(-1.0, 1.0) * max(panel.half[1] - size_v / 2, 0.0)
    centre = np.asarray(panel.centre) + cu * u + cv * v + n * STICKER_OFFSET
    return box("sticker", (size_u, size_v, STICKER_THICKNESS), centre,
               rotation=np.stack([u, v, n], axis=1), rgb=rgb)


def _choose_panels(panels: Sequence[Panel], count: int, rng: np.random.Generator
                   ) -> list[Panel]:
    areas = np.array([p.half[0] * p.half[1] for p in panels])
    picks = rng.choice(len(panels), size=count, p=areas / areas.sum())
    return [panels[int(i)] for i in picks]


def decorations(model: ModelSpec, nominal: Assembly, material: Material, shift: np.ndarray,
                variation: Variation) -> list[Shape]:
    """Wear, sticker and accessory shapes in the nominal frame, each from its own stream so that
    adding one kind does not move the others."""
    wear_seq, sticker_seq, accessory_seq = np.random.SeedSequence(variation.pattern_seed).spawn(3)
    shapes: list[Shape] = []
    if variation.wear:
        rng = np.random.default_rng(wear_seq)
        panels = list(nominal.panels.values())
        for layer, panel in enumerate(_choose_panels(panels, variation.wear, rng)):
            base = clip_rgb(np.asarray(material.colours[panel.role]) + shift)
            shapes.append(_wear_patch(panel, rng, _worn(base, rng), layer))
    if variation.sticker is not None:
        if variation.sticker not in model.sticker_sites:
            raise ValueError(f"sticker site {variation.sticker!r} is not on model {model.name!r}; "
                             f"known: {', '.join(model.sticker_sites)}")
        shapes.append(_sticker(nominal.panels[variation.sticker],
                               np.random.default_rng(sticker_seq), variation.sticker_colour))
    if variation.accessory is not None:
        if variation.accessory not in model.accessories:
            raise ValueError(f"accessory {variation.accessory!r} does not fit model "
                             f"{model.name!r}; known: {', '.join(model.accessories)}")
        make = nominal.accessories[variation.accessory]
        shapes += make(np.random.default_rng(accessory_seq))
    return shapes


