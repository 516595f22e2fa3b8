"""Validated, frozen parameter sets: every field is declared with simgen.options' `option(default,
range=(lo, hi))`, the metadata every options dataclass carries, and checked on construction, so a
bad preset value or override fails with one line that names the field and the range.

This is a thin layer over that metadata, kept for the sensors' own messages
(`sensor.depth.max_range_m: 99.0 is outside 0.1..20`) and their leniency: the values come from a
preset's `[sensor]` tables as numbers, so a whole float is accepted for an integer field."""

from __future__ import annotations

import math
from dataclasses import asdict, fields
from typing import ClassVar

from simgen.errors import UserError


def check_range(where: str, value, lo: float, hi: float) -> float:
    """`value` as a float if it is a finite number in [lo, hi]; otherwise a UserError."""
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value) \
            or not lo <= value <= hi:
        raise UserError(f"{where}: {value!r} is outside {lo:g}..{hi:g}")
    return float(value)


class Ranged:
    """Mixin for frozen dataclasses whose numeric fields carry option(range=...) metadata; a field
    annotated `int` must hold a whole number."""

    SECTION: ClassVar[str] = "sensor"

    def __post_init__(self) -> None:
        for f in fields(self):
            if "range" not in f.metadata:
                continue
            lo, hi = f.metadata["range"]
            where = f"{self.SECTION}.{f.name}"
            value = check_range(where, getattr(self, f.name), lo, hi)
            if f.type in ("int", int):
                if value != int(value):
                    raise UserError(f"{where}: {getattr(self, f.name)!r} is not a whole number in "
                                    f"{lo:g}..{hi:g}")
                value = int(value)
            object.__setattr__(self, f.name, value)
        self.check()

    def check(self) -> None:
        """Constraints between fields (override where there are any)."""

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, values: dict, base=None):
        """`base` (or the defaults) with the fields in `values` replaced; unknown keys fail."""
        names = [f.name for f in fields(cls)]
        unknown = sorted(set(values) - set(names))
        if unknown:
            raise UserError(f"{cls.SECTION}: unknown field {unknown[0]!r}; valid: {', '.join(names)}")
        current = asdict(base) if base is not None else {}
        return cls(**{**current, **values})
