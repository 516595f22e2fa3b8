"""Validated, frozen parameter sets: every field has a documented range, checked on construction,
so a bad preset value or override fails with one line that names the field and the range."""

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
    """Mixin for frozen dataclasses: RANGES maps each numeric field to its (lo, hi)."""

    RANGES: ClassVar[dict[str, tuple[float, float]]] = {}
    INTEGERS: ClassVar[tuple[str, ...]] = ()  # fields that must be whole numbers
    SECTION: ClassVar[str] = "sensor"

    def __post_init__(self) -> None:
        for name, (lo, hi) in self.RANGES.items():
            where = f"{self.SECTION}.{name}"
            value = check_range(where, getattr(self, name), lo, hi)
            if name in self.INTEGERS:
                if value != int(value):
                    raise UserError(f"{where}: {getattr(self, name)!r} is not a whole number in "
                                    f"{lo:g}..{hi:g}")
                value = int(value)
            object.__setattr__(self, name, value)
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
