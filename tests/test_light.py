"""Stage 4, lighting: the profile registry, the ceiling-light grid and the per-frame states."""

from __future__ import annotations

import numpy as np
import pytest

from simgen.config import LightingConfig
from simgen.pipeline.light import (
    PROFILES,
    ProfileKind,
    frame_lighting,
    get_profile,
    make_profile,
    place_lights,
    profile_names,
    profiles_help,
    register_profile,
)
from simgen.scene import FloorPlan, Rect, Room

CFG = LightingConfig()


def _plan(*rects: Rect, height: float = 2.8) -> FloorPlan:
    rooms = tuple(Room(i, "office", r, height) for i, r in enumerate(rects))
    return FloorPlan(rooms, (), (), 0.12)


TWO_ROOMS = _plan(Rect(0.0, 0.0, 10.0, 5.0), Rect(10.0, 0.0, 14.0, 4.0))


def test_registry_lists_the_profiles_in_order_with_help():
    assert profile_names() == ("bright", "dim", "warm", "cool", "room_off", "flicker")
    assert all(PROFILES[n].help for n in profile_names())
    assert [n for n in profile_names() if PROFILES[n].switches_off_a_room] == ["room_off"]
    assert [n for n in profile_names() if PROFILES[n].flickers] == ["flicker"]
    assert profiles_help().startswith("bright: all lights on, strong and white; dim: ")
    assert profiles_help().count(";") == len(PROFILES) - 1


def test_registering_a_name_twice_or_asking_for_an_unknown_one_fails():
    with pytest.raises(ValueError, match="registered twice"):
        register_profile(ProfileKind("dim", "again", 1.0, (1.0, 1.0, 1.0), 1.0))
    with pytest.raises(ValueError, match=r"unknown lighting profile 'disco' \(known: bright, dim"):
        get_profile("disco")


def test_a_registered_profile_is_usable_by_name():
    kind = ProfileKind("test_red", "red light", 2.0, (1.0, 0.0, 0.0), 0.5)
    register_profile(kind)
    try:
        lights = place_lights(TWO_ROOMS, CFG)
        p = make_profile("test_red", TWO_ROOMS, lights, CFG, np.random.default_rng(0))
        assert 2.0 * 0.9 * CFG.intensity <= p.intensity <= 2.0 * 1.1 * CFG.intensity
        assert p.ambient == pytest.approx(0.5 * CFG.ambient)
        assert p.colour[1] == 0.0 and p.colour[2] == 0.0 and p.off_rooms == ()
    finally:
        del PROFILES["test_red"]


def test_lights_form_a_grid_inside_each_room_below_the_ceiling():
    lights = place_lights(TWO_ROOMS, LightingConfig(lights_per_area=0.08))
    # room 0: 50 m2 x 0.08 = 4 wanted; aspect 2:1 -> nx = round(sqrt(8)) = 3, ny = ceil(4/3) = 2
    room0 = [lt for lt in lights if lt.room == 0]
    assert [lt.position for lt in room0] == [
        (x, y, 2.65) for x in (10 / 6, 5.0, 50 / 6) for y in (1.25, 3.75)]
    room1 = [lt for lt in lights if lt.room == 1]  # 16 m2 -> round(1.28) = 1 light, at the centre
    assert [lt.position for lt in room1] == [(12.0, 2.0, 2.65)]
    assert [lt.id for lt in lights] == list(range(len(lights)))


def test_every_room_gets_a_light_even_at_zero_density():
    lights = place_lights(TWO_ROOMS, LightingConfig(lights_per_area=0.0))
    assert [lt.room for lt in lights] == [0, 1]
    assert lights[0].position == (5.0, 2.5, 2.65)


def test_profiles_are_deterministic_by_generator_and_jittered():
    lights = place_lights(TWO_ROOMS, CFG)
    a = make_profile("warm", TWO_ROOMS, lights, CFG, np.random.default_rng(5))
    b = make_profile("warm", TWO_ROOMS, lights, CFG, np.random.default_rng(5))
    c = make_profile("warm", TWO_ROOMS, lights, CFG, np.random.default_rng(6))
    assert a == b and a != c
    base = PROFILES["warm"]
    assert base.intensity * 0.9 * CFG.intensity <= a.intensity <= base.intensity * 1.1 * CFG.intensity
    for got, ref in zip(a.colour, base.colour, strict=True):
        assert min(ref * 0.96, 1.0) <= got <= min(ref * 1.04, 1.0)
    assert len(a.phases) == len(lights)


def test_room_off_switches_off_one_room_and_only_when_there_are_two():
    lights = place_lights(TWO_ROOMS, CFG)
    p = make_profile("room_off", TWO_ROOMS, lights, CFG, np.random.default_rng(1))
    assert len(p.off_rooms) == 1
    state = frame_lighting(p, lights, 0, 10)
    for lt in lights:
        assert (state["lights"][lt.id] == 0.0) == (lt.room in p.off_rooms)
    one = _plan(Rect(0.0, 0.0, 5.0, 5.0))
    assert make_profile("room_off", one, place_lights(one, CFG), CFG,
                        np.random.default_rng(1)).off_rooms == ()


def test_frame_states_drift_around_the_profile_level():
    lights = place_lights(TWO_ROOMS, CFG)
    p = make_profile("bright", TWO_ROOMS, lights, CFG, np.random.default_rng(2))
    states = [frame_lighting(p, lights, f, 50) for f in range(50)]
    levels = np.array([[s["lights"][lt.id] for lt in lights] for s in states])
    assert np.all(levels >= p.intensity * (1 - CFG.drift) - 1e-4)
    assert np.all(levels <= p.intensity * (1 + CFG.drift) + 1e-4)
    assert levels.std(axis=0).min() > 0  # every light drifts
    ambient = np.array([s["ambient"] for s in states])
    assert np.all(np.abs(ambient / p.ambient - 1) <= 0.5 * CFG.drift + 1e-4)
    assert states[0]["profile"] == "bright" and states[0]["colour"] == [round(c, 5) for c in p.colour]
    assert frame_lighting(p, lights, 7, 50) == states[7]


def test_only_flicker_dips_lights_below_the_drift_band():
    plan = _plan(Rect(0.0, 0.0, 20.0, 20.0))
    lights = place_lights(plan, CFG)  # 32 lights
    for name in profile_names():
        p = make_profile(name, plan, lights, CFG, np.random.default_rng(3))
        levels = np.array([[frame_lighting(p, lights, f, 40)["lights"][lt.id] for lt in lights]
                           for f in range(40)])
        dipped = levels < p.intensity * (1 - CFG.drift) - 1e-4
        if name == "flicker":
            assert 0.05 < dipped.mean() < 0.3  # about 15 % of lights per frame
            assert levels.min() >= 0.2 * p.intensity * (1 - CFG.drift) - 1e-4
        else:
            assert not dipped.any(), name
