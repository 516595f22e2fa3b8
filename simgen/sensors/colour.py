"""Colour sensor model: motion blur, vignetting, auto-exposure and auto white balance that adapt
over frames, shot and read noise. Everything is done on linear intensities (the rendered sRGB
image decoded, the result encoded again), as a sensor integrates light, not sRGB values.

Order per frame: decode -> motion blur (the scene moves across the pixels during the exposure)
-> vignetting (the lens) -> exposure gain and white-balance gains (from the controller state of
the frames before) -> shot and read noise -> encode. The controller then measures this frame and
moves its state one step toward the target, so a change of lighting is followed with a lag.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from typing import ClassVar

import numpy as np

from simgen.errors import UserError
from simgen.options import option
from simgen.sensors._params import Ranged
from simgen.sensors.registry import DEFAULT_COLOUR_KIND, register_model

_ENCODE_LEVELS = 16384  # linear -> sRGB through a table this fine (0.2 of an 8-bit step at black)
MAX_BLUR_SAMPLES = 48


def _srgb_encode(linear: np.ndarray) -> np.ndarray:
    return np.where(linear <= 0.0031308, 12.92 * linear, 1.055 * np.power(linear, 1 / 2.4) - 0.055)


_DECODE = np.where(np.arange(256) / 255 <= 0.04045, np.arange(256) / 255 / 12.92,
                   np.power((np.arange(256) / 255 + 0.055) / 1.055, 2.4)).astype(np.float32)
_ENCODE = np.clip(np.round(_srgb_encode(np.arange(_ENCODE_LEVELS) / (_ENCODE_LEVELS - 1)) * 255),
                  0, 255).astype(np.uint8)


def srgb_to_linear(rgb: np.ndarray) -> np.ndarray:
    """uint8 sRGB -> float32 linear intensity in [0, 1] (IEC 61966-2-1 transfer function)."""
    return _DECODE[rgb]


def linear_to_srgb(linear: np.ndarray) -> np.ndarray:
    """Linear intensity (clipped to [0, 1]) -> uint8 sRGB."""
    idx = np.clip(linear, 0.0, 1.0) * (_ENCODE_LEVELS - 1) + 0.5
    return _ENCODE[idx.astype(np.intp)]


@lru_cache(maxsize=8)
def _vignetting(h: int, w: int, fx: float, fy: float, cx: float, cy: float, strength: float):
    x = (np.arange(w) - cx) / fx
    y = (np.arange(h) - cy) / fy
    cos2 = 1.0 / (1.0 + x[None, :] ** 2 + y[:, None] ** 2)
    v = (1.0 - strength * (1.0 - cos2 ** 2)).astype(np.float32)
    v.setflags(write=False)
    return v


def vignetting_map(shape: tuple[int, int], k: np.ndarray, strength: float) -> np.ndarray:
    """Relative illumination 1 - s (1 - cos^4 theta), theta the angle of the pixel's ray to the
    optical axis (the cos^4 law of natural vignetting; s = 1 is the bare law, s = 0 none)."""
    return _vignetting(int(shape[0]), int(shape[1]), float(k[0, 0]), float(k[1, 1]), float(k[0, 2]),
                       float(k[1, 2]), float(strength))


def pixel_flow(depth_m: np.ndarray, k: np.ndarray, linear: np.ndarray, angular: np.ndarray):
    """Image velocity (du/dt, dv/dt) in px/s of static scene points seen by a camera moving with
    `linear` (m/s) and `angular` (rad/s) velocity, both in the camera frame (OpenCV axes).

    A static point P in the camera frame moves as dP/dt = -v - w x P; projecting it
    (x = X/Z, y = Y/Z) gives the flow below. Pixels with no depth are taken as infinitely far
    (rotation only)."""
    h, w = depth_m.shape
    fx, fy, cx, cy = k[0, 0], k[1, 1], k[0, 2], k[1, 2]
    x = ((np.arange(w, dtype=np.float32) - cx) / fx)[None, :]
    y = ((np.arange(h, dtype=np.float32) - cy) / fy)[:, None]
    inv_z = np.zeros(depth_m.shape, dtype=np.float32)
    np.divide(1.0, depth_m, out=inv_z, where=depth_m > 0)
    vx, vy, vz = (float(c) for c in linear)
    wx, wy, wz = (float(c) for c in angular)
    dz = -vz * inv_z - wx * y + wy * x  # (dZ/dt) / Z
    du = fx * (-vx * inv_z - wy + wz * y - x * dz)
    dv = fy * (-vy * inv_z - wz * x + wx - y * dz)
    return du, dv


def motion_blur(image: np.ndarray, du: np.ndarray, dv: np.ndarray, exposure_s: float) -> np.ndarray:
    """Average of the image over the exposure: each pixel integrates the scene along a line of
    length |flow| * exposure_s centred on it (the exposure is centred on the frame's timestamp),
    sampled at least once per pixel of length (up to MAX_BLUR_SAMPLES)."""
    import cv2

    length = float(np.sqrt(np.max(du * du + dv * dv))) * exposure_s
    if length < 0.5:
        return image
    n = min(MAX_BLUR_SAMPLES, math.ceil(length) + 1)
    h, w = image.shape[:2]
    # sample j at time (j + 1/2) / n - 1/2 of the exposure: start at the first, step by 1/n
    t0, dt = np.float32(-0.5 * exposure_s * (1 - 1 / n)), np.float32(exposure_s / n)
    map_x = np.arange(w, dtype=np.float32)[None, :] - du * t0
    map_y = np.arange(h, dtype=np.float32)[:, None] - dv * t0
    step_x, step_y = -du * dt, -dv * dt
    total = np.zeros(image.shape, dtype=np.float32)
    for j in range(n):
        if j:
            map_x += step_x
            map_y += step_y
        total += cv2.remap(image, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    total *= np.float32(1 / n)
    return total


def shot_read_noise(linear: np.ndarray, full_well_e: float, read_noise: float,
                    rng: np.random.Generator) -> np.ndarray:
    """Signal-dependent noise of a photodiode, intensity 1 = `full_well_e` electrons: photon shot
    noise (Poisson, here its Gaussian limit, variance I / full_well_e) plus read noise (variance
    read_noise^2), so var = I / full_well_e + read_noise^2."""
    sigma = np.maximum(linear, 0.0, dtype=np.float32)
    sigma *= np.float32(1.0 / full_well_e)
    sigma += np.float32(read_noise ** 2)
    np.sqrt(sigma, out=sigma)
    sigma *= rng.standard_normal(linear.shape, dtype=np.float32)
    return linear + sigma


def first_order_step(current: np.ndarray | float, target: np.ndarray | float, dt: float, tau: float):
    """One step of a first-order controller: current + (1 - exp(-dt / tau)) (target - current)."""
    return current + (1.0 - math.exp(-dt / tau)) * (np.asarray(target) - np.asarray(current))


def grey_world_gains(channel_means: np.ndarray, strength: float) -> np.ndarray:
    """White-balance gains (green = 1) that make the channel means equal, raised to `strength`
    (0 = no correction, 1 = the full grey-world correction)."""
    means = np.maximum(np.asarray(channel_means, dtype=np.float64), 1e-6)
    return (means[1] / means) ** strength


@dataclass(frozen=True)
class ColourState:
    """What the colour pipeline carries from frame to frame: exposure gain and white-balance gains."""

    gain: float
    wb: tuple[float, float, float]

    def to_dict(self) -> dict:
        return {"gain": self.gain, "wb": list(self.wb)}

    @classmethod
    def from_dict(cls, d: dict) -> ColourState:
        return cls(float(d["gain"]), tuple(float(g) for g in d["wb"]))


@register_model("colour")
@dataclass(frozen=True)
class ColourSensor(Ranged):
    """An RGB camera's non-idealities.

    Noise: shot noise (Poisson, signal dependent) and read noise in linear units, after the
    standard photon-transfer model (Janesick, "Photon transfer", SPIE 2007; the same pair is the
    noise model of Foi et al. 2008, IEEE TIP, "Practical Poissonian-Gaussian noise modeling").
    Auto-exposure: a first-order controller with time constant `ae_time_constant_s` in log gain
    toward the gain that brings the mean linear intensity to `ae_target` (0.18, mid grey),
    within `gain_min`..`gain_max`. Auto white balance: the same controller in log gains toward
    the grey-world gains, `awb_strength` of the full correction. Motion blur: a line kernel of
    length pixel speed x `exposure_time_s`. Vignetting: the cos^4 law at `vignetting` strength.
    The defaults are plausible for each camera, not calibrated ones.
    """

    full_well_e: float = option(1000.0, range=(10.0, 10000000.0))
    read_noise: float = option(0.002, range=(0.0, 0.1))
    exposure_time_s: float = option(0.02, range=(0.0, 0.2))
    vignetting: float = option(0.5, range=(0.0, 1.0))
    ae_target: float = option(0.18, range=(0.01, 0.9))
    ae_time_constant_s: float = option(0.5, range=(0.001, 600.0))
    gain_min: float = option(0.25, range=(0.01, 100.0))
    gain_max: float = option(8.0, range=(0.01, 100.0))
    awb_strength: float = option(0.8, range=(0.0, 1.0))
    awb_time_constant_s: float = option(1.0, range=(0.001, 600.0))

    KIND: ClassVar[str] = DEFAULT_COLOUR_KIND  # the default kind: recorded without a "kind"
    SECTION: ClassVar[str] = "sensor.colour"

    def check(self) -> None:
        if self.gain_min > self.gain_max:
            raise UserError(f"{self.SECTION}.gain_min: {self.gain_min:g} must not exceed gain_max "
                            f"({self.gain_max:g})")

    def target(self, scene: np.ndarray) -> ColourState:
        """Where the controller is heading for this (pre-gain) linear image."""
        sub = scene[::4, ::4].reshape(-1, 3)
        means = sub.mean(axis=0, dtype=np.float64)
        wb = grey_world_gains(means, self.awb_strength)
        level = float(np.mean(means * wb))
        gain = float(np.clip(self.ae_target / max(level, 1e-6), self.gain_min, self.gain_max))
        return ColourState(gain, tuple(float(g) for g in wb))

    def step(self, state: ColourState, scene: np.ndarray, dt: float) -> ColourState:
        """The controller's next state: one first-order step in log gains toward target(scene)."""
        goal = self.target(scene)
        gain = first_order_step(math.log(state.gain), math.log(goal.gain), dt, self.ae_time_constant_s)
        wb = first_order_step(np.log(state.wb), np.log(goal.wb), dt, self.awb_time_constant_s)
        return ColourState(float(math.exp(gain)), tuple(float(g) for g in np.exp(wb)))

    def apply(self, rgb: np.ndarray, depth_m: np.ndarray, k: np.ndarray, rng: np.random.Generator,
              state: ColourState | None, dt: float, velocity) -> tuple[np.ndarray, ColourState]:
        scene = srgb_to_linear(rgb)
        if velocity is not None and self.exposure_time_s > 0:
            du, dv = pixel_flow(depth_m, k, *velocity)
            scene = motion_blur(scene, du, dv, self.exposure_time_s)
        if self.vignetting > 0:
            scene = scene * vignetting_map(scene.shape[:2], k, self.vignetting)[..., None]
        if state is None:  # a camera settles before it records: start at the first frame's target
            state = self.target(scene)
        exposed = scene * (state.gain * np.asarray(state.wb, dtype=np.float32))
        out = linear_to_srgb(shot_read_noise(exposed, self.full_well_e, self.read_noise, rng))
        return out, self.step(state, scene, dt)
