"""Generation: the stages layout -> furnish -> settle -> light -> trajectory, each with its own
seeded generator, into a GeneratedScene and its scene.json record. No pixels here."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from simgen import __version__
from simgen.config import BuildOptions, Preset, scene_config
from simgen.io.dataset import CameraModel
from simgen.options import check_options
from simgen.scene import FloorPlan, Instance, class_table

# New stages go last: a stage's generator depends only on its place here.
STAGES = ("layout", "furnish", "light", "trajectory", "lighting", "randomise")


@dataclass
class GeneratedScene:
    plan: FloorPlan
    instances: list[Instance]
    lights: list  # CeilingLight
    sequences: list[dict]  # name, start_room, profile, rooms_visited, min_clearance
    poses: list[np.ndarray]  # per sequence (N, 4, 4)
    paths: list[np.ndarray]  # per sequence, smoothed path xy for the preview
    settle_report: dict
    # furnishing rules that placed fewer instances than their count's minimum (furnish.Shortfall)
    shortfalls: list = field(default_factory=list)


def validate_options(options: BuildOptions) -> None:
    """Every build option of its type and within its documented range (BuildOptions' option()
    rules), before any work; named by its flag, ranges spelled as the CLI's parser does."""
    check_options(options, flags=True, dotted=True)


def stage_rngs(seed: int) -> dict[str, np.random.Generator]:
    """One generator per stage, so changing one stage leaves the others' draws unchanged."""
    children = np.random.SeedSequence(seed).spawn(len(STAGES))
    return {name: np.random.default_rng(s) for name, s in zip(STAGES, children, strict=False)}


def camera_for(options: BuildOptions, hfov_deg: float) -> CameraModel:
    return CameraModel.from_fov(options.width, options.height, hfov_deg)


def generate_scene(preset: Preset, options: BuildOptions) -> GeneratedScene:
    from simgen.catalog.assets import furnishing_preset
    from simgen.pipeline.freespace import clearance_grid
    from simgen.pipeline.furnish import furnish_with_shortfalls
    from simgen.pipeline.layout import make_floor_plan
    from simgen.pipeline.light import make_profile, place_lights
    from simgen.pipeline.randomise import scene_look
    from simgen.pipeline.settle import settle
    from simgen.pipeline.trajectory import plan_trajectory

    rngs = stage_rngs(options.seed)
    look = scene_look(preset.randomise, rngs["randomise"])
    lighting = preset.lighting if look is None else look.lighting(preset.lighting)
    plan = make_floor_plan(preset, options.rooms, rngs["layout"])
    placed, shortfalls = furnish_with_shortfalls(plan, furnishing_preset(preset), rngs["furnish"],
                                                 look=look)
    instances, report = settle(placed)
    lights = place_lights(plan, lighting)
    grid = clearance_grid(plan, instances)
    sequences, poses, paths = [], [], []
    profiles = list(preset.lighting.profiles)
    first = int(rngs["lighting"].integers(len(profiles)))
    for k in range(options.sequences):
        # Sequences start in different rooms and cycle through the profiles, so two sequences
        # always differ in path and lighting.
        start_room = (k * max(1, len(plan.rooms) // max(options.sequences, 1))) % len(plan.rooms)
        mapping_run = preset.trajectory.survey_sweep_deg > 0 and \
            k < preset.trajectory.survey_sequences
        traj = plan_trajectory(plan, instances, preset.trajectory, start_room,
                               rngs["trajectory"], grid=grid, fps=options.fps,
                               stride=options.stride, max_frames=options.frames,
                               survey=mapping_run)
        profile = make_profile(profiles[(first + k) % len(profiles)], plan, lights,
                               lighting, rngs["lighting"])
        sequences.append({"name": f"seq_{k:02d}", "start_room": start_room,
                          "mapping_run": mapping_run,
                          "rooms_visited": list(traj.rooms_visited),
                          "min_clearance": round(traj.min_clearance, 4),
                          "fps": options.fps, "stride": options.stride or preset.trajectory.stride,
                          "frames": len(traj.poses), "tour_seconds": round(traj.duration, 3),
                          "tour_sensor_frames": traj.sensor_frames, "tour_legs": traj.legs,
                          "profile": profile.to_dict(), "_profile": profile})
        poses.append(traj.poses)
        paths.append(traj.path_xy)
    return GeneratedScene(plan, instances, lights, sequences, poses, paths,
                          {"steps": report.steps, "settled": report.settled,
                           "dropped": list(report.dropped)}, shortfalls)


def scene_to_dict(gen: GeneratedScene, preset: Preset, options: BuildOptions) -> dict:
    from simgen import catalog
    from simgen.catalog.assets import scene_record

    room_colours = {rp.type: [list(rp.floor_colour), list(rp.wall_colour)]
                    for rp in preset.room_programs}
    return {
        "format": "simgen-scene/1",
        "version": __version__,
        "seed": options.seed,
        "config": scene_config(preset, options),
        "rooms": [r.to_dict() for r in gen.plan.rooms],
        "doors": [d.to_dict() for d in gen.plan.doors],
        "walls": [w.to_dict() for w in gen.plan.walls],
        "wall_thickness": gen.plan.wall_thickness,
        "room_colours": room_colours,
        "lights": [lt.to_dict() for lt in gen.lights],
        "instances": [i.to_dict() for i in gen.instances],
        # the semantic stream's class ids: the catalog's classes and the scene's own (user assets)
        "classes": class_table([*catalog.CLASSES, *(i.cls for i in gen.instances)]),
        "sequences": [{k: v for k, v in s.items() if not k.startswith("_")}
                      for s in gen.sequences],
        "settle": gen.settle_report,
        **scene_record(preset),  # user assets: folder, files and their sha256 (none: no key)
    }


def lights_from_dict(scene: dict) -> list:
    from simgen.pipeline.light import CeilingLight

    return [CeilingLight(d["id"], d["room"], tuple(d["position"])) for d in scene["lights"]]
