"""Soft goods: cushions (for sofas, beds and chairs) and bags (on the floor, front pocket at +y,
straps at -y)."""

from __future__ import annotations

from simgen.catalog.palette import BLACK, BROWN_LEATHER, DARK_GREY, mat
from simgen.catalog.registry import model
from simgen.catalog.shapes import (
    PLUS_X,
    PLUS_Y,
    PLUS_Z,
    ROUND_SECTIONS,
    Assembly,
    box,
    face,
    pillow,
    rod,
)

CUSHION_MATERIALS = (
    mat("mustard", fabric=(0.82, 0.62, 0.22)),
    mat("teal", fabric=(0.18, 0.45, 0.48)),
    mat("grey", fabric=(0.55, 0.56, 0.58)),
    mat("rust", fabric=(0.66, 0.30, 0.18)),
)
BAG_MATERIALS = (
    mat("black", body=BLACK, pocket=(0.16, 0.16, 0.17), straps=DARK_GREY),
    mat("navy", body=(0.14, 0.20, 0.38), pocket=(0.20, 0.27, 0.45), straps=BLACK),
    mat("olive", body=(0.36, 0.38, 0.22), pocket=(0.42, 0.44, 0.27), straps=BROWN_LEATHER),
)


# --------------------------------------------------------------------------------------------
# Cushions


def _cushion(radii: tuple[float, float, float], squareness: float, flat: float) -> Assembly:
    """A puffed cushion resting on a flat bottom `flat` z radii below its middle."""
    centre_z = flat * radii[2]
    top = centre_z + radii[2]
    shapes = [pillow("fabric", radii, (0, 0, centre_z), squareness=squareness, floor=-flat)]
    panels = {"top": face("fabric", (0, 0, top), PLUS_Z, (0.04, 0.04))}
    return Assembly(tuple(shapes), panels)


@model("cushion/square", placement="surface", mass=0.5, materials=CUSHION_MATERIALS,
       stickers=("top",), accessories=())
def _cushion_square() -> Assembly:
    return _cushion((0.22, 0.22, 0.07), 0.8, 0.65)


@model("cushion/round", placement="surface", mass=0.4, materials=CUSHION_MATERIALS,
       stickers=("top",), accessories=())
def _cushion_round() -> Assembly:
    return _cushion((0.2, 0.2, 0.06), 0.0, 0.6)


# --------------------------------------------------------------------------------------------
# Bags


@model("backpack/daypack", placement="free", mass=1.2, materials=BAG_MATERIALS,
       stickers=("front", "side"), accessories=())
def _backpack_daypack() -> Assembly:
    w, d, body_h = 0.30, 0.16, 0.36
    top = body_h + d / 2
    shapes = [
        box("body", (w, d, body_h), (0, 0, body_h / 2)),
        rod("body", (-w / 2, 0, body_h), (w / 2, 0, body_h), d / 2, sections=ROUND_SECTIONS),
        box("pocket", (0.24, 0.05, 0.18), (0, d / 2 + 0.025, 0.12)),
        *[box("straps", (0.05, 0.02, 0.34), (sx * 0.08, -d / 2 - 0.01, 0.2)) for sx in (-1, 1)],
        box("straps", (0.08, 0.015, 0.04), (0, 0, top + 0.01)),
    ]
    panels = {
        "front": face("pocket", (0, d / 2 + 0.05, 0.12), PLUS_Y, (0.1, 0.07)),
        "side": face("body", (w / 2, 0, 0.18), PLUS_X, (0.06, 0.14)),
    }
    return Assembly(tuple(shapes), panels)


@model("backpack/messenger", placement="free", mass=1.0, materials=BAG_MATERIALS,
       stickers=("front", "side"), accessories=())
def _backpack_messenger() -> Assembly:
    w, d, h = 0.40, 0.10, 0.30
    handle = ((-0.1, 0, h - 0.005), (-0.06, 0, h + 0.07), (0.06, 0, h + 0.07), (0.1, 0, h - 0.005))
    shapes = [
        box("body", (w, d, h), (0, 0, h / 2)),
        box("pocket", (w, 0.012, 0.2), (0, d / 2 + 0.006, h - 0.1)),
        *[box("straps", (0.03, 0.014, 0.03), (sx * 0.12, d / 2 + 0.019, 0.13)) for sx in (-1, 1)],
        *[rod("straps", a, b, 0.01) for a, b in zip(handle[:-1], handle[1:], strict=True)],
    ]
    panels = {
        "front": face("pocket", (-0.05, d / 2 + 0.012, 0.22), PLUS_Y, (0.1, 0.05)),
        "side": face("body", (w / 2, 0, 0.15), PLUS_X, (0.03, 0.1)),
    }
    return Assembly(tuple(shapes), panels)
