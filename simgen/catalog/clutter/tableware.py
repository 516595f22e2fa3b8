"""Tableware: mugs, bottles and trays, the small things on desks, tables and counters."""

from __future__ import annotations

import math
from functools import partial

import numpy as np

from simgen.catalog.accessories import book_on, mug_handle_template, mug_on, pick
from simgen.catalog.model import RGB
from simgen.catalog.palette import BLACK, CHROME, OFF_WHITE, WALNUT, WHITE, mat
from simgen.catalog.registry import model
from simgen.catalog.shapes import (
    PLUS_Y,
    PLUS_Z,
    Assembly,
    Rest,
    Shape,
    box,
    cylinder,
    ellipsoid,
    face,
    facet,
    placed,
    rod,
    tube,
)

MUG_MATERIALS = (
    mat("white", body=(0.95, 0.95, 0.93), inside=(0.82, 0.82, 0.80)),
    mat("red", body=(0.78, 0.16, 0.15), inside=(0.88, 0.86, 0.82)),
    mat("navy", body=(0.14, 0.22, 0.45), inside=(0.86, 0.86, 0.84)),
    mat("black", body=(0.12, 0.12, 0.13), inside=(0.20, 0.20, 0.21)),
)
BOTTLE_MATERIALS = (
    mat("clear_blue", body=(0.62, 0.78, 0.90), cap=(0.15, 0.35, 0.75), label=(0.92, 0.92, 0.90)),
    mat("green", body=(0.45, 0.68, 0.50), cap=WHITE, label=(0.85, 0.20, 0.20)),
    mat("steel", body=CHROME, cap=BLACK, label=(0.20, 0.22, 0.25)),
)
TRAY_MATERIALS = (
    mat("walnut", base=WALNUT, rim=(0.34, 0.22, 0.14)),
    mat("black", base=BLACK, rim=(0.16, 0.16, 0.17)),
    mat("white", base=WHITE, rim=OFF_WHITE),
)
SPOON: RGB = (0.80, 0.81, 0.82)
SPOON_SHADES: tuple[RGB, ...] = (SPOON, (0.72, 0.60, 0.35), (0.20, 0.20, 0.22))


# --------------------------------------------------------------------------------------------
# Mugs


def _spoon_in(rim_radius: float, rim_z: float, rng: np.random.Generator) -> list[Shape]:
    """A spoon standing in the mug, leaning on the rim, its handle end above it."""
    lean = rng.uniform(0.0, 2.0 * math.pi)
    reach = rim_radius - 0.006
    top = (reach * math.cos(lean), reach * math.sin(lean), rim_z + rng.uniform(0.025, 0.04))
    bottom = (-0.3 * reach * math.cos(lean), -0.3 * reach * math.sin(lean), 0.01)
    colour = pick(rng, SPOON_SHADES)
    return [rod("accessory", bottom, top, 0.003, sections=6, rgb=colour),
            ellipsoid("accessory", (0.005, 0.005, 0.005), top, subdivisions=0, rgb=colour)]


def _mug(r0: float, r1: float, h: float) -> Assembly:
    """A mug with its handle at +x; r0 at the foot, r1 at the rim (a taper when they differ)."""
    handle_vertices, handle_faces = mug_handle_template()
    handle_centre = ((r0 + r1) / 2 + 0.008, 0.0, h / 2 + 0.005)
    shapes = [
        cylinder("body", r0, 0.0, h, radius_top=r1),
        cylinder("inside", r1 - 0.005, h, h + 0.001),
        Shape("body", placed(handle_vertices, (1.0, 1.0, 1.0), None, handle_centre), handle_faces),
    ]
    panels = {"front": facet("body", r0, r1, 0.0, h, h / 2, 0.025)}
    return Assembly(tuple(shapes), panels, {"spoon": partial(_spoon_in, r1, h)})


@model("mug/straight", placement="surface", mass=0.35, materials=MUG_MATERIALS,
       stickers=("front",), accessories=("spoon",))
def _mug_straight() -> Assembly:
    return _mug(0.041, 0.041, 0.095)


@model("mug/tapered", placement="surface", mass=0.3, materials=MUG_MATERIALS,
       stickers=("front",), accessories=("spoon",))
def _mug_tapered() -> Assembly:
    return _mug(0.033, 0.046, 0.10)


# --------------------------------------------------------------------------------------------
# Bottles


@model("bottle/water", placement="surface", mass=0.55, materials=BOTTLE_MATERIALS,
       stickers=("front",), accessories=())
def _bottle_water() -> Assembly:
    r = 0.035
    shapes = [
        cylinder("body", r, 0.0, 0.19),
        cylinder("body", r, 0.19, 0.225, radius_top=0.014),
        cylinder("body", 0.014, 0.225, 0.24, sections=12),
        cylinder("cap", 0.016, 0.24, 0.258, sections=12),
        cylinder("label", r + 0.0005, 0.06, 0.14),
    ]
    panels = {"front": facet("label", r + 0.0005, r + 0.0005, 0.06, 0.14, 0.10, 0.03)}
    return Assembly(tuple(shapes), panels)


@model("bottle/flask", placement="surface", mass=0.45, materials=BOTTLE_MATERIALS,
       stickers=("front",), accessories=())
def _bottle_flask() -> Assembly:
    r, h = 0.037, 0.20
    shapes = [
        cylinder("body", r, 0.0, h),
        cylinder("cap", 0.03, h, h + 0.035),
        box("cap", (0.03, 0.008, 0.012), (0, 0, h + 0.041)),
    ]
    panels = {"front": facet("body", r, r, 0.0, h, h / 2, 0.05)}
    return Assembly(tuple(shapes), panels)


# --------------------------------------------------------------------------------------------
# Trays


@model("tray/rectangular", placement="surface", mass=0.8, materials=TRAY_MATERIALS,
       stickers=("top", "front"), accessories=("mug", "book"))
def _tray_rectangular() -> Assembly:
    w, d, base_t, rim_h, rim_t = 0.45, 0.32, 0.008, 0.03, 0.012
    shapes = [
        box("base", (w, d, base_t), (0, 0, base_t / 2)),
        *[box("rim", (w, rim_t, rim_h), (0, sy * (d / 2 - rim_t / 2), rim_h / 2)) for sy in (-1, 1)],
        *[box("rim", (rim_t, d - 2 * rim_t, rim_h), (sx * (w / 2 - rim_t / 2), 0, rim_h / 2))
          for sx in (-1, 1)],
    ]
    panels = {
        "top": face("base", (0.05, 0.03, base_t), PLUS_Z, (0.15, 0.1)),
        "front": face("rim", (0, d / 2, rim_h / 2), PLUS_Y, (0.18, rim_h / 2 - 0.004)),
    }
    floor = Rest((0, 0, base_t), (w / 2 - rim_t - 0.02, d / 2 - rim_t - 0.02))
    return Assembly(tuple(shapes), panels,
                    {"mug": partial(mug_on, floor), "book": partial(book_on, floor)})


@model("tray/round", placement="surface", mass=0.6, materials=TRAY_MATERIALS,
       stickers=("top", "front"), accessories=("mug", "book"))
def _tray_round() -> Assembly:
    r, base_t, rim_h, sections = 0.2, 0.008, 0.025, 24
    shapes = [
        cylinder("base", r - 0.005, 0.0, base_t, sections=sections),
        tube("rim", r - 0.01, r, 0.0, rim_h, sections=sections),
    ]
    panels = {
        "top": face("base", (0.03, 0.03, base_t), PLUS_Z, (0.08, 0.08)),
        "front": facet("rim", r, r, 0.0, rim_h, rim_h / 2, rim_h / 2 - 0.004, sections=sections),
    }
    floor = Rest((0, 0, base_t), (0.12, 0.12))
    return Assembly(tuple(shapes), panels,
                    {"mug": partial(mug_on, floor), "book": partial(book_on, floor)})

