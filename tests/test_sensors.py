"""Sensor models against their formulas: Kinect v1 noise curve and disparity quantization on flat
walls, projector shadows and stereo fattening at step edges, D435 error growth with z^2, blur length
against pixel speed, vignetting, shot/read noise, the adapting controllers, determinism, errors."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from simgen.errors import UserError
from simgen.io.dataset import DEPTH_SCALE, encode_depth
from simgen.sensors import (
    ActiveStereoDepth,
    ColourSensor,
    ColourState,
    SensorModel,
    StructuredLightDepth,
    apply_sensor,
    camera_velocity,
    frame_rng,
    frame_velocity,
    get_sensor,
    list_sensors,
    sensor_from_config,
    sensor_from_dict,
)
from simgen.sensors.colour import (
    first_order_step,
    linear_to_srgb,
    motion_blur,
    pixel_flow,
    shot_read_noise,
    srgb_to_linear,
    vignetting_map,
)
from simgen.sensors.depth import incidence_cos, jitter_pixels, kinect_axial_sigma_m, offset_shadow

H, W = 480, 640
FX = 525.0  # TUM's colour camera
K = np.array([[FX, 0.0, (W - 1) / 2], [0.0, FX, (H - 1) / 2], [0.0, 0.0, 1.0]])
GREY = np.full((H, W, 3), 128, np.uint8)
# colour model with every effect off, to isolate one at a time
QUIET = ColourSensor(full_well_e=1e7, read_noise=0.0, exposure_time_s=0.0, vignetting=0.0,
                     awb_strength=0.0, gain_min=1.0, gain_max=1.0)


def wall(z: float) -> np.ndarray:
    return np.full((H, W), z, np.float32)


def box_on_wall(z_box=1.0, z_wall=2.0, cols=(280, 360)) -> np.ndarray:
    d = wall(z_wall)
    d[:, cols[0]:cols[1]] = z_box
    return d


def depth_only(depth_model) -> SensorModel:
    return SensorModel("test", depth_model, None)


# --- Kinect v1 -----------------------------------------------------------------------------------

@pytest.mark.parametrize("z", [1.0, 2.0, 3.0])
def test_kinect_wall_error_std_follows_the_nguyen_curve(z):
    _, depth, _ = apply_sensor("kinect_v1", GREY, wall(z), K, np.random.default_rng(1))
    valid = depth > 0
    assert valid.mean() > 0.99
    err = depth[valid].astype(np.float64) - z
    model = 0.0012 + 0.0019 * (z - 0.4) ** 2  # Nguyen, Izadi, Lovell 2012
    assert kinect_axial_sigma_m(z, 0.0012, 0.0019, 0.4) == pytest.approx(model)
    assert abs(err.std() - model) < 0.25 * model
    assert abs(err.mean()) < 0.25 * model  # unbiased to well within the noise


@pytest.mark.parametrize("z", [1.0, 2.0, 3.0])
def test_kinect_depths_are_quantized_disparities(z):
    p = StructuredLightDepth()
    fb = p.focal_px * p.baseline_m
    _, depth, _ = apply_sensor(depth_only(p), GREY, wall(z), K, np.random.default_rng(2))
    values = np.unique(depth[depth > 0]).astype(np.float64)
    assert len(values) >= 3
    steps = fb * p.subpixel_steps / values  # disparity in 1/8 px: whole numbers
    np.testing.assert_allclose(steps, np.round(steps), atol=2e-3)
    near_z = values[np.argsort(np.abs(values - z))[:3]]
    gaps = np.diff(np.sort(near_z))
    np.testing.assert_allclose(gaps, z ** 2 / fb / p.subpixel_steps, rtol=0.05)
    # the steps survive the TUM encoding (0.2 mm units)
    stored = np.unique(encode_depth(depth)).astype(np.float64) / DEPTH_SCALE
    stored = stored[stored > 0]
    assert len(stored) == len(values)
    np.testing.assert_allclose(np.diff(np.sort(stored[np.argsort(np.abs(stored - z))[:3]])),
                               z ** 2 / fb / p.subpixel_steps, rtol=0.1)


def tilted_plane(alpha: float, z_centre: float) -> tuple[np.ndarray, np.ndarray]:
    """A plane through (0, 0, z_centre) turned by alpha about the camera's y axis: its depth map
    and the analytic |cos| of each ray's incidence angle."""
    x = ((np.arange(W) - K[0, 2]) / FX)[None, :].repeat(H, 0)
    y = ((np.arange(H) - K[1, 2]) / FX)[:, None].repeat(W, 1)
    denom = 1 + x * math.tan(alpha)
    depth = np.where(denom > 0.25, z_centre / np.maximum(denom, 0.25), 0.0).astype(np.float32)
    cos = np.abs(x * math.sin(alpha) + math.cos(alpha)) / np.sqrt(x ** 2 + y ** 2 + 1)
    return depth, cos


def test_incidence_angle_from_the_depth_map_matches_the_plane():
    depth, cos = tilted_plane(math.radians(60), 2.0)
    inner = np.zeros_like(depth, bool)
    inner[1:-1, 1:-1] = depth[1:-1, 1:-1] > 0
    inner[:, :260] = False  # away from where the plane leaves the image
    np.testing.assert_allclose(incidence_cos(depth, K)[inner], cos[inner], atol=2e-3)
    np.testing.assert_allclose(incidence_cos(wall(1.0), K)[1:-1, 1:-1],
                               1 / np.sqrt(1 + ((np.arange(1, W - 1) - K[0, 2]) / FX)[None] ** 2
                                           + ((np.arange(1, H - 1) - K[1, 2]) / FX)[:, None] ** 2),
                               atol=1e-5)


def test_kinect_noise_grows_toward_grazing_incidence_as_nguyen_model():
    alpha, zc = math.radians(75), 1.5
    depth, cos = tilted_plane(alpha, zc)
    p = StructuredLightDepth()
    _, out, _ = apply_sensor(depth_only(p), GREY, depth, K, np.random.default_rng(12))
    cols = slice(int(K[0, 2]) - 5, int(K[0, 2]) + 6)
    valid = out[:, cols] > 0
    assert valid.mean() > 0.99
    sigma = p.axial_sigma_m(depth[:, cols], np.arccos(cos[:, cols]))
    assert float(p.axial_sigma_m(zc, alpha)) > 1.4 * float(p.axial_sigma_m(zc))  # the angle term counts
    z_err = (out[:, cols] - depth[:, cols]) / sigma
    assert z_err[valid].std() == pytest.approx(1.0, rel=0.1)


def test_lateral_jitter_moves_an_edge_by_a_rounded_gaussian():
    from scipy.stats import norm

    depth = np.full((4000, 16), 2.0, np.float32)
    depth[:, 8:] = 1.0
    out = jitter_pixels(depth, 0.8, np.random.default_rng(13))
    for col, shift in ((7, 1), (6, 2), (8, -1), (9, -2)):
        reads_other = (out[:, col] != depth[0, col]).mean()
        expected = 1 - norm.cdf((abs(shift) - 0.5) / 0.8)  # P(offset rounds to reach across)
        assert reads_other == pytest.approx(expected, abs=0.02)
    band = np.zeros_like(depth, bool)
    band[:, 6:10] = True
    out = jitter_pixels(depth, 2.0, np.random.default_rng(13), where=band)
    assert (out[:, :6] == 2.0).all() and (out[:, 10:] == 1.0).all()  # only pixels in `where` move
    assert (out[:, 6:8] == 1.0).mean() > 0.1


@pytest.mark.parametrize("z, valid_fraction", [(0.4, 0.0), (0.6, 1.0), (4.3, 1.0), (4.8, 0.0)])
def test_kinect_no_reading_beyond_range(z, valid_fraction):
    _, depth, _ = apply_sensor("kinect_v1", GREY, wall(z), K, np.random.default_rng(3))
    assert (depth > 0).mean() == pytest.approx(valid_fraction, abs=0.01)


def test_projector_shadow_falls_beside_the_near_object_on_the_far_side_from_the_projector():
    d = box_on_wall(1.0, 2.0, (280, 360))
    width = FX * 0.075 * (1 / 1.0 - 1 / 2.0)  # 19.7 px
    right = offset_shadow(d, FX, +0.075)  # projector on the camera's right: shadow left of the box
    u = np.arange(W)
    expected = (u >= 280 - width) & (u < 280)  # pixel centres within `width` left of the box
    assert (right == expected[None, :]).all()
    left = offset_shadow(d, FX, -0.075)
    assert (left == ((u > 359) & (u <= 359 + width))[None, :]).all()
    assert not offset_shadow(wall(2.0), FX, 0.075).any()


def test_kinect_drops_projector_shadow_and_edges_only_around_the_step():
    d = box_on_wall(1.0, 2.0, (280, 360))
    _, depth, _ = apply_sensor("kinect_v1", GREY, d, K, np.random.default_rng(4))
    missing = (depth == 0).sum(axis=0)
    left_band, right_band = missing[255:280].sum(), missing[360:385].sum()
    assert left_band > 15 * H  # the ~20 px shadow, every row
    assert right_band < 4 * H  # only the edge band on the far side
    assert missing[:240].sum() == 0 and missing[400:].sum() == 0
    assert missing[300:340].sum() == 0  # the box's interior reads
    # the edge columns themselves read nothing (the correlation window straddles the step)
    assert (depth[:, 359:361] == 0).mean() > 0.9


# --- RealSense D435 ------------------------------------------------------------------------------

def test_d435_error_grows_with_depth_squared():
    p = ActiveStereoDepth()
    stds = []
    for z in (1.0, 2.0, 3.0):
        _, depth, _ = apply_sensor("realsense_d435", GREY, wall(z), K, np.random.default_rng(5))
        err = depth[depth > 0].astype(np.float64) - z
        model = z ** 2 * p.subpixel_sigma_px / (p.focal_px * p.baseline_m)
        assert p.sigma_m(z) == pytest.approx(model)
        assert abs(err.std() - model) < 0.1 * model
        stds.append(err.std())
    assert stds[1] / stds[0] == pytest.approx(4.0, rel=0.1)
    assert stds[2] / stds[0] == pytest.approx(9.0, rel=0.1)


def test_d435_reports_millimetres_and_range_limits():
    _, depth, _ = apply_sensor("realsense_d435", GREY, wall(1.5), K, np.random.default_rng(6))
    mm = depth[depth > 0].astype(np.float64) * 1000
    np.testing.assert_allclose(mm, np.round(mm), atol=1e-3)
    for z in (0.2, 14.0):
        _, depth, _ = apply_sensor("realsense_d435", GREY, wall(z), K, np.random.default_rng(6))
        assert not depth.any()


def test_d435_fattens_the_foreground_and_drops_what_the_second_imager_cannot_see():
    d = box_on_wall(1.0, 2.0, (280, 360))
    p = ActiveStereoDepth(subpixel_sigma_px=0.0)
    _, depth, _ = apply_sensor(depth_only(p), GREY, d, K, np.random.default_rng(7))
    row = depth[200]
    r = p.fattening_px
    np.testing.assert_allclose(row[360:360 + r], 1.0, atol=1e-3)  # fattened to the right
    np.testing.assert_allclose(row[360 + r:], 2.0, atol=1e-3)
    np.testing.assert_allclose(row[280 - r:360], 1.0, atol=1e-3)  # and to the left
    hidden = FX * 0.05 * (1 / 1.0 - 1 / 2.0)  # 13.1 px hidden from the imager on +x
    zeros = np.nonzero(row == 0)[0]
    assert zeros.max() == 280 - r - 1 and zeros.min() == math.ceil(280 - hidden)


# --- motion --------------------------------------------------------------------------------------

def project(points: np.ndarray) -> np.ndarray:
    return FX * points[:, :2] / points[:, 2:] + K[:2, 2]


def test_pixel_flow_and_camera_velocity_match_a_finite_difference():
    import cv2

    rng = np.random.default_rng(8)
    v, w, dt = np.array([0.3, -0.1, 0.5]), np.array([0.2, 0.7, -0.4]), 1e-4
    pose_a = np.eye(4)
    pose_a[:3, :3] = cv2.Rodrigues(np.array([0.1, -0.2, 0.3]))[0]
    pose_a[:3, 3] = [1.0, 2.0, 0.5]
    step = np.eye(4)
    step[:3, :3] = cv2.Rodrigues(w * dt)[0]
    step[:3, 3] = v * dt
    pose_b = pose_a @ step
    lin, ang = camera_velocity(pose_a, pose_b, dt)
    np.testing.assert_allclose(lin, v, rtol=1e-3)
    np.testing.assert_allclose(ang, w, rtol=1e-6)

    us, vs = rng.integers(0, W, 50), rng.integers(0, H, 50)
    depth = np.zeros((H, W), np.float32)
    depth[vs, us] = rng.uniform(0.5, 5.0, 50)
    du, dv = pixel_flow(depth, K, lin, ang)
    pts_a = np.stack([(us - K[0, 2]) / FX, (vs - K[1, 2]) / FX, np.ones(50)], 1) * depth[vs, us, None]
    world = pts_a @ pose_a[:3, :3].T + pose_a[:3, 3]
    pts_b = (world - pose_b[:3, 3]) @ pose_b[:3, :3]
    flow = (project(pts_b) - project(pts_a)) / dt
    np.testing.assert_allclose(du[vs, us], flow[:, 0], rtol=2e-3, atol=0.05)
    np.testing.assert_allclose(dv[vs, us], flow[:, 1], rtol=2e-3, atol=0.05)


def test_frame_velocity_is_a_central_difference_of_the_neighbours():
    poses = np.repeat(np.eye(4)[None], 5, 0)
    poses[:, 0, 3] = [0.0, 0.1, 0.3, 0.6, 1.0]  # moving along world x = camera x
    dt = 0.5
    np.testing.assert_allclose(frame_velocity(poses, 2, dt)[0], [(0.6 - 0.1) / (2 * dt), 0, 0])
    np.testing.assert_allclose(frame_velocity(poses, 0, dt)[0], [0.1 / dt, 0, 0])
    np.testing.assert_allclose(frame_velocity(poses, 4, dt)[0], [0.4 / dt, 0, 0])
    assert not np.any(frame_velocity(poses[:1], 0, dt)[0])


@pytest.mark.parametrize("length_px", [6.0, 12.0, 24.0])
def test_blur_spreads_a_point_over_pixel_speed_times_exposure(length_px):
    image = np.zeros((64, 96, 3), np.float32)
    image[32, 48] = 1.0
    exposure = 0.02
    du = np.full((64, 96), length_px / exposure, np.float32)
    out = motion_blur(image, du, np.zeros_like(du), exposure)[..., 0]
    assert out.sum() == pytest.approx(1.0, rel=1e-4)  # blur conserves energy
    assert out[31].sum() == pytest.approx(0) and out[33].sum() == pytest.approx(0)
    x = np.arange(96)
    mean = (out[32] * x).sum()
    std = np.sqrt((out[32] * (x - mean) ** 2).sum())
    assert mean == pytest.approx(48, abs=0.1)
    assert std == pytest.approx(length_px / math.sqrt(12), rel=0.1)  # a line of that length
    assert np.count_nonzero(out[32] > 1e-6) == pytest.approx(length_px + 1, abs=1.5)


def test_camera_rotation_blurs_a_vertical_edge_by_its_pixel_speed():
    rgb = np.zeros((H, W, 3), np.uint8)
    rgb[:, W // 2:] = 255
    wy = 0.8  # rad/s pan: pixel speed fx * wy at the centre
    model = SensorModel("test", None, ColourSensor(**{**QUIET.to_dict(), "exposure_time_s": 0.03}))
    out, _, _ = apply_sensor(model, rgb, wall(2.0), K, np.random.default_rng(9),
                             velocity=(np.zeros(3), np.array([0.0, wy, 0.0])))
    profile = srgb_to_linear(out[H // 2, :, 0])
    ramp = np.count_nonzero((profile > 0.02) & (profile < 0.98))
    assert ramp == pytest.approx(FX * wy * 0.03, abs=2.0)  # 12.6 px
    still, _, _ = apply_sensor(model, rgb, wall(2.0), K, np.random.default_rng(9))
    assert np.array_equal(still, rgb)


# --- colour --------------------------------------------------------------------------------------

def test_srgb_round_trip_is_exact():
    values = np.arange(256, dtype=np.uint8)
    assert np.array_equal(linear_to_srgb(srgb_to_linear(values)), values)


def test_vignetting_follows_cos4():
    s = 0.7
    v = vignetting_map((H, W), K, s)
    for u, row in [(0, 0), (W - 1, H - 1), (100, 400), (W // 2, H // 2)]:
        theta = math.atan(math.hypot(u - K[0, 2], row - K[1, 2]) / FX)
        assert v[row, u] == pytest.approx(1 - s * (1 - math.cos(theta) ** 4), rel=1e-5)
    assert v.max() <= 1.0


@pytest.mark.parametrize("level", [0.02, 0.2, 0.6])
def test_shot_and_read_noise_variance(level):
    fw, read = 500.0, 0.004
    x = np.full((400, 400), level, np.float32)
    noisy = shot_read_noise(x, fw, read, np.random.default_rng(10))
    assert noisy.var() == pytest.approx(level / fw + read ** 2, rel=0.05)
    assert noisy.mean() == pytest.approx(level, abs=3 * math.sqrt(level / fw) / 400)


def test_auto_exposure_follows_a_first_order_step_toward_mid_grey():
    p = ColourSensor(**{**QUIET.to_dict(), "gain_min": 0.1, "gain_max": 10.0, "ae_time_constant_s": 0.3})
    dark, bright = np.full((H, W, 3), 60, np.uint8), np.full((H, W, 3), 200, np.uint8)
    model, dt = SensorModel("test", None, p), 1 / 30
    _, _, state = apply_sensor(model, dark, wall(2.0), K, np.random.default_rng(0), None, dt=dt)
    goal_dark = p.ae_target / float(srgb_to_linear(np.uint8(60)))
    assert state.gain == pytest.approx(goal_dark, rel=1e-6)  # starts settled
    goal = p.ae_target / float(srgb_to_linear(np.uint8(200)))
    alpha = 1 - math.exp(-dt / 0.3)
    log_err = math.log(state.gain / goal)
    for n in range(1, 61):  # 6.7 time constants
        _, _, state = apply_sensor(model, bright, wall(2.0), K, np.random.default_rng(n), state, dt=dt)
        assert math.log(state.gain / goal) == pytest.approx(log_err * (1 - alpha) ** n, rel=1e-6)
    out, _, _ = apply_sensor(model, bright, wall(2.0), K, np.random.default_rng(0), state, dt=dt)
    assert srgb_to_linear(out).mean() == pytest.approx(p.ae_target, rel=0.05)  # settled at mid grey
    assert first_order_step(1.0, 3.0, 0.1, 0.1) == pytest.approx(1.0 + 2.0 * (1 - math.exp(-1)))


def test_auto_exposure_gain_stays_within_its_limits():
    p = ColourSensor(**{**QUIET.to_dict(), "gain_min": 0.5, "gain_max": 2.0})
    black = np.full((H, W, 3), 1, np.uint8)
    _, _, state = apply_sensor(SensorModel("t", None, p), black, wall(2.0), K, np.random.default_rng(0))
    assert state.gain == 2.0


def test_white_balance_removes_a_colour_cast_over_frames():
    p = ColourSensor(**{**QUIET.to_dict(), "awb_strength": 1.0, "awb_time_constant_s": 0.2,
                        "gain_min": 0.1, "gain_max": 10.0})
    grey_room, warm = np.full((H, W, 3), 120, np.uint8), np.zeros((H, W, 3), np.uint8)
    warm[:] = (170, 120, 80)  # the lights turn warm
    model = SensorModel("test", None, p)
    _, _, state = apply_sensor(model, grey_room, wall(2.0), K, np.random.default_rng(0))
    assert state.wb == pytest.approx((1.0, 1.0, 1.0))
    first, _, state = apply_sensor(model, warm, wall(2.0), K, np.random.default_rng(0), state)
    means = srgb_to_linear(first).reshape(-1, 3).mean(0)
    assert means[0] / means[2] > 3  # the cast shows at once
    for n in range(60):  # 2 s = 10 time constants
        out, _, state = apply_sensor(model, warm, wall(2.0), K, np.random.default_rng(n), state)
    means = srgb_to_linear(out).reshape(-1, 3).mean(0)
    np.testing.assert_allclose(means / means[1], 1.0, rtol=0.03)


# --- determinism, the registry, errors -----------------------------------------------------------

def scene_frame():
    rng = np.random.default_rng(11)
    rgb = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
    return rgb, box_on_wall(1.2, 3.1)


@pytest.mark.parametrize("name", ["kinect_v1", "realsense_d435"])
def test_same_seed_same_bytes_different_seed_different(name):
    rgb, depth = scene_frame()
    vel = (np.array([0.4, 0.0, 0.2]), np.array([0.0, 0.5, 0.0]))
    a = apply_sensor(name, rgb, depth, K, frame_rng(3, 0, 5), velocity=vel)
    b = apply_sensor(name, rgb, depth, K, frame_rng(3, 0, 5), velocity=vel)
    c = apply_sensor(name, rgb, depth, K, frame_rng(3, 0, 6), velocity=vel)
    assert a[0].tobytes() == b[0].tobytes() and a[1].tobytes() == b[1].tobytes() and a[2] == b[2]
    assert a[0].tobytes() != c[0].tobytes() and a[1].tobytes() != c[1].tobytes()
    assert not np.array_equal(a[0], rgb) and not np.array_equal(a[1], depth)


def test_ideal_is_the_identity():
    rgb, depth = scene_frame()
    out_rgb, out_depth, state = apply_sensor("ideal", rgb, depth, K, np.random.default_rng(0))
    assert np.array_equal(out_rgb, rgb) and np.array_equal(out_depth, depth) and state is None
    assert get_sensor("ideal").to_dict() == {"name": "ideal", "depth": None, "colour": None}


def test_registry_and_round_trip_through_camera_json():
    assert list_sensors() == ("ideal", "kinect_v1", "realsense_d435")
    for name in list_sensors():
        model = get_sensor(name)
        assert sensor_from_dict(json.loads(json.dumps(model.to_dict()))) == model
    state = ColourState(1.5, (1.2, 1.0, 0.8))
    assert ColourState.from_dict(json.loads(json.dumps(state.to_dict()))) == state


def test_preset_overrides_replace_only_the_named_parameters():
    model = sensor_from_config({"name": "kinect_v1", "depth": {"max_range_m": 4.0},
                                "colour": {"exposure_time_s": 0.01}})
    assert model.depth == StructuredLightDepth(max_range_m=4.0)
    assert model.colour.exposure_time_s == 0.01 and model.colour.vignetting == 0.6
    assert sensor_from_config({}).is_ideal


def one_line_error(fn, *args, **kwargs) -> str:
    with pytest.raises(UserError) as e:
        fn(*args, **kwargs)
    message = str(e.value)
    assert "\n" not in message
    return message


def test_bad_names_and_parameters_get_one_line_errors():
    msg = one_line_error(get_sensor, "kinect")
    assert "'kinect'" in msg and "ideal, kinect_v1, realsense_d435" in msg
    msg = one_line_error(apply_sensor, "d435", GREY, wall(1.0), K, np.random.default_rng(0))
    assert "kinect_v1" in msg
    msg = one_line_error(sensor_from_config, {"name": "kinect2"})
    assert msg.startswith("sensor.name:") and "realsense_d435" in msg
    msg = one_line_error(sensor_from_config, {"name": "kinect_v1", "depth": {"max_range_m": -1}})
    assert "sensor.depth.max_range_m" in msg and "0.1..20" in msg
    msg = one_line_error(sensor_from_config, {"name": "kinect_v1", "depth": {"axial_a_m": float("nan")}})
    assert "sensor.depth.axial_a_m" in msg and "nan" in msg
    msg = one_line_error(sensor_from_config, {"name": "kinect_v1", "depth": {"edge_radius_px": 1.5}})
    assert "edge_radius_px" in msg and "whole number" in msg
    msg = one_line_error(sensor_from_config, {"name": "kinect_v1", "depth": {"noise": 1}})
    assert "'noise'" in msg and "axial_a_m" in msg
    msg = one_line_error(sensor_from_config, {"name": "kinect_v1", "depht": {}})
    assert "'depht'" in msg and "depth" in msg
    msg = one_line_error(sensor_from_config, {"name": "ideal", "colour": {"read_noise": 0.1}})
    assert "sensor.colour" in msg
    msg = one_line_error(StructuredLightDepth, min_range_m=3.0, max_range_m=2.0)
    assert "min_range_m" in msg
    msg = one_line_error(ColourSensor, exposure_time_s=True)
    assert "sensor.colour.exposure_time_s" in msg and "0..0.2" in msg
    msg = one_line_error(ColourSensor, gain_min=4.0, gain_max=2.0)
    assert "gain_min" in msg


def test_bad_frames_get_one_line_errors():
    rng = np.random.default_rng(0)
    nan_depth = wall(1.0)
    nan_depth[3, 4] = np.nan
    assert "depth_m" in one_line_error(apply_sensor, "kinect_v1", GREY, nan_depth, K, rng)
    assert "depth_m" in one_line_error(apply_sensor, "kinect_v1", GREY, wall(1.0)[:10], K, rng)
    assert "rgb" in one_line_error(apply_sensor, "kinect_v1", GREY.astype(np.float32), wall(1.0), K, rng)
    assert "k:" in one_line_error(apply_sensor, "kinect_v1", GREY, wall(1.0), K * np.nan, rng)
    assert "dt" in one_line_error(apply_sensor, "kinect_v1", GREY, wall(1.0), K, rng, dt=0.0)
    bad_velocity = (np.zeros(3), np.array([0.0, np.inf, 0.0]))
    assert "velocity" in one_line_error(apply_sensor, "kinect_v1", GREY, wall(1.0), K, rng,
                                        velocity=bad_velocity)
