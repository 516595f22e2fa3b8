"""Floor items: open waste baskets (their inside visible) and coat racks."""

from __future__ import annotations

import math
from functools import partial

import numpy as np

from simgen.catalog.accessories import BAG_COLOURS, bag_round, pick
from simgen.catalog.model import RGB
from simgen.catalog.palette import BLACK, BRASS, CHROME, DARK_GREY, GREY, OAK, WHITE, mat
from simgen.catalog.registry import model
from simgen.catalog.shapes import (
    PLUS_X,
    PLUS_Y,
    PLUS_Z,
    Assembly,
    Shape,
    box,
    cylinder,
    ellipsoid,
    face,
    facet,
    pillow,
    rod,
    tube,
)

BASKET_MATERIALS = (
    mat("black", body=BLACK, rim=DARK_GREY),
    mat("grey", body=GREY, rim=DARK_GREY),
    mat("white", body=WHITE, rim=GREY),
)
RACK_MATERIALS = (
    mat("black_metal", base=BLACK, pole=BLACK, hooks=CHROME),
    mat("oak", base=OAK, pole=OAK, hooks=BRASS),
    mat("white", base=WHITE, pole=WHITE, hooks=CHROME),
)
PAPER_BALL: RGB = (0.93, 0.93, 0.90)
HAT_COLOURS: tuple[RGB, ...] = ((0.20, 0.16, 0.12), (0.55, 0.45, 0.30), (0.12, 0.12, 0.14),
                                (0.60, 0.15, 0.15))


# --------------------------------------------------------------------------------------------
# Waste baskets


def _paper_ball(floor_z: float, reach: float, rng: np.random.Generator) -> list[Shape]:
    """A crumpled sheet lying on the basket's floor."""
    radius = rng.uniform(0.025, 0.035)
    angle, distance = rng.uniform(0.0, 2.0 * math.pi), rng.uniform(0.0, reach - radius)
    centre = (distance * math.cos(angle), distance * math.sin(angle), floor_z + 0.9 * radius)
    return [ellipsoid("accessory", (radius, radius, 0.9 * radius), centre, subdivisions=0,
                      rgb=PAPER_BALL)]


def _liner_square(side: float, z0: float, z1: float, rng: np.random.Generator) -> list[Shape]:
    """A bin liner folded over a square rim: four thin walls just outside it."""
    colour = pick(rng, BAG_COLOURS)
    t, zc, h = 0.002, (z0 + z1) / 2, z1 - z0
    return [*[box("accessory", (side + 2 * t, t, h), (0, sy * (side / 2 + t / 2), zc), rgb=colour)
              for sy in (-1, 1)],
            *[box("accessory", (t, side, h), (sx * (side / 2 + t / 2), 0, zc), rgb=colour)
              for sx in (-1, 1)]]


@model("waste_basket/round", placement="free", mass=0.6, materials=BASKET_MATERIALS,
       stickers=("front",), accessories=("bag", "paper"))
def _waste_basket_round() -> Assembly:
    r, h, wall = 0.13, 0.30, 0.004
    shapes = [
        tube("body", r - wall, r, 0.0, h),
        cylinder("body", r - wall - 0.0005, 0.0, 0.006, shade=0.8),
        tube("rim", r - wall - 0.001, r + 0.004, h - 0.012, h),
    ]
    panels = {"front": facet("body", r, r, 0.0, h, 0.13, 0.06)}
    return Assembly(tuple(shapes), panels, {
        "bag": partial(bag_round, r + 0.0045, h - 0.06, h + 0.004),
        "paper": partial(_paper_ball, 0.006, r - wall)})


@model("waste_basket/square", placement="free", mass=0.7, materials=BASKET_MATERIALS,
       stickers=("front", "side"), accessories=("bag", "paper"))
def _waste_basket_square() -> Assembly:
    s, h, t = 0.26, 0.30, 0.006
    shapes = [
        box("body", (s, s, t), (0, 0, t / 2)),
        *[box("body", (s, t, h), (0, sy * (s / 2 - t / 2), h / 2)) for sy in (-1, 1)],
        *[box("body", (t, s - 2 * t, h), (sx * (s / 2 - t / 2), 0, h / 2)) for sx in (-1, 1)],
    ]
    panels = {
        "front": face("body", (0, s / 2, 0.15), PLUS_Y, (0.09, 0.08)),
        "side": face("body", (s / 2, 0, 0.15), PLUS_X, (0.09, 0.08)),
    }
    return Assembly(tuple(shapes), panels, {
        "bag": partial(_liner_square, s, h - 0.06, h + 0.002),
        "paper": partial(_paper_ball, t, s / 2 - t)})


# --------------------------------------------------------------------------------------------
# Coat racks


def _hat_on(top_z: float, rng: np.random.Generator) -> list[Shape]:
    """A hat hung on the top of the pole."""
    colour = pick(rng, HAT_COLOURS)
    brim, crown = rng.uniform(0.13, 0.16), rng.uniform(0.09, 0.11)
    return [cylinder("accessory", brim, top_z - 0.012, top_z - 0.006, sections=24, rgb=colour),
            pillow("accessory", (0.085, 0.085, crown), (0, 0, top_z - 0.01), floor=0.0,
                   subdivisions=1, rgb=colour)]


def _hooks(z: float, count: int, reach: float, phase: float) -> list[Shape]:
    shapes = []
    for k in range(count):
        a = phase + k * 2 * math.pi / count
        tip = (reach * math.cos(a), reach * math.sin(a), z + 0.07)
        shapes += [rod("hooks", (0.0, 0.0, z), tip, 0.008),
                   ellipsoid("hooks", (0.012, 0.012, 0.012), tip, subdivisions=0)]
    return shapes


@model("coat_rack/disc_base", placement="free", mass=6.0, materials=RACK_MATERIALS,
       stickers=("base", "pole"), accessories=("hat",))
def _coat_rack_disc_base() -> Assembly:
    pole_r, h = 0.02, 1.75
    shapes = [
        cylinder("base", 0.2, 0.0, 0.025, radius_top=0.18, sections=24),
        cylinder("pole", pole_r, 0.025, h - 0.03, sections=12),
        ellipsoid("pole", (0.03, 0.03, 0.03), (0, 0, h - 0.03)),
        *_hooks(h - 0.12, 4, 0.15, math.pi / 4),
    ]
    panels = {
        "base": face("base", (0, 0.1, 0.025), PLUS_Z, (0.04, 0.03)),
        "pole": facet("pole", pole_r, pole_r, 0.025, h - 0.03, 1.0, 0.05, sections=12),
    }
    return Assembly(tuple(shapes), panels, {"hat": partial(_hat_on, h)})


@model("coat_rack/tripod", placement="free", mass=4.5, materials=RACK_MATERIALS,
       stickers=("pole",), accessories=("hat",))
def _coat_rack_tripod() -> Assembly:
    pole_r, h, joint = 0.022, 1.8, 0.35
    feet = [(0.28 * math.cos(a), 0.28 * math.sin(a), 0.0)
            for a in (math.pi / 2 + k * 2 * math.pi / 3 for k in range(3))]
    shapes = [
        *[rod("base", foot, (0.0, 0.0, joint), 0.015) for foot in feet],
        cylinder("pole", pole_r, joint - 0.05, h - 0.03, sections=12),
        ellipsoid("pole", (0.032, 0.032, 0.032), (0, 0, h - 0.03)),
        *_hooks(h - 0.12, 3, 0.16, math.pi / 2),
        *_hooks(h - 0.40, 3, 0.14, math.pi / 2 + math.pi / 3),
    ]
    panels = {"pole": facet("pole", pole_r, pole_r, joint - 0.05, h - 0.03, 1.0, 0.05, sections=12)}
    return Assembly(tuple(shapes), panels, {"hat": partial(_hat_on, h)})
