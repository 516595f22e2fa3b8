"""The registry of lighting profiles a sequence can draw (bright, dim, warm, cool, a room switched
off, flicker; `register_profile` adds one). A leaf: presets validate profile names against it
and simgen.pipeline.light draws from it."""

from __future__ import annotations

from dataclasses import dataclass

from simgen.pipeline.registry_base import add_entry, entry_named


@dataclass(frozen=True)
class ProfileKind:
    """One lighting profile a sequence can draw: its base levels and what else it does.

    `intensity` scales the preset's ceiling-light intensity, `ambient` its ambient level;
    `switches_off_a_room`: one room's lights are off for the whole sequence; `flickers`: each
    frame some lights dip to 20-70 %.
    """

    name: str
    help: str
    intensity: float
    colour: tuple[float, float, float]
    ambient: float
    switches_off_a_room: bool = False
    flickers: bool = False


PROFILES: dict[str, ProfileKind] = {}


def register_profile(kind: ProfileKind) -> ProfileKind:
    return add_entry(PROFILES, kind.name, kind, "lighting profile")


def profile_names() -> tuple[str, ...]:
    """Every registered lighting profile, in registration order."""
    return tuple(PROFILES)


def profiles_help() -> str:
    """One line naming every profile with its help text, for --help texts and docs."""
    return "; ".join(f"{k.name}: {k.help}" for k in PROFILES.values())


def get_profile(name: str) -> ProfileKind:
    return entry_named(PROFILES, name, "lighting profile")


for _kind in (
    ProfileKind("bright", "all lights on, strong and white", 1.3, (1.0, 1.0, 1.0), 1.2),
    ProfileKind("dim", "all lights on at under half strength", 0.45, (1.0, 0.97, 0.92), 0.5),
    ProfileKind("warm", "yellowish light", 0.9, (1.0, 0.82, 0.6), 0.9),
    ProfileKind("cool", "bluish light", 1.0, (0.72, 0.84, 1.0), 1.0),
    ProfileKind("room_off", "one room's lights switched off", 1.0, (1.0, 0.98, 0.95), 0.8,
                switches_off_a_room=True),
    ProfileKind("flicker", "lights dip to 20-70 % at random frames", 0.9, (1.0, 0.95, 0.9), 0.9,
                flickers=True),
):
    register_profile(_kind)
