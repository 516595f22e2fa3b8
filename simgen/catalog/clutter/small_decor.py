"""Small decor: picture frames and wall clocks (wall-mounted: back flat at -y, face to +y) and
small potted plants for desks and shelves."""

from __future__ import annotations

import math
from functools import partial

from simgen.catalog.accessories import plant_tag
from simgen.catalog.palette import BLACK, DARK_GREY, LEAVES, OAK, RED, SOIL, WALNUT, WHITE, mat
from simgen.catalog.registry import model
from simgen.catalog.shapes import (
    PLUS_X,
    PLUS_Y,
    PLUS_Z,
    ROUND_SECTIONS,
    Assembly,
    Rest,
    Shape,
    box,
    cone,
    cylinder,
    ellipsoid,
    face,
    facet,
    rod,
    rot_y,
)

FRAME_MATERIALS = (
    mat("black_seascape", back=(0.45, 0.38, 0.30), frame=BLACK, picture=(0.75, 0.85, 0.93),
        art_a=(0.15, 0.35, 0.60), art_b=(0.98, 0.92, 0.70)),
    mat("oak_meadow", back=(0.45, 0.38, 0.30), frame=OAK, picture=(0.85, 0.90, 0.95),
        art_a=(0.35, 0.60, 0.25), art_b=(0.95, 0.75, 0.20)),
    mat("white_sunset", back=(0.45, 0.38, 0.30), frame=WHITE, picture=(0.98, 0.75, 0.50),
        art_a=(0.35, 0.20, 0.35), art_b=(0.95, 0.40, 0.20)),
)
CLOCK_MATERIALS = (
    mat("black_white", frame=BLACK, face=WHITE, marks=BLACK, hands=BLACK),
    mat("walnut_cream", frame=WALNUT, face=(0.95, 0.92, 0.84), marks=WALNUT, hands=BLACK),
    mat("red_white", frame=RED, face=WHITE, marks=DARK_GREY, hands=RED),
)
POTTED_MATERIALS = (
    mat("terracotta", pot=(0.72, 0.38, 0.24), soil=SOIL, leaves=LEAVES),
    mat("white_ceramic", pot=WHITE, soil=SOIL, leaves=(0.30, 0.52, 0.22)),
    mat("blue_glaze", pot=(0.25, 0.40, 0.65), soil=SOIL, leaves=(0.18, 0.40, 0.24)),
)


# --------------------------------------------------------------------------------------------
# Picture frames


def _picture_frame(w: float, h: float, horizon: float, sun: tuple[float, float]) -> Assembly:
    """A frame around a recessed picture: a band below `horizon` (fraction of the picture's
    height) and a disc at `sun` (fractions of its width and height from its lower left)."""
    depth, border = 0.025, 0.04
    iw, ih = w - 2 * border, h - 2 * border
    art_y = 0.0055
    sun_x, sun_z = -iw / 2 + sun[0] * iw, border + sun[1] * ih
    shapes = [
        box("back", (w - 0.01, 0.004, h - 0.01), (0, -depth / 2 + 0.002, h / 2)),
        *[box("frame", (w, depth, border), (0, 0, z)) for z in (border / 2, h - border / 2)],
        *[box("frame", (border, depth, h - 2 * border), (sx * (w / 2 - border / 2), 0, h / 2))
          for sx in (-1, 1)],
        box("picture", (iw + 0.004, 0.002, ih + 0.004), (0, 0.004, h / 2)),
        box("art_a", (iw, 0.001, horizon * ih), (0, art_y, border + horizon * ih / 2)),
        rod("art_b", (sun_x, art_y - 0.0005, sun_z), (sun_x, art_y + 0.0007, sun_z), 0.12 * ih,
            sections=ROUND_SECTIONS),
    ]
    panels = {
        "front": face("frame", (0, depth / 2, border / 2), PLUS_Y, (w / 2 - 0.06, border / 2 - 0.006)),
        "top": face("frame", (0, 0, h), PLUS_Z, (w / 2 - 0.05, depth / 2 - 0.004)),
    }
    return Assembly(tuple(shapes), panels)


@model("picture_frame/landscape", placement="wall_mounted", mass=1.5, materials=FRAME_MATERIALS,
       stickers=("front", "top"), accessories=(), mount_height=1.25)
def _picture_frame_landscape() -> Assembly:
    return _picture_frame(0.60, 0.45, 0.4, (0.72, 0.68))


@model("picture_frame/portrait", placement="wall_mounted", mass=1.2, materials=FRAME_MATERIALS,
       stickers=("front", "top"), accessories=(), mount_height=1.2)
def _picture_frame_portrait() -> Assembly:
    return _picture_frame(0.40, 0.55, 0.3, (0.35, 0.7))


# --------------------------------------------------------------------------------------------
# Wall clocks


def _dial(centre_z: float, radius: float, face_y: float) -> list[Shape]:
    """Hour marks and hands (at ten past ten) in front of a clock face at y = face_y. Seen from
    +y, 3 o'clock is at -x."""

    def radial(angle: float, r: float, y: float) -> tuple[float, float, float]:
        return (-r * math.sin(angle), y, centre_z + r * math.cos(angle))

    shapes = []
    for hour in range(12):
        angle = hour * math.pi / 6
        major = hour % 3 == 0
        shapes.append(box("marks", (0.01 if major else 0.006, 0.001, 0.03 if major else 0.02),
                          radial(angle, 0.8 * radius, face_y + 0.0005), rotation=rot_y(-angle)))
    for angle, length, width, y in (((10 + 10 / 60) * math.pi / 6, 0.5 * radius, 0.008, 0.0015),
                                    (2 * math.pi / 6, 0.75 * radius, 0.005, 0.0025)):
        shapes.append(box("hands", (width, 0.001, length),
                          radial(angle, length / 2 - 0.01, face_y + y), rotation=rot_y(-angle)))
    shapes.append(rod("hands", (0, face_y, centre_z), (0, face_y + 0.004, centre_z), 0.006))
    return shapes


@model("wall_clock/round", placement="wall_mounted", mass=1.0, materials=CLOCK_MATERIALS,
       stickers=("front",), accessories=(), mount_height=1.85)
def _wall_clock_round() -> Assembly:
    r, depth = 0.15, 0.04
    face_y = depth / 2 + 0.001
    shapes = [
        rod("frame", (0, -depth / 2, r), (0, depth / 2, r), r, sections=24),
        rod("face", (0, depth / 2, r), (0, face_y, r), r - 0.015, sections=24),
        *_dial(r, r - 0.025, face_y),
    ]
    panels = {"front": face("face", (0, face_y, r - 0.075), PLUS_Y, (0.03, 0.012))}
    return Assembly(tuple(shapes), panels)


@model("wall_clock/square", placement="wall_mounted", mass=1.4, materials=CLOCK_MATERIALS,
       stickers=("front", "side"), accessories=(), mount_height=1.85)
def _wall_clock_square() -> Assembly:
    side, depth = 0.28, 0.04
    c = side / 2
    face_y = depth / 2 + 0.001
    shapes = [
        box("frame", (side, depth, side), (0, 0, c)),
        box("face", (side - 0.03, 0.001, side - 0.03), (0, depth / 2 + 0.0005, c)),
        *_dial(c, c - 0.025, face_y),
    ]
    panels = {
        "front": face("face", (0, face_y, c - 0.07), PLUS_Y, (0.03, 0.012)),
        "side": face("frame", (c, 0, c), PLUS_X, (depth / 2 - 0.006, 0.1)),
    }
    return Assembly(tuple(shapes), panels)


# --------------------------------------------------------------------------------------------
# Potted plants


@model("potted_plant/cactus", placement="surface", mass=0.7, materials=POTTED_MATERIALS,
       stickers=("pot",), accessories=("tag",))
def _potted_cactus() -> Assembly:
    r0, r1, h = 0.045, 0.055, 0.09
    stem_top = h + 0.13
    arms = ((1, 0.06, 0.11), (-1, 0.035, 0.075))  # side, height of the elbow, height of the tip
    shapes = [
        cylinder("pot", r0, 0.0, h, radius_top=r1),
        cylinder("soil", r1 - 0.004, h, h + 0.006),
        cylinder("leaves", 0.022, h, stem_top, sections=12),
        ellipsoid("leaves", (0.022, 0.022, 0.02), (0, 0, stem_top)),
    ]
    for sx, elbow, tip in arms:
        shapes += [
            rod("leaves", (sx * 0.015, 0, h + elbow), (sx * 0.045, 0, h + elbow + 0.01), 0.011),
            rod("leaves", (sx * 0.045, 0, h + elbow + 0.01), (sx * 0.045, 0, h + tip), 0.011),
            ellipsoid("leaves", (0.011, 0.011, 0.011), (sx * 0.045, 0, h + tip), subdivisions=0),
        ]
    panels = {"pot": facet("pot", r0, r1, 0.0, h, h / 2, 0.025)}
    soil = Rest((0.0, 0.035, h + 0.006), (0.01, 0.005))
    return Assembly(tuple(shapes), panels, {"tag": partial(plant_tag, soil, 0.06)})


@model("potted_plant/fern", placement="surface", mass=0.9, materials=POTTED_MATERIALS,
       stickers=("pot",), accessories=("tag",))
def _potted_fern() -> Assembly:
    r, h = 0.06, 0.10
    base = (0.0, 0.0, h + 0.004)
    fronds = [(math.sin(0.9) * math.cos(a), math.sin(0.9) * math.sin(a), math.cos(0.9))
              for a in (k * 2 * math.pi / 7 + 0.2 for k in range(7))]
    shapes = [
        cylinder("pot", r, 0.0, h),
        cylinder("pot", r + 0.005, h - 0.015, h + 0.003, shade=0.92),
        cylinder("soil", r - 0.004, h, h + 0.006),
        cone("leaves", 0.02, 0.16, base, shade=1.1),
        *[cone("leaves", 0.018, 0.15, base, direction, shade=0.85 + 0.05 * (k % 3))
          for k, direction in enumerate(fronds)],
    ]
    panels = {"pot": facet("pot", r, r, 0.0, h, 0.04, 0.025)}
    soil = Rest((0.0, 0.04, h + 0.006), (0.01, 0.005))
    return Assembly(tuple(shapes), panels, {"tag": partial(plant_tag, soil, 0.07)})
