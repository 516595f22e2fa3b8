"""Stage 4: lighting. Ceiling lights on a grid in every room plus ambient light; each sequence
draws a lighting profile from the registry `PROFILES` (bright, dim, warm, cool, a room switched
off, flicker; `register_profile` adds one) and every frame varies around it. The per-frame state
is what frames.jsonl records."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from simgen.config import LightingConfig
from simgen.pipeline.light_profiles import (  # noqa: F401 (the registry is part of this stage's API)
    PROFILES,
    ProfileKind,
    get_profile,
    profile_names,
    profiles_help,
    register_profile,
)
from simgen.scene import FloorPlan


@dataclass(frozen=True)
class CeilingLight:
    id: int
    room: int
    position: tuple[float, float, float]

    def to_dict(self) -> dict:
        return {"id": self.id, "room": self.room, "position": list(self.position)}


@dataclass(frozen=True)
class LightingProfile:
    name: str
    intensity: float
    colour: tuple[float, float, float]
    ambient: float
    off_rooms: tuple[int, ...]
    drift: float
    phases: tuple[float, ...]  # per light, for the slow drift
    flicker_seed: int

    def to_dict(self) -> dict:
        return {"name": self.name, "intensity": self.intensity, "colour": list(self.colour),
                "ambient": self.ambient, "off_rooms": list(self.off_rooms), "drift": self.drift}


def place_lights(plan: FloorPlan, cfg: LightingConfig) -> list[CeilingLight]:
    """A regular grid of lights per room, 15 cm below the ceiling (no randomness needed)."""
    lights = []
    for room in plan.rooms:
        r = room.rect
        n = max(1, int(round(r.area * cfg.lights_per_area)))
        nx = max(1, int(round(np.sqrt(n * r.width / r.depth))))
        ny = max(1, int(np.ceil(n / nx)))
        for i in range(nx):
            for j in range(ny):
                x = r.x0 + (i + 0.5) * r.width / nx
                y = r.y0 + (j + 0.5) * r.depth / ny
                lights.append(CeilingLight(len(lights), room.id, (x, y, room.height - 0.15)))
    return lights


def make_profile(name: str, plan: FloorPlan, lights: list[CeilingLight], cfg: LightingConfig,
                 rng: np.random.Generator) -> LightingProfile:
    kind = get_profile(name)
    # Jitter so that two sequences with the same profile still differ.
    scale = kind.intensity * float(rng.uniform(0.9, 1.1))
    colour = tuple(float(np.clip(c * rng.uniform(0.96, 1.04), 0, 1)) for c in kind.colour)
    ambient = kind.ambient
    off = ()
    if kind.switches_off_a_room and len(plan.rooms) > 1:
        off = (int(rng.integers(len(plan.rooms))),)
    return LightingProfile(name, scale * cfg.intensity, colour, ambient * cfg.ambient, off,
                           cfg.drift, tuple(float(v) for v in rng.uniform(0, 2 * np.pi, len(lights))),
                           int(rng.integers(2**31)))


def frame_lighting(profile: LightingProfile, lights: list[CeilingLight], frame: int,
                   n_frames: int) -> dict:
    """The lighting state of one frame: ambient level and each light's intensity and colour."""
    t = frame / max(n_frames, 1)
    flicker = np.ones(len(lights))
    if get_profile(profile.name).flickers:
        frng = np.random.default_rng([profile.flicker_seed, frame])
        flicker = np.where(frng.random(len(lights)) < 0.15, frng.uniform(0.2, 0.7, len(lights)), 1.0)
    states = {}
    for light, phase, fl in zip(lights, profile.phases, flicker, strict=False):
        on = light.room not in profile.off_rooms
        level = profile.intensity * (1 + profile.drift * np.sin(2 * np.pi * 3 * t + phase)) * fl
        states[light.id] = round(float(level) if on else 0.0, 5)
    ambient = profile.ambient * (1 + 0.5 * profile.drift * np.sin(2 * np.pi * 2 * t))
    return {"profile": profile.name, "ambient": round(float(ambient), 5),
            "colour": [round(c, 5) for c in profile.colour], "lights": states}
