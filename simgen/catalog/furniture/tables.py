"""Tables and desks: supports with a top others stand on."""

from __future__ import annotations

from collections.abc import Sequence
from functools import partial

from simgen.catalog.accessories import book_on, cable_along, mug_on
from simgen.catalog.model import Vec3
from simgen.catalog.palette import BLACK, CHROME, DARK_GREY, GREY, OAK, WALNUT, WHITE, mat
from simgen.catalog.registry import model
from simgen.catalog.shapes import (
    PLUS_X,
    PLUS_Y,
    PLUS_Z,
    AccessoryMaker,
    Assembly,
    Rest,
    box,
    cylinder,
    face,
    facet,
)

TABLE_MATERIALS = (
    mat("oak", top=OAK, leg=OAK),
    mat("walnut", top=WALNUT, leg=WALNUT),
    mat("white_black", top=WHITE, leg=BLACK),
)
DESK_MATERIALS = (
    mat("white", top=WHITE, frame=GREY, drawer=WHITE, handle=CHROME),
    mat("oak_black", top=OAK, frame=BLACK, drawer=OAK, handle=BLACK),
    mat("grey", top=(0.62, 0.62, 0.60), frame=DARK_GREY, drawer=GREY, handle=CHROME),
)

TABLE_ACCESSORIES = ("mug", "book")
DESK_ACCESSORIES = ("mug", "book", "cable")


@model("table/dining_rect", placement="table", mass=30.0, materials=TABLE_MATERIALS,
       stickers=("top", "front"), accessories=TABLE_ACCESSORIES, support=True)
def _table_dining_rect() -> Assembly:
    w, d, h, top_t, leg = 1.60, 0.90, 0.75, 0.035, 0.06
    xl, yl = w / 2 - 0.05 - leg / 2, d / 2 - 0.05 - leg / 2
    apron_z = h - top_t - 0.045
    shapes = [
        box("top", (w, d, top_t), (0, 0, h - top_t / 2)),
        *[box("leg", (leg, leg, h - top_t), (sx * xl, sy * yl, (h - top_t) / 2))
          for sx in (-1, 1) for sy in (-1, 1)],
        *[box("leg", (2 * xl - leg, 0.022, 0.09), (0, sy * (d / 2 - 0.061), apron_z))
          for sy in (-1, 1)],
        *[box("leg", (0.022, 2 * yl - leg, 0.09), (sx * (w / 2 - 0.061), 0, apron_z))
          for sx in (-1, 1)],
    ]
    panels = {
        "top": face("top", (0, 0, h), PLUS_Z, (w / 2 - 0.05, d / 2 - 0.05)),
        "front": face("leg", (0, d / 2 - 0.05, apron_z), PLUS_Y, (w / 2 - 0.2, 0.035)),
    }
    corner = Rest((w / 2 - 0.25, -(d / 2 - 0.17), h), (0.17, 0.11))
    return Assembly(tuple(shapes), panels,
                    {"mug": partial(mug_on, corner), "book": partial(book_on, corner)})


@model("table/round_pedestal", placement="table", mass=25.0, materials=TABLE_MATERIALS,
       stickers=("top", "edge"), accessories=TABLE_ACCESSORIES, support=True)
def _table_round_pedestal() -> Assembly:
    r, h, top_t = 0.50, 0.75, 0.035
    shapes = [
        cylinder("top", r, h - top_t, h, sections=24),
        cylinder("leg", 0.06, 0.06, h - top_t),
        cylinder("leg", 0.30, 0.0, 0.06, radius_top=0.10),
        cylinder("leg", 0.16, h - top_t - 0.03, h - top_t, radius_top=0.22, shade=0.85),
    ]
    panels = {
        "top": face("top", (0, 0, h), PLUS_Z, (0.28, 0.28)),
        "edge": facet("top", r, r, h - top_t, h, h - top_t / 2, top_t / 2 - 0.004, sections=24),
    }
    corner = Rest((0.22, -0.22, h), (0.1, 0.08))
    return Assembly(tuple(shapes), panels,
                    {"mug": partial(mug_on, corner), "book": partial(book_on, corner)})


@model("table/coffee", placement="table", mass=15.0, materials=TABLE_MATERIALS,
       stickers=("top", "front"), accessories=TABLE_ACCESSORIES, support=True)
def _table_coffee() -> Assembly:
    w, d, h, top_t, leg = 1.10, 0.60, 0.45, 0.04, 0.045
    xl, yl = w / 2 - 0.03 - leg / 2, d / 2 - 0.03 - leg / 2
    shapes = [
        box("top", (w, d, top_t), (0, 0, h - top_t / 2)),
        box("top", (2 * xl, 2 * yl, 0.02), (0, 0, 0.11), shade=0.9),
        *[box("leg", (leg, leg, h - top_t), (sx * xl, sy * yl, (h - top_t) / 2))
          for sx in (-1, 1) for sy in (-1, 1)],
    ]
    panels = {
        "top": face("top", (0, 0, h), PLUS_Z, (w / 2 - 0.05, d / 2 - 0.05)),
        "front": face("top", (0, d / 2, h - top_t / 2), PLUS_Y, (w / 2 - 0.1, top_t / 2 - 0.004)),
    }
    corner = Rest((-(w / 2 - 0.2), -(d / 2 - 0.15), h), (0.15, 0.1))
    return Assembly(tuple(shapes), panels,
                    {"mug": partial(mug_on, corner), "book": partial(book_on, corner)})


def _desk_accessories(corner: Rest, cable_path: Sequence[Vec3]) -> dict[str, AccessoryMaker]:
    return {"mug": partial(mug_on, corner), "book": partial(book_on, corner),
            "cable": partial(cable_along, cable_path)}


@model("desk/straight", placement="desk", mass=30.0, materials=DESK_MATERIALS,
       stickers=("side", "modesty", "top"), accessories=DESK_ACCESSORIES, support=True)
def _desk_straight() -> Assembly:
    w, d, h, top_t = 1.40, 0.70, 0.74, 0.03
    side_x = w / 2 - 0.05
    modesty_y = -d / 2 + 0.06
    shapes = [
        box("top", (w, d, top_t), (0, 0, h - top_t / 2)),
        *[box("frame", (0.03, d - 0.04, h - top_t), (sx * side_x, 0, (h - top_t) / 2))
          for sx in (-1, 1)],
        box("frame", (2 * side_x - 0.03, 0.018, 0.35), (0, modesty_y, 0.495)),
    ]
    panels = {
        "top": face("top", (0, 0, h), PLUS_Z, (w / 2 - 0.05, d / 2 - 0.05)),
        "side": face("frame", (side_x + 0.015, 0, (h - top_t) / 2), PLUS_X,
                     (d / 2 - 0.06, 0.3)),
        "modesty": face("frame", (0, modesty_y + 0.009, 0.495), PLUS_Y, (0.5, 0.15)),
    }
    corner = Rest((w / 2 - 0.25, -(d / 2 - 0.16), h), (0.16, 0.1))
    cable = ((0.35, -0.33, h - top_t - 0.004), (0.37, -0.335, 0.45), (0.40, -0.335, 0.15),
             (0.45, -0.32, 0.004), (0.55, -0.25, 0.004))
    return Assembly(tuple(shapes), panels, _desk_accessories(corner, cable))


@model("desk/pedestal", placement="desk", mass=40.0, materials=DESK_MATERIALS,
       stickers=("front", "side", "top"), accessories=DESK_ACCESSORIES, support=True)
def _desk_pedestal() -> Assembly:
    w, d, h, top_t = 1.20, 0.60, 0.75, 0.03
    body_h = h - top_t
    ped_x, ped_w = w / 2 - 0.22, 0.40
    front_y = d / 2 - 0.03
    drawer_h, drawer_z = 0.215, (0.1275, 0.3525, 0.5775)
    shapes = [
        box("top", (w, d, top_t), (0, 0, h - top_t / 2)),
        *[box("frame", (0.05, 0.05, body_h), (-(w / 2 - 0.045), sy * (d / 2 - 0.045), body_h / 2))
          for sy in (-1, 1)],
        box("frame", (ped_w, d - 0.05, body_h), (ped_x, (front_y - d / 2 + 0.02) / 2, body_h / 2)),
        box("frame", (w - ped_w - 0.12, 0.018, 0.3), (-0.22, -d / 2 + 0.05, 0.5)),
        *[box("drawer", (ped_w - 0.02, 0.015, drawer_h), (ped_x, front_y + 0.0075, z))
          for z in drawer_z],
        *[box("handle", (0.12, 0.02, 0.015), (ped_x, front_y + 0.025, z + 0.07))
          for z in drawer_z],
    ]
    panels = {
        "top": face("top", (0, 0, h), PLUS_Z, (w / 2 - 0.05, d / 2 - 0.05)),
        "front": face("drawer", (ped_x, front_y + 0.015, drawer_z[1] - 0.03), PLUS_Y,
                      (0.17, 0.06)),
        "side": face("frame", (ped_x + ped_w / 2, -0.005, body_h / 2), PLUS_X, (0.22, 0.3)),
    }
    corner = Rest((-(w / 2 - 0.22), -(d / 2 - 0.16), h), (0.15, 0.1))
    cable = ((-0.1, -0.28, h - top_t - 0.004), (-0.12, -0.29, 0.45), (-0.1, -0.29, 0.15),
             (-0.05, -0.27, 0.004), (0.05, -0.2, 0.004))
    return Assembly(tuple(shapes), panels, _desk_accessories(corner, cable))


@model("desk/standing", placement="desk", mass=35.0, materials=DESK_MATERIALS,
       stickers=("leg", "top"), accessories=DESK_ACCESSORIES, support=True)
def _desk_standing() -> Assembly:
    w, d, h, top_t = 1.60, 0.75, 0.76, 0.025
    col_x = w / 2 - 0.18
    shapes = [
        box("top", (w, d, top_t), (0, 0, h - top_t / 2)),
        *[box("frame", (0.08, 0.06, h - top_t - 0.05), (sx * col_x, 0, (h - top_t + 0.05) / 2))
          for sx in (-1, 1)],
        *[box("frame", (0.07, d - 0.05, 0.05), (sx * col_x, 0, 0.025)) for sx in (-1, 1)],
        *[box("frame", (0.06, d - 0.15, 0.03), (sx * col_x, 0, h - top_t - 0.015))
          for sx in (-1, 1)],
        box("frame", (2 * col_x - 0.08, 0.05, 0.05), (0, 0, 0.62)),
    ]
    panels = {
        "top": face("top", (0, 0, h), PLUS_Z, (w / 2 - 0.05, d / 2 - 0.05)),
        "leg": face("frame", (col_x, 0.03, 0.38), PLUS_Y, (0.03, 0.2)),
    }
    corner = Rest((-(w / 2 - 0.25), -(d / 2 - 0.16), h), (0.16, 0.1))
    cable = ((0.45, -0.30, h - top_t - 0.004), (0.58, -0.08, 0.62), (col_x, -0.035, 0.35),
             (col_x, -0.034, 0.054))
    return Assembly(tuple(shapes), panels, _desk_accessories(corner, cable))
