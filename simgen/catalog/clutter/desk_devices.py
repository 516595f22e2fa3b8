"""Desk devices: keyboards, mice, laptops, desk phones and printers. They stand on a support;
the side that faces the user is +y (a keyboard's space bar, a laptop's screen, a printer's
output), so that they face the same way as the monitor in front of them."""

from __future__ import annotations

import math
from functools import partial

import numpy as np

from simgen.catalog.accessories import note_on, paper_on
from simgen.catalog.palette import (
    BLACK,
    CHROME,
    DARK_GREY,
    GREY,
    OFF_WHITE,
    SCREEN,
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
    Rest,
    Shape,
    box,
    cylinder,
    ellipsoid,
    face,
    facet,
    pillow,
    rod,
    rot_x,
)

KEYBOARD_MATERIALS = (
    mat("black", case=BLACK, keys=(0.16, 0.16, 0.17)),
    mat("white", case=WHITE, keys=OFF_WHITE),
    mat("silver", case=CHROME, keys=WHITE),
)
MOUSE_MATERIALS = (
    mat("black", shell=BLACK, wheel=DARK_GREY),
    mat("white", shell=WHITE, wheel=GREY),
    mat("silver", shell=CHROME, wheel=BLACK),
)
LAPTOP_MATERIALS = (
    mat("silver", case=CHROME, lid=CHROME, keys=BLACK, pad=(0.70, 0.71, 0.73), screen=SCREEN,
        logo=WHITE),
    mat("space_grey", case=(0.38, 0.39, 0.41), lid=(0.38, 0.39, 0.41), keys=BLACK,
        pad=(0.33, 0.34, 0.36), screen=SCREEN, logo=CHROME),
    mat("black", case=(0.12, 0.12, 0.13), lid=(0.12, 0.12, 0.13), keys=(0.05, 0.05, 0.05),
        pad=(0.16, 0.16, 0.17), screen=SCREEN, logo=GREY),
)
PHONE_MATERIALS = (
    mat("black", body=BLACK, top=DARK_GREY, keys=GREY, screen=SCREEN, handset=BLACK),
    mat("grey", body=GREY, top=(0.45, 0.46, 0.48), keys=DARK_GREY, screen=SCREEN,
        handset=DARK_GREY),
    mat("white", body=WHITE, top=OFF_WHITE, keys=GREY, screen=SCREEN, handset=WHITE),
)
PRINTER_MATERIALS = (
    mat("white_grey", body=WHITE, tray=GREY, lid=OFF_WHITE, panel=DARK_GREY, screen=SCREEN),
    mat("black", body=(0.14, 0.14, 0.15), tray=BLACK, lid=(0.18, 0.18, 0.19), panel=DARK_GREY,
        screen=SCREEN),
    mat("beige", body=(0.84, 0.80, 0.70), tray=(0.62, 0.60, 0.55), lid=(0.80, 0.76, 0.66),
        panel=DARK_GREY, screen=SCREEN),
)


# --------------------------------------------------------------------------------------------
# Keyboards


def _keyboard(width: float, depth: float, numpad: bool) -> Assembly:
    """Key rows as blocks (main, navigation, numeric pad), front row split around the space bar."""
    case_t, key_t, pitch, row_d = 0.016, 0.008, 0.021, 0.017
    key_z = case_t + key_t / 2
    x0 = -width / 2 + 0.015
    blocks = [(x0, x0 + 0.28), (x0 + 0.29, x0 + 0.34)]
    if numpad:
        blocks.append((x0 + 0.35, x0 + 0.41))
    front_y = depth / 2 - 0.016 - row_d / 2
    shapes = [box("case", (width, depth, case_t), (0, 0, case_t / 2))]
    for block, (a, b) in enumerate(blocks):
        for row in range(1 if block == 0 else 0, 5):
            shapes.append(box("keys", (b - a, row_d, key_t), ((a + b) / 2, front_y - row * pitch,
                                                              key_z)))
        if block < 2:  # function keys run over the main and navigation blocks
            shapes.append(box("keys", (b - a, 0.01, key_t),
                              ((a + b) / 2, front_y - 4 * pitch - 0.02, key_z)))
    main0, main1 = blocks[0]
    space = (main0 + 0.05, main0 + 0.21)
    for a, b in ((main0, space[0] - 0.004), space, (space[1] + 0.004, main1)):
        shapes.append(box("keys", (b - a, row_d, key_t), ((a + b) / 2, front_y, key_z)))
    panels = {
        "top": face("keys", ((space[0] + space[1]) / 2, front_y, case_t + key_t), PLUS_Z,
                    (0.07, row_d / 2 - 0.002)),
        "back": face("case", (0, -depth / 2, case_t / 2), MINUS_Y, (width / 2 - 0.03, 0.005)),
        "side": face("case", (width / 2, 0, case_t / 2), PLUS_X, (depth / 2 - 0.01, 0.005)),
    }
    return Assembly(tuple(shapes), panels)


@model("keyboard/full_size", placement="surface", mass=0.9, materials=KEYBOARD_MATERIALS,
       stickers=("top", "back", "side"), accessories=())
def _keyboard_full_size() -> Assembly:
    return _keyboard(0.44, 0.135, numpad=True)


@model("keyboard/compact", placement="surface", mass=0.6, materials=KEYBOARD_MATERIALS,
       stickers=("top", "back", "side"), accessories=())
def _keyboard_compact() -> Assembly:
    return _keyboard(0.37, 0.13, numpad=False)


# --------------------------------------------------------------------------------------------
# Mice


def _mouse(rx: float, ry: float, h: float) -> Assembly:
    """A domed shell, buttons and wheel towards -y (away from the user)."""
    wheel_y = -0.45 * ry
    wheel_z = h * math.sqrt(1.0 - 0.45**2) - 0.004
    top_y = 0.25 * ry
    top_z = h * math.sqrt(1.0 - 0.25**2)
    normal = np.array((0.0, top_y / ry**2, top_z / h**2))
    shapes = [
        pillow("shell", (rx, ry, h), (0, 0, 0), floor=0.0),
        rod("wheel", (-0.0035, wheel_y, wheel_z), (0.0035, wheel_y, wheel_z), 0.007, sections=12),
    ]
    panels = {"top": face("shell", (0.0, top_y, top_z), tuple(normal / np.linalg.norm(normal)),
                          (0.008, 0.008))}
    return Assembly(tuple(shapes), panels)


@model("mouse/ergonomic", placement="surface", mass=0.12, materials=MOUSE_MATERIALS,
       stickers=("top",), accessories=())
def _mouse_ergonomic() -> Assembly:
    return _mouse(0.033, 0.062, 0.04)


@model("mouse/travel", placement="surface", mass=0.08, materials=MOUSE_MATERIALS,
       stickers=("top",), accessories=())
def _mouse_travel() -> Assembly:
    return _mouse(0.028, 0.05, 0.032)


# --------------------------------------------------------------------------------------------
# Laptops


@model("laptop/open", placement="surface", mass=1.5, materials=LAPTOP_MATERIALS,
       stickers=("top", "back", "side"), accessories=("note",))
def _laptop_open() -> Assembly:
    w, d, base_t = 0.32, 0.22, 0.016
    lid_h, lid_t = 0.21, 0.007
    rotation = rot_x(math.radians(15))  # opened to 105 degrees: the lid leans back
    up = rotation @ np.array((0.0, 0.0, 1.0))
    normal = rotation @ np.array((0.0, 1.0, 0.0))
    lid_c = np.array((0.0, -d / 2 + 0.006, base_t)) + up * lid_h / 2
    shapes = [
        box("case", (w, d, base_t), (0, 0, base_t / 2)),
        box("keys", (0.27, 0.095, 0.001), (0, -0.035, base_t + 0.0005)),
        box("pad", (0.10, 0.06, 0.0006), (0, 0.06, base_t + 0.0003)),
        box("lid", (w, lid_t, lid_h), lid_c, rotation=rotation),
        box("screen", (w - 0.03, 0.001, lid_h - 0.03), lid_c + normal * (lid_t / 2 + 0.0005) + up * 0.005,
            rotation=rotation),
    ]
    panels = {
        "top": face("case", (0.105, 0.065, base_t), PLUS_Z, (0.04, 0.03)),
        "back": face("lid", tuple(lid_c - normal * lid_t / 2 + up * 0.02), tuple(-normal),
                     (0.1, 0.07), up=tuple(up)),
        "side": face("case", (w / 2, 0, base_t / 2), PLUS_X, (0.08, base_t / 2 - 0.003)),
    }
    palm = Rest((-0.105, 0.065, base_t), (0.04, 0.03))
    return Assembly(tuple(shapes), panels, {"note": partial(note_on, palm)})


@model("laptop/closed", placement="surface", mass=1.3, materials=LAPTOP_MATERIALS,
       stickers=("top", "front", "side"), accessories=("note",))
def _laptop_closed() -> Assembly:
    w, d = 0.30, 0.21
    shapes = [
        box("case", (w, d, 0.009), (0, 0, 0.0045)),
        box("lid", (w, d, 0.008), (0, 0, 0.013)),
        box("logo", (0.03, 0.03, 0.0006), (0, 0, 0.0173)),
    ]
    panels = {
        "top": face("lid", (0.08, 0.04, 0.017), PLUS_Z, (0.05, 0.04)),
        "front": face("case", (0, d / 2, 0.0085), PLUS_Y, (0.1, 0.005)),
        "side": face("case", (w / 2, 0, 0.0085), PLUS_X, (0.08, 0.005)),
    }
    lid = Rest((-0.08, 0.0, 0.017), (0.06, 0.08))
    return Assembly(tuple(shapes), panels, {"note": partial(note_on, lid)})


# --------------------------------------------------------------------------------------------
# Desk phones


@model("desk_phone/corded", placement="surface", mass=0.9, materials=PHONE_MATERIALS,
       stickers=("front", "side"), accessories=())
def _phone_corded() -> Assembly:
    back, front = (-0.05, -0.095, 0.08), (-0.05, 0.03, 0.055)  # the handset's two ends
    shapes = [
        box("body", (0.19, 0.20, 0.035), (0, 0, 0.0175)),
        box("body", (0.19, 0.09, 0.03), (0, -0.055, 0.05)),
        box("keys", (0.06, 0.07, 0.004), (0.045, 0.04, 0.037)),
        box("screen", (0.07, 0.002, 0.022), (0.045, -0.009, 0.05)),
        rod("handset", back, front, 0.016, sections=12),
        *[ellipsoid("handset", (0.026, 0.03, 0.02), end) for end in (back, front)],
    ]
    panels = {
        "front": face("body", (0, 0.1, 0.0175), PLUS_Y, (0.08, 0.012)),
        "side": face("body", (0.095, 0.03, 0.0175), PLUS_X, (0.06, 0.012)),
    }
    return Assembly(tuple(shapes), panels)


@model("desk_phone/conference", placement="surface", mass=0.8, materials=PHONE_MATERIALS,
       stickers=("front", "top"), accessories=())
def _phone_conference() -> Assembly:
    microphones = [(0.103 * math.cos(a), 0.103 * math.sin(a))
                   for a in (math.pi / 2 + k * 2 * math.pi / 3 + math.pi / 3 for k in range(3))]
    shapes = [
        cylinder("body", 0.13, 0.0, 0.03, radius_top=0.115, sections=24),
        cylinder("top", 0.09, 0.03, 0.04, radius_top=0.08, sections=24),
        box("keys", (0.06, 0.04, 0.003), (0, 0.03, 0.0415)),
        box("screen", (0.06, 0.025, 0.001), (0, -0.02, 0.0405)),
        *[cylinder("keys", 0.008, 0.03, 0.032, xy, sections=12) for xy in microphones],
    ]
    panels = {
        "front": facet("body", 0.13, 0.115, 0.0, 0.03, 0.015, 0.008, sections=24),
        "top": face("top", (0.045, -0.035, 0.04), PLUS_Z, (0.01, 0.01)),
    }
    return Assembly(tuple(shapes), panels)


# --------------------------------------------------------------------------------------------
# Printers


def _screen_on(panel_box: Shape) -> Shape:
    """A small display on top of a control panel box."""
    lo, hi = panel_box.vertices.min(axis=0), panel_box.vertices.max(axis=0)
    centre = ((lo[0] + hi[0]) / 2 - 0.01, (lo[1] + hi[1]) / 2, hi[2] + 0.0005)
    return box("screen", (0.5 * (hi[0] - lo[0]), 0.6 * (hi[1] - lo[1]), 0.001), centre)


@model("printer/laser", placement="surface", mass=9.0, materials=PRINTER_MATERIALS,
       stickers=("front", "side", "top"), accessories=("paper",))
def _printer_laser() -> Assembly:
    w, d, h = 0.40, 0.38, 0.24
    panel = box("panel", (0.10, 0.04, 0.02), (0.13, d / 2 - 0.03, h + 0.01))
    shapes = [
        box("body", (w, d, h), (0, 0, h / 2)),
        box("tray", (0.34, 0.02, 0.06), (0, d / 2 + 0.01, 0.05)),
        box("tray", (0.20, 0.12, 0.008), (0, 0.04, h + 0.004)),
        panel,
        _screen_on(panel),
    ]
    panels = {
        "front": face("body", (-0.05, d / 2, 0.16), PLUS_Y, (0.12, 0.05)),
        "side": face("body", (w / 2, 0, 0.12), PLUS_X, (0.15, 0.09)),
        "top": face("body", (-0.15, -0.12, h), PLUS_Z, (0.04, 0.05)),
    }
    output = Rest((0, 0.04, h + 0.008), (0.1, 0.06))
    return Assembly(tuple(shapes), panels, {"paper": partial(paper_on, output)})


@model("printer/all_in_one", placement="surface", mass=7.0, materials=PRINTER_MATERIALS,
       stickers=("front", "side", "top"), accessories=("paper",))
def _printer_all_in_one() -> Assembly:
    w, d, h = 0.44, 0.36, 0.20
    panel = box("panel", (0.16, 0.05, 0.02), (0.1, 0.15, h + 0.01))
    shapes = [
        box("body", (w, d, h), (0, 0, h / 2)),
        box("lid", (w, 0.30, 0.03), (0, -0.03, h + 0.015)),
        panel,
        _screen_on(panel),
        box("tray", (0.30, 0.03, 0.015), (0, d / 2 + 0.015, 0.08)),
    ]
    panels = {
        "front": face("body", (-0.1, d / 2, 0.14), PLUS_Y, (0.1, 0.035)),
        "side": face("body", (w / 2, 0, 0.1), PLUS_X, (0.14, 0.07)),
        "top": face("lid", (-0.1, -0.03, h + 0.03), PLUS_Z, (0.08, 0.1)),
    }
    scanner = Rest((0.0, -0.03, h + 0.03), (0.2, 0.13))
    return Assembly(tuple(shapes), panels, {"paper": partial(paper_on, scanner)})
