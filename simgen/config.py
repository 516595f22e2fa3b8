"""Typed, validated configuration: scene presets (TOML in scenes/) and build options.

Every field is checked on load; a bad value raises UserError naming the field and the allowed
range, so the CLI can exit 2 before anything is written.
"""

from __future__ import annotations

import dataclasses
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from simgen.errors import UserError

PRESET_DIR = Path(__file__).resolve().parent.parent / "scenes"
MAX_ROOMS = 32
ROOM_TYPES = ("office", "lab", "meeting_room", "kitchen", "living_room", "bedroom", "corridor",
              "storage")
LIGHTING_PROFILES = ("bright", "dim", "warm", "cool", "room_off", "flicker")


@dataclass(frozen=True)
class FurnitureRule:
    """How many of one class a room gets and how they are arranged.

    `per`: the count is per instance of that class (chairs per desk); `on`: the objects stand on
    instances of that class (monitors on desks) and are settled by physics; `models`: how many
    distinct models of the class the room uses (1 = every instance is a twin of the same model).
    """

    cls: str
    count: tuple[int, int] = (1, 1)
    per: str | None = None
    on: str | None = None
    models: int = 1
    arrangement: str = "auto"  # auto | rows | wall | centre | free


@dataclass(frozen=True)
class RoomProgram:
    type: str
    weight: float = 1.0
    size: tuple[tuple[float, float], tuple[float, float]] = ((4.0, 6.0), (4.0, 6.0))
    furniture: tuple[FurnitureRule, ...] = ()
    floor_colour: tuple[float, float, float] = (0.55, 0.5, 0.45)
    wall_colour: tuple[float, float, float] = (0.85, 0.84, 0.8)


@dataclass(frozen=True)
class LightingConfig:
    profiles: tuple[str, ...] = ("bright", "dim", "warm", "cool", "room_off")
    ambient: float = 0.3
    intensity: float = 6.0  # point-light intensity of one ceiling light at profile "bright" x1
    lights_per_area: float = 0.08  # ceiling lights per square metre (at least one per room)
    drift: float = 0.08  # relative slow per-frame intensity variation


@dataclass(frozen=True)
class TrajectoryConfig:
    camera_height: float = 1.1
    pitch: float = -0.12  # radians, negative looks down
    safety_margin: float = 0.35  # metres from walls and furniture
    look_around: float = 0.6  # radians amplitude of the yaw sweep
    look_period: float = 4.0  # metres of path per sweep
    hfov_deg: float = 62.4  # TUM Freiburg-like (fx = 525 at 640 px)


@dataclass(frozen=True)
class Preset:
    name: str
    description: str = ""
    rooms: int = 4
    twin_variation: float = 0.3
    wall_height: tuple[float, float] = (2.6, 3.0)
    wall_thickness: float = 0.12
    door_width: float = 1.1
    door_height: float = 2.1
    extra_door_prob: float = 0.3
    room_programs: tuple[RoomProgram, ...] = ()
    first_rooms: tuple[str, ...] = ()  # room types forced for the first rooms, in order
    lighting: LightingConfig = field(default_factory=LightingConfig)
    trajectory: TrajectoryConfig = field(default_factory=TrajectoryConfig)


@dataclass(frozen=True)
class BuildOptions:
    rooms: int
    seed: int = 0
    sequences: int = 2
    frames: int = 300
    width: int = 640
    height: int = 480
    workers: int = 1
    antialias: bool = False  # 4x MSAA on the colour pass: smoother edges, ~40% slower


# --- generic dict -> dataclass with validation -------------------------------------------------


def _fail(where: str, message: str) -> UserError:
    return UserError(f"{where}: {message}")


def _coerce(value: Any, annotation: str, where: str) -> Any:
    """Convert a TOML value to the annotated type (by name: dataclass fields are strings)."""
    ann = annotation.replace(" ", "")
    if ann.endswith("|None"):
        return None if value is None else _coerce(value, ann[: -len("|None")], where)
    if ann == "str":
        if not isinstance(value, str):
            raise _fail(where, f"expected a string, got {value!r}")
        return value
    if ann == "int":
        if isinstance(value, bool) or not isinstance(value, int):
            raise _fail(where, f"expected an integer, got {value!r}")
        return value
    if ann == "float":
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise _fail(where, f"expected a number, got {value!r}")
        return float(value)
    if ann.startswith("tuple[") and ann.endswith(",...]"):
        inner = ann[len("tuple["): -len(",...]")]
        if not isinstance(value, list):
            raise _fail(where, f"expected a list, got {value!r}")
        return tuple(_coerce(v, inner, f"{where}[{i}]") for i, v in enumerate(value))
    if ann.startswith("tuple["):
        parts = _split_top(ann[len("tuple["): -1])
        if not isinstance(value, list) or len(value) != len(parts):
            raise _fail(where, f"expected a list of {len(parts)} values, got {value!r}")
        pairs = enumerate(zip(value, parts, strict=True))
        return tuple(_coerce(v, p, f"{where}[{i}]") for i, (v, p) in pairs)
    cls = _DATACLASSES.get(ann)
    if cls is not None:
        if not isinstance(value, dict):
            raise _fail(where, f"expected a table, got {value!r}")
        return from_dict(cls, value, where)
    raise TypeError(f"unsupported annotation {annotation}")


def _split_top(s: str) -> list[str]:
    parts, depth, start = [], 0, 0
    for i, ch in enumerate(s):
        if ch == "[":
            depth += 1
        elif ch == "]":
            depth -= 1
        elif ch == "," and depth == 0:
            parts.append(s[start:i])
            start = i + 1
    parts.append(s[start:])
    return parts


def from_dict(cls: type, data: dict, where: str) -> Any:
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise _fail(where, f"unknown key {unknown[0]!r} (known: {', '.join(fields)})")
    kwargs = {}
    for name, f in fields.items():
        if name in data:
            kwargs[name] = _coerce(data[name], str(f.type), f"{where}.{name}")
        elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            raise _fail(where, f"missing required key {name!r}")
    return cls(**kwargs)


_DATACLASSES = {c.__name__: c for c in (FurnitureRule, RoomProgram, LightingConfig,
                                          TrajectoryConfig)}


def to_dict(obj: Any) -> Any:
    """JSON-able form of a config dataclass (tuples become lists)."""
    if dataclasses.is_dataclass(obj):
        return {f.name: to_dict(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, tuple | list):
        return [to_dict(v) for v in obj]
    return obj


# --- semantic checks ---------------------------------------------------------------------------


def _check_range(where: str, value: float, lo: float, hi: float) -> None:
    if not lo <= value <= hi:
        raise _fail(where, f"{value} is outside [{lo}, {hi}]")


def validate_preset(p: Preset) -> Preset:
    from simgen import catalog

    w = f"preset {p.name!r}"
    _check_range(f"{w}: rooms", p.rooms, 1, MAX_ROOMS)
    _check_range(f"{w}: twin_variation", p.twin_variation, 0.0, 1.0)
    _check_range(f"{w}: wall_thickness", p.wall_thickness, 0.02, 0.5)
    _check_range(f"{w}: door_width", p.door_width, 0.8, 2.0)
    _check_range(f"{w}: extra_door_prob", p.extra_door_prob, 0.0, 1.0)
    lo, hi = p.wall_height
    if not 2.2 <= lo <= hi <= 5.0:
        raise _fail(f"{w}: wall_height", f"{list(p.wall_height)} must satisfy 2.2 <= min <= max <= 5")
    if not 1.9 <= p.door_height < lo:
        raise _fail(f"{w}: door_height", f"{p.door_height} must be in [1.9, wall_height min)")
    if not p.room_programs:
        raise _fail(w, "no [[room_programs]] given")
    types = [rp.type for rp in p.room_programs]
    for i, rp in enumerate(p.room_programs):
        rw = f"{w}: room_programs[{i}]"
        if rp.type not in ROOM_TYPES:
            raise _fail(f"{rw}.type", f"unknown room type {rp.type!r} (known: {', '.join(ROOM_TYPES)})")
        if rp.weight <= 0:
            raise _fail(f"{rw}.weight", f"{rp.weight} must be > 0")
        for axis, (a, b) in zip("xy", rp.size, strict=False):
            if not 1.5 <= a <= b <= 30:
                raise _fail(f"{rw}.size", f"{axis} range {[a, b]} must satisfy 1.5 <= min <= max <= 30")
        classes_here = {r.cls for r in rp.furniture}
        for j, rule in enumerate(rp.furniture):
            fw = f"{rw}.furniture[{j}]"
            if rule.cls not in catalog.CLASSES:
                raise _fail(f"{fw}.cls", f"unknown class {rule.cls!r} (known: {', '.join(catalog.CLASSES)})")
            cmin, cmax = rule.count
            if not 0 <= cmin <= cmax <= 64:
                raise _fail(f"{fw}.count", f"{list(rule.count)} must satisfy 0 <= min <= max <= 64")
            if rule.models < 1:
                raise _fail(f"{fw}.models", f"{rule.models} must be >= 1")
            for ref in (rule.per, rule.on):
                if ref is not None and ref not in classes_here:
                    raise _fail(fw, f"refers to class {ref!r}, which this room does not furnish")
            if rule.arrangement not in ("auto", "rows", "wall", "centre", "free"):
                raise _fail(f"{fw}.arrangement", f"unknown arrangement {rule.arrangement!r}")
    for t in p.first_rooms:
        if t not in types:
            raise _fail(f"{w}: first_rooms", f"room type {t!r} has no room program")
    for prof in p.lighting.profiles:
        if prof not in LIGHTING_PROFILES:
            raise _fail(f"{w}: lighting.profiles",
                        f"unknown profile {prof!r} (known: {', '.join(LIGHTING_PROFILES)})")
    if not p.lighting.profiles:
        raise _fail(f"{w}: lighting.profiles", "must list at least one profile")
    t = p.trajectory
    _check_range(f"{w}: trajectory.camera_height", t.camera_height, 0.2, 2.0)
    _check_range(f"{w}: trajectory.safety_margin", t.safety_margin, 0.1, 0.45)
    _check_range(f"{w}: trajectory.hfov_deg", t.hfov_deg, 30.0, 120.0)
    return p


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
    elif not path.is_file():
        raise UserError(f"{kind} file does not exist: {path}")
    try:
        return tomllib.loads(path.read_text()), path
    except tomllib.TOMLDecodeError as exc:
        raise UserError(f"malformed {kind} {path}: {exc}") from None


def load_preset(name_or_path: str) -> Preset:
    """A preset by name (scenes/NAME.toml) or by path to a TOML file."""
    data, path = read_named_toml(name_or_path, PRESET_DIR, "preset")
    data.setdefault("name", path.stem)
    return validate_preset(from_dict(Preset, data, f"preset {path.stem!r}"))


def parse_size(text: str) -> tuple[int, int]:
    """'640x480' -> (640, 480); images from 64x48 to 4096x4096."""
    try:
        w_text, h_text = text.lower().split("x")
        w, h = int(w_text), int(h_text)
    except ValueError:
        raise UserError(f"--size: {text!r} is not WIDTHxHEIGHT (e.g. 640x480)") from None
    if not (64 <= w <= 4096 and 48 <= h <= 4096):
        raise UserError(f"--size: {text} is outside 64x48 .. 4096x4096")
    return w, h
