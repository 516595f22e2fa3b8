"""The options loader (simgen.options) and the preset / build options built on it (simgen.config)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import pytest

from simgen.errors import UserError
from simgen.options import (
    OptionError,
    allowed_range,
    check_options,
    field_help,
    load_options,
    option,
    options_to_dict,
)


def _names() -> tuple[str, ...]:
    return ("red", "green")


@dataclass(frozen=True)
class Inner:
    period: float = option(4.0, range=(0.5, 100.0), help="metres per sweep")
    colours: tuple[str, ...] = option(("red",), choices=_names, length=(1, 3))


@dataclass(frozen=True)
class Outer:
    frames: int = option(300, range=(2, 1000), flag="--frames")
    size: tuple[float, float] = option((1.0, 2.0), range=(0.0, 10.0))
    mode: Literal["fast", "exact"] = "fast"
    label: str | None = None
    fancy: bool = False
    inner: Inner = option(Inner())
    weights: dict[str, float] | None = option(None, range=(0.0, 1.0))

    def check(self) -> None:
        if self.size[0] > self.size[1]:
            raise OptionError("size", f"{list(self.size)} must satisfy min <= max")


@dataclass(frozen=True)
class Required:
    rooms: int


def _error(data, **kw) -> str:
    with pytest.raises(UserError) as info:
        load_options(Outer, data, **kw)
    message = str(info.value)
    assert "\n" not in message
    return message


def test_defaults_and_conversions():
    got = load_options(Outer, {"size": [1, 3], "inner": {"colours": ["green", "red"]},
                               "weights": {"a": 0.5}})
    assert got == Outer(size=(1.0, 3.0), inner=Inner(colours=("green", "red")), weights={"a": 0.5})
    assert isinstance(got.size, tuple) and type(got.size[0]) is float
    assert type(got.inner.period) is float
    assert load_options(Outer, {}) == Outer()


def test_round_trip_through_a_dict():
    value = Outer(frames=10, size=(0.5, 0.75), mode="exact", label="x", fancy=True,
                  inner=Inner(period=2.5, colours=("green",)), weights={"b": 1.0})
    data = options_to_dict(value)
    assert data["size"] == [0.5, 0.75] and data["inner"] == {"period": 2.5, "colours": ["green"]}
    assert load_options(Outer, data) == value
    assert check_options(value) == value


@pytest.mark.parametrize("data, message", [
    ({"inner": {"period": 0}}, "inner.period: 0.0 is outside [0.5, 100.0]"),
    ({"inner": {"period": math.nan}}, "inner.period: nan is not a finite number"),
    ({"inner": {"period": math.inf}}, "inner.period: inf is not a finite number"),
    ({"inner": {"period": "4"}}, "inner.period: expected a number, got '4'"),
    ({"inner": {"period": True}}, "inner.period: expected a number, got true"),
    ({"frames": 2.0}, "frames: expected an integer, got 2.0"),
    ({"frames": True}, "frames: expected an integer, got true"),
    ({"frames": 10**12}, "frames: 1000000000000 is outside [2, 1000]"),
    ({"fancy": 1}, "fancy: expected true or false, got 1"),
    ({"mode": "slow"}, "mode: 'slow' is not one of fast, exact"),
    ({"label": 3}, "label: expected a string, got 3"),
    ({"size": [1.0]}, "size: expected a list of 2 values, got [1.0]"),
    ({"size": "1x2"}, "size: expected a list, got '1x2'"),
    ({"size": [1.0, 11.0]}, "size[1]: 11.0 is outside [0.0, 10.0]"),
    ({"size": [3.0, 2.0]}, "size: [3.0, 2.0] must satisfy min <= max"),
    ({"inner": {"colours": []}}, "inner.colours: has 0 entries, allowed 1 to 3"),
    ({"inner": {"colours": ["red", "blue"]}},
     "inner.colours[1]: unknown value 'blue' (known: red, green)"),
    ({"inner": 3}, "inner: expected a table, got 3"),
    ({"weights": {"a": 2.0}}, "weights.a: 2.0 is outside [0.0, 1.0]"),
    ({"inner": {"perod": 1.0}},
     "inner: unknown key 'perod', did you mean 'period'? (known: period, colours)"),
    ({"colour": 1}, "unknown key 'colour' (known: frames, size, mode, label, fancy, inner, weights)"),
])
def test_bad_values_name_the_path_and_the_allowed_values(data, message):
    assert _error(data) == message


def test_where_prefixes_and_flags_replace_the_path():
    assert _error({"frames": 1}, where="preset 'x'") == "preset 'x': frames: 1 is outside [2, 1000]"
    assert _error({"frames": 1}, flags=True) == "--frames: 1 is outside [2, 1000]"
    # a field without a flag keeps its path
    assert _error({"mode": "x"}, flags=True) == "mode: 'x' is not one of fast, exact"


def test_check_hook_errors_also_use_flags():
    @dataclass(frozen=True)
    class Pair:
        lo: int = option(0, flag="--lo")
        hi: int = option(1, flag="--hi")

        def check(self) -> None:
            if self.lo > self.hi:
                raise OptionError("hi", f"{self.hi} must be >= lo ({self.lo})")

    with pytest.raises(UserError, match=r"^--hi: 1 must be >= lo \(5\)$"):
        load_options(Pair, {"lo": 5}, flags=True)
    with pytest.raises(UserError, match=r"^hi: 1 must be >= lo \(5\)$"):
        load_options(Pair, {"lo": 5})


def test_missing_required_key_and_non_mapping_input():
    with pytest.raises(UserError, match=r"^missing required key 'rooms'$"):
        load_options(Required, {})
    with pytest.raises(UserError, match=r"^expected a table, got \[1, 2\]$"):
        load_options(Required, [1, 2])
    assert load_options(Required, {"rooms": 3}) == Required(3)


def test_check_options_validates_objects_built_in_python():
    with pytest.raises(UserError, match=r"^inner\.period: nan is not a finite number$"):
        check_options(Outer(inner=Inner(period=math.nan)))
    with pytest.raises(UserError, match=r"^--frames: 0 is outside \[2, 1000\]$"):
        check_options(Outer(frames=0), flags=True)


def test_metadata_helpers():
    assert field_help(Inner) == {"period": "metres per sweep"}
    assert allowed_range(Outer, "frames") == (2, 1000)
    with pytest.raises(TypeError):
        option([1, 2])
