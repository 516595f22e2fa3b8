"""Books standing in a bookshelf's rows: the catalog's bookshelves draw no books, they keep rows
of their boards for them (`BookRow`), and furnishing stands one `book/upright` instance per book
there, each with a size and colour of its own, from the left of the row towards its end, 2 mm
apart, the backs just off the back panel, as far along the row as the preset's `book_rows` says
(0 by default: no books). Every book is then an instance (its own id, pose and mask)
standing exactly on its board: the model does not settle (`settles=False`), so physics keeps it
where it stands, as a static body for what settles beside it, and spends no steps on it."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from simgen import catalog
from simgen.catalog.registry import bounds
from simgen.catalog.shapes import BookRow

UPRIGHT_BOOK = "book/upright"  # stood in rows only: furnishing rules do not scatter it
ROW_GAP = 0.002  # metres between neighbouring books of a row


@dataclass(frozen=True)
class RowBook:
    """One book of a row: its centre (x, y) in the bookshelf's frame, its size (thickness x,
    depth y, height z), its material (cover colour) and a brightness change of that colour."""

    x: float
    y: float
    size: tuple[float, float, float]
    material: str
    shade: float


def instance_book_rows(spec: catalog.ModelSpec, variation: catalog.Variation
                       ) -> tuple[BookRow, ...]:
    """The model's book rows fitted to the instance's size, in its frame (as
    catalog.instance_ledges fits the ledges)."""
    design = catalog.nominal(spec.name)
    if not design.book_rows:
        return ()
    lo, hi = bounds(design.shapes)
    ox, oy, oz = (lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, lo[2]
    gx, gy, gz = np.asarray(catalog.instance_size(spec, variation)) / (hi - lo)
    return tuple(BookRow(row.surface, float((row.z - oz) * gz),
                         (float((row.rect[0] - ox) * gx), float((row.rect[1] - oy) * gy),
                          float((row.rect[2] - ox) * gx), float((row.rect[3] - oy) * gy)),
                         float(row.headroom * gz))
                 for row in design.book_rows)


def row_books(row: BookRow, rng: np.random.Generator, fill: float = 1.0) -> list[RowBook]:
    """The books of one row: widths of 2 to 4.5 cm until the next would pass `fill` of the
    row's length, heights of 55 to 88% of the headroom (at most 32 cm), depths of 60 to 100% of
    the row's."""
    materials = catalog.get_model(UPRIGHT_BOOK).materials
    x0, y0, x1, y1 = row.rect
    x1 = x0 + fill * (x1 - x0)
    books = []
    x = x0
    while True:
        width = float(rng.uniform(0.02, 0.045))
        if x + width > x1:
            return books
        height = min(float(rng.uniform(0.55, 0.88)) * row.headroom, 0.32)
        depth = float(rng.uniform(0.6, 1.0)) * (y1 - y0)
        material = materials[int(rng.integers(len(materials)))]
        shade = float(rng.uniform(0.85, 1.1))
        books.append(RowBook(x + width / 2, y0 + depth / 2, (width, depth, height),
                             material.name, shade))
        x += width + ROW_GAP


def book_variation(book: RowBook) -> catalog.Variation:
    """The upright book's variation that gives it the row book's size and shade (the shade as a
    colour shift of its cover colour)."""
    spec = catalog.get_model(UPRIGHT_BOOK)
    cover = np.asarray(spec.material(book.material).colours["cover"])
    shift = tuple(float(round(c, 4)) for c in (book.shade - 1.0) * cover)
    scale = tuple(float(s / n) for s, n in zip(book.size, spec.size, strict=True))
    return catalog.Variation(colour_shift=shift, scale=scale)
