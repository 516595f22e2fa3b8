"""Typed, validated configuration: scene presets (TOML in scenes/) and build options.

Every field declares its allowed range next to it and is checked on load by `simgen.options`;
a bad value raises UserError naming the field and the allowed range, so the CLI can exit 2
before anything is written. The field meanings are in docs/formats.md and README.md.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from simgen.errors import UserError
from simgen.limits import BUILD_LIMITS
from simgen.options import (
    OptionError,
    allowed_range,
    check_options,
    load_options,
    option,
    options_to_dict,
)
from simgen.pipeline.arrangements import arrangement_names, arrangements_help, get_arrangement
from simgen.pipeline.rooms import room_type_names

PRESET_DIR = Path(__file__).resolve().parent / "presets"  # also at the top level as scenes/
MAX_ROOMS = BUILD_LIMITS["rooms"][1]
# The default image: the TUM RGB-D / PrimeSense camera, fx = fy = 525 px at 640x480, kept as a
# field of view (fx = 525 exactly at 640, 320 and 160 px wide, in proportion at other widths).
# BuildOptions' width and height defaults and trajectory.hfov_deg's default are these.
DEFAULT_WIDTH, DEFAULT_HEIGHT = 640, 480
TUM_FOCAL_PX = 525
TUM_HFOV_DEG = math.degrees(2 * math.atan(DEFAULT_WIDTH / 2 / TUM_FOCAL_PX))
DOOR_SIDE_MARGIN = 0.35  # metres of wall kept either side of a door (simgen.pipeline.layout uses it)

to_dict = options_to_dict


def _lighting_profiles() -> tuple[str, ...]:
    from simgen.pipeline.light_profiles import profile_names

    return profile_names()


def _furniture_classes() -> tuple[str, ...]:
    from simgen.pipeline.child_processes import sigint_deferred

    with sigint_deferred():  # trimesh's imports catch BaseException: a Ctrl-C would be lost
        from simgen import catalog

    return catalog.classes()  # read now: user assets (simgen.catalog.assets) may have joined


def surface_kinds(cls: str) -> set[str]:
    """The kinds of surface that models of class `cls` offer to others: "top" for supports and
    each ledge's kind ("shelf" for shelf_0, shelf_1, ...; "seat")."""
    from simgen import catalog

    kinds: set[str] = set()
    if cls not in catalog.classes():  # the room program's check names an unknown class
        return kinds
    for spec in catalog.models_of(cls):
        if spec.support_height is not None:
            kinds.add("top")
        kinds.update(catalog.surface_kind(ledge.name) for ledge in catalog.nominal(spec.name).ledges)
    return kinds


def _arrangements() -> tuple[str, ...]:
    return arrangement_names()


def _check_min_max(name: str, pair: tuple[float, float]) -> None:
    if pair[0] > pair[1]:
        raise OptionError(name, f"{list(pair)} must satisfy min <= max")


@dataclass(frozen=True)
class FurnitureRule:
    """How many of one class a room gets and how they are arranged.

    `per`: the count is per instance of that class (chairs per desk); `on`: the objects stand on
    instances of that class (monitors on desks) and are settled by physics; `models`: how many
    distinct models of the class the room uses (1 = every instance is a twin of the same model).
    """

    cls: str = option(choices=_furniture_classes, kind="class", help="furniture class")
    count: tuple[int, int] = option((1, 1), range=(0, 64), help="min and max count")
    per: str | None = option(None, help="the count is per instance of this class")
    on: str | None = option(None, help="stand on instances of this class")
    surface: str = option("top", help="which surface of the `on` class: top, shelf (any shelf "
                                      "board, as bookshelves have) or seat (a sofa's)")
    models: int = option(1, range=(1, 64), help="distinct models of the class in the room")
    arrangement: str = option("auto", choices=_arrangements, kind="arrangement",
                              help=f"how the instances are placed ({arrangements_help()})")

    def check(self) -> None:
        _check_min_max("count", self.count)
        arrangement = get_arrangement(self.arrangement)
        if arrangement.needs_anchor == "per" and self.per is None:
            raise OptionError("arrangement", f"{self.arrangement!r} places next to each instance "
                                             "of a class: give it as `per`")
        if (arrangement.kind == "surface" and arrangement.needs_anchor is None
                and self.on is None):
            raise OptionError("arrangement", f"{self.arrangement!r} places on a support: give "
                                             "its class as `on`")
        if self.surface != "top" and self.on is None:
            raise OptionError("surface", f"{self.surface!r} is a surface of the `on` class: give "
                                         "`on` too")
        offered = surface_kinds(self.on) if self.on is not None else set()
        if offered and self.surface not in offered:
            raise OptionError("surface", f"{self.on!r} models offer no {self.surface!r} surface "
                                         f"(they offer: {', '.join(sorted(offered))})")
        if self.on is not None and arrangement.kind in ("floor", "wall"):
            raise OptionError("arrangement", f"{self.arrangement!r} places on the {arrangement.kind}"
                                             f", not on {self.on!r}: use a surface arrangement")


@dataclass(frozen=True)
class RoomProgram:
    type: str = option(choices=room_type_names, kind="room type", help="room type")
    weight: float = option(1.0, range=(0.001, 1000.0), help="relative frequency of this room")
    size: tuple[tuple[float, float], tuple[float, float]] = option(
        ((4.0, 6.0), (4.0, 6.0)), range=(1.5, 30.0), help="[[x min, x max], [y min, y max]] metres")
    furniture: tuple[FurnitureRule, ...] = option((), length=(0, 64), help="furniture rules")
    clutter: tuple[FurnitureRule, ...] = option(
        (), length=(0, 64), help="rules for small objects, placed after the furniture (on its "
                                 "supports, walls and floor); their counts scale with "
                                 "clutter_density")
    clutter_density: float = option(1.0, range=(0.0, 4.0),
                                    help="scales the room-level clutter counts in this room "
                                         "type (rules with `per` keep their count per instance)")
    floor_colour: tuple[float, float, float] = option((0.55, 0.5, 0.45), range=(0.0, 1.0),
                                                      help="linear RGB")
    wall_colour: tuple[float, float, float] = option((0.85, 0.84, 0.8), range=(0.0, 1.0),
                                                     help="linear RGB")

    def check(self) -> None:
        for axis, pair in zip("xy", self.size, strict=True):
            if pair[0] > pair[1]:
                raise OptionError("size", f"{axis} range {list(pair)} must satisfy min <= max")
        classes_here = {r.cls for r in (*self.furniture, *self.clutter)}
        for section, rules in (("furniture", self.furniture), ("clutter", self.clutter)):
            for j, rule in enumerate(rules):
                for key, ref in (("per", rule.per), ("on", rule.on)):
                    if ref is not None and ref not in classes_here:
                        raise OptionError(f"{section}[{j}].{key}",
                                          f"refers to class {ref!r}, which this room does not "
                                          "furnish")


@dataclass(frozen=True)
class LightingConfig:
    profiles: tuple[str, ...] = option(("bright", "dim", "warm", "cool", "room_off"),
                                       choices=_lighting_profiles, kind="lighting profile",
                                       length=(1, 64),
                                       help="the profiles sequences cycle through")
    ambient: float = option(0.3, range=(0.0, 2.0), help="ambient light level")
    intensity: float = option(6.0, range=(0.0, 100.0),
                              help="point-light intensity of one ceiling light at profile 'bright' x1")
    lights_per_area: float = option(0.08, range=(0.0, 0.5),
                                    help="ceiling lights per square metre (at least one per room)")
    drift: float = option(0.08, range=(0.0, 0.5), help="relative slow per-frame intensity variation")


@dataclass(frozen=True)
class TrajectoryConfig:
    camera_height: float = option(1.1, range=(0.2, 2.0), help="metres above the floor")
    pitch: float = option(-0.12, range=(-1.0, 1.0), help="radians, negative looks down")
    safety_margin: float = option(0.35, range=(0.1, 0.45), help="metres from walls and furniture")
    look_around: float = option(0.6, range=(0.0, 1.5), help="radians amplitude of the yaw sweep")
    look_period: float = option(4.0, range=(0.5, 100.0), help="metres of path per sweep")
    hfov_deg: float = option(TUM_HFOV_DEG, range=(30.0, 120.0),
                             help=f"horizontal field of view, degrees (default: fx = {TUM_FOCAL_PX} at "
                                  f"{DEFAULT_WIDTH} px)")
    cruise_speed: float = option(0.5, range=(0.05, 2.0),
                                 help="m/s on the open path (slower where the view turns fast)")
    max_speed: float = option(1.0, range=(0.05, 3.0), help="m/s never exceeded, shake included")
    acceleration: float = option(0.5, range=(0.05, 5.0), help="m/s^2 at most, speeding up or slowing")
    yaw_rate_deg: float = option(45.0, range=(5.0, 180.0),
                                 help="deg/s the camera turns at most while planned (yaw and pitch)")
    max_angular_rate_deg: float = option(90.0, range=(5.0, 360.0),
                                         help="deg/s never exceeded, shake included")
    stride: int = option(6, range=BUILD_LIMITS["stride"],
                         help="save every stride-th sensor frame (--stride overrides)")
    shake: float = option(0.0, range=(0.0, 3.0),
                          help="hand-held shake: 0 off, 1 = 3 mm and 0.5 deg per axis (std)")
    shake_hz: float = option(2.0, range=(0.2, 10.0), help="shake frequency cut-off, Hz")
    survey_sweep_deg: float = option(0.0, range=(0.0, 90.0),
                                     help="mapping runs stop in each room and look this far to "
                                          "either side of its furniture; 0 = no stops")
    survey_sequences: int = option(1, range=(0, 1000),
                                   help="the first N sequences are mapping runs")

    def check(self) -> None:
        if self.cruise_speed > self.max_speed:
            raise OptionError("cruise_speed", f"{self.cruise_speed} must not exceed max_speed "
                                              f"({self.max_speed})")
        if self.yaw_rate_deg > self.max_angular_rate_deg:
            raise OptionError("yaw_rate_deg", f"{self.yaw_rate_deg} must not exceed "
                                              f"max_angular_rate_deg ({self.max_angular_rate_deg})")


def _sensor_names() -> tuple[str, ...]:
    from simgen.sensors import list_sensors

    return list_sensors()


@dataclass(frozen=True)
class SensorConfig:
    """The camera's sensor model ([sensor]): a registered model (simgen.sensors) and overrides of
    its depth and colour parameters, e.g. depth = {max_range_m = 4.0}. docs/sensors.md lists them."""

    name: str = option("ideal", choices=_sensor_names, kind="sensor", flag="--sensor",
                       help="sensor model; ideal = the renderer's exact output")
    depth: dict[str, float] = field(default_factory=dict, metadata={
        "length": (0, 64), "help": "depth-model parameters replacing the model's defaults"})
    colour: dict[str, float] = field(default_factory=dict, metadata={
        "length": (0, 64), "help": "colour-model parameters replacing the model's defaults"})

    def check(self) -> None:
        self.model()

    def model(self):
        """The simgen.sensors.SensorModel this section names (parameters checked)."""
        from simgen.sensors import sensor_from_config

        try:
            return sensor_from_config({"name": self.name, "depth": dict(self.depth),
                                       "colour": dict(self.colour)})
        except UserError as exc:  # "sensor.depth.x: ..." -> the path below [sensor]
            where, _, message = str(exc).partition(": ")
            raise OptionError(where.removeprefix("sensor").lstrip("."), message) from None


def _check_texture_size(size: int) -> None:
    if size & (size - 1):
        raise OptionError("texture_size", f"{size} must be a power of two")


@dataclass(frozen=True)
class MaterialsConfig:
    """Surface materials ([materials]): procedural textures (simgen.render.textures: wood, fabric,
    carpet, tiles, plaster, brushed metal) with per-instance wear, and shadows from the ceiling
    lights. They change the colour images only. docs/materials.md shows them."""

    textures: bool = option(True, flag="--textures",
                            help="draw procedural textures (false: one flat colour per face)")
    wear: float = option(0.5, range=(0.0, 1.0),
                         help="worn fraction of a textured surface at the highest wear count")
    shadows: bool = option(False, flag="--shadows", help="the ceiling lights cast shadows")
    texture_size: int = option(128, range=(32, 512),
                               help="texels a side of each texture tile (a power of two)")

    def check(self) -> None:
        _check_texture_size(self.texture_size)


@dataclass(frozen=True)
class RandomiseConfig:
    """Domain randomisation per scene ([randomise]; simgen.pipeline.randomise): each scene draws
    its own look of the catalog (a colour shift per model and material, proportions per model)
    and its own light levels, so a corpus varies in more than its layouts. Twins share their
    scene's draw, so they stay twins. All 0 = off: nothing is drawn and a scene is as without."""

    palette: float = option(0.0, range=(0.0, 0.5),
                            help="largest shift per scene of each colour channel of a model's "
                                 "material (0-1 RGB), drawn per model and material")
    shape: float = option(0.0, range=(0.0, 0.3),
                          help="largest change per scene of a model's width, depth and height, "
                               "as a log-scale factor drawn per model and axis")
    lighting: float = option(0.0, range=(0.0, 1.0),
                             help="largest change per scene of the light intensity and the "
                                  "ambient level, as a log-scale factor drawn for each")

    def active(self) -> bool:
        return any(v > 0.0 for v in (self.palette, self.shape, self.lighting))


@dataclass(frozen=True)
class Preset:
    name: str = option(help="the preset's name (default: the file name)")
    description: str = option("", help="one line for listings")
    rooms: int = option(4, range=(1, MAX_ROOMS), help="rooms when --rooms is not given")
    sequences: int = option(2, range=BUILD_LIMITS["sequences"],
                            help="posed RGB-D sequences when --sequences is not given")
    twin_variation: float = option(0.3, range=(0.0, 1.0), help="0 = twins are identical copies")
    book_rows: float = option(0.0, range=(0.0, 1.0),
                              help="how full a bookshelf's rows of upright books are, each book "
                                   "an instance of its own: 0 = none (its boards hold only "
                                   "clutter), 1 = as long as the design's rows")
    wall_height: tuple[float, float] = option((2.6, 3.0), range=(2.2, 5.0), help="min, max metres")
    wall_thickness: float = option(0.12, range=(0.02, 0.5), help="metres")
    door_width: float = option(1.1, range=(0.8, 2.0),
                               help="metres; every room side must be at least door_width + 0.7")
    door_height: float = option(2.1, range=(1.9, 5.0), help="metres, below wall_height's min")
    extra_door_prob: float = option(0.3, range=(0.0, 1.0),
                                    help="chance of a door between two other neighbours")
    room_programs: tuple[RoomProgram, ...] = option((), length=(1, 64),
                                                    help="the kinds of room ([[room_programs]])")
    first_rooms: tuple[str, ...] = option((), choices=room_type_names, kind="room type",
                                          length=(0, MAX_ROOMS),
                                          help="room types forced for the first rooms, in order")
    lighting: LightingConfig = option(LightingConfig())
    trajectory: TrajectoryConfig = option(TrajectoryConfig())
    sensor: SensorConfig = option(SensorConfig())
    materials: MaterialsConfig = option(MaterialsConfig())
    randomise: RandomiseConfig = option(RandomiseConfig())
    assets: str | None = option(None, help="folder of user meshes with an assets.toml manifest "
                                           "(relative to the preset file; docs/assets.md)")

    def check(self) -> None:
        _check_min_max("wall_height", self.wall_height)
        if self.door_height >= self.wall_height[0]:
            raise OptionError("door_height", f"{self.door_height} must be below wall_height's min "
                                             f"({self.wall_height[0]})")
        need = round(self.door_width + 2 * DOOR_SIDE_MARGIN, 3)
        for i, rp in enumerate(self.room_programs):
            for axis, (lo, _) in zip("xy", rp.size, strict=True):
                if lo < need:
                    raise OptionError(
                        f"room_programs[{i}].size",
                        f"{rp.type}: {axis} min {lo} m is too small for a door: rooms need at least "
                        f"door_width + {2 * DOOR_SIDE_MARGIN} = {need} m")
        types = {rp.type for rp in self.room_programs}
        for t in self.first_rooms:
            if t not in types:
                raise OptionError("first_rooms", f"room type {t!r} has no room program")


@dataclass(frozen=True)
class BuildOptions:
    rooms: int = option(range=BUILD_LIMITS["rooms"], flag="--rooms", help="rooms in the scene")
    seed: int = option(0, range=BUILD_LIMITS["seed"], flag="--seed", help="random seed")
    sequences: int = option(2, range=BUILD_LIMITS["sequences"], flag="--sequences",
                            help="posed RGB-D sequences")
    frames: int | None = option(None, range=BUILD_LIMITS["frames"], flag="--frames",
                                help="saved frames per sequence, at most (default: the whole tour)")
    fps: int = option(30, range=BUILD_LIMITS["fps"], flag="--fps",
                      help="sensor clock, frames per second (timestamps are k * stride / fps)")
    stride: int | None = option(None, range=BUILD_LIMITS["stride"], flag="--stride",
                                help="save every K-th sensor frame (default: trajectory.stride)")
    width: int = option(DEFAULT_WIDTH, range=BUILD_LIMITS["width"], flag="--size",
                        help="image width, px")
    height: int = option(DEFAULT_HEIGHT, range=BUILD_LIMITS["height"], flag="--size",
                         help="image height, px")
    workers: int = option(1, range=BUILD_LIMITS["workers"], flag="--workers",
                          help="render processes (the frames do not depend on it)")
    antialias: bool = option(False, flag="--antialias",
                             help="4x MSAA on the colour pass: smoother edges, ~40% slower")


def validate_preset(p: Preset) -> Preset:
    """Check a preset built in Python as `load_preset` checks one read from TOML."""
    return check_options(p, where=f"preset {p.name!r}")


def check_build_options(options: BuildOptions) -> BuildOptions:
    """Check build options (named by their CLI flags in messages)."""
    return check_options(options, flags=True)


def available_presets() -> list[str]:
    return sorted(p.stem for p in PRESET_DIR.glob("*.toml"))


def read_named_toml(name_or_path: str, folder: Path, kind: str) -> tuple[dict, Path]:
    """Parse `folder/NAME.toml`, or the file itself when given a path ending in .toml; a
    missing, unknown or malformed one raises UserError naming it (`kind`: "preset", "suite")."""
    path = Path(name_or_path)
    if path.suffix != ".toml":
        path = folder / f"{name_or_path}.toml"
        if not path.is_file():
            known = ", ".join(sorted(p.stem for p in folder.glob("*.toml"))) or "none"
            raise UserError(f"unknown {kind} {name_or_path!r} (available: {known})")
    elif not path.exists():
        raise UserError(f"{kind} file does not exist: {path}")
    from simgen.io.dataset_paths import JSON_FILE_LIMIT, read_regular_bytes

    try:
        raw = read_regular_bytes(path, JSON_FILE_LIMIT, f"{kind} file")  # a FIFO: one line
    except OSError as exc:
        raise UserError(f"cannot read {kind} {path}: {exc.strerror}") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise UserError(f"{kind} {path} is not UTF-8 text (byte {exc.start})") from None
    try:
        return tomllib.loads(text), path
    except tomllib.TOMLDecodeError as exc:
        raise UserError(f"malformed {kind} {path}: {exc}") from None


def load_preset(name_or_path: str) -> Preset:
    """A preset by name (scenes/NAME.toml) or by path to a TOML file."""
    data, path = read_named_toml(name_or_path, PRESET_DIR, "preset")
    data.setdefault("name", path.stem)
    if isinstance(data.get("assets"), str):  # relative to the preset file; simgen.catalog.assets loads it
        data["assets"] = str((path.parent / data["assets"]).resolve())
    return load_options(Preset, data, where=f"preset {path.stem!r}")


def scene_config(preset: Preset, options: BuildOptions) -> dict:
    """The "config" object a build records in scene.json: the preset and the options without
    --workers, which changes how the frames are made, not what they are (so scene.json and
    --resume do not depend on it)."""
    return {"preset": to_dict(preset),
            "options": {k: v for k, v in to_dict(options).items() if k != "workers"}}


def same_scene_config(recorded: object, wanted: dict) -> bool:
    """Whether a scene.json's recorded config (a preset and build options) is `wanted` (JSON
    form). The recorded one is read with today's defaults, so a build recorded before an option
    existed still matches when that option's default, which keeps the former behaviour, is
    what is wanted: --resume and a finished build's check then carry over a new release."""
    import json

    if recorded == wanted:
        return True
    try:
        preset = load_options(Preset, recorded["preset"])  # type: ignore[index]
        options = load_options(BuildOptions, {"workers": 1, **recorded["options"]})  # type: ignore[index]
    except (UserError, KeyError, TypeError):
        return False
    return json.loads(json.dumps(scene_config(preset, options))) == wanted


def parse_size(text: str) -> tuple[int, int]:
    """'640x480' -> (640, 480), within BuildOptions' width and height ranges (64x48 to
    4096x4096)."""
    try:
        w_text, h_text = text.lower().split("x")
        w, h = int(w_text), int(h_text)
    except ValueError:
        raise UserError(f"--size: {text!r} is not WIDTHxHEIGHT (e.g. {DEFAULT_WIDTH}x"
                        f"{DEFAULT_HEIGHT})") from None
    (w_lo, w_hi), (h_lo, h_hi) = allowed_range(BuildOptions, "width"), allowed_range(BuildOptions, "height")
    if not (w_lo <= w <= w_hi and h_lo <= h <= h_hi):
        raise UserError(f"--size: {text} is outside {w_lo}x{h_lo} .. {w_hi}x{h_hi}")
    return w, h
