"""Shelf items: books lying flat, books standing upright in a bookshelf's rows, stacks of books and
storage boxes. A lying book's spine is at -x, an upright book's at +y (out of the shelf); a box's
front (its label) is at +y."""

from __future__ import annotations

from collections.abc import Sequence
from functools import partial

import numpy as np

from simgen.catalog.accessories import BOOK_COLOURS, book_on, mug_on, pick
from simgen.catalog.model import RGB
from simgen.catalog.palette import BLACK, DARK_GREY, GREY, WHITE, mat
from simgen.catalog.registry import model
from simgen.catalog.shapes import (
    PLUS_X,
    PLUS_Y,
    PLUS_Z,
    Assembly,
    Rest,
    Shape,
    box,
    face,
    rot_z,
)

PAGES: RGB = (0.93, 0.91, 0.85)
BOOK_MATERIALS = (
    mat("red_cloth", cover=(0.58, 0.12, 0.12), pages=PAGES),
    mat("blue_cloth", cover=(0.13, 0.24, 0.48), pages=PAGES),
    mat("green_cloth", cover=(0.15, 0.38, 0.22), pages=PAGES),
    mat("black", cover=(0.11, 0.11, 0.12), pages=(0.90, 0.89, 0.84)),
)
STACK_MATERIALS = (
    mat("warm", cover_a=(0.62, 0.14, 0.12), cover_b=(0.85, 0.66, 0.22), pages=PAGES),
    mat("cool", cover_a=(0.14, 0.26, 0.50), cover_b=(0.20, 0.50, 0.45), pages=PAGES),
    mat("mono", cover_a=(0.12, 0.12, 0.13), cover_b=(0.62, 0.62, 0.60), pages=PAGES),
)
BOX_MATERIALS = (
    mat("grey_plastic", body=GREY, lid=DARK_GREY, label=WHITE, slot=BLACK),
    mat("white_plastic", body=WHITE, lid=(0.82, 0.82, 0.80), label=(0.95, 0.85, 0.30),
        slot=DARK_GREY),
    mat("kraft", body=(0.70, 0.55, 0.38), lid=(0.66, 0.50, 0.34), label=WHITE,
        slot=(0.20, 0.15, 0.10)),
)
RIBBON_COLOURS: tuple[RGB, ...] = ((0.75, 0.10, 0.12), (0.10, 0.20, 0.55), (0.85, 0.70, 0.20))


# --------------------------------------------------------------------------------------------
# Books


def _book(size: Sequence[float], board: float, *, cover: str = "cover",
          at: Sequence[float] = (0.0, 0.0, 0.0), yaw: float = 0.0) -> list[Shape]:
    """A book lying flat: two boards and a spine of `cover`, pages set back from the edges."""
    w, d, t = size
    inset = 2 * board + 0.0005
    rotation = rot_z(yaw)
    offset = np.asarray(at, dtype=np.float64)

    def part(role: str, extent: tuple[float, float, float], centre: tuple[float, float, float]
             ) -> Shape:
        return box(role, extent, rotation @ np.asarray(centre) + offset, rotation=rotation)

    pages_w = w - board - inset
    return [
        part(cover, (w, d, board), (0, 0, board / 2)),
        part(cover, (w, d, board), (0, 0, t - board / 2)),
        part(cover, (board, d, t), (-w / 2 + board / 2, 0, t / 2)),
        part("pages", (pages_w, d - 2 * inset, t - 2 * board), (-w / 2 + board + pages_w / 2, 0, t / 2)),
    ]


def _bookmark(size: Sequence[float], rng: np.random.Generator) -> list[Shape]:
    """A ribbon between the pages whose tail shows past the front edge."""
    w, d, t = size
    x = rng.uniform(-0.3, 0.3) * w
    z = t * rng.uniform(0.35, 0.65)
    return [box("accessory", (0.006, 0.03, 0.0008), (x, d / 2 - 0.01, z),
                rgb=pick(rng, RIBBON_COLOURS))]


def _lying_book(size: tuple[float, float, float], board: float) -> Assembly:
    w, d, t = size
    panels = {
        "top": face("cover", (0, 0, t), PLUS_Z, (w / 2 - 0.02, d / 2 - 0.03)),
        "spine": face("cover", (-w / 2, 0, t / 2), (-1.0, 0.0, 0.0), (d / 2 - 0.02, t / 2 - 0.003)),
    }
    return Assembly(tuple(_book(size, board)), panels, {"bookmark": partial(_bookmark, size)})


@model("book/hardcover", placement="surface", mass=0.9, materials=BOOK_MATERIALS,
       stickers=("top", "spine"), accessories=("bookmark",))
def _book_hardcover() -> Assembly:
    return _lying_book((0.17, 0.24, 0.032), 0.003)


@model("book/paperback", placement="surface", mass=0.35, materials=BOOK_MATERIALS,
       stickers=("top", "spine"), accessories=("bookmark",))
def _book_paperback() -> Assembly:
    return _lying_book((0.13, 0.20, 0.022), 0.0012)


# An upright book's colours: the bookshelf rows' cover colours, each a material.
UPRIGHT_BOOK_MATERIALS = tuple(mat(f"cover_{k}", cover=rgb, pages=PAGES)
                               for k, rgb in enumerate(BOOK_COLOURS))
UPRIGHT_BOOK_SIZE = (0.03, 0.20, 0.24)  # thickness x, depth y, height z: rows scale it per book


@model("book/upright", placement="surface", mass=0.5, materials=UPRIGHT_BOOK_MATERIALS,
       stickers=("spine",), accessories=(), settles=False)
def _book_upright() -> Assembly:
    """A book standing on its bottom edge: covers at -x and +x, the spine at +y facing out of
    the shelf, the pages set back from the other three edges."""
    t, d, h = UPRIGHT_BOOK_SIZE
    board = 0.002
    inset = board + 0.002
    pages_d = d - board - inset
    shapes = (
        *[box("cover", (board, d, h), (sx * (t / 2 - board / 2), 0, h / 2)) for sx in (-1, 1)],
        box("cover", (t - 2 * board, board, h), (0, d / 2 - board / 2, h / 2)),
        box("pages", (t - 2 * board, pages_d, h - 2 * inset),
            (0, d / 2 - board - pages_d / 2, h / 2)),
    )
    panels = {"spine": face("cover", (0, d / 2, h / 2), PLUS_Y, (t / 2 - 0.004, h / 2 - 0.03))}
    return Assembly(shapes, panels)


def _book_stack(count: int, seed: int) -> Assembly:
    """Books of different sizes, the middle ones turned a little; the bottom and top books lie
    square and centred (panels and the rest for a mug are on them)."""
    rng = np.random.default_rng(seed)  # fixed: the stack is one design
    shapes: list[Shape] = []
    z = 0.0
    sizes = []
    for k in range(count):
        w = rng.uniform(0.17, 0.20) if k == 0 else rng.uniform(0.14, 0.18)
        size = (w, w * rng.uniform(1.3, 1.45), rng.uniform(0.018, 0.04))
        square = k in (0, count - 1)
        yaw = 0.0 if square else rng.uniform(-0.12, 0.12)
        shift = (0.0, 0.0) if square else tuple(rng.uniform(-0.01, 0.01, size=2))
        shapes += _book(size, 0.003, cover="cover_a" if k % 2 == 0 else "cover_b",
                        at=(*shift, z), yaw=yaw)
        sizes.append(size)
        z += size[2]
    (w0, d0, t0), (wt, dt, _) = sizes[0], sizes[-1]
    top_role = "cover_a" if (count - 1) % 2 == 0 else "cover_b"
    panels = {
        "top": face(top_role, (0, 0, z), PLUS_Z, (wt / 2 - 0.02, dt / 2 - 0.03)),
        "spine": face("cover_a", (-w0 / 2, 0, t0 / 2), (-1.0, 0.0, 0.0), (d0 / 2 - 0.02, t0 / 2 - 0.003)),
    }
    top = Rest((0, 0, z), (wt / 2 - 0.02, dt / 2 - 0.03))
    return Assembly(tuple(shapes), panels, {"mug": partial(mug_on, top)})


@model("book_stack/three", placement="surface", mass=2.2, materials=STACK_MATERIALS,
       stickers=("top", "spine"), accessories=("mug",))
def _book_stack_three() -> Assembly:
    return _book_stack(3, 31)


@model("book_stack/five", placement="surface", mass=3.6, materials=STACK_MATERIALS,
       stickers=("top", "spine"), accessories=("mug",))
def _book_stack_five() -> Assembly:
    return _book_stack(5, 57)


# --------------------------------------------------------------------------------------------
# Storage boxes


@model("storage_box/lidded", placement="surface", mass=1.5, materials=BOX_MATERIALS,
       stickers=("front", "side", "top"), accessories=("book", "mug"), support=True)
def _storage_box_lidded() -> Assembly:
    w, d, h, lid_t = 0.40, 0.30, 0.22, 0.03
    top = h + lid_t - 0.005  # the lid sits 5 mm down over the body
    shapes = [
        box("body", (w, d, h), (0, 0, h / 2)),
        box("lid", (w + 0.01, d + 0.01, lid_t), (0, 0, top - lid_t / 2)),
        box("label", (0.10, 0.003, 0.05), (0.1, d / 2 + 0.0015, h / 2)),
    ]
    panels = {
        "front": face("body", (-0.1, d / 2, 0.1), PLUS_Y, (0.08, 0.06)),
        "side": face("body", (w / 2, 0, 0.1), PLUS_X, (0.1, 0.07)),
        "top": face("lid", (0, 0, top), PLUS_Z, (0.15, 0.1)),
    }
    lid = Rest((-0.06, 0, top), (0.12, 0.1))
    return Assembly(tuple(shapes), panels,
                    {"book": partial(book_on, lid), "mug": partial(mug_on, lid)})


@model("storage_box/crate", placement="free", mass=2.0, materials=BOX_MATERIALS,
       stickers=("front", "side"), accessories=("book",))
def _storage_box_crate() -> Assembly:
    w, d, h, t = 0.45, 0.32, 0.26, 0.012
    shapes = [
        box("body", (w, d, t), (0, 0, t / 2)),
        *[box("body", (w, t, h), (0, sy * (d / 2 - t / 2), h / 2)) for sy in (-1, 1)],
        *[box("body", (t, d - 2 * t, h), (sx * (w / 2 - t / 2), 0, h / 2)) for sx in (-1, 1)],
        *[box("slot", (0.002, 0.1, 0.03), (sx * (w / 2 + 0.001), 0, h - 0.05)) for sx in (-1, 1)],
    ]
    panels = {
        "front": face("body", (0, d / 2, 0.45 * h), PLUS_Y, (0.16, 0.08)),
        "side": face("body", (w / 2, 0, 0.08), PLUS_X, (0.1, 0.05)),
    }
    floor = Rest((0, 0, t), (w / 2 - t - 0.03, d / 2 - t - 0.03))
    return Assembly(tuple(shapes), panels, {"book": partial(book_on, floor)})
