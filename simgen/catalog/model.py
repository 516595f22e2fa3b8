"""The catalog's data types: materials, model specs, per-instance variations and built parts."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

Vec3 = tuple[float, float, float]
RGB = tuple[float, float, float]

# "wall": stands on the floor with its back to a wall; "wall_mounted": hangs on a wall, its back
# at -y, its bottom `ModelSpec.mount_height` above the floor; "surface": stands on a support.
PLACEMENTS = ("wall", "free", "table", "desk", "seat", "surface", "wall_mounted")


@dataclass(frozen=True)
class Material:
    name: str
    colours: dict[str, RGB]  # part role -> RGB in [0, 1]

    def __hash__(self) -> int:  # the dict field would make the generated hash fail
        return hash((self.name, tuple(sorted(self.colours.items()))))


@dataclass(frozen=True)
class ModelSpec:
    name: str  # "<class>/<model>", globally unique
    cls: str
    size: Vec3  # bounding-box extent (x width, y depth, z height) at the identity variation
    placement: str  # one of PLACEMENTS
    materials: tuple[Material, ...]
    support_height: float | None = None  # z of the top others can stand on, None if no support
    dynamic: bool = False  # settled by physics (surface placements unless the model says not)
    mass: float = 1.0  # kg
    sticker_sites: tuple[str, ...] = ()  # values `Variation.sticker` may take for this model
    accessories: tuple[str, ...] = ()  # values `Variation.accessory` may take for this model
    mount_height: float | None = None  # z of the bottom of a wall-mounted model, else None
    wear: bool = True  # wear patches may be drawn (False: the model has no panels)

    def material(self, name: str) -> Material:
        for material in self.materials:
            if material.name == name:
                return material
        known = ", ".join(m.name for m in self.materials)
        raise ValueError(f"unknown material {name!r} for model {self.name!r}; known: {known}")


def _float_triple(value: Any, field_name: str) -> Vec3:
    triple = tuple(float(x) for x in value)
    if len(triple) != 3 or not all(math.isfinite(x) for x in triple):
        raise ValueError(f"Variation.{field_name} must be 3 finite numbers, got {value!r}")
    return triple  # type: ignore[return-value]


@dataclass(frozen=True)
class Variation:
    colour_shift: Vec3 = (0.0, 0.0, 0.0)
    scale: Vec3 = (1.0, 1.0, 1.0)
    wear: int = 0  # number of wear patches
    sticker: str | None = None  # sticker site (see ModelSpec.sticker_sites), None = no sticker
    sticker_colour: RGB = (0.0, 0.0, 0.0)
    accessory: str | None = None  # see ModelSpec.accessories, None = no accessory
    pattern_seed: int = 0  # seeds where wear patches, sticker and accessory go

    def __post_init__(self) -> None:
        # Coerce lists (from JSON) to tuples so that equal variations compare and hash equal.
        object.__setattr__(self, "colour_shift", _float_triple(self.colour_shift, "colour_shift"))
        object.__setattr__(self, "scale", _float_triple(self.scale, "scale"))
        object.__setattr__(
            self, "sticker_colour", _float_triple(self.sticker_colour, "sticker_colour"))
        if any(s <= 0.0 for s in self.scale):
            raise ValueError(f"Variation.scale must be positive, got {self.scale}")
        if any(not 0.0 <= c <= 1.0 for c in self.sticker_colour):
            raise ValueError(f"Variation.sticker_colour must be in [0, 1], got "
                             f"{self.sticker_colour}")
        if int(self.wear) != self.wear or self.wear < 0:
            raise ValueError(f"Variation.wear must be an integer >= 0, got {self.wear!r}")
        if int(self.pattern_seed) != self.pattern_seed or self.pattern_seed < 0:
            raise ValueError(
                f"Variation.pattern_seed must be an integer >= 0, got {self.pattern_seed!r}")
        object.__setattr__(self, "wear", int(self.wear))
        object.__setattr__(self, "pattern_seed", int(self.pattern_seed))

    def to_dict(self) -> dict[str, Any]:
        return {
            "colour_shift": list(self.colour_shift),
            "scale": list(self.scale),
            "wear": self.wear,
            "sticker": self.sticker,
            "sticker_colour": list(self.sticker_colour),
            "accessory": self.accessory,
            "pattern_seed": self.pattern_seed,
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Variation:
        known = {f for f in cls.__dataclass_fields__}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"unknown Variation fields {unknown}; known: {sorted(known)}")
        return cls(**dict(d))

    def is_identity(self) -> bool:
        """True when the variation changes nothing (pattern_seed alone has no effect)."""
        return (self.colour_shift == (0.0, 0.0, 0.0) and self.scale == (1.0, 1.0, 1.0)
                and self.wear == 0 and self.sticker is None and self.accessory is None)


@dataclass(frozen=True, eq=False)
class Part:
    """One coloured piece of a built instance (model frame, metres)."""

    role: str  # material role, or "wear", "sticker", "accessory"
    vertices: np.ndarray  # (N, 3) float64
    faces: np.ndarray  # (M, 3) int64
    rgb: RGB
