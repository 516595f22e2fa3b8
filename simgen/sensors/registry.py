"""The sensor registries: named cameras (`register_sensor`) and the depth and colour model kinds
they are made of (`register_model`), each registered next to its implementation.

A module of simgen.sensors that defines a model registers its class with
`@register_model("depth")` (its KIND is what camera.json records) and the named cameras built from
it with `@register_sensor("name")`; the modules of the package are imported the first time a
registry is read, so a new sensor is one new module here (and, where a preset uses it, that
preset). `list_sensors()` and `sensor_help()` are what `simgen build --help` shows.
"""

from __future__ import annotations

import importlib
import pkgutil
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from simgen.errors import UserError

PARTS = ("depth", "colour")
DEFAULT_COLOUR_KIND = "photon_transfer"  # what a colour record without a "kind" is


@dataclass(frozen=True)
class SensorModel:
    """A named camera: a depth model and a colour model (None = that stream is exact)."""

    name: str
    depth: Any = None  # a registered depth model (simgen.sensors.depth's, ...)
    colour: Any = None  # a registered colour model (simgen.sensors.colour.ColourSensor, ...)

    @property
    def is_ideal(self) -> bool:
        return self.depth is None and self.colour is None

    def to_dict(self) -> dict:
        return {"name": self.name,
                "depth": self.depth.to_dict() if self.depth is not None else None,
                "colour": self.colour.to_dict() if self.colour is not None else None}


_SENSORS: dict[str, Callable[[], SensorModel]] = {}
_MODELS: dict[str, dict[str, type]] = {part: {} for part in PARTS}
_discovered = False


def register_sensor(name: str):
    """Decorator: `name` makes the SensorModel the decorated function returns (the first line of
    its docstring is its --help text)."""
    def add(factory: Callable[[], SensorModel]) -> Callable[[], SensorModel]:
        if name in _SENSORS:
            raise ValueError(f"sensor {name!r} is registered already")
        _SENSORS[name] = factory
        return factory
    return add


def register_model(part: str):
    """Class decorator: a depth or colour model kind, found again by its KIND when a recorded
    sensor (camera.json) is read back."""
    def add(cls: type) -> type:
        kinds = _MODELS[part]
        if cls.KIND in kinds:
            raise ValueError(f"{part} model kind {cls.KIND!r} is registered already")
        kinds[cls.KIND] = cls
        return cls
    return add


def unregister(sensor: str | None = None, model: tuple[str, str] | None = None) -> None:
    """Remove a named sensor and / or a (part, kind) model (tests that register their own)."""
    if sensor is not None:
        _SENSORS.pop(sensor)
    if model is not None:
        _MODELS[model[0]].pop(model[1])


def _discover() -> None:
    """Import every public module of simgen.sensors once: each registers what it defines."""
    global _discovered
    if _discovered:
        return
    _discovered = True
    import simgen.sensors as package

    for info in pkgutil.iter_modules(package.__path__):
        if not info.name.startswith("_"):
            importlib.import_module(f"{package.__name__}.{info.name}")


@register_sensor("ideal")
def ideal() -> SensorModel:
    """exact: the renderer's output unchanged (the default)."""
    return SensorModel("ideal")


def list_sensors() -> tuple[str, ...]:
    _discover()
    return tuple(_SENSORS)


def sensor_help() -> str:
    """'name (first line of its docstring); ...' for every registered sensor, for --help."""
    def first_sentence(factory) -> str:
        doc = " ".join((factory.__doc__ or "").split())
        return doc.split(": ")[0].split(". ")[0].rstrip(".")

    _discover()
    return "; ".join(f"{name} ({first_sentence(f)})" for name, f in _SENSORS.items())


def get_sensor(name: str, where: str = "--sensor") -> SensorModel:
    """The registered sensor `name` with its default parameters; `where` names the flag or field
    in the error for an unknown name."""
    _discover()
    if not isinstance(name, str) or name not in _SENSORS:
        raise UserError(f"{where}: unknown sensor {name!r}; valid: {', '.join(_SENSORS)}")
    return _SENSORS[name]()


def model_kind(part: str, kind: str | None) -> type:
    """The registered `part` ("depth" or "colour") model class of a recorded `kind`."""
    _discover()
    kinds = _MODELS[part]
    if kind not in kinds:
        raise UserError(f"sensor.{part}.kind: {kind!r} is not one of {', '.join(kinds)}")
    return kinds[kind]


def model_from_dict(part: str, record: dict):
    """A recorded depth or colour model (its to_dict()) made again."""
    params = dict(record)
    default = DEFAULT_COLOUR_KIND if part == "colour" else None
    return model_kind(part, params.pop("kind", default)).from_dict(params)
