"""Sensor models as data: what a real RGB-D camera does to a rendered frame.

    model = get_sensor("kinect_v1")                 # or sensor_from_config({...}) for a preset
    state = None
    for i, frame in enumerate(frames):
        rgb, depth, state = apply_sensor(model, frame.rgb, frame.depth, camera.k,
                                         frame_rng(seed, seq, i), state, dt=1 / fps,
                                         velocity=frame_velocity(poses, i, 1 / fps))

`apply_sensor` is pure given its inputs: the random draws come from the generator passed in, and
what adapts over frames (auto-exposure, white balance) is the returned state, passed to the next
frame. `ideal` is the identity. The models and their sources are in simgen.sensors.depth and
simgen.sensors.colour, registered there with simgen.sensors.registry (a new sensor is a new
module of this package, found by the registry); `SensorModel.to_dict()` is what camera.json
records.
"""

from __future__ import annotations

import numpy as np

from simgen.errors import UserError
from simgen.sensors._params import check_range
from simgen.sensors.colour import ColourSensor, ColourState
from simgen.sensors.depth import ActiveStereoDepth, StructuredLightDepth
from simgen.sensors.registry import (
    SensorModel,
    get_sensor,
    list_sensors,
    model_from_dict,
    register_model,
    register_sensor,
    sensor_help,
)

SENSOR_STREAM = 0x5E45  # mixed into the seed so sensor draws never collide with the build stages'

__all__ = ["ColourSensor", "ColourState", "SensorModel", "StructuredLightDepth", "ActiveStereoDepth",
           "apply_sensor", "camera_velocity", "frame_rng", "frame_velocity", "get_sensor", "list_sensors",
           "register_model", "register_sensor", "sensor_from_config", "sensor_from_dict", "sensor_help"]


def sensor_from_config(section: dict) -> SensorModel:
    """A preset's [sensor] table: `name` (a registered sensor) and optional `depth` and `colour`
    tables overriding that sensor's parameters, e.g. {"name": "kinect_v1", "depth":
    {"max_range_m": 4.0}}. Unknown keys and out-of-range values fail with one line."""
    unknown = sorted(set(section) - {"name", "depth", "colour"})
    if unknown:
        raise UserError(f"sensor: unknown field {unknown[0]!r}; valid: name, depth, colour")
    base = get_sensor(section.get("name", "ideal"), "sensor.name")
    parts = {}
    for part in ("depth", "colour"):
        overrides = section.get(part) or {}
        if not isinstance(overrides, dict):
            raise UserError(f"sensor.{part}: expected a table of parameters, got {overrides!r}")
        current = getattr(base, part)
        if overrides and current is None:
            raise UserError(f"sensor.{part}: sensor {base.name!r} has no {part} model to adjust")
        parts[part] = type(current).from_dict(overrides, current) if overrides else current
    return SensorModel(base.name, parts["depth"], parts["colour"])


def sensor_from_dict(d: dict) -> SensorModel:
    """Inverse of SensorModel.to_dict (e.g. read back from camera.json): each part's model is
    the registered kind it recorded."""
    parts = {part: None if d.get(part) is None else model_from_dict(part, d[part])
             for part in ("depth", "colour")}
    return SensorModel(str(d["name"]), parts["depth"], parts["colour"])


def frame_rng(seed: int, sequence: int, frame: int) -> np.random.Generator:
    """The generator for one frame's sensor noise: a function of (seed, sequence, frame) only, so
    a resumed or parallel build draws the same noise for the same frame."""
    return np.random.default_rng(np.random.SeedSequence([int(seed), SENSOR_STREAM, int(sequence),
                                                         int(frame)]))


def camera_velocity(pose_a: np.ndarray, pose_b: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Mean linear (m/s) and angular (rad/s) velocity, in camera axes, of a camera going from
    camera-to-world pose_a to pose_b in dt seconds (pass the neighbours of a frame and 2 dt for a
    central difference)."""
    import cv2

    check_range("dt", dt, 1e-6, 1e3)
    rel = np.linalg.inv(np.asarray(pose_a, dtype=np.float64)) @ np.asarray(pose_b, dtype=np.float64)
    rotvec, _ = cv2.Rodrigues(rel[:3, :3])
    return rel[:3, 3] / dt, rotvec.ravel() / dt


def frame_velocity(poses: np.ndarray, i: int, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Camera velocity at frame i of a pose sequence whose entries are dt seconds apart: a central
    difference of its neighbours, one-sided at the ends, zero for a single pose."""
    a, b = max(i - 1, 0), min(i + 1, len(poses) - 1)
    if a == b:
        return np.zeros(3), np.zeros(3)
    return camera_velocity(poses[a], poses[b], (b - a) * dt)


def _check_inputs(rgb, depth_m, k, dt, velocity) -> None:
    if not (isinstance(rgb, np.ndarray) and rgb.dtype == np.uint8 and rgb.ndim == 3 and rgb.shape[2] == 3):
        raise UserError(f"rgb: expected a uint8 HxWx3 image, got {getattr(rgb, 'dtype', type(rgb))} "
                        f"{getattr(rgb, 'shape', '')}")
    if not (isinstance(depth_m, np.ndarray) and depth_m.shape == rgb.shape[:2]
            and np.issubdtype(depth_m.dtype, np.floating)):
        raise UserError(f"depth_m: expected float metres of shape {rgb.shape[:2]}, got "
                        f"{getattr(depth_m, 'dtype', type(depth_m))} {getattr(depth_m, 'shape', '')}")
    if not np.all(np.isfinite(depth_m)) or np.any(depth_m < 0):
        raise UserError("depth_m: every value must be finite and >= 0 (0 = no reading)")
    k = np.asarray(k, dtype=np.float64)
    if k.shape != (3, 3) or not np.all(np.isfinite(k)) or k[0, 0] <= 0 or k[1, 1] <= 0:
        raise UserError("k: expected a finite 3x3 intrinsic matrix with fx, fy > 0")
    check_range("dt", dt, 1e-6, 10.0)
    if velocity is not None:
        parts = [np.asarray(v, dtype=np.float64) for v in velocity]
        if len(parts) != 2 or any(p.shape != (3,) or not np.all(np.isfinite(p)) for p in parts):
            raise UserError("velocity: expected (linear m/s, angular rad/s), two finite 3-vectors")


def apply_sensor(sensor: str | SensorModel, rgb: np.ndarray, depth_m: np.ndarray, k: np.ndarray,
                 rng: np.random.Generator, state: ColourState | None = None, *, dt: float = 1 / 30,
                 velocity: tuple[np.ndarray, np.ndarray] | None = None):
    """One frame through a sensor: returns (rgb uint8, depth float32 metres with 0 = no reading,
    state for the next frame). `velocity` is the camera's (linear, angular) velocity in camera
    axes, for motion blur; `dt` the time since the previous frame, for the adapting controllers.
    The depth model draws first, then the colour model, all from `rng`."""
    model = get_sensor(sensor) if isinstance(sensor, str) else sensor
    _check_inputs(rgb, depth_m, k, dt, velocity)
    if model.is_ideal:
        return rgb, depth_m.astype(np.float32, copy=False), state
    k = np.asarray(k, dtype=np.float64)
    depth_out = model.depth.apply(depth_m, k, rng) if model.depth is not None else depth_m
    if model.colour is not None:
        velocity = None if velocity is None else tuple(np.asarray(v, dtype=np.float64) for v in velocity)
        rgb, state = model.colour.apply(rgb, depth_m, k, rng, state, dt, velocity)
    return rgb, depth_out.astype(np.float32, copy=False), state
