"""Scene invariants that several test modules hold scenes to (imported by name: pytest puts the
tests folder on sys.path)."""

from __future__ import annotations

import numpy as np

from simgen import catalog
from simgen.pipeline.clutter import footprint_of, surface_height
from simgen.scene import Instance

TOUCH = 0.005  # metres: boxes may overlap this much along their thinnest overlap (resting contact)


def _mesh(inst: Instance):
    return catalog.build_mesh(catalog.get_model(inst.model), inst.material,
                              catalog.Variation.from_dict(inst.variation))


def _part_boxes(support: Instance) -> list[tuple[np.ndarray, np.ndarray]]:
    """The boxes of a support's parts in its own frame (stickers and wear patches aside)."""
    parts = catalog.build_parts(catalog.get_model(support.model), support.material,
                                catalog.Variation.from_dict(support.variation))
    boxes = [(p.vertices.min(axis=0), p.vertices.max(axis=0)) for p in parts]
    return [(lo, hi) for lo, hi in boxes if (hi - lo).min() >= 1e-3]


def _deepest(lo, hi, boxes) -> float:
    """The largest thinnest-axis overlap of box (lo, hi) with any of `boxes` (< 0: apart)."""
    return max((float((np.minimum(hi, b_hi) - np.maximum(lo, b_lo)).min()) for b_lo, b_hi in boxes),
               default=-1.0)


def interpenetrations(instances: list[Instance]) -> list[tuple[str, int, str, int]]:
    """Pairs of instances that overlap by more than TOUCH: oriented footprints and height
    ranges of upright pairs, world boxes where one is tilted by settling, and an object against
    each part of the support it stands on (it may stand inside it, on a shelf board)."""
    meshes = {i.id: _mesh(i) for i in instances}
    shapes = {i.id: footprint_of(meshes[i.id], i.pose) for i in instances}
    tilted = {i.id for i in instances if abs(i.pose[2, 2] - 1) > 1e-6}
    found = []
    for k, a in enumerate(instances):
        for b in instances[k + 1:]:
            if a.support == b.id or b.support == a.id:
                obj, support = (a, b) if a.support == b.id else (b, a)
                local = np.linalg.inv(support.pose) @ obj.pose
                v = meshes[obj.id].vertices @ local[:3, :3].T + local[:3, 3]
                if _deepest(v.min(axis=0), v.max(axis=0), _part_boxes(support)) > TOUCH:
                    found.append((a.model, a.id, b.model, b.id))
            elif a.id in tilted or b.id in tilted:
                if _deepest(np.array(a.aabb[0]), np.array(a.aabb[1]), [(b.aabb[0], b.aabb[1])]
                            ) > TOUCH:
                    found.append((a.model, a.id, b.model, b.id))
            else:
                (fa, za0, za1), (fb, zb0, zb1) = shapes[a.id], shapes[b.id]
                if min(za1, zb1) - max(za0, zb0) > TOUCH and fa.intersection(fb).area >= 1e-4:
                    found.append((a.model, a.id, b.model, b.id))
    return found


def resting_errors(instances: list[Instance]) -> list[tuple[str, str, float]]:
    """(model, surface, metres) for every supported object whose base is more than 1 cm from
    the height of the surface it stands on."""
    by_id = {i.id: i for i in instances}
    out = []
    for inst in instances:
        if inst.support is None:
            continue
        z = surface_height(by_id[inst.support], inst.surface)
        if abs(inst.aabb[0][2] - z) >= 0.01:
            out.append((inst.model, inst.surface, inst.aabb[0][2] - z))
    return out
