"""Accessories: objects that an instance's variation may add (a cushion on a seat, a mug or a
book on a top, a cable, a bin liner, a plant label, a marker). They have fixed colours of their
own, not the model's palette, and each takes the generator seeded by the variation."""

from __future__ import annotations

import math
from collections.abc import Sequence
from functools import cache

import numpy as np
import trimesh

from simgen.catalog.model import RGB, Vec3
from simgen.catalog.shapes import (
    ROUND_SECTIONS,
    Rest,
    Shape,
    box,
    cylinder,
    ellipsoid,
    placed,
    rod,
    rot_x,
    rot_z,
)

CUSHION_COLOURS: tuple[RGB, ...] = (
    (0.78, 0.25, 0.22), (0.93, 0.80, 0.35), (0.30, 0.55, 0.62), (0.55, 0.38, 0.62),
    (0.90, 0.88, 0.82), (0.35, 0.55, 0.30))
BOOK_COLOURS: tuple[RGB, ...] = (
    (0.62, 0.12, 0.12), (0.12, 0.24, 0.48), (0.14, 0.40, 0.22), (0.85, 0.72, 0.25),
    (0.90, 0.88, 0.84), (0.12, 0.12, 0.14), (0.52, 0.32, 0.18), (0.80, 0.42, 0.15),
    (0.42, 0.22, 0.45), (0.30, 0.58, 0.66))
MUG_COLOURS: tuple[RGB, ...] = (
    (0.95, 0.95, 0.93), (0.80, 0.15, 0.15), (0.15, 0.30, 0.60), (0.20, 0.20, 0.22),
    (0.95, 0.75, 0.20))
CABLE_COLOURS: tuple[RGB, ...] = ((0.05, 0.05, 0.05), (0.92, 0.92, 0.90), (0.35, 0.35, 0.36))
BAG_COLOURS: tuple[RGB, ...] = ((0.06, 0.06, 0.07), (0.60, 0.62, 0.64), (0.90, 0.90, 0.88))
TAG_COLOURS: tuple[RGB, ...] = ((0.96, 0.96, 0.94), (0.98, 0.85, 0.20), (0.40, 0.75, 0.95))
MARKER_COLOURS: tuple[RGB, ...] = (
    (0.85, 0.10, 0.10), (0.10, 0.25, 0.80), (0.08, 0.08, 0.08), (0.10, 0.60, 0.20))
COFFEE = (0.23, 0.13, 0.07)
STICK = (0.55, 0.45, 0.30)


def pick(rng: np.random.Generator, colours: Sequence[RGB]) -> RGB:
    return colours[int(rng.integers(len(colours)))]


def spot_in(rest: Rest, rng: np.random.Generator, extent_x: float, extent_y: float
            ) -> tuple[float, float]:
    """A random centre that keeps an object of the given xy extent inside the rest."""
    free_x = max(rest.half[0] - extent_x / 2.0, 0.0)
    free_y = max(rest.half[1] - extent_y / 2.0, 0.0)
    return (rest.centre[0] + rng.uniform(-free_x, free_x),
            rest.centre[1] + rng.uniform(-free_y, free_y))


def yawed_extent(size_x: float, size_y: float, yaw: float) -> tuple[float, float]:
    c, s = abs(math.cos(yaw)), abs(math.sin(yaw))
    return size_x * c + size_y * s, size_x * s + size_y * c


def cushion_on(rest: Rest, rng: np.random.Generator) -> list[Shape]:
    rx = min(rest.half[0], 0.22) * rng.uniform(0.6, 0.9)
    ry = min(rest.half[1], 0.22) * rng.uniform(0.6, 0.9)
    rz = rng.uniform(0.03, 0.045)
    yaw = rng.uniform(-0.4, 0.4)
    x, y = spot_in(rest, rng, *yawed_extent(2 * rx, 2 * ry, yaw))
    centre = (x, y, rest.centre[2] + 0.9 * rz)  # sinks in a little
    return [ellipsoid("accessory", (rx, ry, rz), centre, rotation=rot_z(yaw),
                      rgb=pick(rng, CUSHION_COLOURS))]


def book_on(rest: Rest, rng: np.random.Generator) -> list[Shape]:
    yaw = rng.uniform(-0.5, 0.5)
    size_x = min(rng.uniform(0.15, 0.24), 1.6 * rest.half[0])
    size_y = min(rng.uniform(0.20, 0.28), 1.6 * rest.half[1])
    thickness = rng.uniform(0.02, 0.045)
    x, y = spot_in(rest, rng, *yawed_extent(size_x, size_y, yaw))
    return [box("accessory", (size_x, size_y, thickness),
                (x, y, rest.centre[2] + thickness / 2), rotation=rot_z(yaw),
                rgb=pick(rng, BOOK_COLOURS))]


@cache
def mug_handle_template() -> tuple[np.ndarray, np.ndarray]:
    torus = trimesh.creation.torus(major_radius=0.024, minor_radius=0.006, major_sections=8,
                                   minor_sections=6)
    vertices = np.array(torus.vertices) @ rot_x(math.pi / 2).T  # ring in the x-z plane
    faces = np.array(torus.faces, dtype=np.int64)
    vertices.setflags(write=False)
    faces.setflags(write=False)
    return vertices, faces


def mug_on(rest: Rest, rng: np.random.Generator) -> list[Shape]:
    radius, height = 0.04, rng.uniform(0.085, 0.105)
    x, y = spot_in(rest, rng, 2 * radius + 0.06, 2 * radius + 0.06)
    z = rest.centre[2]
    colour = pick(rng, MUG_COLOURS)
    yaw = rng.uniform(0.0, 2.0 * math.pi)
    handle_vertices, handle_faces = mug_handle_template()
    handle_centre = (x + (radius + 0.008) * math.cos(yaw), y + (radius + 0.008) * math.sin(yaw),
                     z + height / 2)
    handle = Shape("accessory", placed(handle_vertices, (1, 1, 1), rot_z(yaw), handle_centre),
                   handle_faces, rgb=colour)
    return [
        cylinder("accessory", radius, z, z + height, (x, y), sections=12, rgb=colour),
        cylinder("accessory", radius - 0.005, z + height, z + height + 0.001, (x, y),
                 sections=12, rgb=COFFEE),
        handle,
    ]


def cable_along(path: Sequence[Vec3], rng: np.random.Generator, radius: float = 0.004,
                wander: float = 0.01) -> list[Shape]:
    """A cable through `path`; inner points wander in x/y so that no two cables match."""
    points = np.array(path, dtype=np.float64)
    points[1:-1, :2] += rng.uniform(-wander, wander, size=(len(points) - 2, 2))
    colour = pick(rng, CABLE_COLOURS)
    shapes = [rod("accessory", a, b, radius, sections=6, rgb=colour)
              for a, b in zip(points[:-1], points[1:], strict=True)]
    shapes += [ellipsoid("accessory", (radius, radius, radius), p, subdivisions=0, rgb=colour)
               for p in points[1:-1]]
    return shapes


def bag_round(radius: float, z0: float, z1: float, rng: np.random.Generator) -> list[Shape]:
    """A bin liner folded over a round rim: a thin open ring, so the inside stays visible."""
    ring = trimesh.creation.annulus(r_min=radius, r_max=radius + 0.002, height=z1 - z0,
                                    sections=ROUND_SECTIONS)
    vertices = np.array(ring.vertices) + (0.0, 0.0, (z0 + z1) / 2)
    return [Shape("accessory", vertices, np.array(ring.faces, dtype=np.int64),
                  rgb=pick(rng, BAG_COLOURS))]


def bag_square(size: float, z0: float, z1: float, rng: np.random.Generator) -> list[Shape]:
    return [box("accessory", (size, size, z1 - z0), (0.0, 0.0, (z0 + z1) / 2),
                rgb=pick(rng, BAG_COLOURS))]


def plant_tag(rest: Rest, height: float, rng: np.random.Generator) -> list[Shape]:
    """A plant label on a stick, pushed into the soil, sized to the plant."""
    label_w, label_h = 0.4 * height, 0.25 * height
    x, y = spot_in(rest, rng, label_w, 0.01)
    z = rest.centre[2]
    return [
        rod("accessory", (x, y, z - 0.01), (x, y, z + height), 0.003, sections=6, rgb=STICK),
        box("accessory", (label_w, 0.004, label_h), (x, y + 0.004, z + height - label_h),
            rgb=pick(rng, TAG_COLOURS)),
    ]


def marker_on(rest: Rest, rng: np.random.Generator) -> list[Shape]:
    length, radius = 0.13, 0.009
    x, y = spot_in(rest, rng, length, 2 * radius)
    z = rest.centre[2] + radius
    colour = pick(rng, MARKER_COLOURS)
    body = (0.92, 0.92, 0.92)
    return [
        rod("accessory", (x - length / 2, y, z), (x + length / 3, y, z), radius, rgb=body),
        rod("accessory", (x + length / 3, y, z), (x + length / 2, y, z), radius, rgb=colour),
    ]



NOTE_COLOURS: tuple[RGB, ...] = (
    (0.99, 0.93, 0.35), (0.98, 0.62, 0.75), (0.55, 0.85, 0.95), (0.70, 0.92, 0.45))
PAPER = (0.96, 0.96, 0.94)


def note_on(rest: Rest, rng: np.random.Generator) -> list[Shape]:
    """A sticky note lying flat."""
    side = min(rng.uniform(0.045, 0.076), 1.6 * min(rest.half))
    yaw = rng.uniform(-0.3, 0.3)
    x, y = spot_in(rest, rng, *yawed_extent(side, side, yaw))
    return [box("accessory", (side, side, 0.001), (x, y, rest.centre[2] + 0.0005),
                rotation=rot_z(yaw), rgb=pick(rng, NOTE_COLOURS))]


def paper_on(rest: Rest, rng: np.random.Generator) -> list[Shape]:
    """A few sheets of paper, A4 where they fit."""
    size_x, size_y = min(0.21, 1.6 * rest.half[0]), min(0.297, 1.6 * rest.half[1])
    thickness = rng.uniform(0.001, 0.008)
    yaw = rng.uniform(-0.15, 0.15)
    x, y = spot_in(rest, rng, *yawed_extent(size_x, size_y, yaw))
    return [box("accessory", (size_x, size_y, thickness), (x, y, rest.centre[2] + thickness / 2),
                rotation=rot_z(yaw), rgb=PAPER)]
