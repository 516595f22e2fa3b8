"""Beds: headboard at -y against a wall, foot at +y."""

from __future__ import annotations

from functools import partial

from simgen.catalog.accessories import book_on, cushion_on
from simgen.catalog.palette import OAK, OFF_WHITE, WALNUT, WHITE, mat
from simgen.catalog.registry import model
from simgen.catalog.shapes import PLUS_X, PLUS_Y, PLUS_Z, Assembly, Rest, box, ellipsoid, face

BED_MATERIALS = (
    mat("oak_white", frame=OAK, mattress=WHITE, bedding=(0.88, 0.90, 0.93), pillow=WHITE),
    mat("walnut_grey", frame=WALNUT, mattress=WHITE, bedding=(0.48, 0.50, 0.54),
        pillow=(0.75, 0.76, 0.78)),
    mat("white_blue", frame=WHITE, mattress=OFF_WHITE, bedding=(0.35, 0.48, 0.68),
        pillow=(0.80, 0.86, 0.94)),
)


def _bed(w: float, length: float, head_h: float, pillows: int) -> Assembly:
    frame_z0, frame_z1, mattress_top = 0.12, 0.34, 0.54
    head_y = -length / 2 + 0.06
    foot_y = length / 2 - 0.02
    duvet_len = 1.35
    shapes = [
        *[box("frame", (0.06, 0.06, frame_z0), (sx * (w / 2 - 0.05), y, frame_z0 / 2))
          for sx in (-1, 1) for y in (head_y + 0.05, foot_y - 0.05)],
        box("frame", (w, foot_y - head_y, frame_z1 - frame_z0),
            (0, (foot_y + head_y) / 2, (frame_z0 + frame_z1) / 2)),
        box("frame", (w, 0.06, head_h), (0, -length / 2 + 0.03, head_h / 2)),
        box("mattress", (w - 0.04, foot_y - head_y - 0.04, mattress_top - frame_z1),
            (0, (foot_y + head_y) / 2, (frame_z1 + mattress_top) / 2)),
        box("bedding", (w - 0.02, duvet_len, 0.04),
            (0, foot_y - duvet_len / 2, mattress_top + 0.02)),
        box("bedding", (w - 0.02, 0.02, 0.18), (0, length / 2 - 0.01, mattress_top - 0.05)),
    ]
    pillow_w = (w - 0.12) / pillows
    for k in range(pillows):
        x = -(w - 0.12) / 2 + pillow_w * (k + 0.5)
        shapes.append(ellipsoid("pillow", (pillow_w / 2 - 0.02, 0.18, 0.06),
                                (x, head_y + 0.24, mattress_top + 0.05)))
    panels = {
        "front": face("frame", (0, foot_y, 0.23), PLUS_Y, (w / 2 - 0.12, 0.08)),
        "side": face("frame", (w / 2, 0.2, 0.23), PLUS_X, (0.6, 0.08)),
        "head": face("frame", (0, head_y, (0.62 + head_h) / 2), PLUS_Y,
                     (w / 2 - 0.1, (head_h - 0.62) / 2 - 0.03)),
        "top": face("bedding", (0, foot_y - duvet_len / 2, mattress_top + 0.04), PLUS_Z,
                    (w / 2 - 0.08, duvet_len / 2 - 0.1)),
    }
    rest = Rest((0, 0.3, mattress_top + 0.04), (w / 2 - 0.2, 0.3))
    return Assembly(tuple(shapes), panels,
                    {"cushion": partial(cushion_on, rest), "book": partial(book_on, rest)})


@model("bed/single", placement="wall", mass=45.0, materials=BED_MATERIALS,
       stickers=("front", "side", "head"), accessories=("cushion", "book"))
def _bed_single() -> Assembly:
    return _bed(1.00, 2.05, 1.00, 1)


@model("bed/double", placement="wall", mass=70.0, materials=BED_MATERIALS,
       stickers=("front", "side", "head"), accessories=("cushion", "book"))
def _bed_double() -> Assembly:
    return _bed(1.60, 2.10, 1.10, 2)
