"""Direct tests of simgen.pipeline.trajectory: the speed profile and timing against hand-computed cases,
kinematic limits of built tours (seeds 0-3), the sensor clock and strides, every room visited,
shake, determinism, and bad --fps / --stride values."""

import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest

from simgen.config import BuildOptions, TrajectoryConfig, load_preset
from simgen.geometry import camera_pose_look
from simgen.io.dataset import open_sequence, read_groundtruth, read_image_list
from simgen.pipeline.build import build
from simgen.pipeline.freespace import CELL
from simgen.pipeline.generate import generate_scene
from simgen.pipeline.trajectory import (
    SHAKE_POSITION_M,
    Motion,
    add_shake,
    frame_rates,
    knot_times,
    rooms_in_order,
    speed_profile,
)

CFG = TrajectoryConfig()


def test_straight_line_takes_its_length_at_cruise_plus_one_ramp_time():
    # 3 m in 1 cm steps, no turns, cruise 0.5 m/s, 0.5 m/s^2: each ramp takes v/a = 1 s over
    # v^2/2a = 0.25 m, which at cruise would take 0.5 s, so the whole line takes 6 + 1 = 7 s.
    ds, dtheta = np.full(300, 0.01), np.zeros(300)
    v = speed_profile(ds, dtheta, 0.5, np.radians(45), 0.5)
    assert v[0] == 0.0 and v[-1] == 0.0 and v.max() == pytest.approx(0.5)
    s = np.concatenate([[0.0], np.cumsum(ds)])
    np.testing.assert_allclose(v, np.minimum(0.5, np.sqrt(2 * 0.5 * np.minimum(s, 3.0 - s))),
                               atol=1e-6)
    t = knot_times(ds, dtheta, v, np.radians(45))
    assert t[-1] == pytest.approx(7.0, abs=1e-9)


def test_turns_slow_the_camera_to_the_turn_rate_and_acceleration_stays_bounded():
    rng = np.random.default_rng(0)
    ds = rng.uniform(0.005, 0.05, 400)
    dtheta = np.abs(rng.normal(0, 0.02, 400)) * (rng.uniform(size=400) < 0.3)
    rate, accel = np.radians(45), 0.4
    v = speed_profile(ds, dtheta, 0.5, rate, accel)
    t = knot_times(ds, dtheta, v, rate)
    dt = np.diff(t)
    assert np.all(dt > 0)
    assert np.all(dtheta / dt <= rate * (1 + 1e-9))  # turn rate on every segment
    assert np.all(ds / dt <= 0.5 * (1 + 1e-9))  # speed
    assert np.all(np.abs(np.diff(v ** 2)) <= 2 * accel * ds * (1 + 1e-9))  # acceleration
    # a segment that only turns (no length) takes its turn at the turn rate
    t_spot = knot_times(np.array([0.0]), np.array([np.pi / 2]), np.zeros(2), np.pi / 4)
    assert t_spot[-1] == pytest.approx(2.0)


def test_motion_accelerates_uniformly_between_knots():
    # from rest to 0.5 m/s over 1 m: a = 0.125 m/s^2, 4 s; at t = 2 s, s = a t^2 / 2 = 0.25 m
    m = Motion(np.array([0.0, 4.0, 6.0]), np.array([0.0, 1.0, 1.0]), np.array([0.0, 0.5, 0.0]),
               np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 1.0], [1.0, 0.0, 1.0]]),
               np.array([0.0, 0.4, 0.4 + np.pi]), np.array([-0.1, -0.1, -0.1]))
    p, end, spot = m.poses_at(np.array([2.0, 4.0, 5.0]))
    np.testing.assert_allclose(p, camera_pose_look(np.array([0.25, 0.0, 1.0]), 0.1, -0.1), atol=1e-12)
    np.testing.assert_allclose(end, camera_pose_look(np.array([1.0, 0.0, 1.0]), 0.4, -0.1), atol=1e-12)
    # the last segment has no length: it turns half a turn uniformly in its 2 s
    np.testing.assert_allclose(spot, camera_pose_look(np.array([1.0, 0.0, 1.0]), 0.4 + np.pi / 2,
                                                      -0.1), atol=1e-12)
    speed, _ = frame_rates(m.poses_at(np.arange(0, 4.001, 0.01)), 0.01)
    np.testing.assert_allclose(np.diff(speed) / 0.01, 0.125, atol=1e-6)  # uniform acceleration


def test_frame_rates_of_hand_made_poses():
    poses = np.stack([camera_pose_look(np.array([0.1 * k, 0.0, 1.0]), np.radians(3 * k), 0.0)
                      for k in range(5)])
    speed, rate = frame_rates(poses, 0.1)
    np.testing.assert_allclose(speed, 1.0)
    np.testing.assert_allclose(np.degrees(rate), 30.0)


def test_shake_is_off_by_default_and_sized_and_bounded_when_on():
    poses = np.stack([camera_pose_look(np.array([0.5 * k / 30, 0.0, 1.1]), 0.0, 0.0)
                      for k in range(900)])
    rng = np.random.default_rng(1)
    before = rng.bit_generator.state
    assert add_shake(poses, CFG, 30, rng) is poses and rng.bit_generator.state == before
    shaken = add_shake(poses, replace(CFG, shake=1.0), 30, np.random.default_rng(1))
    offsets = np.einsum("nji,nj->ni", poses[:, :3, :3], shaken[:, :3, 3] - poses[:, :3, 3])
    np.testing.assert_allclose(offsets.std(axis=0), SHAKE_POSITION_M, rtol=0.05)
    speed, rate = frame_rates(shaken, 1 / 30)
    assert speed.max() <= CFG.max_speed and np.degrees(rate.max()) <= CFG.max_angular_rate_deg
    again = add_shake(poses, replace(CFG, shake=1.0), 30, np.random.default_rng(1))
    np.testing.assert_array_equal(shaken, again)
    # too strong for the limits: scaled down until they hold
    tight = replace(CFG, shake=3.0, shake_hz=10.0, max_angular_rate_deg=20.0)
    speed, rate = frame_rates(add_shake(poses, tight, 30, np.random.default_rng(1)), 1 / 30)
    assert np.degrees(rate.max()) <= 20.0


@pytest.fixture(scope="module")
def tours():
    """Whole tours of 2-room default scenes on the 30 Hz clock, every sensor frame kept."""
    preset = load_preset("default")
    return {seed: generate_scene(preset, BuildOptions(rooms=2, seed=seed, sequences=2, stride=1))
            for seed in range(4)}


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_tours_keep_the_kinematic_limits(tours, seed):
    for seq, poses in zip(tours[seed].sequences, tours[seed].poses, strict=True):
        assert seq["fps"] == 30 and seq["stride"] == 1 and len(poses) == seq["tour_sensor_frames"]
        speed, rate = frame_rates(poses, 1 / 30)
        # the planned speed is the cruise speed; the 2 cm bob adds well under 1% to it
        assert speed.max() <= 1.01 * CFG.cruise_speed <= CFG.max_speed
        # on the move, mostly at cruise speed (a mapping run also stands at its stops)
        moving = speed[speed > 1e-6] if seq["mapping_run"] else speed
        assert np.median(moving) > 0.8 * CFG.cruise_speed
        assert np.degrees(rate.max()) <= CFG.yaw_rate_deg * 1.01
        # acceleration from second differences of the camera centre: along the path and across
        # it (each within the limit, so together within sqrt(2) of it), plus the bob's vertical
        # 0.12 m/s^2 at cruise
        accel = np.linalg.norm(np.diff(poses[:, :3, 3], 2, axis=0), axis=1) * 30 ** 2
        assert np.quantile(accel, 0.99) <= CFG.acceleration * 1.3
        assert accel.max() <= CFG.acceleration * np.sqrt(2) + 0.12
        assert seq["min_clearance"] >= CFG.safety_margin + CELL - 1e-4  # the path keeps the margin
        np.testing.assert_allclose(poses[[0, -1], :3, 3], poses[[1, -2], :3, 3], atol=1e-3)  # at rest


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_tours_visit_every_room(tours, seed):
    gen = tours[seed]
    rooms = {r.id for r in gen.plan.rooms}
    for seq, poses in zip(gen.sequences, gen.poses, strict=True):
        assert set(seq["rooms_visited"]) == rooms
        assert seq["rooms_visited"][0] == seq["start_room"]
        assert {gen.plan.room_of_point(*p[:2, 3]) for p in poses} >= rooms


def test_four_room_tour_visits_every_room_at_the_default_stride():
    gen = generate_scene(load_preset("default"), BuildOptions(rooms=4, seed=0, sequences=2))
    for seq, poses in zip(gen.sequences, gen.poses, strict=True):
        assert sorted(seq["rooms_visited"]) == [0, 1, 2, 3]
        assert seq["stride"] == CFG.stride and len(poses) == (seq["tour_sensor_frames"] - 1) // 6 + 1


def test_rooms_in_order_of_first_entry(tours):
    plan = tours[0].plan
    centres = np.array([r.rect.centre for r in plan.rooms])
    xy = np.concatenate([centres[[1]], centres[[0]], centres[[1]], [[-50.0, -50.0]]])
    assert rooms_in_order(plan, xy) == (1, 0)


def test_stride_keeps_every_kth_sensor_frame_and_frames_cut_the_tour(tours):
    preset = load_preset("default")
    full = tours[1]
    strided = generate_scene(preset, BuildOptions(rooms=2, seed=1, sequences=2, stride=4))
    cut = generate_scene(preset, BuildOptions(rooms=2, seed=1, sequences=2, stride=4, frames=10))
    for k in range(2):
        np.testing.assert_array_equal(strided.poses[k], full.poses[k][::4])
        np.testing.assert_array_equal(cut.poses[k], full.poses[k][:40:4])
        assert cut.sequences[k]["frames"] == 10
        assert cut.sequences[k]["tour_seconds"] == full.sequences[k]["tour_seconds"]
    faster = generate_scene(preset, BuildOptions(rooms=2, seed=1, sequences=1, fps=60, stride=1))
    seconds = full.sequences[0]["tour_seconds"]
    assert faster.sequences[0]["tour_seconds"] == seconds  # the motion does not depend on the clock
    assert len(faster.poses[0]) == int(np.floor(seconds * 60 + 1e-9)) + 1


def test_more_frames_than_a_tour_holds_patrol_back_and_forth():
    preset = load_preset("default")
    one = generate_scene(preset, BuildOptions(rooms=1, seed=0, sequences=1, stride=1))
    tour = one.poses[0]
    n = 4 * len(tour) + 300  # there, back and there again, with the turns about (~4 s each)
    gen = generate_scene(preset, BuildOptions(rooms=1, seed=0, sequences=1, stride=1, frames=n))
    seq, poses = gen.sequences[0], gen.poses[0]
    assert len(poses) == n and seq["tour_legs"] >= 3 and seq["frames"] == n
    assert seq["tour_seconds"] == one.sequences[0]["tour_seconds"]  # one tour's, not the patrol's
    assert seq["tour_sensor_frames"] == len(tour)
    np.testing.assert_array_equal(poses[:len(tour)], tour)  # the first leg is the tour
    # every later position lies on the tour's path, and the camera gets back to the start
    gaps = np.linalg.norm(poses[len(tour):, None, :2, 3] - tour[None, :, :2, 3], axis=2).min(axis=1)
    assert gaps.max() < 0.02
    home = np.linalg.norm(poses[len(tour):, :2, 3] - tour[0, :2, 3], axis=1)
    assert home.min() < 0.02
    speed, rate = frame_rates(poses, 1 / 30)
    assert speed.max() <= 1.01 * CFG.cruise_speed and np.degrees(rate.max()) <= 1.01 * CFG.yaw_rate_deg
    assert seq["min_clearance"] >= CFG.safety_margin + CELL - 1e-4


def test_same_seed_same_poses_other_seed_other_poses(tours):
    again = generate_scene(load_preset("default"), BuildOptions(rooms=2, seed=2, sequences=2, stride=1))
    for a, b in zip(tours[2].poses, again.poses, strict=True):
        np.testing.assert_array_equal(a, b)
    assert not np.allclose(tours[2].poses[0][:50], tours[3].poses[0][:50])


def test_built_sequence_is_stamped_on_the_sensor_clock(tmp_path):
    out = tmp_path / "scene"
    options = BuildOptions(rooms=1, seed=0, sequences=1, frames=4, fps=15, stride=3, width=64,
                           height=48)
    build(load_preset("default"), options, out, progress=False, log=lambda s: None)
    seq = open_sequence(out / "seq_00")
    want = [k * 3 / 15 for k in range(4)]
    for name in ("rgb.txt", "depth.txt"):
        assert [t for t, _ in read_image_list(seq.folder / name)] == pytest.approx(want, abs=1e-9)
    gt = read_groundtruth(seq.folder / "groundtruth.txt")
    assert [t for t, _ in gt] == pytest.approx(want, abs=1e-9)
    assert [f["timestamp"] for f in seq.frames] == pytest.approx(want, abs=1e-9)
    tour = generate_scene(load_preset("default"), replace(options, stride=1, frames=None))
    np.testing.assert_allclose(np.stack([p for _, p in gt]), tour.poses[0][:12:3], atol=1e-6)


def _simgen(*args, cwd):
    return subprocess.run([sys.executable, "-m", "simgen.cli", "build", *args], cwd=cwd,
                          capture_output=True, text=True)


@pytest.mark.parametrize("flags, message", [
    (["--fps", "0"], "argument --fps: 0 is outside 1..240"),
    (["--fps", "29.97"], "argument --fps: invalid integer '29.97'"),
    (["--fps", "nan"], "argument --fps: invalid integer 'nan'"),
    (["--stride", "0"], "argument --stride: 0 is outside 1..1000"),
    (["--stride", "1001"], "argument --stride: 1001 is outside 1..1000"),
    (["--stride", "x"], "argument --stride: invalid integer 'x'"),
    (["--stride", "1000"], "--stride: 1000 keeps 1 of the tour's"),
])
def test_bad_fps_and_stride_are_one_line_errors_and_write_nothing(tmp_path, flags, message):
    proc = _simgen("--rooms", "1", "--sequences", "1", "--size", "64x48", "--out", "scene",
                   *flags, cwd=tmp_path)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], proc.stderr
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("section, message", [
    ("cruise_speed = nan", "trajectory.cruise_speed: nan is not a finite number"),
    ("cruise_speed = 1.5", "trajectory.cruise_speed: 1.5 must not exceed max_speed (1.0)"),
    ("yaw_rate_deg = 100.0", "trajectory.yaw_rate_deg: 100.0 must not exceed max_angular_rate_deg"),
    ("acceleration = 0", "trajectory.acceleration: 0.0 is outside [0.05, 5.0]"),
    ("stride = 0", "trajectory.stride: 0 is outside [1, 1000]"),
    ("stride = 2.5", "trajectory.stride: expected an integer, got 2.5"),
    ("shake = inf", "trajectory.shake: inf is not a finite number"),
    ("shake = -0.1", "trajectory.shake: -0.1 is outside [0.0, 3.0]"),
])
def test_bad_motion_fields_in_a_preset_are_one_line_errors(tmp_path, section, message):
    from simgen.config import PRESET_DIR

    text = (PRESET_DIR / "default.toml").read_text()
    path = tmp_path / "bad.toml"
    path.write_text(text + f"\n[trajectory]\n{section}\n" if "[trajectory]" not in text else
                    text.replace("[trajectory]\n", f"[trajectory]\n{section}\n", 1))
    proc = _simgen("--preset", str(path), "--out", "scene", cwd=tmp_path)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], proc.stderr
    assert not (tmp_path / "scene").exists()


def _standing_sweeps(poses: np.ndarray, fps: int = 30) -> list[tuple[int, int]]:
    """(first, last) frame of each stretch where the camera stands still and turns."""
    speed, rate = frame_rates(poses, 1 / fps)
    standing = (speed < 1e-6) & (rate > 1e-6)
    runs, start = [], None
    for k, flag in enumerate(np.append(standing, False)):
        if flag and start is None:
            start = k
        elif not flag and start is not None:
            runs.append((start, k))
            start = None
    return runs


@pytest.mark.parametrize("seed", [0, 1])
def test_mapping_runs_stop_and_sweep_over_each_rooms_furniture(tours, seed):
    from simgen.pipeline.tour import room_focus, rooms_of_points

    gen = tours[seed]
    sweep = load_preset("default").trajectory.survey_sweep_deg
    assert sweep > 0
    assert [s["mapping_run"] for s in gen.sequences] == [True, False]  # survey_sequences = 1
    assert _standing_sweeps(gen.poses[1]) == []  # the other sequence never stands and turns
    focus = room_focus(gen.plan, gen.instances)
    runs = _standing_sweeps(gen.poses[0])
    stopped_in = set()
    for first, last in runs:
        stand = gen.poses[0][first:last + 1]
        xy = stand[0, :2, 3]
        np.testing.assert_allclose(stand[:, :2, 3], np.broadcast_to(xy, (len(stand), 2)),
                                   atol=1e-9)
        room = int(rooms_of_points(gen.plan, xy[None])[0])
        towards = np.arctan2(*(focus[room] - xy)[::-1])
        forward = stand[:, :3, 2]  # the optical axis (OpenCV camera frame: +z)
        yaw = np.unwrap(np.arctan2(forward[:, 1], forward[:, 0]))
        rel = yaw - towards
        rel -= 2 * np.pi * np.round(np.median(rel) / (2 * np.pi))
        # each stop sweeps from sweep degrees one side of the furniture to sweep the other side
        # (the turns in from the way it came and out to the way on may go further; frames are
        # 1.5 degrees apart), or turns a full circle when the furniture is all around it
        if np.hypot(*(focus[room] - xy)) < 0.5:
            assert np.degrees(np.ptp(yaw)) > 358.5 - 1e-6  # 240 frames 1.5 degrees apart
            stopped_in.add(room)
        elif np.degrees(np.ptp(rel)) > sweep:
            stopped_in.add(room)
            assert np.degrees(rel.max()) > sweep - 1.5 and np.degrees(rel.min()) < 1.5 - sweep
    # every room of the tour has a stop
    assert stopped_in == set(gen.sequences[0]["rooms_visited"])
    speed, rate = frame_rates(gen.poses[0], 1 / 30)
    assert np.degrees(rate.max()) <= CFG.yaw_rate_deg * 1.01  # the sweeps turn at the limit


def test_mapping_runs_follow_the_preset():
    preset = load_preset("default")
    for sequences, sweep, expected in ((2, 90.0, [True, True]), (0, 90.0, [False, False]),
                                       (1, 0.0, [False, False])):
        cfg = replace(preset.trajectory, survey_sequences=sequences, survey_sweep_deg=sweep)
        gen = generate_scene(replace(preset, trajectory=cfg),
                             BuildOptions(rooms=1, seed=0, sequences=2, frames=20))
        assert [s["mapping_run"] for s in gen.sequences] == expected
    # no mapping run: the tour of a preset without stops, pose for pose
    plain = replace(preset.trajectory, survey_sweep_deg=0.0)
    a = generate_scene(replace(preset, trajectory=plain), BuildOptions(rooms=1, seed=0,
                                                                       sequences=2, frames=20))
    b = generate_scene(replace(preset, trajectory=replace(plain, survey_sequences=0)),
                       BuildOptions(rooms=1, seed=0, sequences=2, frames=20))
    for pa, pb in zip(a.poses, b.poses, strict=True):
        np.testing.assert_array_equal(pa, pb)


def test_a_tour_of_no_length_turns_about_instead_of_hanging():
    """Default preset, one room, seed 7: the second sequence's waypoints fall on one spot (its
    tour lasts 0 s). Asking for more frames than that tour holds once patrolled it with legs of
    no length and no turn, adding 1 microsecond per leg forever; now each leg turns half round."""
    from simgen.config import BuildOptions, load_preset
    from simgen.pipeline.generate import generate_scene

    scene = generate_scene(load_preset("default"),
                           BuildOptions(rooms=1, seed=7, frames=3, width=64, height=48,
                                        sequences=2))
    assert [len(p) for p in scene.poses] == [3, 3]
    still = scene.poses[1]
    if np.ptp(still[:, :3, 3], axis=0).max() < 1e-6:  # the degenerate tour: it turns instead
        headings = np.arctan2(still[:, 1, 0], still[:, 0, 0])
        assert np.ptp(np.unwrap(headings)) > 0.1
