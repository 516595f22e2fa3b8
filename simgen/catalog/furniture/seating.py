"""Seating: chairs, office chairs and sofas. Seats face +y, backrests at -y."""

from __future__ import annotations

import math
from functools import partial

import numpy as np

from simgen.catalog.accessories import book_on, cushion_on
from simgen.catalog.model import Vec3
from simgen.catalog.palette import (
    BEECH,
    BLACK,
    BLACK_LEATHER,
    BLUE_FABRIC,
    BROWN_LEATHER,
    CHROME,
    DARK_GREY,
    GREEN_PAINT,
    GREY,
    GREY_FABRIC,
    MUSTARD,
    OAK,
    OFF_WHITE,
    RED,
    RUSH,
    WALNUT,
    WHITE,
    mat,
)
from simgen.catalog.registry import model
from simgen.catalog.shapes import (
    MINUS_Y,
    PLUS_X,
    PLUS_Y,
    PLUS_Z,
    Assembly,
    Ledge,
    Rest,
    Shape,
    box,
    cylinder,
    ellipsoid,
    face,
    rod,
    rot_z,
)

CHAIR_MATERIALS = (
    mat("oak_burgundy", frame=OAK, seat=(0.50, 0.12, 0.16)),
    mat("black_grey", frame=BLACK, seat=GREY_FABRIC),
    mat("white_blue", frame=WHITE, seat=BLUE_FABRIC),
)
LADDER_MATERIALS = (
    mat("walnut_rush", frame=WALNUT, seat=RUSH),
    mat("green_rush", frame=GREEN_PAINT, seat=RUSH),
    mat("beech_natural", frame=BEECH, seat=(0.86, 0.80, 0.66)),
)
STOOL_MATERIALS = (
    mat("black_oak", frame=BLACK, seat=OAK),
    mat("chrome_red", frame=CHROME, seat=RED),
    mat("white_mustard", frame=WHITE, seat=MUSTARD),
)
TASK_CHAIR_MATERIALS = (
    mat("black_mesh", base=BLACK, frame=DARK_GREY, seat=BLACK, back=(0.18, 0.18, 0.2)),
    mat("grey_fabric", base=BLACK, frame=GREY, seat=GREY_FABRIC, back=GREY_FABRIC),
    mat("blue_fabric", base=DARK_GREY, frame=DARK_GREY, seat=BLUE_FABRIC, back=BLUE_FABRIC),
)
EXECUTIVE_MATERIALS = (
    mat("black_leather", base=CHROME, frame=DARK_GREY, seat=BLACK_LEATHER, back=BLACK_LEATHER),
    mat("brown_leather", base=CHROME, frame=DARK_GREY, seat=BROWN_LEATHER, back=BROWN_LEATHER),
    mat("white_leather", base=CHROME, frame=GREY, seat=OFF_WHITE, back=OFF_WHITE),
)


SOFA_MATERIALS = (
    mat("grey_fabric", body=GREY_FABRIC, cushion=(0.50, 0.51, 0.53), leg=WALNUT),
    mat("blue_fabric", body=BLUE_FABRIC, cushion=(0.24, 0.34, 0.60), leg=OAK),
    mat("brown_leather", body=BROWN_LEATHER, cushion=(0.50, 0.31, 0.18), leg=BLACK),
)


@model("chair/four_leg", placement="seat", mass=5.0, materials=CHAIR_MATERIALS,
       stickers=("back", "front", "side"), accessories=("cushion",))
def _chair_four_leg() -> Assembly:
    w, d, h = 0.46, 0.50, 0.86
    seat_top, seat_t, leg = 0.46, 0.04, 0.035
    xl, yl = w / 2 - leg / 2, d / 2 - leg / 2
    back_w, back_z, back_h = w - 2 * leg, h - 0.16, 0.24
    shapes = [
        box("seat", (w, d, seat_t), (0, 0, seat_top - seat_t / 2)),
        *[box("frame", (leg, leg, seat_top - seat_t), (sx * xl, yl, (seat_top - seat_t) / 2))
          for sx in (-1, 1)],
        *[box("frame", (leg, leg, h), (sx * xl, -yl, h / 2)) for sx in (-1, 1)],
        *[box("frame", (0.02, d - 2 * leg, 0.025), (sx * xl, 0, 0.16)) for sx in (-1, 1)],
        box("frame", (w - 2 * leg, 0.02, 0.025), (0, yl, 0.16)),
        box("seat", (back_w, 0.025, back_h), (0, -yl, back_z)),
        box("frame", (back_w, 0.03, 0.03), (0, -yl, h - 0.015)),
    ]
    panels = {
        "back": face("seat", (0, -yl - 0.0125, back_z), MINUS_Y, (back_w / 2 - 0.01, 0.1)),
        "front": face("seat", (0, -yl + 0.0125, back_z), PLUS_Y, (back_w / 2 - 0.01, 0.1)),
        "side": face("seat", (w / 2, 0, seat_top - seat_t / 2), PLUS_X,
                     (d / 2 - leg - 0.01, seat_t / 2 - 0.004)),
        "seat": face("seat", (0, 0, seat_top), PLUS_Z, (w / 2 - leg - 0.01, d / 2 - leg - 0.01)),
    }
    seat = Rest((0, 0.01, seat_top), (w / 2 - leg - 0.02, d / 2 - leg - 0.03))
    return Assembly(tuple(shapes), panels, {"cushion": partial(cushion_on, seat)})


@model("chair/ladder_back", placement="seat", mass=5.5, materials=LADDER_MATERIALS,
       stickers=("back", "front"), accessories=("cushion",))
def _chair_ladder_back() -> Assembly:
    w, d, h = 0.44, 0.47, 0.95
    seat_top, seat_t, r_leg, r_post = 0.46, 0.035, 0.016, 0.019
    xl, yl = w / 2 - r_post, d / 2 - r_post
    slat_z = (seat_top + 0.16, seat_top + 0.29, seat_top + 0.42)
    shapes = [
        box("seat", (w - 0.01, d - 0.01, seat_t), (0, 0, seat_top - seat_t / 2)),
        *[cylinder("frame", r_leg, 0, seat_top - seat_t, (sx * xl, yl), sections=12)
          for sx in (-1, 1)],
        *[cylinder("frame", r_post, 0, h - 0.035, (sx * xl, -yl), sections=12)
          for sx in (-1, 1)],
        *[ellipsoid("frame", (0.021, 0.021, 0.021), (sx * xl, -yl, h - 0.021))
          for sx in (-1, 1)],
        *[box("frame", (2 * xl, 0.018, 0.055), (0, -yl, z)) for z in slat_z],
        rod("frame", (-xl, yl, 0.2), (xl, yl, 0.2), 0.011),
        rod("frame", (-xl, -yl, 0.2), (xl, -yl, 0.2), 0.011),
        *[rod("frame", (sx * xl, -yl, 0.14), (sx * xl, yl, 0.14), 0.011) for sx in (-1, 1)],
    ]
    top_slat = slat_z[-1]
    panels = {
        "back": face("frame", (0, -yl - 0.009, top_slat), MINUS_Y, (xl - 0.04, 0.024)),
        "front": face("frame", (0, -yl + 0.009, top_slat), PLUS_Y, (xl - 0.04, 0.024)),
        "seat": face("seat", (0, 0.01, seat_top), PLUS_Z, (xl - 0.03, yl - 0.04)),
    }
    seat = Rest((0, 0.01, seat_top), (xl - 0.03, yl - 0.04))
    return Assembly(tuple(shapes), panels, {"cushion": partial(cushion_on, seat)})


@model("chair/stool_back", placement="seat", mass=6.0, materials=STOOL_MATERIALS,
       stickers=("back", "front"), accessories=("cushion",))
def _chair_stool_back() -> Assembly:
    h, seat_top, seat_t, seat_r, cy = 0.95, 0.66, 0.045, 0.20, 0.02
    top, foot = 0.12, 0.16
    corners = [(sx, sy) for sx in (-1, 1) for sy in (-1, 1)]
    leg_top = {c: np.array((c[0] * top, cy + c[1] * top, seat_top - seat_t)) for c in corners}
    leg_foot = {c: np.array((c[0] * foot, cy + c[1] * foot, 0.0)) for c in corners}
    ring_t = 0.26 / (seat_top - seat_t)

    def on_leg(c: tuple[int, int]) -> np.ndarray:
        return leg_foot[c] + ring_t * (leg_top[c] - leg_foot[c])

    ring = [((-1, -1), (1, -1)), ((1, -1), (1, 1)), ((1, 1), (-1, 1)), ((-1, 1), (-1, -1))]
    band_y, band_z = -0.205, h - 0.045
    shapes = [
        cylinder("seat", seat_r, seat_top - seat_t, seat_top, (0, cy)),
        *[rod("frame", leg_foot[c], leg_top[c], 0.016) for c in corners],
        *[rod("frame", on_leg(a), on_leg(b), 0.01) for a, b in ring],
        *[rod("frame", (sx * 0.10, cy - 0.16, seat_top - 0.01), (sx * 0.11, band_y, band_z),
              0.012) for sx in (-1, 1)],
        box("seat", (0.30, 0.02, 0.09), (0, band_y, band_z)),
    ]
    panels = {
        "back": face("seat", (0, band_y - 0.01, band_z), MINUS_Y, (0.08, 0.035)),
        "front": face("seat", (0, band_y + 0.01, band_z), PLUS_Y, (0.08, 0.035)),
        "seat": face("seat", (0, cy, seat_top), PLUS_Z, (0.12, 0.12)),
    }
    seat = Rest((0, cy + 0.01, seat_top), (0.11, 0.11))
    return Assembly(tuple(shapes), panels, {"cushion": partial(cushion_on, seat)})


def _office_chair(*, base_radius: float, seat: Vec3, seat_top: float, back: Vec3,
                  back_bottom: float, back_y: float, arm_z: float, headrest: bool) -> Assembly:
    sw, sd, st = seat
    bw, bd, bh = back
    shapes: list[Shape] = []
    for k in range(5):
        angle = math.pi / 2 + k * 2 * math.pi / 5  # one leg points forward
        direction = np.array((math.cos(angle), math.sin(angle), 0.0))
        tangent = np.array((-direction[1], direction[0], 0.0))
        shapes.append(box("base", (base_radius, 0.045, 0.03),
                          (*(direction[:2] * base_radius / 2), 0.065), rotation=rot_z(angle)))
        wheel = direction * base_radius + (0.0, 0.0, 0.025)
        shapes.append(rod("base", wheel - 0.011 * tangent, wheel + 0.011 * tangent, 0.025,
                          sections=12, shade=0.6))
    column_top = seat_top - st - 0.04
    shapes += [
        cylinder("base", 0.05, 0.05, 0.10),
        cylinder("base", 0.028, 0.10, 0.30, shade=0.8),
        cylinder("frame", 0.02, 0.30, column_top, sections=12),
        box("frame", (0.22, 0.22, 0.04), (0, 0, column_top + 0.02)),
        box("seat", (sw, sd, st), (0, 0.02, seat_top - st / 2)),
        box("frame", (0.07, abs(back_y) - 0.05, 0.025), (0, (back_y - 0.05) / 2, column_top)),
        box("frame", (0.07, 0.025, back_bottom + 0.1 - column_top),
            (0, back_y - bd / 2 - 0.0125, (column_top + back_bottom + 0.1) / 2)),
        box("back", (bw, bd, bh), (0, back_y, back_bottom + bh / 2)),
    ]
    back_top = back_bottom + bh
    if headrest:
        shapes += [
            *[box("frame", (0.03, 0.02, 0.06), (sx * 0.08, back_y, back_top + 0.01))
              for sx in (-1, 1)],
            box("back", (0.30, 0.07, 0.12), (0, back_y, back_top + 0.09)),
        ]
    arm_x = sw / 2 + 0.03
    for sx in (-1, 1):
        shapes += [
            box("frame", (0.03, 0.04, arm_z - seat_top + st / 2),
                (sx * arm_x, -0.02, (arm_z + seat_top - st / 2) / 2)),
            box("base", (0.07, 0.26, 0.03), (sx * arm_x, 0.0, arm_z + 0.015)),
        ]
    panels = {
        "back": face("back", (0, back_y - bd / 2, back_bottom + 0.6 * bh), MINUS_Y,
                     (bw / 2 - 0.06, 0.3 * bh)),
        "side": face("seat", (sw / 2, 0.05, seat_top - st / 2), PLUS_X,
                     (sd / 2 - 0.15, st / 2 - 0.008)),
        "seat": face("seat", (0, 0.04, seat_top), PLUS_Z, (sw / 2 - 0.06, sd / 2 - 0.08)),
        "backrest": face("back", (0, back_y + bd / 2, back_bottom + 0.55 * bh), PLUS_Y,
                         (bw / 2 - 0.06, 0.3 * bh)),
    }
    rest = Rest((0, 0.04, seat_top), (sw / 2 - 0.08, sd / 2 - 0.1))
    return Assembly(tuple(shapes), panels, {"cushion": partial(cushion_on, rest)})


@model("office_chair/task", placement="seat", mass=12.0, materials=TASK_CHAIR_MATERIALS,
       stickers=("back", "side"), accessories=("cushion",))
def _office_chair_task() -> Assembly:
    return _office_chair(base_radius=0.30, seat=(0.50, 0.48, 0.07), seat_top=0.52,
                         back=(0.46, 0.05, 0.46), back_bottom=0.56, back_y=-0.25, arm_z=0.70,
                         headrest=False)


@model("office_chair/executive", placement="seat", mass=18.0, materials=EXECUTIVE_MATERIALS,
       stickers=("back", "side"), accessories=("cushion",))
def _office_chair_executive() -> Assembly:
    return _office_chair(base_radius=0.32, seat=(0.54, 0.52, 0.11), seat_top=0.54,
                         back=(0.52, 0.09, 0.50), back_bottom=0.57, back_y=-0.27, arm_z=0.72,
                         headrest=True)


def _sofa(w: float, seats: int) -> Assembly:
    d, h, arm_w = 0.88, 0.84, 0.16 if seats > 1 else 0.15
    inner = w - 2 * arm_w
    cushion_w = inner / seats
    back_front = -d / 2 + 0.18
    shapes = [
        *[cylinder("leg", 0.025, 0.0, 0.08, (sx * (w / 2 - 0.06), sy * (d / 2 - 0.1)), sections=12)
          for sx in (-1, 1) for sy in (-1, 1)],
        box("body", (inner, d - 0.06, 0.22), (0, -0.03, 0.19)),
        *[box("body", (arm_w, d - 0.06, 0.56), (sx * (w / 2 - arm_w / 2), -0.03, 0.36))
          for sx in (-1, 1)],
        box("body", (inner, 0.18, h - 0.30), (0, -d / 2 + 0.09, (h + 0.30) / 2)),
    ]
    for k in range(seats):
        x = -inner / 2 + cushion_w * (k + 0.5)
        shapes += [
            box("cushion", (cushion_w - 0.008, d / 2 - back_front, 0.13),
                (x, (back_front + d / 2) / 2, 0.365)),
            box("cushion", (cushion_w - 0.008, 0.14, 0.36), (x, back_front + 0.07, 0.61),
                shade=0.95),
        ]
    panels = {
        "front": face("body", (0, d / 2 - 0.06, 0.19), PLUS_Y, (inner / 2 - 0.05, 0.09)),
        "side": face("body", (w / 2, -0.03, 0.36), PLUS_X, (d / 2 - 0.12, 0.22)),
        "arm": face("body", (w / 2 - arm_w / 2, -0.03, 0.64), PLUS_Z,
                    (arm_w / 2 - 0.02, d / 2 - 0.12)),
        "seat": face("cushion", (-inner / 2 + cushion_w / 2, 0.12, 0.43), PLUS_Z,
                     (cushion_w / 2 - 0.06, 0.12)),
    }
    rest = Rest((0, 0.12, 0.43), (inner / 2 - 0.08, 0.12))
    seat = Ledge("seat", 0.43, (-inner / 2, back_front + 0.14, inner / 2, d / 2), h - 0.43)
    return Assembly(tuple(shapes), panels,
                    {"cushion": partial(cushion_on, rest), "book": partial(book_on, rest)},
                    (seat,))


@model("sofa/armchair", placement="wall", mass=25.0, materials=SOFA_MATERIALS,
       stickers=("front", "side"), accessories=("cushion", "book"))
def _sofa_armchair() -> Assembly:
    return _sofa(0.90, 1)


@model("sofa/two_seat", placement="wall", mass=40.0, materials=SOFA_MATERIALS,
       stickers=("front", "side"), accessories=("cushion", "book"))
def _sofa_two_seat() -> Assembly:
    return _sofa(1.60, 2)


@model("sofa/three_seat", placement="wall", mass=55.0, materials=SOFA_MATERIALS,
       stickers=("front", "side"), accessories=("cushion", "book"))
def _sofa_three_seat() -> Assembly:
    return _sofa(2.10, 3)
