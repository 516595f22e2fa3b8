"""Devices: monitors (screen at +y) and lamps."""

from __future__ import annotations

import math
from functools import partial

from simgen.catalog.accessories import cable_along
from simgen.catalog.palette import (
    BLACK,
    BRASS,
    CHROME,
    DARK_GREY,
    GREY,
    OFF_WHITE,
    SCREEN,
    WARM_LIGHT,
    WHITE,
    mat,
)
from simgen.catalog.registry import model
from simgen.catalog.shapes import (
    MINUS_Y,
    PLUS_Y,
    PLUS_Z,
    THIN_SECTIONS,
    Assembly,
    Shape,
    box,
    cylinder,
    ellipsoid,
    face,
    facet,
    rod,
)

MONITOR_MATERIALS = (
    mat("black", body=BLACK, stand=DARK_GREY, screen=SCREEN),
    mat("silver", body=CHROME, stand=GREY, screen=SCREEN),
    mat("white", body=WHITE, stand=OFF_WHITE, screen=SCREEN),
)
LAMP_MATERIALS = (
    mat("white_shade", base=BLACK, pole=BLACK, shade=(0.95, 0.93, 0.88), bulb=WARM_LIGHT,
        arm=BLACK),
    mat("brass_linen", base=BRASS, pole=BRASS, shade=(0.85, 0.78, 0.64), bulb=WARM_LIGHT,
        arm=BRASS),
    mat("chrome_black", base=CHROME, pole=CHROME, shade=(0.15, 0.15, 0.16), bulb=WARM_LIGHT,
        arm=CHROME),
)


def _monitor(panel_w: float, panel_h: float, panel_bottom: float, panel_d: float,
             base: tuple[float, float]) -> Assembly:
    base_w, base_d = base
    base_t = 0.015
    panel_y0, panel_y1 = -0.025, -0.025 + panel_d  # rear, front of the panel
    bulge_y0 = panel_y0 - 0.02
    neck_y = bulge_y0 - 0.0125
    shapes = [
        box("stand", (base_w, base_d, base_t), (0, neck_y + 0.05, base_t / 2)),
        box("stand", (0.05, 0.025, panel_bottom + 0.6 * panel_h - base_t),
            (0, neck_y, (panel_bottom + 0.6 * panel_h + base_t) / 2)),
        box("body", (panel_w, panel_d, panel_h), (0, (panel_y0 + panel_y1) / 2,
                                                  panel_bottom + panel_h / 2)),
        box("body", (0.2, 0.02, 0.5 * panel_h),
            (0, panel_y0 - 0.01, panel_bottom + 0.55 * panel_h),
            shade=0.9),
        box("screen", (panel_w - 0.02, 0.002, panel_h - 0.04),
            (0, panel_y1 + 0.001, panel_bottom + 0.03 + (panel_h - 0.04) / 2)),
    ]
    panels = {
        "bezel": face("body", (panel_w / 4, panel_y1, panel_bottom + 0.015), PLUS_Y,
                      (0.08, 0.011)),
        "back": face("body", (panel_w / 2 - 0.1, panel_y0, panel_bottom + 0.55 * panel_h),
                     MINUS_Y, (0.06, 0.3 * panel_h)),
    }
    cable = ((0.0, bulge_y0 - 0.002, panel_bottom + 0.3 * panel_h),
             (0.01, neck_y - 0.018, panel_bottom * 0.5),
             (0.02, neck_y - 0.025, base_t + 0.004))
    return Assembly(tuple(shapes), panels, {"cable": partial(cable_along, cable)})


@model("monitor/standard", placement="surface", mass=4.0, materials=MONITOR_MATERIALS,
       stickers=("bezel", "back"), accessories=("cable",))
def _monitor_standard() -> Assembly:
    return _monitor(0.54, 0.32, 0.12, 0.035, (0.24, 0.20))


@model("monitor/ultrawide", placement="surface", mass=7.0, materials=MONITOR_MATERIALS,
       stickers=("bezel", "back"), accessories=("cable",))
def _monitor_ultrawide() -> Assembly:
    return _monitor(0.82, 0.36, 0.11, 0.04, (0.36, 0.22))


def _lamp_floor(*, tripod: bool) -> Assembly:
    shade_r0, shade_r1, shade_z0, shade_z1 = (0.22, 0.20, 1.30, 1.58) if tripod else (
        0.21, 0.18, 1.32, 1.60)
    shapes: list[Shape]
    if tripod:
        joint_z = 0.95
        feet = [(0.26 * math.cos(a), 0.26 * math.sin(a), 0.0)
                for a in (math.pi / 2 + k * 2 * math.pi / 3 for k in range(3))]
        shapes = [
            *[rod("base", foot, (0.0, 0.0, joint_z), 0.012) for foot in feet],
            cylinder("base", 0.025, joint_z - 0.05, joint_z + 0.05, sections=12),
            cylinder("pole", 0.01, joint_z + 0.05, shade_z0 + 0.05, sections=THIN_SECTIONS),
        ]
        cable = ((0.02, 0.0, joint_z - 0.04), (0.05, -0.06, 0.5), (0.06, -0.1, 0.1),
                 (0.05, -0.15, 0.004), (0.0, -0.2, 0.004))
        base_panel = facet("base", 0.025, 0.025, joint_z - 0.05, joint_z + 0.05, joint_z, 0.035,
                           sections=12)
    else:
        shapes = [
            cylinder("base", 0.15, 0.0, 0.03),
            cylinder("pole", 0.012, 0.03, shade_z0 + 0.05, sections=THIN_SECTIONS),
        ]
        cable = ((0.0, -0.14, 0.007), (0.04, -0.175, 0.004), (0.02, -0.2, 0.004))
        base_panel = face("base", (0, 0.08, 0.03), PLUS_Z, (0.05, 0.035))
    shapes += [
        cylinder("shade", shade_r0, shade_z0, shade_z1, radius_top=shade_r1),
        ellipsoid("bulb", (0.04, 0.04, 0.04), (0, 0, shade_z0 + 0.05)),
    ]
    panels = {
        "shade": facet("shade", shade_r0, shade_r1, shade_z0, shade_z1,
                       (shade_z0 + shade_z1) / 2, 0.09),
        "base": base_panel,
    }
    return Assembly(tuple(shapes), panels, {"cable": partial(cable_along, cable)})


@model("lamp/floor_drum", placement="free", mass=4.0, materials=LAMP_MATERIALS,
       stickers=("shade",), accessories=("cable",))
def _lamp_floor_drum() -> Assembly:
    return _lamp_floor(tripod=False)


@model("lamp/tripod", placement="free", mass=3.5, materials=LAMP_MATERIALS,
       stickers=("shade", "base"), accessories=("cable",))
def _lamp_tripod() -> Assembly:
    return _lamp_floor(tripod=True)


@model("lamp/desk", placement="surface", mass=1.2, materials=LAMP_MATERIALS,
       stickers=("base",), accessories=("cable",))
def _lamp_desk() -> Assembly:
    head_y, head_z0, head_z1, head_r0, head_r1 = 0.17, 0.26, 0.36, 0.06, 0.022
    shapes = [
        cylinder("base", 0.075, 0.0, 0.025),
        ellipsoid("arm", (0.015, 0.015, 0.015), (0, -0.02, 0.035)),
        rod("arm", (0, -0.02, 0.03), (0, 0.03, 0.30), 0.008),
        ellipsoid("arm", (0.014, 0.014, 0.014), (0, 0.03, 0.30)),
        rod("arm", (0, 0.03, 0.30), (0, head_y, head_z1), 0.007),
        cylinder("shade", head_r0, head_z0, head_z1, (0, head_y), radius_top=head_r1),
        ellipsoid("bulb", (0.02, 0.02, 0.02), (0, head_y, head_z0 + 0.012)),
    ]
    panels = {
        "base": face("base", (0, 0.035, 0.025), PLUS_Z, (0.025, 0.025)),
    }
    # Off the back of the base to the floor at a corner of the footprint, clear of the base.
    cable = ((0.01, -0.055, 0.029), (0.04, -0.068, 0.018), (0.058, -0.062, 0.004))
    return Assembly(tuple(shapes), panels,
                    {"cable": partial(cable_along, cable, wander=0.003)})
