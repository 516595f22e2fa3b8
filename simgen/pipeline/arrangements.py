"""The registry of arrangements: how the instances of one furnishing rule are laid out. A leaf:
presets validate `arrangement = "..."` against it, the preset help lists it, and simgen.pipeline.furnish
and simgen.pipeline.clutter draw their candidate poses from it (`register_arrangement` adds one).

Three kinds, by where the instances go:

- `floor`: candidate floor poses (x, y, yaw) in the room's inner rectangle (`FloorSite`);
  a `slots` arrangement (rows) yields one fixed set of slots filled in order, the others yield
  `tries` random candidates for each instance;
- `surface`: candidate poses (x, y, yaw) in the frame of a support surface (`SurfaceSite`),
  possibly next to an anchor object (a keyboard in front of its monitor, a mug near a seat);
- `wall`: candidate poses for a wall-mounted object, its back flush with a wall.

Every generator is a pure function of its site and the site's `rng`.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass

import numpy as np

from simgen.geometry import pose_from_xy_yaw
from simgen.scene import Rect

KINDS = ("floor", "surface", "wall")


@dataclass(frozen=True)
class FloorSite:
    """What a floor arrangement may read: the room's usable rectangle, the room's rng and a
    predicate `fits(pose, size)` that says whether an upright box of `size` fits at `pose`."""

    rng: np.random.Generator
    inner: Rect
    fits: Callable[[np.ndarray, tuple[float, float, float]], bool]


@dataclass(frozen=True)
class Anchor:
    """An object that a surface arrangement places next to, in the support's frame: its pose
    (x, y, yaw) and its half extents (x, y) in its own frame."""

    x: float
    y: float
    yaw: float
    half: tuple[float, float]


@dataclass(frozen=True)
class SurfaceSite:
    """A support surface in its own frame: the usable rectangle (x0, y0, x1, y1) after a margin,
    the front of the support at +y (where a user sits), and an optional anchor."""

    rng: np.random.Generator
    rect: tuple[float, float, float, float]
    anchor: Anchor | None = None


@dataclass(frozen=True)
class Arrangement:
    name: str
    kind: str  # one of KINDS ("auto" has kind "any")
    help: str
    poses: Callable[..., Iterator] | None  # None for "auto" (resolved by placement)
    slots: bool = False  # a floor arrangement whose poses are fixed slots filled in order
    needs_anchor: str | None = None  # "per": the anchors are the rule's `per` instances


ARRANGEMENTS: dict[str, Arrangement] = {}


def register_arrangement(arrangement: Arrangement) -> Arrangement:
    if arrangement.name in ARRANGEMENTS:
        raise ValueError(f"arrangement {arrangement.name!r} is registered twice")
    if arrangement.kind not in (*KINDS, "any"):
        raise ValueError(f"arrangement {arrangement.name!r}: kind {arrangement.kind!r} is not one "
                         f"of {', '.join(KINDS)}")
    ARRANGEMENTS[arrangement.name] = arrangement
    return arrangement


def arrangement_names() -> tuple[str, ...]:
    """Every registered arrangement, in registration order."""
    return tuple(ARRANGEMENTS)


def get_arrangement(name: str) -> Arrangement:
    try:
        return ARRANGEMENTS[name]
    except KeyError:
        raise ValueError(f"unknown arrangement {name!r}; known: "
                         f"{', '.join(ARRANGEMENTS)}") from None


def arrangements_help() -> str:
    """One line listing every arrangement and what it does (for --help and docs)."""
    return "; ".join(f"{a.name}: {a.help}" for a in ARRANGEMENTS.values())


# Placement of a model -> the arrangement "auto" means for it (floor rules with few desks: wall).
AUTO_BY_PLACEMENT = {"wall": "wall", "table": "centre", "desk": "rows", "surface": "scatter",
                     "wall_mounted": "wall_mounted"}


def resolve_auto(placement: str, count: int) -> str:
    """The arrangement `auto` stands for, given the model's placement and the rule's count."""
    if placement == "desk" and count < 3:
        return "wall"
    return AUTO_BY_PLACEMENT.get(placement, "free")


# --- floor ------------------------------------------------------------------------------------


def wall_poses(site: FloorSite, size: tuple[float, float, float], tries: int) -> Iterator:
    """Back against a random wall (front, +y in the object frame, faces the room)."""
    r = site.inner
    _, depth, _ = size
    for _ in range(tries):
        side = int(site.rng.integers(4))
        u = float(site.rng.uniform(0.0, 1.0))
        off = depth / 2 + 0.005
        if side == 0:
            yield pose_from_xy_yaw(r.x0 + u * r.width, r.y0 + off, 0.0, 0.0)
        elif side == 1:
            yield pose_from_xy_yaw(r.x0 + u * r.width, r.y1 - off, 0.0, np.pi)
        elif side == 2:
            yield pose_from_xy_yaw(r.x1 - off, r.y0 + u * r.depth, 0.0, np.pi / 2)
        else:
            yield pose_from_xy_yaw(r.x0 + off, r.y0 + u * r.depth, 0.0, -np.pi / 2)


def free_poses(site: FloorSite, size: tuple[float, float, float], tries: int,
               corner_bias: float = 0.6) -> Iterator:
    """Anywhere, most often near a corner, at any yaw."""
    r = site.inner
    for _ in range(tries):
        if site.rng.random() < corner_bias:
            cx = r.x0 + 0.4 if site.rng.random() < 0.5 else r.x1 - 0.4
            cy = r.y0 + 0.4 if site.rng.random() < 0.5 else r.y1 - 0.4
            x, y = cx + site.rng.normal(0, 0.3), cy + site.rng.normal(0, 0.3)
        else:
            x, y = site.rng.uniform(r.x0, r.x1), site.rng.uniform(r.y0, r.y1)
        yield pose_from_xy_yaw(float(x), float(y), 0.0, float(site.rng.uniform(-np.pi, np.pi)))


def centre_poses(site: FloorSite, size: tuple[float, float, float], tries: int) -> Iterator:
    """At the room centre (then near it), along the room's long side."""
    cx, cy = site.inner.centre
    base_yaw = 0.0 if site.inner.width >= site.inner.depth else np.pi / 2
    for i in range(tries):
        s = 0.0 if i == 0 else 0.4
        yield pose_from_xy_yaw(cx + float(site.rng.normal(0, s)),
                               cy + float(site.rng.normal(0, s)), 0.0, base_yaw)


def row_grid(inner: Rect, size: tuple[float, float, float], along_x: bool, flip: bool
             ) -> list[np.ndarray]:
    """Desk slots in rows all facing the same way. Each row leaves room for its chairs and
    an aisle behind them, and the rows stop short of the walls so the aisles connect."""
    w, d, _ = size
    end_gap, chair_and_aisle = 1.0, 1.9
    r = inner
    length, span = (r.width, r.depth) if along_x else (r.depth, r.width)
    usable = length - 2 * end_gap
    per_row = max(int((usable + 0.05) // (w + 0.05)), 1)
    pitch_row = d + chair_and_aisle
    rows = max(int((span - 0.3) // pitch_row), 1)
    poses = []
    for j in range(rows):
        for i in range(per_row):
            a = end_gap + (i + 0.5) * (usable / per_row)
            b = 0.3 + d / 2 + j * pitch_row
            if along_x:  # desks face +y (or -y when flipped, rows from the far wall)
                y, yaw = (r.y1 - b, np.pi) if flip else (r.y0 + b, 0.0)
                poses.append(pose_from_xy_yaw(r.x0 + a, y, 0.0, yaw))
            else:
                x, yaw = (r.x0 + b, -np.pi / 2) if flip else (r.x1 - b, np.pi / 2)
                poses.append(pose_from_xy_yaw(x, r.y0 + a, 0.0, yaw))
    return poses


def row_poses(site: FloorSite, size: tuple[float, float, float], tries: int) -> Iterator:
    """The row grid (of four orientations) with the most slots clear of doors and walls, each
    desk counted with the 0.9 m chair zone in front of it."""
    w, d, h = size
    with_chair = (w, d + 0.9, h)

    def free_slots(poses: list[np.ndarray]) -> int:
        shift = np.eye(4)
        shift[1, 3] = 0.45  # the box of desk + chair zone is centred 0.45 m in front
        return sum(site.fits(pose @ shift, with_chair) for pose in poses)

    grids = [row_grid(site.inner, size, ax, fl) for ax in (True, False) for fl in (False, True)]
    yield from max(grids, key=free_slots)


# --- surfaces ---------------------------------------------------------------------------------


def _uniform(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(rng.uniform(lo, hi)) if hi > lo else (lo + hi) / 2


def scatter_poses(site: SurfaceSite, half: tuple[float, float], tries: int) -> Iterator:
    """Anywhere on the surface: every other try square to its edges (a small turn), the others
    at any yaw (the object's bounding circle kept inside)."""
    x0, y0, x1, y1 = site.rect
    radius = float(np.hypot(*half))
    for k in range(tries):
        if k % 2 == 0:  # square to the support's edges, as most things are put down
            quarter = int(site.rng.integers(4))
            hx, hy = (half if quarter % 2 == 0 else half[::-1])
            hx, hy = hx + 0.1 * hy, hy + 0.1 * hx  # the small turn below
            yield (_uniform(site.rng, x0 + hx, x1 - hx), _uniform(site.rng, y0 + hy, y1 - hy),
                   quarter * np.pi / 2 + float(site.rng.normal(0, 0.05)))
        else:
            yield (_uniform(site.rng, x0 + radius, x1 - radius),
                   _uniform(site.rng, y0 + radius, y1 - radius),
                   float(site.rng.uniform(-np.pi, np.pi)))


def back_poses(site: SurfaceSite, half: tuple[float, float], tries: int) -> Iterator:
    """Along the back edge (-y), facing the front: a monitor, a printer, a desk lamp."""
    x0, y0, x1, y1 = site.rect
    slack = 0.02  # room for the small turn
    for k in range(tries):
        spread = 0.15 if k < tries // 4 else 1.0  # centred first, then anywhere along the edge
        cx = (x0 + x1) / 2
        x = cx + spread * _uniform(site.rng, x0 + half[0] + slack - cx, x1 - half[0] - slack - cx)
        y = y0 + half[1] + slack + (0.0 if k < tries // 4 else _uniform(site.rng, 0.0, 0.1))
        yield x, y, float(site.rng.normal(0, 0.05))


def front_poses(site: SurfaceSite, half: tuple[float, float], tries: int) -> Iterator:
    """Near the front edge (+y), facing the user: a laptop, a book, a phone."""
    x0, y0, x1, y1 = site.rect
    slack = float(np.hypot(*half)) - min(half)  # room for the turn
    for k in range(tries):
        yield (_uniform(site.rng, x0 + half[0] + slack, x1 - half[0] - slack),
               y1 - half[1] - slack - _uniform(site.rng, 0.0, 0.12 + 0.01 * k),
               float(site.rng.normal(0, 0.2)))


def _anchor_frame(anchor: Anchor, u: float, v: float) -> tuple[float, float]:
    c, s = np.cos(anchor.yaw), np.sin(anchor.yaw)
    return anchor.x + c * u - s * v, anchor.y + s * u + c * v


def front_of_poses(site: SurfaceSite, half: tuple[float, float], tries: int) -> Iterator:
    """In front of the anchor (its +y side), centred on it, facing the same way: a keyboard in
    front of its monitor."""
    a = site.anchor
    assert a is not None
    for k in range(tries):
        gap = 0.06 + 0.02 * k
        u = float(site.rng.normal(0, 0.02))
        x, y = _anchor_frame(a, u, a.half[1] + gap + half[1])
        yield x, y, a.yaw + float(site.rng.normal(0, 0.04))


def right_of_poses(site: SurfaceSite, half: tuple[float, float], tries: int) -> Iterator:
    """Beside the anchor on its right (the user's right: -x of a +y-facing object), level
    with it: a mouse beside its keyboard."""
    a = site.anchor
    assert a is not None
    for k in range(tries):
        gap = 0.04 + 0.02 * k
        x, y = _anchor_frame(a, -(a.half[0] + gap + half[0]), float(site.rng.normal(0, 0.015)))
        yield x, y, a.yaw + float(site.rng.normal(0, 0.15))


def near_seat_poses(site: SurfaceSite, half: tuple[float, float], tries: int) -> Iterator:
    """At the edge of the surface nearest the anchor (a seat at the table), a hand's reach in:
    a mug or a bottle in front of each chair."""
    a = site.anchor
    assert a is not None
    x0, y0, x1, y1 = site.rect
    radius = float(np.hypot(*half))
    for k in range(tries):
        reach = 0.1 + 0.01 * k
        spread = 0.08 + 0.01 * k  # then further to the side (a keyboard may be in the way)
        x = float(np.clip(a.x + site.rng.normal(0, spread), x0 + radius, x1 - radius))
        y = float(np.clip(a.y + site.rng.normal(0, spread), y0 + radius, y1 - radius))
        # Pull in from the nearest edge by `reach`.
        edges = {"x0": x - x0, "x1": x1 - x, "y0": y - y0, "y1": y1 - y}
        nearest = min(edges, key=edges.__getitem__)
        if nearest == "x0":
            x = min(x0 + radius + reach, (x0 + x1) / 2)
        elif nearest == "x1":
            x = max(x1 - radius - reach, (x0 + x1) / 2)
        elif nearest == "y0":
            y = min(y0 + radius + reach, (y0 + y1) / 2)
        else:
            y = max(y1 - radius - reach, (y0 + y1) / 2)
        yield x, y, float(site.rng.uniform(-np.pi, np.pi))


# --- walls ------------------------------------------------------------------------------------


def wall_mounted_poses(site: FloorSite, size: tuple[float, float, float], tries: int) -> Iterator:
    """Back flush with a random wall (`site.inner` is the walls' inner faces); the caller sets the
    height from the model's mount height."""
    r = site.inner
    w, depth, _ = size
    for _ in range(tries):
        side = int(site.rng.integers(4))
        off = depth / 2 + 0.001
        if side < 2:
            x = _uniform(site.rng, r.x0 + w / 2 + 0.1, r.x1 - w / 2 - 0.1)
            yield (pose_from_xy_yaw(x, r.y0 + off, 0.0, 0.0) if side == 0
                   else pose_from_xy_yaw(x, r.y1 - off, 0.0, np.pi))
        else:
            y = _uniform(site.rng, r.y0 + w / 2 + 0.1, r.y1 - w / 2 - 0.1)
            yield (pose_from_xy_yaw(r.x1 - off, y, 0.0, np.pi / 2) if side == 2
                   else pose_from_xy_yaw(r.x0 + off, y, 0.0, -np.pi / 2))


for _arrangement in (
    Arrangement("auto", "any", "by the model's placement (wall items on walls, tables at the "
                "centre, three or more desks in rows, small objects scattered on their support)",
                None),
    Arrangement("rows", "floor", "rows of slots facing one way, aisles between", row_poses,
                slots=True),
    Arrangement("wall", "floor", "standing with the back to a wall", wall_poses),
    Arrangement("centre", "floor", "at the room centre", centre_poses),
    Arrangement("free", "floor", "anywhere, most often near a corner", free_poses),
    Arrangement("scatter", "surface", "anywhere on the support's top", scatter_poses),
    Arrangement("back", "surface", "along the back edge of the support, facing front",
                back_poses),
    Arrangement("front", "surface", "near the front edge of the support", front_poses),
    Arrangement("front_of", "surface", "in front of each `per` instance, on its support",
                front_of_poses, needs_anchor="per"),
    Arrangement("right_of", "surface", "to the right of each `per` instance, on its support",
                right_of_poses, needs_anchor="per"),
    Arrangement("near_seat", "surface", "on the table or desk each `per` seat faces, in "
                "front of the seat", near_seat_poses, needs_anchor="per"),
    Arrangement("wall_mounted", "wall", "hung on a wall at the model's mount height, clear of "
                "doors and furniture", wall_mounted_poses),
):
    register_arrangement(_arrangement)
