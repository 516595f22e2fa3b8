"""Decor: plants, bins and whiteboards."""

from __future__ import annotations

import math
from functools import partial

import numpy as np

from simgen.catalog.accessories import bag_round, bag_square, marker_on, plant_tag
from simgen.catalog.model import Vec3
from simgen.catalog.palette import BLACK, CHROME, DARK_GREY, GREY, LEAVES, SOIL, WHITE, mat
from simgen.catalog.registry import model
from simgen.catalog.shapes import (
    MINUS_Y,
    PLUS_X,
    PLUS_Y,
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
    rot_x,
)

PLANT_MATERIALS = (
    mat("terracotta", pot=(0.72, 0.38, 0.24), soil=SOIL, trunk=(0.40, 0.30, 0.20), leaves=LEAVES),
    mat("white_ceramic", pot=WHITE, soil=SOIL, trunk=(0.40, 0.30, 0.20),
        leaves=(0.30, 0.52, 0.22)),
    mat("concrete", pot=(0.60, 0.60, 0.58), soil=SOIL, trunk=(0.35, 0.27, 0.18),
        leaves=(0.16, 0.38, 0.22)),
)
BIN_MATERIALS = (
    mat("grey_plastic", body=GREY, rim=DARK_GREY, inside=(0.08, 0.08, 0.09), lid=DARK_GREY,
        pedal=BLACK),
    mat("black_metal", body=BLACK, rim=DARK_GREY, inside=(0.03, 0.03, 0.03), lid=BLACK,
        pedal=CHROME),
    mat("white", body=WHITE, rim=GREY, inside=(0.12, 0.12, 0.13), lid=WHITE, pedal=GREY),
)
WHITEBOARD_MATERIALS = (
    mat("aluminium", board=(0.97, 0.97, 0.97), trim=CHROME, frame=GREY),
    mat("black_frame", board=(0.96, 0.96, 0.95), trim=DARK_GREY, frame=BLACK),
)


# Leaf blobs (centre, radii, shade) in units of the crown size; fixed so the plant is one design.
_CROWN_BLOBS: tuple[tuple[Vec3, Vec3, float], ...] = (
    ((0.0, 0.0, 0.15), (0.62, 0.58, 0.55), 1.0),
    ((0.42, 0.25, -0.15), (0.5, 0.45, 0.42), 0.88),
    ((-0.42, 0.18, -0.05), (0.48, 0.46, 0.44), 1.1),
    ((-0.12, -0.45, -0.2), (0.5, 0.42, 0.4), 0.92),
    ((0.15, -0.2, 0.6), (0.4, 0.4, 0.38), 1.05),
    ((0.4, -0.32, 0.15), (0.42, 0.38, 0.4), 0.95),
    ((-0.25, 0.38, 0.45), (0.38, 0.36, 0.36), 1.15),
)


def _crown(centre: Vec3, size: float) -> list[Shape]:
    return [ellipsoid("leaves", tuple(size * r for r in radii),
                      tuple(c + size * o for c, o in zip(centre, offset, strict=True)),
                      shade=shade)
            for offset, radii, shade in _CROWN_BLOBS]


@model("plant/floor_tall", placement="free", mass=8.0, materials=PLANT_MATERIALS,
       stickers=("pot",), accessories=("tag",))
def _plant_floor_tall() -> Assembly:
    pot_r0, pot_r1, pot_h = 0.12, 0.16, 0.34
    shapes = [
        cylinder("pot", pot_r0, 0.0, pot_h, radius_top=pot_r1),
        cylinder("pot", pot_r1 + 0.008, pot_h - 0.02, pot_h + 0.01, shade=0.92),
        cylinder("soil", pot_r1 - 0.005, pot_h, pot_h + 0.012),
        rod("trunk", (0, 0, pot_h), (0.02, 0.0, 0.85), 0.018),
        *_crown((0.0, 0.0, 1.0), 0.3),
    ]
    panels = {
        "pot": facet("pot", pot_r0, pot_r1, 0.0, pot_h, pot_h / 2, 0.09),
    }
    soil = Rest((0.0, 0.10, pot_h + 0.012), (0.06, 0.02))
    return Assembly(tuple(shapes), panels, {"tag": partial(plant_tag, soil, 0.12)})


@model("plant/bush", placement="free", mass=12.0, materials=PLANT_MATERIALS,
       stickers=("front", "side"), accessories=("tag",))
def _plant_bush() -> Assembly:
    box_w, box_h = 0.40, 0.32
    shapes = [
        box("pot", (box_w, box_w, box_h), (0, 0, box_h / 2)),
        box("pot", (box_w + 0.02, box_w + 0.02, 0.03), (0, 0, box_h), shade=0.92),
        box("soil", (box_w - 0.02, box_w - 0.02, 0.012), (0, 0, box_h + 0.015)),
        *_crown((0.0, 0.0, 0.53), 0.24),
        *[cone("leaves", 0.04, 0.22, (0.12 * math.cos(a), 0.12 * math.sin(a), 0.5),
               (0.6 * math.cos(a), 0.6 * math.sin(a), 1.0), shade=0.8)
          for a in (k * 2 * math.pi / 5 + 0.3 for k in range(5))],
    ]
    panels = {
        "front": face("pot", (0, box_w / 2 + 0.0, box_h / 2 - 0.02), PLUS_Y, (0.15, 0.1)),
        "side": face("pot", (box_w / 2, 0, box_h / 2 - 0.02), PLUS_X, (0.15, 0.1)),
    }
    soil = Rest((0.0, 0.15, box_h + 0.021), (0.1, 0.02))
    return Assembly(tuple(shapes), panels, {"tag": partial(plant_tag, soil, 0.1)})


@model("plant/succulent", placement="surface", mass=0.6, materials=PLANT_MATERIALS,
       stickers=("pot",), accessories=("tag",))
def _plant_succulent() -> Assembly:
    pot_r, pot_h = 0.06, 0.085
    base = (0.0, 0.0, pot_h)
    shapes = [
        cylinder("pot", pot_r, 0.0, pot_h),
        cylinder("soil", pot_r - 0.004, pot_h, pot_h + 0.006),
        cone("leaves", 0.016, 0.11, base, shade=1.1),
        *[cone("leaves", 0.014, 0.09, base,
               (math.sin(0.55) * math.cos(a), math.sin(0.55) * math.sin(a), math.cos(0.55)),
               shade=0.85 + 0.05 * (k % 3))
          for k, a in enumerate(k * 2 * math.pi / 6 for k in range(6))],
        *[ellipsoid("leaves", (0.018, 0.018, 0.014), (0.03 * math.cos(a), 0.03 * math.sin(a),
                                                      pot_h + 0.012), subdivisions=0, shade=0.95)
          for a in (k * 2 * math.pi / 3 + 0.5 for k in range(3))],
    ]
    panels = {"pot": facet("pot", pot_r, pot_r, 0.0, pot_h, pot_h / 2, 0.025)}
    soil = Rest((0.0, 0.035, pot_h + 0.006), (0.01, 0.005))
    return Assembly(tuple(shapes), panels, {"tag": partial(plant_tag, soil, 0.07)})


@model("bin/round", placement="free", mass=1.5, materials=BIN_MATERIALS,
       stickers=("front",), accessories=("bag",))
def _bin_round() -> Assembly:
    r0, r1, h = 0.125, 0.15, 0.40
    shapes = [
        cylinder("body", r0, 0.0, h, radius_top=r1),
        cylinder("rim", r1 + 0.005, h - 0.015, h + 0.005),
        cylinder("inside", r1 - 0.007, h + 0.005, h + 0.006),
    ]
    panels = {"front": facet("body", r0, r1, 0.0, h, h / 2, 0.08)}
    return Assembly(tuple(shapes), panels,
                    {"bag": partial(bag_round, r1 + 0.0075, h - 0.07, h + 0.01)})


@model("bin/square_pedal", placement="free", mass=3.0, materials=BIN_MATERIALS,
       stickers=("front", "side"), accessories=("bag",))
def _bin_square_pedal() -> Assembly:
    side, h = 0.28, 0.42
    shapes = [
        box("body", (side, side, h), (0, 0, h / 2)),
        box("lid", (side + 0.01, side + 0.01, 0.03), (0, 0, h + 0.015)),
        box("pedal", (0.14, 0.05, 0.02), (0, side / 2 + 0.025, 0.02)),
    ]
    panels = {
        "front": face("body", (0, side / 2, 0.25), PLUS_Y, (0.1, 0.1)),
        "side": face("body", (side / 2, 0, 0.25), PLUS_X, (0.1, 0.1)),
    }
    return Assembly(tuple(shapes), panels,
                    {"bag": partial(bag_square, side + 0.006, h - 0.05, h)})


@model("whiteboard/mobile", placement="wall", mass=18.0, materials=WHITEBOARD_MATERIALS,
       stickers=("front", "back"), accessories=("marker",))
def _whiteboard_mobile() -> Assembly:
    d, h = 0.55, 1.90
    post_x, board_w, board_z0, board_z1 = 0.72, 1.38, 0.85, 1.75
    board_zc = (board_z0 + board_z1) / 2
    shapes = [
        *[box("frame", (0.05, d, 0.04), (sx * post_x, 0, 0.02)) for sx in (-1, 1)],
        *[box("frame", (0.04, 0.04, h - 0.04), (sx * post_x, 0, (h + 0.04) / 2))
          for sx in (-1, 1)],
        box("frame", (2 * post_x - 0.04, 0.03, 0.04), (0, 0, 0.30)),
        box("board", (board_w, 0.02, board_z1 - board_z0), (0, 0, board_zc)),
        *[box("trim", (board_w + 0.02, 0.026, 0.02), (0, 0, z)) for z in (board_z0, board_z1)],
        *[box("trim", (0.02, 0.026, board_z1 - board_z0 + 0.02), (sx * (board_w / 2), 0, board_zc))
          for sx in (-1, 1)],
        box("trim", (1.2, 0.07, 0.015), (0, 0.048, board_z0 - 0.0175)),
    ]
    panels = {
        "front": face("board", (0.35, 0.01, board_z1 - 0.22), PLUS_Y, (0.3, 0.18)),
        "back": face("board", (-0.3, -0.01, board_zc), MINUS_Y, (0.3, 0.3)),
    }
    tray = Rest((0, 0.048, board_z0 - 0.01), (0.55, 0.02))
    return Assembly(tuple(shapes), panels, {"marker": partial(marker_on, tray)})


@model("whiteboard/easel", placement="wall", mass=7.0, materials=WHITEBOARD_MATERIALS,
       stickers=("front", "back"), accessories=("marker",))
def _whiteboard_easel() -> Assembly:
    tilt = 0.2  # leans back: the board's top is further from the viewer
    rotation = rot_x(tilt)
    normal = rotation @ np.array((0.0, 1.0, 0.0))
    up = rotation @ np.array((0.0, 0.0, 1.0))
    board_c = np.array((0.0, 0.05, 1.25))
    board_w, board_h = 0.72, 0.95
    tray_y = board_c[1] - up[1] * board_h / 2 + 0.015
    tray_z = board_c[2] - up[2] * board_h / 2 - 0.01
    shapes = [
        box("trim", (board_w, 0.025, board_h), board_c, rotation=rotation),
        box("board", (board_w - 0.04, 0.002, board_h - 0.04), board_c + normal * 0.0135,
            rotation=rotation),
        *[rod("trim", (sx * 0.33, 0.25, 0.0), (sx * 0.30, -0.02, 1.72), 0.014) for sx in (-1, 1)],
        rod("trim", (0.0, -0.33, 0.0), (0.0, -0.06, 1.68), 0.014),
        box("trim", (board_w, 0.06, 0.02), (0, tray_y, tray_z)),
    ]
    face_c = board_c + normal * 0.0145 + up * 0.2 + np.array((0.12, 0.0, 0.0))
    panels = {
        "front": face("board", tuple(face_c), tuple(normal), (0.18, 0.2), up=tuple(up)),
        "back": face("trim", tuple(board_c - normal * 0.0125), tuple(-normal), (0.25, 0.3),
                     up=tuple(up)),
    }
    tray = Rest((0, tray_y, tray_z + 0.01), (0.3, 0.015))
    return Assembly(tuple(shapes), panels, {"marker": partial(marker_on, tray)})
