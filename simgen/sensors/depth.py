"""Depth sensor models: a structured-light camera (Kinect v1) and an active-stereo camera
(RealSense D435), each a frozen parameter set and small pure functions over a metric depth map
(float metres, 0 = no reading), registered with simgen.sensors.registry beside the named cameras
(kinect_v1, realsense_d435) made of them.

Geometry that lives in the image (projector and second-imager shadows, blur, edge bands) uses the
image's own intrinsics `k`; the disparity physics (quantization, noise) uses the sensor's native
focal length `focal_px` and baseline, so a model means the same thing at any rendered size.

A lookup-based alternative is habitat-sim's RedwoodDepthNoiseModel, which distorts depth with a
table measured on a real structured-light camera (Choi, Zhou, Koltun, "Robust reconstruction of
indoor scenes", CVPR 2015); the models here are parametric so that every term has a formula to
test against.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from simgen.errors import UserError
from simgen.options import option
from simgen.sensors._params import Ranged
from simgen.sensors.colour import ColourSensor
from simgen.sensors.registry import SensorModel, register_model, register_sensor


def disparity_px(depth_m: np.ndarray, focal_baseline: float) -> np.ndarray:
    """Disparity f b / z in pixels (float32, ample for 1/8-px steps), 0 where there is no reading."""
    out = np.zeros(depth_m.shape, dtype=np.float32)
    np.divide(np.float32(focal_baseline), depth_m, out=out, where=depth_m > 0)
    return out


def depth_from_disparity(disp: np.ndarray, focal_baseline: float) -> np.ndarray:
    """Depth f b / d in metres (float32), 0 where the disparity is not positive."""
    out = np.zeros(disp.shape, dtype=np.float32)
    np.divide(np.float32(focal_baseline), disp, out=out, where=disp > 0)
    return out


def quantize_disparity(disp: np.ndarray, steps_per_px: float) -> np.ndarray:
    """Disparity rounded to 1/steps_per_px of a pixel (the Kinect v1 reports 1/8 px)."""
    return np.round(disp * np.float32(steps_per_px)) / np.float32(steps_per_px)


def quantization_step_m(z: float | np.ndarray, focal_baseline: float, steps_per_px: float):
    """Spacing of the depth values a disparity quantizer can report near z: z^2 / (f b s)."""
    return np.square(z) / (focal_baseline * steps_per_px)


def angle_factor(theta: float | np.ndarray):
    """theta / (pi/2 - theta), the growth of Nguyen et al.'s noise terms toward grazing incidence."""
    return theta / (np.float32(np.pi / 2) - theta)


def kinect_axial_sigma_m(z: float | np.ndarray, a: float, b: float, z0: float,
                         theta: float | np.ndarray = 0.0, c: float = 0.0):
    """Nguyen, Izadi, Lovell 2012 (3DIMPVT, "Modeling Kinect sensor noise for improved 3D
    reconstruction and tracking"), axial noise of a Kinect v1 at depth z and incidence angle theta:
    sigma_z = a + b (z - z0)^2 + c / sqrt(z) * (theta / (pi/2 - theta))^2, with a = 0.0012 m,
    b = 0.0019 /m, z0 = 0.4 m, c = 0.0001 m^1.5; the last term matters only near grazing."""
    z = np.asarray(z)
    out = a + b * np.square(z - z0)  # keeps a float32 map float32
    if c:
        out = out + c / np.sqrt(np.maximum(z, 1e-3)) * np.square(angle_factor(theta))
    return out


def incidence_cos(depth_m: np.ndarray, k: np.ndarray) -> np.ndarray:
    """|cos| of the angle between each pixel's ray and its surface normal (1 where a neighbour
    has no reading).

    With P = z (x, y, 1) and x = (u - cx) / fx, the cross product of dP/du and dP/dv is parallel
    to n = (-gu, -gv, gu x + gv y + z) with gu = fx dz/du, gv = fy dz/dv, and n . (x, y, 1) = z,
    so cos = z / (|n| |(x, y, 1)|), from the depth map's central differences alone."""
    import cv2

    h, w = depth_m.shape
    x = ((np.arange(w, dtype=np.float32) - k[0, 2]) / k[0, 0])[None, :]
    y = ((np.arange(h, dtype=np.float32) - k[1, 2]) / k[1, 1])[:, None]
    z = depth_m.astype(np.float32, copy=False)
    gv, gu = np.gradient(z)
    gu *= np.float32(k[0, 0])
    gv *= np.float32(k[1, 1])
    n3 = gu * x + gv * y + z
    norm = np.sqrt((gu * gu + gv * gv + n3 * n3) * (x * x + y * y + 1))
    cos = np.ones_like(z)
    inside = cv2.erode((depth_m > 0).astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool) & (norm > 0)
    np.divide(z, norm, out=cos, where=inside)
    return np.minimum(cos, 1.0)


def jitter_pixels(depth_m: np.ndarray, sigma_px: float | np.ndarray, rng: np.random.Generator,
                  where: np.ndarray | None = None) -> np.ndarray:
    """Lateral noise: a pixel reads the depth of a neighbour at a Gaussian offset (sigma_px per
    axis, a number or a per-pixel map, rounded to whole pixels). Only pixels in `where` move (all
    if None): on smooth surfaces
    the shift changes almost nothing, at depth edges it makes the ragged, wandering boundaries of
    a real sensor (Nguyen et al. 2012 measure a lateral sigma of about 0.8-1 px; Handa et al. 2014
    shift pixels the same way)."""
    if not np.any(sigma_px):
        return depth_m
    h, w = depth_m.shape
    ys, xs = np.nonzero(np.ones((h, w), bool) if where is None else where)
    sigma = sigma_px[ys, xs] if isinstance(sigma_px, np.ndarray) else np.float32(sigma_px)
    offsets = np.rint(rng.standard_normal((2, ys.size), dtype=np.float32) * sigma).astype(np.intp)
    out = depth_m.copy()
    out[ys, xs] = depth_m[np.clip(ys + offsets[0], 0, h - 1), np.clip(xs + offsets[1], 0, w - 1)]
    return out


def near(mask: np.ndarray, radius_px: int) -> np.ndarray:
    """Pixels within `radius_px` (a square window) of a True pixel of mask."""
    import cv2

    if radius_px <= 0:
        return mask
    return cv2.dilate(mask.astype(np.uint8), np.ones((2 * radius_px + 1,) * 2, np.uint8)).astype(bool)


def offset_shadow(depth_m: np.ndarray, fx: float, offset_m: float) -> np.ndarray:
    """Pixels whose surface point a second device offset by `offset_m` along the camera's x axis
    cannot see (the IR projector of a structured-light camera, the second imager of a stereo
    pair): True where the point is occluded from there.

    In the offset device's rectified view a pixel at column u with disparity d = fx |b| / z lands
    at u - d (device on +x). Along a row, the point is hidden when some pixel between it and the
    device lands at or before it: for a device on +x, when u - d >= min over u' > u of (u' - d').
    So a device on +x shadows the background just left of a nearer object, over
    fx |b| (1/z_near - 1/z_far) pixels. Pixels with no reading neither cast nor receive shadow."""
    if offset_m == 0:
        return np.zeros(depth_m.shape, dtype=bool)
    if offset_m < 0:
        return offset_shadow(depth_m[:, ::-1], fx, -offset_m)[:, ::-1]
    valid = depth_m > 0
    w = depth_m.shape[1]
    columns = np.arange(w, dtype=np.float32)[None, :]
    landed = np.where(valid, columns - disparity_px(depth_m, fx * offset_m), np.float32(np.inf))
    right_min = np.minimum.accumulate(landed[:, ::-1], axis=1)[:, ::-1]
    beyond = np.full_like(landed, np.inf)
    beyond[:, :-1] = right_min[:, 1:]
    return valid & (landed >= beyond)


def disparity_jumps(disp: np.ndarray, radius_px: int) -> np.ndarray:
    """Per pixel, the range (max - min) of the valid disparities in its (2r+1)^2 window."""
    import cv2

    if radius_px == 0:
        return np.zeros(disp.shape)
    kernel = np.ones((2 * radius_px + 1,) * 2, np.uint8)
    valid = disp > 0
    hi = cv2.dilate(np.where(valid, disp, np.float32(0)), kernel)
    lo = cv2.erode(np.where(valid, disp, np.float32(np.inf)), kernel)
    return np.where(valid, hi - lo, np.float32(0))


class RangedDepth(Ranged):
    """A depth model's parameters: a reading range (min_range_m < max_range_m) and a recorded
    kind."""

    KIND: ClassVar[str] = ""
    SECTION: ClassVar[str] = "sensor.depth"

    def check(self) -> None:
        if self.min_range_m >= self.max_range_m:
            raise UserError(f"{self.SECTION}.min_range_m: {self.min_range_m:g} must be below "
                            f"max_range_m ({self.max_range_m:g})")

    def to_dict(self) -> dict:
        return {"kind": self.KIND, **super().to_dict()}


@register_model("depth")
@dataclass(frozen=True)
class StructuredLightDepth(RangedDepth):
    """Kinect v1 (the TUM RGB-D camera), structured light.

    - Depth is triangulated from a disparity quantized to 1/8 px between the IR camera and the IR
      projector (baseline 0.075 m, IR focal length about 580 px): Khoshelham and Elberink 2012
      (Sensors 12(2), "Accuracy and resolution of Kinect depth data for indoor mapping
      applications"), whose depth resolution grows as z^2 / (f b) / 8; the same 1/8-px
      quantization of a noisy disparity is the ICL-NUIM model (Handa, Whelan, McDonald, Davison
      2014, ICRA, "A benchmark for RGB-D visual odometry, 3D reconstruction and SLAM").
    - Axial noise sigma_z = 0.0012 + 0.0019 (z - 0.4)^2 + 0.0001 / sqrt(z) (theta / (pi/2 - theta))^2
      m, theta the incidence angle (Nguyen, Izadi, Lovell 2012). The curve is a real sensor's
      total error, quantization included, so the Gaussian disparity noise carries the variance
      the quantizer does not add (Sheppard: a quantizer of step q adds q^2 / 12).
    - Lateral noise: pixel jitter of sigma_L = 0.8 + 0.035 theta / (pi/2 - theta) px (Nguyen et
      al. 2012) within 3 sigma of depth discontinuities, the only place it shows.
    - No reading outside 0.5-4.5 m (Khoshelham and Elberink report 0.5-5 m with the error
      unusable beyond about 4-5 m), where the correlation window straddles a depth discontinuity
      (a disparity range above `edge_disparity_px` within `edge_radius_px`), at incidence beyond
      `max_incidence_deg` (the pattern is too foreshortened to match), and in the shadow of
      the IR projector, which sits `projector_offset_m` along the camera's x axis (+0.075: on the
      camera's right as it looks out; the shadow falls left of near objects).
    """

    focal_px: float = option(580.0, range=(50.0, 5000.0))
    baseline_m: float = option(0.075, range=(0.005, 1.0))
    subpixel_steps: float = option(8.0, range=(1.0, 64.0))
    axial_a_m: float = option(0.0012, range=(0.0, 0.1))
    axial_b_per_m: float = option(0.0019, range=(0.0, 0.1))
    axial_z0_m: float = option(0.4, range=(0.0, 2.0))
    axial_angle_m: float = option(0.0001, range=(0.0, 0.1))
    lateral_sigma_px: float = option(0.8, range=(0.0, 5.0))
    lateral_angle_px: float = option(0.035, range=(0.0, 1.0))
    max_incidence_deg: float = option(85.0, range=(1.0, 89.0))
    min_range_m: float = option(0.5, range=(0.0, 10.0))
    max_range_m: float = option(4.5, range=(0.1, 20.0))
    edge_disparity_px: float = option(2.0, range=(0.1, 1000.0))
    edge_radius_px: int = option(1, range=(0, 5))
    projector_offset_m: float = option(0.075, range=(-1.0, 1.0))

    KIND: ClassVar[str] = "structured_light"

    def axial_sigma_m(self, z, theta=0.0):
        """The model's total axial noise at depth z and incidence theta (radians)."""
        return kinect_axial_sigma_m(z, self.axial_a_m, self.axial_b_per_m, self.axial_z0_m, theta,
                                    self.axial_angle_m)

    def gaussian_sigma_m(self, z: np.ndarray, theta: float | np.ndarray = 0.0) -> np.ndarray:
        """The Gaussian part of the axial noise: the Nguyen curve less the quantizer's share."""
        z = np.asarray(z, dtype=np.float32)
        total = self.axial_sigma_m(z, theta)
        step = quantization_step_m(z, self.focal_px * self.baseline_m, self.subpixel_steps)
        return np.sqrt(np.maximum(np.square(total) - np.square(step) / 12.0, 0.0))

    def apply(self, depth_m: np.ndarray, k: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        fb = self.focal_px * self.baseline_m
        keep = (depth_m > 0) & ~offset_shadow(depth_m, float(k[0, 0]), self.projector_offset_m)
        theta = np.arccos(incidence_cos(depth_m, k))
        theta_max = np.float32(np.radians(self.max_incidence_deg))
        keep &= theta <= theta_max
        theta = np.minimum(theta, theta_max)
        jumps = disparity_jumps(disparity_px(depth_m, fb), max(self.edge_radius_px, 1))
        edges = jumps > self.edge_disparity_px
        if self.edge_radius_px > 0:
            keep &= ~edges
        lateral = self.lateral_sigma_px + self.lateral_angle_px * angle_factor(theta)
        band = near(edges, int(np.ceil(3 * self.lateral_sigma_px)))
        z = jitter_pixels(depth_m.astype(np.float32, copy=False), lateral, rng, band)
        disp = disparity_px(z, fb)
        # d(disp)/dz = fb / z^2 = disp^2 / fb
        sigma_d = (self.gaussian_sigma_m(z, theta) * (np.square(disp) / fb)).astype(np.float32)
        sigma_d *= rng.standard_normal(z.shape, dtype=np.float32)
        measured = depth_from_disparity(quantize_disparity(disp + sigma_d, self.subpixel_steps), fb)
        keep &= (measured >= self.min_range_m) & (measured <= self.max_range_m)
        return np.where(keep, measured, 0.0).astype(np.float32)


@register_sensor("kinect_v1")
def kinect_v1() -> SensorModel:
    """Microsoft Kinect v1, the TUM RGB-D camera: structured-light depth, a noisy, slow colour
    camera (about 20 ms exposure indoors)."""
    return SensorModel("kinect_v1", StructuredLightDepth(),
                       ColourSensor(full_well_e=1000.0, read_noise=0.002, exposure_time_s=0.02,
                                    vignetting=0.6))


@register_model("depth")
@dataclass(frozen=True)
class ActiveStereoDepth(RangedDepth):
    """Intel RealSense D435, active stereo (two IR imagers 0.05 m apart and a pattern projector).

    - Depth error: Grunnet-Jepsen, Sweetser, Woodfill, "Best-known-methods for tuning Intel
      RealSense D400 depth cameras for best performance" (Intel white paper, 2018): the RMS depth
      error is z^2 * (sub-pixel disparity error) / (f b), with a sub-pixel error of about 0.08 px
      on well-textured scenes; disparity noise of `subpixel_sigma_px` gives exactly that to first
      order. Focal length about 430 px (848x480 depth mode, 87 degree horizontal field of view).
    - Depth is reported in 1 mm units (the D4xx default depth unit).
    - Edge fattening: block matching gives pixels near a depth discontinuity the disparity of the
      nearer surface; the foreground grows by `fattening_px` (about half the matching window)
      wherever the window's disparity range exceeds `edge_disparity_px`.
    - No reading where the second imager (at `second_imager_offset_m` along x, +0.05) cannot see
      the point (the left-right check fails there), and outside `min_range_m`-`max_range_m`
      (about 0.28 m minimum at 848x480; Intel quotes about 10 m as the practical maximum).
    """

    focal_px: float = option(430.0, range=(50.0, 5000.0))
    baseline_m: float = option(0.05, range=(0.005, 1.0))
    subpixel_sigma_px: float = option(0.08, range=(0.0, 2.0))
    depth_unit_m: float = option(0.001, range=(0.0, 0.1))
    fattening_px: int = option(2, range=(0, 10))
    edge_disparity_px: float = option(1.0, range=(0.1, 1000.0))
    min_range_m: float = option(0.28, range=(0.0, 10.0))
    max_range_m: float = option(10.0, range=(0.1, 65.0))
    second_imager_offset_m: float = option(0.05, range=(-1.0, 1.0))

    KIND: ClassVar[str] = "active_stereo"

    def sigma_m(self, z: float | np.ndarray):
        """The model's RMS depth error at z: z^2 * subpixel / (f b)."""
        return np.square(z) * self.subpixel_sigma_px / (self.focal_px * self.baseline_m)

    def apply(self, depth_m: np.ndarray, k: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        import cv2

        fb = self.focal_px * self.baseline_m
        valid = depth_m > 0
        disp = disparity_px(depth_m, fb)
        fattened = np.zeros_like(valid)
        if self.fattening_px > 0:
            kernel = np.ones((2 * self.fattening_px + 1,) * 2, np.uint8)
            near = cv2.dilate(disp, kernel)
            fattened = valid & (near - disp > self.edge_disparity_px)
            disp = np.where(fattened, near, disp)
        hidden = offset_shadow(depth_m, float(k[0, 0]), self.second_imager_offset_m) & ~fattened
        noise = rng.standard_normal(depth_m.shape, dtype=np.float32)
        noise *= np.float32(self.subpixel_sigma_px)
        measured = depth_from_disparity(np.where(disp > 0, disp + noise, np.float32(0)), fb)
        if self.depth_unit_m > 0:
            unit = np.float32(self.depth_unit_m)
            measured = np.round(measured / unit) * unit
        keep = valid & ~hidden & (measured >= self.min_range_m) & (measured <= self.max_range_m)
        return np.where(keep, measured, 0.0).astype(np.float32)


@register_sensor("realsense_d435")
def realsense_d435() -> SensorModel:
    """Intel RealSense D435: active-stereo depth, a cleaner colour camera with shorter exposure."""
    return SensorModel("realsense_d435", ActiveStereoDepth(),
                       ColourSensor(full_well_e=4000.0, read_noise=0.001, exposure_time_s=0.01,
                                    vignetting=0.4))
