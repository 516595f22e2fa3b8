"""The options loader (simgen.options) and the preset / build options built on it (simgen.config)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import pytest

from simgen import config
from simgen.config import BuildOptions, Preset, RoomProgram, check_build_options, load_preset
from simgen.errors import UserError
from simgen.options import (
    OptionError,
    allowed_range,
    check_fields,
    check_options,
    field_help,
    load_options,
    option,
    options_table,
    options_to_dict,
)
from simgen.pipeline.generate import validate_options
from simgen.pipeline.light import profile_names


def _names() -> tuple[str, ...]:
    return ("red", "green")


@dataclass(frozen=True)
class Inner:
    period: float = option(4.0, range=(0.5, 100.0), help="metres per sweep")
    colours: tuple[str, ...] = option(("red",), choices=_names, kind="colour", length=(1, 3))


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
     "inner.colours[1]: unknown colour 'blue' (known: red, green)"),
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


def test_dotted_spells_ranges_as_the_cli_parsers_do():
    assert _error({"frames": 1}, flags=True, dotted=True) == "--frames: 1 is outside 2..1000"
    assert _error({"weights": {"a": 2.0}}, dotted=True) == "weights.a: 2.0 is outside 0.0..1.0"


def test_check_fields_checks_a_constructed_instance_from_its_post_init():
    @dataclass(frozen=True)
    class Limits:
        top_m: int = option(5, range=(1, math.inf))
        linkage: str = option("average", choices=("average", "single"), kind="linkage")

        def __post_init__(self) -> None:
            check_fields(self, where="localizer")

    assert Limits(top_m=3).top_m == 3
    with pytest.raises(UserError, match=r"^localizer: top_m: 0 is outside \[1, inf\]$"):
        Limits(top_m=0)
    with pytest.raises(UserError, match=r"^localizer: linkage: unknown linkage 'x' \(known: "
                                        r"average, single\)$"):
        Limits(linkage="x")


def test_validate_options_names_flags_and_spells_ranges_as_the_cli_does():
    with pytest.raises(UserError, match=r"^--rooms: 0 is outside 1\.\.32$"):
        validate_options(BuildOptions(rooms=0))
    with pytest.raises(UserError, match=r"^--size: 10 is outside 64\.\.4096$"):
        validate_options(BuildOptions(rooms=2, width=10))
    validate_options(BuildOptions(rooms=2, frames=None, stride=None))


def test_options_table_documents_every_field_with_its_rules():
    table = options_table(Outer).splitlines()
    assert table[0] == "| field | type | default | allowed | meaning |"
    assert "| `frames` | int | 300 | 2 to 1000 |  |" in table
    assert "| `inner.period` | float | 4.0 | 0.5 to 100.0 | metres per sweep |" in table
    assert "| `inner.colours` | list of str | [\"red\"] | red, green; 1 to 3 entries |  |" in table
    assert "| `mode` | str | \"fast\" | fast, exact |  |" in table
    assert "| `label` | str or none | null |  |  |" in table
    assert len(table) == 2 + 8  # seven fields, `inner` replaced by its two
    preset = options_table(Preset)
    assert "| `room_programs[].furniture[].count` | [int, int] | [1, 1] | 0 to 64 |" in preset
    assert f"| {', '.join(profile_names())}; 1 to 64 entries |" in preset


def test_metadata_helpers():
    assert field_help(Inner) == {"period": "metres per sweep"}
    assert allowed_range(Outer, "frames") == (2, 1000)
    with pytest.raises(TypeError):
        option([1, 2])


# --- presets and build options -----------------------------------------------------------------

OFFICE = "[[room_programs]]\ntype = 'office'\n"


def _preset_error(tmp_path, text: str | bytes) -> str:
    path = tmp_path / "bad.toml"
    if isinstance(text, bytes):
        path.write_bytes(text)
    else:
        path.write_text(text)
    with pytest.raises(UserError) as info:
        load_preset(str(path))
    message = str(info.value)
    assert "\n" not in message
    return message


@pytest.mark.parametrize("name", config.available_presets())
def test_shipped_presets_load_and_round_trip(name):
    preset = load_preset(name)
    assert preset.name == name
    again = config.load_options(Preset, config.to_dict(preset))
    assert again == preset


@pytest.mark.parametrize("text, message", [
    ("[trajectory]\nlook_period = 0\n" + OFFICE,
     "preset 'bad': trajectory.look_period: 0.0 is outside [0.5, 100.0]"),
    ("[lighting]\nambient = nan\n" + OFFICE, "preset 'bad': lighting.ambient: nan is not a finite number"),
    ("[lighting]\nintensity = inf\n" + OFFICE,
     "preset 'bad': lighting.intensity: inf is not a finite number"),
    ("[lighting]\nlights_per_area = 1e9\n" + OFFICE,
     "preset 'bad': lighting.lights_per_area: 1000000000.0 is outside [0.0, 0.5]"),
    ("[lighting]\nprofiles = []\n" + OFFICE, "preset 'bad': lighting.profiles: has 0 entries"),
    ("rooms = 'four'\n" + OFFICE, "preset 'bad': rooms: expected an integer, got 'four'"),
    ("rooms = 33\n" + OFFICE, "preset 'bad': rooms: 33 is outside [1, 32]"),
    ("rooms = true\n" + OFFICE, "preset 'bad': rooms: expected an integer, got true"),
    ("wall_height = [3.0, 2.5]\n" + OFFICE, "preset 'bad': wall_height: [3.0, 2.5] must satisfy min <= max"),
    ("door_height = 2.7\nwall_height = [2.6, 3.0]\n" + OFFICE,
     "preset 'bad': door_height: 2.7 must be below wall_height's min (2.6)"),
    ("", "preset 'bad': room_programs: has 0 entries, allowed 1 to 64"),
    ("first_rooms = ['kitchen']\n" + OFFICE,
     "preset 'bad': first_rooms: room type 'kitchen' has no room program"),
    (OFFICE + "weight = 0\n", "preset 'bad': room_programs[0].weight: 0.0 is outside [0.001, 1000.0]"),
    (OFFICE + "size = [[5.0, 4.0], [4.0, 5.0]]\n",
     "preset 'bad': room_programs[0].size: x range [5.0, 4.0] must satisfy min <= max"),
    (OFFICE + "floor_colour = [0.5, 0.5, 1.5]\n",
     "preset 'bad': room_programs[0].floor_colour[2]: 1.5 is outside [0.0, 1.0]"),
    (OFFICE + "furniture = [{cls = 'desk', count = [3, 1]}]\n",
     "preset 'bad': room_programs[0].furniture[0].count: [3, 1] must satisfy min <= max"),
    (OFFICE + "furniture = [{cls = 'chair', per = 'desk'}]\n",
     "preset 'bad': room_programs[0].furniture[0].per: refers to class 'desk', which this room"),
    (OFFICE + "furniture = [{cls = 'desk', arrangement = 'circle'}]\n",
     "preset 'bad': room_programs[0].furniture[0].arrangement: unknown arrangement 'circle'"),
    ("this is not toml", "malformed preset"),
])
def test_bad_presets_give_one_line_naming_the_field(tmp_path, text, message):
    assert message in _preset_error(tmp_path, text)


def test_unknown_profile_lists_the_registered_ones(tmp_path):
    message = _preset_error(tmp_path, "[lighting]\nprofiles = ['disco']\n" + OFFICE)
    assert message == ("preset 'bad': lighting.profiles[0]: unknown lighting profile 'disco' "
                       f"(known: {', '.join(profile_names())})")


def test_rooms_too_small_for_a_door_are_refused_naming_the_room_program(tmp_path):
    message = _preset_error(tmp_path, "door_width = 1.1\n" + OFFICE + "size = [[1.5, 1.6], [4, 5]]\n")
    assert message == ("preset 'bad': room_programs[0].size: office: x min 1.5 m is too small for a "
                       "door: rooms need at least door_width + 0.7 = 1.8 m")


def test_preset_that_is_not_utf8(tmp_path):
    message = _preset_error(tmp_path, b"description = '\xff\xfe'\n")
    assert message.startswith("preset ") and message.endswith("is not UTF-8 text (byte 15)")


def test_bad_preset_exits_2_with_one_line_and_writes_nothing(tmp_path, capsys):
    from simgen.cli import main

    path = tmp_path / "bad.toml"
    path.write_text("[trajectory]\nlook_period = 0\n" + OFFICE)
    rc = main(["build", "--preset", str(path), "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "trajectory.look_period: 0.0 is outside" in err[0]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.toml"]


def test_validate_preset_checks_presets_built_in_python():
    good = Preset(name="p", room_programs=(RoomProgram("office"),))
    assert config.validate_preset(good) == good
    bad = Preset(name="p", room_programs=(RoomProgram("office", weight=math.nan),))
    with pytest.raises(UserError, match=r"^preset 'p': room_programs\[0\]\.weight: nan is not a finite"):
        config.validate_preset(bad)


@pytest.mark.parametrize("changes, message", [
    ({"frames": 10_000_000_000}, "--frames: 10000000000 is outside [2, 100000]"),
    ({"frames": 1}, "--frames: 1 is outside [2, 100000]"),
    ({"seed": -1}, "--seed: -1 is outside [0, 4294967295]"),
    ({"rooms": 0}, "--rooms: 0 is outside [1, 32]"),
    ({"sequences": 65}, "--sequences: 65 is outside [1, 64]"),
    ({"width": 5000}, "--size: 5000 is outside [64, 4096]"),
    ({"workers": 0}, "--workers: 0 is outside [1, 64]"),
    ({"antialias": 1}, "--antialias: expected true or false, got 1"),
])
def test_build_options_have_bounds_named_by_flag(changes, message):
    with pytest.raises(UserError) as info:
        check_build_options(BuildOptions(**{"rooms": 2, **changes}))
    assert str(info.value) == message


def test_build_options_in_range_pass_unchanged():
    options = BuildOptions(rooms=4, seed=3, sequences=2, frames=600, width=640, height=480)
    assert check_build_options(options) == options


@pytest.mark.parametrize("width, height, fx", [(640, 480, 525.0), (320, 240, 262.5), (160, 120, 131.25)])
def test_default_camera_is_the_tum_primesense_one(width, height, fx):
    from simgen.io.dataset import CameraModel

    camera = CameraModel.from_fov(width, height, load_preset("default").trajectory.hfov_deg)
    assert camera.fx == camera.fy == fx
    assert (camera.cx, camera.cy) == ((width - 1) / 2, (height - 1) / 2)


# --- fuzzing: any mapping gives a checked preset or one line ----------------------------------


def _leaf_paths(data, prefix=()):
    """Every path into a preset mapping (tables, lists and their elements)."""
    out = [prefix] if prefix else []
    if isinstance(data, dict):
        for k, v in data.items():
            out += _leaf_paths(v, (*prefix, k))
    elif isinstance(data, list):
        for i, v in enumerate(data):
            out += _leaf_paths(v, (*prefix, i))
    return out


def _replace(data, path, value):
    import copy

    data = copy.deepcopy(data)
    node = data
    for key in path[:-1]:
        node = node[key]
    node[path[-1]] = value
    return data


def _finite_numbers(obj) -> bool:
    data = config.to_dict(obj)
    stack = [data]
    while stack:
        v = stack.pop()
        if isinstance(v, dict):
            stack += list(v.values())
        elif isinstance(v, list):
            stack += v
        elif isinstance(v, float) and not math.isfinite(v):
            return False
    return True


def test_presets_fuzzed_load_checked_or_fail_in_one_line():
    from hypothesis import HealthCheck, given, settings
    from hypothesis import strategies as st

    base = config.to_dict(load_preset("default"))
    paths = _leaf_paths(base)
    value = st.one_of(
        st.none(), st.booleans(), st.text(max_size=5), st.integers(-(2**70), 2**70),
        st.floats(allow_nan=True, allow_infinity=True, allow_subnormal=False),
        st.lists(st.one_of(st.integers(-3, 70), st.floats(-1e12, 1e12, allow_subnormal=False),
                           st.text(max_size=3)), max_size=3),
        st.dictionaries(st.text(max_size=4), st.integers(-3, 3), max_size=2),
        st.sampled_from(["office", "desk", "bright", "rows", "chair"]))

    @settings(max_examples=300, derandomize=True, deadline=None,
              suppress_health_check=[HealthCheck.too_slow])
    @given(edits=st.lists(st.tuples(st.sampled_from(paths), value), min_size=1, max_size=3))
    def check(edits):
        data = base
        for path, v in edits:
            try:
                data = _replace(data, path, v)
            except (KeyError, IndexError, TypeError):  # an earlier edit removed the parent
                continue
        try:
            preset = config.load_options(Preset, data, where="preset 'fuzz'")
        except UserError as exc:
            assert "\n" not in str(exc) and str(exc).startswith("preset 'fuzz': ")
            return
        assert _finite_numbers(preset)
        assert config.validate_preset(preset) == preset

    check()
