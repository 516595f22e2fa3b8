"""Storage: bookshelves (open to +y, rows kept for books of their own) and cabinets (doors and
drawers at +y)."""

from __future__ import annotations

from collections.abc import Sequence
from functools import partial

import numpy as np

from simgen.catalog.accessories import book_on, mug_on
from simgen.catalog.palette import (
    BEIGE,
    BLACK,
    BRASS,
    CHROME,
    DARK_GREY,
    GREY,
    OAK,
    OFF_WHITE,
    WALNUT,
    WHITE,
    mat,
)
from simgen.catalog.registry import model
from simgen.catalog.shapes import (
    PLUS_X,
    PLUS_Y,
    PLUS_Z,
    Assembly,
    BookRow,
    Ledge,
    Rest,
    box,
    face,
    rod,
)

BOOKSHELF_MATERIALS = (
    mat("white", frame=WHITE, back=OFF_WHITE),
    mat("oak", frame=OAK, back=(0.62, 0.47, 0.30)),
    mat("black", frame=BLACK, back=DARK_GREY),
)
CABINET_MATERIALS = (
    mat("white", body=WHITE, door=WHITE, handle=CHROME),
    mat("oak", body=OAK, door=OAK, handle=BLACK),
    mat("grey_walnut", body=DARK_GREY, door=WALNUT, handle=BRASS),
)
FILING_MATERIALS = (
    mat("grey_metal", body=GREY, door=(0.60, 0.61, 0.63), handle=CHROME),
    mat("black_metal", body=BLACK, door=(0.14, 0.14, 0.15), handle=CHROME),
    mat("beige_metal", body=BEIGE, door=(0.85, 0.79, 0.67), handle=DARK_GREY),
)


def _bookshelf(w: float, d: float, h: float, levels: int, divider: bool) -> Assembly:
    """Boards, sides and back only: the books on its boards are instances of their own, stood
    in the model's book rows by the scene (a row from the left of each compartment, the ledge
    beside it free for clutter)."""
    t, plinth = 0.018, 0.07
    inner_w = w - 2 * t
    bottom = plinth + t  # top of the bottom board
    clearance = (h - t - bottom - (levels - 1) * t) / levels
    level_z = [bottom + k * (clearance + t) for k in range(levels)]
    back_y = -d / 2 + 0.006
    shapes = [
        *[box("frame", (t, d, h), (sx * (w / 2 - t / 2), 0, h / 2)) for sx in (-1, 1)],
        box("frame", (inner_w, d, t), (0, 0, h - t / 2)),
        box("frame", (inner_w, d - 0.02, t), (0, -0.01, plinth + t / 2)),
        box("frame", (inner_w, 0.018, plinth), (0, d / 2 - 0.031, plinth / 2)),
        box("back", (inner_w, 0.006, h - plinth), (0, -d / 2 + 0.003, (h + plinth) / 2)),
        *[box("frame", (inner_w, d - 0.02, t), (0, -0.01, z - t / 2)) for z in level_z[1:]],
    ]
    bays = [(-inner_w / 2, inner_w / 2)]
    if divider:
        shapes.append(box("frame", (t, d - 0.02, h - t - bottom),
                          (0, -0.01, (h - t + bottom) / 2)))
        bays = [(-inner_w / 2, -t / 2), (t / 2, inner_w / 2)]
    # Two compartments keep a gap for a lying book and a mug (the accessories).
    gap_slots = [(len(bays) - 1, min(1, levels - 1)), (len(bays) - 1, levels - 1)]
    rng = np.random.default_rng(20240611)  # fixed: how full each row is is the model's design
    rests: list[Rest] = []
    ledges: list[Ledge] = []
    rows: list[BookRow] = []
    for level, z in enumerate(level_z):
        for bay, (x0, x1) in enumerate(bays):
            reserve = (x1 - x0) - 0.30 if (bay, level) in gap_slots else rng.uniform(0.45, 0.70) * (
                x1 - x0)
            fill_end = x0 + 0.005 + reserve
            name = f"shelf_{len(ledges)}"
            # 3 mm off the back panel: books that touch it make settling them slow
            rows.append(BookRow(name, z, (x0 + 0.005, back_y + 0.003, fill_end, back_y + d - 0.06),
                                clearance))
            if (bay, level) in gap_slots:
                rests.append(Rest(((fill_end + x1) / 2, -0.01, z),
                                  ((x1 - fill_end) / 2 - 0.02, (d - 0.02) / 2 - 0.03)))
            # The board beside the books, from the back panel to the board's front edge.
            ledges.append(Ledge(name, z, (fill_end, back_y, x1, d / 2 - 0.02), clearance))
    panels = {
        "side": face("frame", (w / 2, 0, h / 2), PLUS_X, (d / 2 - 0.03, h / 2 - 0.1)),
        "plinth": face("frame", (0, d / 2 - 0.022, plinth / 2), PLUS_Y,
                       (inner_w / 2 - 0.05, plinth / 2 - 0.01)),
        "top": face("frame", (0, 0, h), PLUS_Z, (inner_w / 2 - 0.02, d / 2 - 0.03)),
    }
    return Assembly(tuple(shapes), panels,
                    {"book": partial(book_on, rests[0]), "mug": partial(mug_on, rests[-1])},
                    tuple(ledges), tuple(rows))


@model("bookshelf/tall", placement="wall", mass=35.0, materials=BOOKSHELF_MATERIALS,
       stickers=("side", "plinth"), accessories=("book", "mug"), support=True)
def _bookshelf_tall() -> Assembly:
    return _bookshelf(0.80, 0.30, 1.80, 5, False)


@model("bookshelf/low_wide", placement="wall", mass=30.0, materials=BOOKSHELF_MATERIALS,
       stickers=("side", "plinth"), accessories=("book", "mug"), support=True)
def _bookshelf_low_wide() -> Assembly:
    return _bookshelf(1.20, 0.35, 0.90, 2, True)


def _cabinet(w: float, d: float, h: float, *, fronts: Sequence[tuple[float, float, float, float]],
             knobs: Sequence[tuple[float, float]], bars: Sequence[tuple[float, float]],
             plinth: float, front_panel: tuple[float, float, float, float]) -> Assembly:
    """Box cabinet with door/drawer fronts (x centre, z centre, width, height), round knobs and bar
    handles (x, z) on the fronts; `front_panel` is (x, z, half u, half v) for stickers."""
    body_d = d - 0.045  # fronts and handles take the rest of the depth
    body_y = -d / 2 + body_d / 2
    front_y = -d / 2 + body_d
    shapes = [
        box("body", (w, body_d, h - plinth), (0, body_y, (h + plinth) / 2)),
        *[box("door", (fw, 0.018, fh), (fx, front_y + 0.009, fz)) for fx, fz, fw, fh in fronts],
        *[rod("handle", (kx, front_y + 0.018, kz), (kx, d / 2, kz), 0.012, sections=10)
          for kx, kz in knobs],
        *[box("handle", (0.16, 0.027, 0.018), (bx, front_y + 0.018 + 0.0135, bz))
          for bx, bz in bars],
    ]
    if plinth > 0:
        shapes.append(box("body", (w - 0.04, body_d - 0.04, plinth), (0, body_y - 0.01,
                                                                      plinth / 2), shade=0.7))
    px, pz, pu, pv = front_panel
    panels = {
        "front": face("door", (px, front_y + 0.018, pz), PLUS_Y, (pu, pv)),
        "side": face("body", (w / 2, body_y, (h + plinth) / 2), PLUS_X,
                     (body_d / 2 - 0.04, (h - plinth) / 2 - 0.06)),
        "top": face("body", (0, body_y, h), PLUS_Z, (w / 2 - 0.03, body_d / 2 - 0.03)),
    }
    top = Rest((-(w / 2 - 0.16), body_y - 0.02, h), (0.12, min(0.1, body_d / 2 - 0.05)))
    return Assembly(tuple(shapes), panels,
                    {"mug": partial(mug_on, top), "book": partial(book_on, top)})


@model("cabinet/two_door", placement="wall", mass=35.0, materials=CABINET_MATERIALS,
       stickers=("front", "side"), accessories=("mug", "book"), support=True)
def _cabinet_two_door() -> Assembly:
    w, d, h, plinth = 0.90, 0.47, 0.95, 0.07
    door_h, door_z = h - plinth - 0.01, (h + plinth) / 2
    assembly = _cabinet(
        w, d, h, plinth=plinth,
        fronts=[(sx * w / 4, door_z, w / 2 - 0.004, door_h) for sx in (-1, 1)],
        knobs=[], bars=[], front_panel=(-w / 4 - 0.04, door_z, 0.13, 0.3))
    # Vertical bar handles either side of the gap between the doors.
    handles = tuple(box("handle", (0.012, 0.027, 0.14),
                        (sx * 0.035, d / 2 - 0.0135, door_z + 0.15)) for sx in (-1, 1))
    return Assembly(assembly.shapes + handles, assembly.panels, assembly.accessories)


@model("cabinet/drawers", placement="wall", mass=40.0, materials=CABINET_MATERIALS,
       stickers=("front", "side"), accessories=("mug", "book"), support=True)
def _cabinet_drawers() -> Assembly:
    w, h, plinth, n = 0.80, 0.86, 0.06, 4
    front_h = (h - plinth - 0.01) / n
    zs = [plinth + 0.005 + front_h * (k + 0.5) for k in range(n)]
    return _cabinet(
        w, 0.47, h, plinth=plinth,
        fronts=[(0.0, z, w - 0.01, front_h - 0.006) for z in zs],
        knobs=[(sx * w / 4, z) for z in zs for sx in (-1, 1)], bars=[],
        front_panel=(0.0, zs[-1], 0.1, front_h / 2 - 0.03))


@model("cabinet/filing", placement="wall", mass=30.0, materials=FILING_MATERIALS,
       stickers=("front", "side"), accessories=("mug", "book"), support=True)
def _cabinet_filing() -> Assembly:
    w, h, n = 0.47, 1.02, 3
    front_h = (h - 0.02) / n
    zs = [0.01 + front_h * (k + 0.5) for k in range(n)]
    assembly = _cabinet(
        w, 0.62, h, plinth=0.0,
        fronts=[(0.0, z, w - 0.02, front_h - 0.008) for z in zs],
        knobs=[], bars=[(0.0, z + 0.06) for z in zs],
        front_panel=(0.0, zs[1] - 0.06, 0.15, 0.06))
    label_y = 0.62 / 2 - 0.045 + 0.018 + 0.002
    labels = tuple(box("handle", (0.09, 0.004, 0.04), (0.0, label_y, z + 0.12), shade=1.2)
                   for z in zs)
    return Assembly(assembly.shapes + labels, assembly.panels, assembly.accessories)
