"""The one-pass renderer against pyrender's own pipeline on a generated scene: the same instance
masks and depth as pyrender's segmentation pass, frames unchanged by per-instance culling, and
--antialias changing colour only."""

import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest
from png_checks import png_chunks

from simgen.config import BuildOptions, load_preset
from simgen.pipeline.generate import camera_for, generate_scene, lights_from_dict, scene_to_dict
from simgen.pipeline.light import frame_lighting
from simgen.scene import instances_from_dict, plan_from_dict

OPTS = BuildOptions(rooms=1, seed=1, sequences=1, frames=6, width=96, height=72)


@pytest.fixture(scope="module")
def scene():
    preset = load_preset("default")
    gen = generate_scene(preset, OPTS)
    data = scene_to_dict(gen, preset, OPTS)
    camera = camera_for(OPTS, preset.trajectory.hfov_deg)
    colours = {t: (tuple(fc), tuple(wc)) for t, (fc, wc) in data["room_colours"].items()}
    args = (plan_from_dict(data), instances_from_dict(data), colours, lights_from_dict(data),
            camera)
    lights = [frame_lighting(gen.sequences[0]["_profile"], gen.lights, i, len(gen.poses[0]))
              for i in range(len(gen.poses[0]))]
    return gen, camera, args, gen.poses[0], lights


def render_all(args, poses, lights, **kwargs):
    from simgen.render.renderer import SceneRenderer

    r = SceneRenderer(*args, **kwargs)
    try:
        return [r.render(p, lt) for p, lt in zip(poses, lights, strict=True)]
    finally:
        r.close()


def pyrender_reference(gen, camera, poses):
    """Ids and depth from pyrender's stock segmentation pass: one node per instance and room
    structure, ids as 24-bit colours."""
    import pyrender

    from simgen.geometry import CV_TO_GL
    from simgen.render.renderer import _coloured_mesh, _import_pyrender, instance_mesh, room_structure_mesh

    _import_pyrender()
    material = pyrender.MetallicRoughnessMaterial(alphaMode="OPAQUE")
    scene = pyrender.Scene(bg_color=[0, 0, 0, 0])
    seg = {}
    colours = {rp.type: (rp.floor_colour, rp.wall_colour)
               for rp in load_preset("default").room_programs}
    for room in gen.plan.rooms:
        mesh = room_structure_mesh(room, list(gen.plan.walls), *colours[room.type])
        seg[scene.add(_coloured_mesh(pyrender, mesh, material))] = (0, 0, 0)
    for inst in gen.instances:
        node = scene.add(_coloured_mesh(pyrender, instance_mesh(inst), material), pose=inst.pose)
        seg[node] = (inst.id & 255, inst.id >> 8, 0)
    cam = scene.add(pyrender.IntrinsicsCamera(camera.fx, camera.fy, camera.cx + 0.5,
                                              camera.cy + 0.5, znear=0.05, zfar=60.0))
    r = pyrender.OffscreenRenderer(camera.width, camera.height)
    out = []
    try:
        for pose in poses:
            scene.set_pose(cam, pose @ CV_TO_GL)
            colour, depth = r.render(scene, flags=pyrender.RenderFlags.SEG, seg_node_map=seg)
            out.append((colour[..., 0].astype(np.uint16) | (colour[..., 1].astype(np.uint16) << 8),
                        depth))
    finally:
        r.delete()
    return out


def test_masks_and_depth_match_pyrenders_segmentation_pass(scene):
    gen, camera, args, poses, lights = scene
    ours = render_all(args, poses, lights)
    theirs = pyrender_reference(gen, camera, poses)
    assert all(frame.instance.any() for frame in ours)  # furniture in view
    for frame, (ids, depth) in zip(ours, theirs, strict=True):
        # the same fragments win, up to rounding of the two projections at a few edge pixels
        assert (frame.instance == ids).mean() > 0.998
        both = (frame.instance == ids) & (depth > 0)
        assert ((frame.depth > 0) == (depth > 0)).mean() > 0.998
        err = np.abs(frame.depth - depth)[both]
        # pyrender inverts a 24-bit depth buffer; ours is the camera z itself
        assert np.percentile(err, 99) < 1e-3 and np.median(err) < 1e-4
        counts = np.bincount(frame.instance.ravel())
        assert frame.visible == {i: int(c) for i, c in enumerate(counts) if i and c}


def test_culling_changes_nothing_but_the_work(scene):
    _, _, args, poses, lights = scene
    culled = render_all(args, poses, lights)
    everything = render_all(args, poses, lights, cull=False)
    for a, b in zip(culled, everything, strict=True):
        assert np.array_equal(a.rgb, b.rgb)
        assert np.array_equal(a.instance, b.instance)
        assert np.array_equal(a.depth, b.depth)
    assert sum(a.pieces_drawn for a in culled) < sum(b.pieces_drawn for b in everything)


def test_antialias_smooths_colour_and_leaves_ids_and_depth_exact(scene):
    _, _, args, poses, lights = scene
    plain = render_all(args, poses[:2], lights[:2])
    smooth = render_all(args, poses[:2], lights[:2], antialias=True)
    for a, b in zip(plain, smooth, strict=True):
        assert np.array_equal(a.instance, b.instance)
        assert np.array_equal(a.depth, b.depth)
        diff = np.abs(a.rgb.astype(int) - b.rgb.astype(int)).max(axis=2)
        assert 0 < (diff > 0).mean() < 0.2  # edges only


def test_colour_read_as_rgba_is_the_rgb_readback_byte_for_byte(scene):
    from OpenGL import GL

    from simgen.render.renderer import SceneRenderer

    _, camera, args, poses, lights = scene
    r = SceneRenderer(*args)
    try:
        frame = r.render(poses[2], lights[2])
        rgb = np.empty((camera.height, camera.width, 3), dtype=np.uint8)
        GL.glBindFramebuffer(GL.GL_READ_FRAMEBUFFER, r.targets.fbo)
        GL.glReadBuffer(GL.GL_COLOR_ATTACHMENT0)
        GL.glReadPixels(0, 0, camera.width, camera.height, GL.GL_RGB, GL.GL_UNSIGNED_BYTE,
                        rgb.ctypes.data)
    finally:
        r.close()
    assert frame.rgb.shape == rgb.shape and frame.rgb.flags.c_contiguous
    assert frame.rgb.mean() > 10
    np.testing.assert_array_equal(frame.rgb, rgb)


# The frame writer: PNGs from simgen's encoder, written on threads.


def test_png_encoder_round_trips_through_opencv(tmp_path):
    import cv2

    from simgen.io.dataset import encode_png

    rng = np.random.default_rng(0)
    images = [rng.integers(0, 256, (5, 7, 3), dtype=np.uint8),
              rng.integers(0, 65536, (6, 3), dtype=np.uint16),
              np.array([[0, 65535, 1], [256, 255, 32768]], dtype=np.uint16),
              rng.integers(0, 256, (4, 9), dtype=np.uint8)]
    for k, image in enumerate(images):
        path = tmp_path / f"{k}.png"
        path.write_bytes(encode_png(image))
        back = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        assert back.dtype == image.dtype
        np.testing.assert_array_equal(back[..., ::-1] if image.ndim == 3 else back, image)
    with pytest.raises(ValueError, match="expected uint8 or uint16"):
        encode_png(np.zeros((2, 2), dtype=np.float32))
    with pytest.raises(ValueError, match=r"expected \(H, W\) or \(H, W, 3\)"):
        encode_png(np.zeros((2, 2, 4), dtype=np.uint8))


def test_png_encoder_writes_standard_chunks_and_zlib_streams():
    """Every chunk's CRC is zlib's CRC-32 of its type and data, and the image data is a zlib
    stream that Python's own zlib inflates to the Up-filtered rows: simgen's encoder writes
    what any PNG reader expects, not only what OpenCV tolerates."""
    import struct
    import zlib

    from simgen.io.dataset import encode_png

    image = np.random.default_rng(1).integers(0, 65536, (4, 5), dtype=np.uint16)
    data = encode_png(image)
    chunks = png_chunks(data)
    assert list(chunks) == [b"IHDR", b"IDAT", b"IEND"]
    assert struct.unpack(">IIBBBBB", chunks[b"IHDR"]) == (5, 4, 16, 0, 0, 0, 0)
    rows = np.frombuffer(zlib.decompress(chunks[b"IDAT"]), dtype=np.uint8).reshape(4, 11)
    assert (rows[:, 0] == 2).all()  # the Up filter on every row
    big_endian = image.astype(">u2").view(np.uint8).reshape(4, 10)
    np.testing.assert_array_equal(rows[0, 1:], big_endian[0])
    np.testing.assert_array_equal(rows[1:, 1:], big_endian[1:] - big_endian[:-1])


def test_frame_pngs_are_deflated_by_their_streams_deflaters(tmp_path):
    """A frame's bytes are a function of its pixels: colour and depth (the sensor's and the exact
    one) carry libdeflate's level-1 stream of their filtered rows, the instance mask zlib-ng's
    level-2 stream."""
    import zlib

    import deflate
    from zlib_ng import zlib_ng

    from simgen.io.dataset import CameraModel, SequenceWriter

    rng = np.random.default_rng(2)
    camera = CameraModel(fx=60.0, fy=60.0, cx=31.5, cy=23.5, width=64, height=48)
    writer = SequenceWriter(tmp_path / "seq_00", camera, depth_gt=True)
    instance = np.zeros((48, 64), dtype=np.uint16)
    instance[10:30, 5:40] = 7
    writer.write_frame(0, 0.0, rng.integers(0, 256, (48, 64, 3), dtype=np.uint8),
                       rng.uniform(0.5, 4.0, (48, 64)), instance, np.eye(4), {},
                       depth_gt=rng.uniform(0.5, 4.0, (48, 64)))
    expected = {"rgb": lambda raw: deflate.zlib_compress(raw, 1),
                "depth": lambda raw: deflate.zlib_compress(raw, 1),
                "depth_gt": lambda raw: deflate.zlib_compress(raw, 1),
                "instance": lambda raw: zlib_ng.compress(raw, 2)}
    for stream, deflater in expected.items():
        idat = png_chunks((tmp_path / "seq_00" / stream / "000000.png").read_bytes())[b"IDAT"]
        assert idat == deflater(zlib.decompress(idat)), stream


def test_depth_encoding_rounds_and_drops_out_of_range():
    from simgen.io.dataset import encode_depth

    depth = np.array([0.0, 1.0, 0.00009, 0.00011, 2.00002, 13.107, 13.1072, -0.5, np.nan, np.inf,
                      -np.inf], dtype=np.float32)
    # x 5000: 0, 5000, 0.45, 0.55, 10000.1, 65535, 65536 (past 16 bits: no reading), negative, ...
    assert encode_depth(depth).tolist() == [0, 5000, 0, 1, 10000, 65535, 0, 0, 0, 0, 0]


def _frames(n: int, shape=(12, 16)):
    rng = np.random.default_rng(1)
    for i in range(n):
        rgb = rng.integers(0, 256, (*shape, 3), dtype=np.uint8)
        depth = rng.uniform(0.3, 8.0, shape).astype(np.float32)
        ids = rng.integers(0, 40, shape, dtype=np.uint16)
        pose = np.eye(4)
        pose[:3, 3] = (i, 0.5 * i, 1.2)
        yield i, i / 30.0, rgb, depth, ids, pose, {"visible": {"1": int((ids == 1).sum())}}


def test_threaded_writer_writes_what_the_plain_writer_writes(tmp_path):
    from simgen.io.dataset import CameraModel, SequenceWriter
    from simgen.pipeline.build import FRAME_STEPS, ThreadedFrameWriter

    cam = CameraModel.from_fov(16, 12, 60.0)
    plain = SequenceWriter(tmp_path / "plain", cam)
    for frame in _frames(7):
        plain.write_frame(*frame)
    seconds = dict.fromkeys(FRAME_STEPS, 0.0)
    threaded = ThreadedFrameWriter(SequenceWriter(tmp_path / "threaded", cam), seconds,
                                   threads=3, backlog=2)
    for frame in _frames(7):
        threaded.write_frame(*frame)
    threaded.close()
    for sub in ("rgb", "depth", "instance"):
        for i in range(7):
            name = f"{sub}/{i:06d}.png"
            assert (tmp_path / "plain" / name).read_bytes() == \
                (tmp_path / "threaded" / name).read_bytes()
    assert (tmp_path / "plain/frames.jsonl").read_text() == \
        (tmp_path / "threaded/frames.jsonl").read_text()
    assert seconds["encode"] > 0 and seconds["write"] > 0


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="per-thread nice is Linux's")
def test_writer_threads_run_at_the_lowest_priority_and_leave_the_caller_alone():
    import os
    import threading

    from simgen.io.dataset import CameraModel, SequenceWriter
    from simgen.pipeline.build import FRAME_STEPS, ThreadedFrameWriter

    class Probe(SequenceWriter):
        def write_frame(self, *args, **kwargs):
            seen.append(os.getpriority(os.PRIO_PROCESS, threading.get_native_id()))
            return super().write_frame(*args, **kwargs)

    seen: list[int] = []
    before = os.getpriority(os.PRIO_PROCESS, threading.get_native_id())
    with tempfile.TemporaryDirectory() as tmp:
        threaded = ThreadedFrameWriter(Probe(Path(tmp), CameraModel.from_fov(16, 12, 60.0)),
                                       dict.fromkeys(FRAME_STEPS, 0.0), threads=2, backlog=1)
        for frame in _frames(3):
            threaded.write_frame(*frame)
        threaded.close()
    assert seen == [19, 19, 19]
    assert os.getpriority(os.PRIO_PROCESS, threading.get_native_id()) == before


def test_frames_jsonl_has_each_record_on_disk_before_the_next_frame(tmp_path):
    """frames.jsonl stays open between frames, and each line is flushed as it is appended: a
    reader (or a --resume after a crash) sees every frame recorded so far."""
    import json

    from simgen.io.dataset import CameraModel, SequenceWriter

    writer = SequenceWriter(tmp_path / "seq", CameraModel.from_fov(16, 12, 60.0))
    for k, frame in enumerate(_frames(3)):
        writer.write_frame(*frame)
        lines = (tmp_path / "seq/frames.jsonl").read_text().splitlines()
        assert [json.loads(line)["index"] for line in lines] == list(range(k + 1))
    assert [r["index"] for r in SequenceWriter(tmp_path / "seq", writer.camera)
            .completed_frames()] == [0, 1, 2]
    writer.finish()
    assert writer._records is None
    assert len((tmp_path / "seq/groundtruth.txt").read_text().splitlines()) == 2 + 3


def test_threaded_writer_records_only_the_frames_before_a_failed_one(tmp_path):
    from simgen.io.dataset import CameraModel, SequenceWriter
    from simgen.pipeline.build import FRAME_STEPS, ThreadedFrameWriter

    writer = SequenceWriter(tmp_path / "seq", CameraModel.from_fov(16, 12, 60.0))
    (tmp_path / "seq/depth/000003.png").mkdir()  # frame 3's depth cannot be written
    threaded = ThreadedFrameWriter(writer, dict.fromkeys(FRAME_STEPS, 0.0), threads=2, backlog=1)
    with pytest.raises(IsADirectoryError):
        for frame in _frames(6):
            threaded.write_frame(*frame)
        threaded.close()
    threaded.abort()
    assert [r["index"] for r in writer.completed_frames()] == [0, 1, 2]
