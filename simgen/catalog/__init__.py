"""Procedural furniture catalog: classes, models, materials and per-instance variation.

Every model is assembled from trimesh primitives (boxes, cylinders, cones, spheres) in a fixed
design frame, registered next to its builder (`registry.model`), and fitted to its size times
the instance's scale. Its size is the design's own bounding box, rounded to the millimetre. The
mesh frame is the contract with the rest of simgen:

- footprint centred at the origin in x/y, bottom exactly at z = 0;
- front facing +y (seat side of a chair, screen of a monitor, doors of a cabinet, open side of
  a bookshelf); a wall-placed model's back is at -y;
- at the identity variation the bounding box of the mesh is exactly `ModelSpec.size`; with a
  `Variation.scale` it is exactly `size * scale` before decorations. Stickers and wear stand at
  most 1.5 mm off a face; accessories stay inside the footprint but may rise above a support's top
  (a mug on a table).

Per-instance variation (colour shift, wear patches, a sticker, a scale change, an accessory) is
geometry with face colours, seeded only by `Variation.pattern_seed`: the same inputs give the
same arrays, and the identity variation gives the same mesh for every instance.

A family is a module that registers its models on import: furniture families in
simgen/catalog/furniture/ (seating, tables, ...), clutter families (small and mid-size objects
for supports, floors and walls) in simgen/catalog/clutter/. They are found, not listed: every
module of the two folders is imported, furniture first, each folder in name order. Adding a
family is adding its module there (and a preset that uses its classes). User meshes join later
(simgen.catalog.assets).
"""

import importlib
import pkgutil

from simgen.catalog.build import (
    UNSHIFTED_ROLES,
    Geometry,
    build_geometry,
    build_mesh,
    build_parts,
    instance_ledges,
    instance_size,
    instance_support_height,
)
from simgen.catalog.model import PLACEMENTS, RGB, Material, ModelSpec, Part, Variation, Vec3
from simgen.catalog.registry import (
    all_models,
    classes,
    design_size,
    get_model,
    list_models,
    model,
    models_of,
    nominal,
)
from simgen.catalog.shapes import surface_kind
from simgen.catalog.variation import (
    KIND_PROBABILITY,
    MAX_COLOUR_SHIFT,
    MAX_SCALE_CHANGE,
    MAX_WEAR_PATCHES,
    sample_variation,
)

# Furniture registers first, so furniture lists and error messages come before the clutter.
FAMILY_FOLDERS = ("furniture", "clutter")


def _import_families() -> tuple[str, ...]:
    """Import every family module (registering its models); their names, in registration order."""
    names = []
    for folder in FAMILY_FOLDERS:
        package = importlib.import_module(f"{__name__}.{folder}")
        for name in sorted(m.name for m in pkgutil.iter_modules(package.__path__)):
            importlib.import_module(f"{package.__name__}.{name}")
            names.append(f"{folder}.{name}")
    return tuple(names)


# The family modules ("furniture.seating", ...), in registration order (the order of
# `list_models()` and `CLASSES`).
FAMILIES: tuple[str, ...] = _import_families()
CLASSES: tuple[str, ...] = classes()

__all__ = [
    "CLASSES", "FAMILIES", "KIND_PROBABILITY", "MAX_COLOUR_SHIFT", "MAX_SCALE_CHANGE",
    "MAX_WEAR_PATCHES", "PLACEMENTS", "RGB", "UNSHIFTED_ROLES", "Geometry", "Material",
    "ModelSpec", "Part", "Variation", "Vec3", "all_models", "build_geometry", "build_mesh",
    "build_parts", "classes", "design_size", "get_model", "instance_ledges", "instance_size",
    "instance_support_height", "list_models", "model", "models_of", "nominal",
    "sample_variation", "surface_kind",
]
