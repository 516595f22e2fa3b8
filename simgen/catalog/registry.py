"""The model registry: every model is registered next to its builder with `@model(...)`, which
records its class (the part of the name before the slash), placement, mass, materials, sticker
sites and accessories. The size is not written down: it is the builder's own bounding box,
rounded to the millimetre, and the build fits the design to exactly that size.

Lookups (`list_models`, `all_models`, `models_of`, `get_model`) build a model's spec on first
use, so importing the catalog builds no geometry.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import cache

import numpy as np

from simgen.catalog.model import PLACEMENTS, Material, ModelSpec, Vec3
from simgen.catalog.shapes import Assembly, Shape

Builder = Callable[[], Assembly]

# Sizes are the design's extent at this resolution (metres): a millimetre.
SIZE_DECIMALS = 3


@dataclass(frozen=True)
class _Entry:
    name: str
    cls: str
    placement: str
    mass: float
    materials: tuple[Material, ...]
    sticker_sites: tuple[str, ...]
    accessories: tuple[str, ...]
    support: bool
    mount_height: float | None
    builder: Builder
    wear: bool = True
    settles: bool = True


_ENTRIES: dict[str, _Entry] = {}


def _check_entry(name: str, placement: str, mass: float, materials: Sequence[Material],
                 mount_height: float | None) -> str:
    cls, slash, model_name = name.partition("/")
    if not (cls and slash and model_name) or "/" in model_name:
        raise ValueError(f"model name {name!r} must be '<class>/<model>'")
    if name in _ENTRIES:
        raise ValueError(f"model {name!r} is registered twice")
    if placement not in PLACEMENTS:
        raise ValueError(f"model {name!r}: placement {placement!r} is not one of "
                         f"{', '.join(PLACEMENTS)}")
    if not (math.isfinite(mass) and mass > 0.0):
        raise ValueError(f"model {name!r}: mass must be a positive number of kg, got {mass!r}")
    names = [m.name for m in materials]
    if not names or len(set(names)) != len(names):
        raise ValueError(f"model {name!r}: materials must be distinct and at least one, got {names}")
    if (placement == "wall_mounted") != (mount_height is not None):
        raise ValueError(f"model {name!r}: a mount height is given exactly for wall_mounted models")
    if mount_height is not None and not (math.isfinite(mount_height) and mount_height > 0.0):
        raise ValueError(f"model {name!r}: mount height must be positive metres, got {mount_height!r}")
    return cls


def model(name: str, *, placement: str, mass: float, materials: tuple[Material, ...],
          stickers: tuple[str, ...], accessories: tuple[str, ...], support: bool = False,
          mount_height: float | None = None, wear: bool = True,
          settles: bool = True) -> Callable[[Builder], Builder]:
    """Register the decorated builder as model `name` ("<class>/<model>"). `support` says that
    others may stand on its top (the top of its bounding box); `mount_height` is where the bottom
    of a wall-mounted model hangs above the floor; `wear` says that wear patches may be drawn
    (False for a model without panels, such as a loaded mesh); `settles` False keeps a surface
    model where it is placed (exactly on its surface, a static body for the others while they
    settle) instead of dropping it with physics."""

    def register(builder: Builder) -> Builder:
        cls = _check_entry(name, placement, mass, materials, mount_height)
        _ENTRIES[name] = _Entry(name, cls, placement, float(mass), tuple(materials),
                                tuple(stickers), tuple(accessories), support, mount_height, builder,
                                wear, settles)
        return builder

    return register


@cache
def nominal(name: str) -> Assembly:
    """Model `name` as its builder makes it (design frame, read-only arrays)."""
    assembly = _entry(name).builder()
    for shape in assembly.shapes:
        shape.vertices.setflags(write=False)
    return assembly


def bounds(shapes: Sequence[Shape]) -> tuple[np.ndarray, np.ndarray]:
    stacked = np.concatenate([s.vertices for s in shapes])
    return stacked.min(axis=0), stacked.max(axis=0)


def design_size(assembly: Assembly) -> Vec3:
    """The extent of an assembly's body, rounded to the millimetre."""
    lo, hi = bounds(assembly.shapes)
    return tuple(float(round(float(e), SIZE_DECIMALS)) for e in hi - lo)  # type: ignore[return-value]


def _entry(name: str) -> _Entry:
    try:
        return _ENTRIES[name]
    except KeyError:
        raise ValueError(f"unknown model {name!r}; known: {', '.join(_ENTRIES)}") from None


@cache
def _spec(name: str) -> ModelSpec:
    entry = _entry(name)
    size = design_size(nominal(name))
    return ModelSpec(name=name, cls=entry.cls, size=size, placement=entry.placement,
                     materials=entry.materials, support_height=size[2] if entry.support else None,
                     dynamic=entry.placement == "surface" and entry.settles, mass=entry.mass,
                     sticker_sites=entry.sticker_sites, accessories=entry.accessories,
                     mount_height=entry.mount_height, wear=entry.wear)


def unregister(name: str) -> None:
    """Remove model `name` (user models loaded from files are replaced this way when another
    asset folder is loaded); the lookup caches are cleared so that no stale spec remains."""
    _entry(name)
    del _ENTRIES[name]
    nominal.cache_clear()
    _spec.cache_clear()


def is_registered(name: str) -> bool:
    return name in _ENTRIES


def classes() -> tuple[str, ...]:
    """Every class, in registration order."""
    return tuple(dict.fromkeys(entry.cls for entry in _ENTRIES.values()))


def list_models(cls: str | None = None, placement: str | None = None) -> tuple[str, ...]:
    """Names of the registered models, in registration order, optionally of one class and/or one
    placement."""
    if cls is not None and cls not in classes():
        raise ValueError(f"unknown furniture class {cls!r}; known: {', '.join(classes())}")
    if placement is not None and placement not in PLACEMENTS:
        raise ValueError(f"unknown placement {placement!r}; known: {', '.join(PLACEMENTS)}")
    return tuple(e.name for e in _ENTRIES.values()
                 if (cls is None or e.cls == cls) and (placement is None or e.placement == placement))


def all_models() -> tuple[ModelSpec, ...]:
    return tuple(_spec(name) for name in _ENTRIES)


def models_of(cls: str) -> tuple[ModelSpec, ...]:
    return tuple(_spec(name) for name in list_models(cls))


def get_model(name: str) -> ModelSpec:
    return _spec(name)
