"""Named colours and the material constructor shared by the family modules, and the texture kind
of every part (`texture_kind`: wood, fabric, metal, ... from its colour or role)."""

from __future__ import annotations

import numpy as np

from simgen.catalog.model import RGB, Material
from simgen.pipeline.rooms import find_room_type


def mat(name: str, **colours: RGB) -> Material:
    return Material(name, dict(colours))


OAK, WALNUT, BEECH = (0.70, 0.53, 0.33), (0.38, 0.25, 0.16), (0.80, 0.66, 0.47)
WHITE, OFF_WHITE, BLACK = (0.92, 0.92, 0.90), (0.86, 0.84, 0.80), (0.10, 0.10, 0.11)
GREY, DARK_GREY, CHROME = (0.55, 0.56, 0.58), (0.28, 0.29, 0.30), (0.76, 0.77, 0.79)
BRASS, GREEN_PAINT, RED = (0.72, 0.58, 0.30), (0.30, 0.42, 0.32), (0.62, 0.14, 0.14)
GREY_FABRIC, BLUE_FABRIC = (0.45, 0.46, 0.48), (0.20, 0.30, 0.55)
BEIGE, BROWN_LEATHER, BLACK_LEATHER = (0.82, 0.75, 0.62), (0.45, 0.28, 0.16), (0.13, 0.12, 0.12)
MUSTARD, RUSH = (0.80, 0.62, 0.20), (0.74, 0.64, 0.42)
SCREEN, LEAVES = (0.04, 0.05, 0.07), (0.22, 0.45, 0.20)
SOIL, WARM_LIGHT = (0.24, 0.17, 0.11), (1.0, 0.95, 0.8)



def clip_rgb(rgb: np.ndarray) -> RGB:
    return tuple(float(c) for c in np.clip(rgb, 0.0, 1.0))  # type: ignore[return-value]


# --------------------------------------------------------------------------------------------
# Texture kinds (simgen.render.textures draws them; docs/materials.md shows them)

TEXTURE_KINDS = ("plain", "wood", "fabric", "carpet", "tiles", "plaster", "metal")
# Metres of surface one texture tile covers, per kind (the UV scale: uv = metres / tile).
TILE_METRES = {"plain": 1.0, "wood": 0.8, "fabric": 0.15, "carpet": 0.6, "tiles": 1.2,
               "plaster": 2.0, "metal": 0.5}
# A part's kind comes from its material colour when that is a named finish ...
COLOUR_KINDS: dict[RGB, str] = {
    OAK: "wood", WALNUT: "wood", BEECH: "wood", RUSH: "fabric",
    GREY_FABRIC: "fabric", BLUE_FABRIC: "fabric",
    CHROME: "metal", BRASS: "metal",
    BROWN_LEATHER: "plain", BLACK_LEATHER: "plain", SCREEN: "plain", WARM_LIGHT: "plain",
}
# ... else from its role (upholstery is cloth whatever its colour), else it is plain.
ROLE_KINDS = {role: "fabric" for role in (
    "seat", "cushion", "bedding", "pillow", "mattress", "fabric")}
# Room structure: floors by room type (simgen.pipeline.rooms), walls and ceilings painted plaster.
FALLBACK_FLOOR_KIND = "wood"  # a room type no longer registered (a scene read from a file)
WALL_KIND = "plaster"
CEILING_KIND = "plaster"


def texture_kind(material: Material, role: str) -> str:
    """The texture kind of a part of `role` in `material` (decorations and roles the material
    does not colour are plain)."""
    colour = material.colours.get(role)
    if colour is not None and tuple(colour) in COLOUR_KINDS:
        return COLOUR_KINDS[tuple(colour)]
    return ROLE_KINDS.get(role, "plain")


def floor_kind(room_type: str) -> str:
    """The texture kind of the floor of a room of `room_type`."""
    registered = find_room_type(room_type)
    return registered.floor_kind if registered is not None else FALLBACK_FLOOR_KIND
