"""Building an instance: the model's design fitted to its size times the variation's scale,
coloured by a material and the variation's shift, plus the variation's decorations."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh

from simgen.catalog import registry
from simgen.catalog.model import RGB, Material, ModelSpec, Part, Variation, Vec3
from simgen.catalog.palette import clip_rgb
from simgen.catalog.shapes import Assembly, Ledge, Shape
from simgen.catalog.variation import decorations

# A screen is dark glass and a bulb is light: neither takes the instance's palette shift.
UNSHIFTED_ROLES = frozenset({"screen", "bulb"})


def instance_size(model: ModelSpec, variation: Variation) -> Vec3:
    """Bounding-box extent of an instance's body (decorations aside)."""
    return tuple(s * k for s, k in zip(model.size, variation.scale, strict=True))  # type: ignore


def instance_support_height(model: ModelSpec, variation: Variation) -> float | None:
    if model.support_height is None:
        return None
    return model.support_height * variation.scale[2]


def instance_ledges(model: ModelSpec, variation: Variation) -> tuple[Ledge, ...]:
    """The model's inner surfaces (shelf boards, a seat) fitted to the instance's size, in its
    frame."""
    design = registry.nominal(model.name)
    if not design.ledges:
        return ()
    (ox, oy, oz), (gx, gy, gz) = _fit(design, instance_size(model, variation))
    return tuple(Ledge(ledge.name, float((ledge.z - oz) * gz),
                       (float((ledge.rect[0] - ox) * gx), float((ledge.rect[1] - oy) * gy),
                        float((ledge.rect[2] - ox) * gx), float((ledge.rect[3] - oy) * gy)),
                       float(ledge.headroom * gz))
                 for ledge in design.ledges)


def _fit(design: Assembly, target: Vec3) -> tuple[np.ndarray, np.ndarray]:
    """(origin, gain) of the per-axis map p -> (p - origin) * gain that puts the body's bounding
    box at exactly `target`, centred in x/y, bottom at z = 0."""
    lo, hi = registry.bounds(design.shapes)
    origin = np.array(((lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, lo[2]))
    return origin, np.asarray(target, dtype=np.float64) / (hi - lo)


def _body_colour(shape: Shape, material: Material, shift: np.ndarray) -> RGB:
    if shape.rgb is not None:
        base = np.asarray(shape.rgb)
    else:
        try:
            base = np.asarray(material.colours[shape.role])
        except KeyError:
            raise ValueError(f"material {material.name!r} has no colour for part role "
                             f"{shape.role!r}") from None
    if shape.role in UNSHIFTED_ROLES:
        return clip_rgb(base * shape.shade)
    return clip_rgb(base * shape.shade + shift)


def build_parts(model: ModelSpec, material: str, variation: Variation) -> tuple[Part, ...]:
    """The instance as coloured parts in the model frame (body parts first, then decorations)."""
    if not registry.is_registered(model.name):
        raise ValueError(f"unknown model {model.name!r}; known: {', '.join(registry.list_models())}")
    palette = model.material(material)
    design = registry.nominal(model.name)
    shift = np.asarray(variation.colour_shift)
    origin, gain = _fit(design, instance_size(model, variation))
    body = [(shape, _body_colour(shape, palette, shift)) for shape in design.shapes]
    extra = [(shape, shape.rgb) for shape in decorations(model, design, palette, shift, variation)]
    return tuple(Part(shape.role, (shape.vertices - origin) * gain, np.array(shape.faces), rgb)
                 for shape, rgb in body + extra)


@dataclass(frozen=True)
class Geometry:
    """An instance's triangles in the model frame without their colours: what furnishing
    measures. Cheaper to make than build_mesh's trimesh.Trimesh, which also checks its caches
    on every read."""

    vertices: np.ndarray  # (V, 3) float64
    faces: np.ndarray  # (F, 3)
    bounds: np.ndarray  # (2, 3) min and max of the vertices the faces use, as trimesh's bounds


def _stacked(parts: tuple[Part, ...]) -> tuple[np.ndarray, np.ndarray]:
    """The parts' vertices and faces as one mesh's."""
    offsets = np.cumsum([0] + [len(p.vertices) for p in parts[:-1]])
    vertices = np.concatenate([p.vertices for p in parts])
    faces = np.concatenate([p.faces + offset for p, offset in zip(parts, offsets, strict=True)])
    return vertices, faces


def build_geometry(model: ModelSpec, material: str, variation: Variation) -> Geometry:
    """The instance's triangles (build_mesh's vertices and faces, and its bounds)."""
    vertices, faces = _stacked(build_parts(model, material, variation))
    used = np.zeros(len(vertices), dtype=bool)
    used[faces] = True
    return Geometry(vertices, faces, np.array([vertices[used].min(axis=0),
                                               vertices[used].max(axis=0)]))


def build_mesh(model: ModelSpec, material: str, variation: Variation) -> trimesh.Trimesh:
    """The instance as one mesh with per-face RGBA colours (uint8, alpha 255)."""
    parts = build_parts(model, material, variation)
    vertices, faces = _stacked(parts)
    rgba = [np.round(np.array((*p.rgb, 1.0)) * 255.0).astype(np.uint8) for p in parts]
    face_colours = np.concatenate([np.tile(c, (len(p.faces), 1))
                                   for p, c in zip(parts, rgba, strict=True)])
    return trimesh.Trimesh(vertices=vertices, faces=faces, face_colors=face_colours,
                           process=False)
