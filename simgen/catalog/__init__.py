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

One module per family registers its models on import. Furniture: seating, tables, beds, storage,
devices, decor. Clutter (small and mid-size objects for supports, floors and walls): desk_devices,
tableware, shelf_items, small_decor, soft_goods, floor_items.
"""

import importlib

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

# The family modules, in registration order (the order of `list_models()` and `CLASSES`).
FAMILIES = ("seating", "tables", "beds", "storage", "devices", "decor",
            "desk_devices", "tableware", "shelf_items", "small_decor", "soft_goods", "floor_items")
for _family in FAMILIES:
    importlib.import_module(f"{__name__}.{_family}")

CLASSES: tuple[str, ...] = classes()

__all__ = [
    "CLASSES", "FAMILIES", "KIND_PROBABILITY", "MAX_COLOUR_SHIFT", "MAX_SCALE_CHANGE",
    "MAX_WEAR_PATCHES", "PLACEMENTS", "RGB", "UNSHIFTED_ROLES", "Geometry", "Material",
    "ModelSpec", "Part", "Variation", "Vec3", "all_models", "build_geometry", "build_mesh",
    "build_parts", "classes", "design_size", "get_model", "instance_ledges", "instance_size",
    "instance_support_height", "list_models", "model", "models_of", "nominal",
    "sample_variation", "surface_kind",
]
