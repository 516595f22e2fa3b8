"""`simgen view OUT --out X.rrd`: a rerun recording of a built scene (open it with `rerun X.rrd`).

Needs the optional extra `pip install -e .[viz]` (rerun-sdk, numpy-1 build). The recording holds,
in the world frame (z-up, metres; docs/formats.md):

    world                        view coordinates (right-handed, z up); annotation context: one
                                 label and colour per instance id, so masks show class and id
    world/objects                scene.json's instance boxes (world AABBs), labelled "class #id"
    world/seq_XX/trajectory      the camera path of the sequence (all its positions)
    world/seq_XX/camera          the camera pose per frame (camera-to-world) and its pinhole
                                 (camera.json's K, OpenCV axes: x right, y down, z forward)
      .../camera/rgb             colour frame (the PNG itself)
      .../camera/depth           depth frame (the 16-bit PNG, meter = depth_scale)
      .../camera/instance        instance ids (segmentation image, 0 = structure)
    world/map/object_IIII        with --map: the object map, one point cloud per object

Timelines: `frame` (the frame index) and `sensor_time` (the timestamp of rgb.txt, seconds).

Every frame file is read checked (read_frame): a regular file inside the scene folder (a link out
of it, a FIFO or a device is refused unopened), no larger than a frame of its camera can be, and a
complete PNG that decodes to the camera's size and the stream's channels and dtype; anything else
is a one-line error naming the file.

The object map (--map) is the map the localizer forms from a sequence: every `--map-every`-th
frame (default 30, as the localizer) of the map sequence, each visible instance's mask with at
least 200 pixels is back-projected to world points with the depth and the pose, and the views of
one instance are fused (what the localizer's consolidation does with the oracle embedder) and
voxel-downsampled. It is computed here from the ground-truth masks, so simgen needs nothing from
the localizer; `log_object_map` logs any other map (a list of MapObject) into a recording.

One view writes a recording at a time (`.X.rrd.lock` beside it, simgen.io.staging's
file_output_lock): another one meanwhile exits 2 naming the first's pid. The recording is
written under a temporary name (simgen.io.atomic); those that views killed mid-write left are
removed by the next view of the same --out.
"""

from __future__ import annotations

import contextlib
import os
import stat
from dataclasses import dataclass
from pathlib import Path

from simgen.errors import UserError
from simgen.io.dataset_paths import inside_dataset
from simgen.io.png import PNG_HEAD_BYTES, parse_png_header

MAP_EVERY = 30
MAP_MIN_PIXELS = 200
MAP_VOXEL = 0.02  # metres
INSTALL_HINT = "pip install -e .[viz]"
VIEW_WRITER = "simgen view"  # how the output lock's messages name this writer


@dataclass(frozen=True)
class MapObject:
    """One object of an object map: a label, an id and its world points (N, 3) metres."""

    object_id: int
    label: str
    points: object  # np.ndarray (N, 3)
    colour: tuple[int, int, int] = (200, 200, 200)


def import_rerun():
    """rerun, or a one-line error naming the extra that installs it."""
    try:
        import rerun
    except ImportError:
        raise UserError(f"simgen view needs the rerun SDK, an optional extra: {INSTALL_HINT}"
                        ) from None
    return rerun


# ---------------------------------------------------------------------------------------------
# Reading frames: regular files inside the dataset, bounded in size, decoding to their shape

# kind -> (channel counts accepted, numpy dtype name, what the error calls it)
FRAME_FORMATS = {"rgb": ((3, 4), "uint8", "8-bit colour"),
                 "depth": ((1,), "uint16", "16-bit depth"),
                 "instance": ((1,), "uint16", "16-bit instance"),
                 "amodal": ((1,), "uint8", "8-bit grey")}
FRAME_SLACK_BYTES = 1 << 20  # PNG chunks and deflate's worst case beyond the raw pixels


def frame_byte_limit(width: int, height: int) -> int:
    """The most bytes a frame file of a width x height camera may have: twice its largest raw
    size (4 channels of 16 bits, a filter byte per row) and some slack. A file beyond it is not a
    frame (a link to a device, a huge file), and is refused before it is read."""
    return 2 * height * (width * 4 * 2 + 1) + FRAME_SLACK_BYTES


def _regular(status: os.stat_result, path: Path, limit: int) -> None:
    if not stat.S_ISREG(status.st_mode):
        raise UserError(f"frame file is not a regular file: {path}")
    if status.st_size > limit:
        raise UserError(f"frame file is {status.st_size} bytes, more than a frame of this "
                        f"camera can be ({limit}): {path}")


def read_frame_bytes(path: Path, root: Path, limit: int) -> bytes:
    """The bytes of a frame file that is a regular file inside the dataset `root` and at most
    `limit` bytes; a one-line UserError naming it otherwise. It is stat-ed before it is opened
    (a FIFO or a device is never opened), opened without blocking and checked again on the
    open file, so nothing swapped in between is read either."""
    real = inside_dataset(path, root)
    try:
        _regular(os.stat(real), path, limit)
        fd = os.open(real, os.O_RDONLY | os.O_NONBLOCK | os.O_NOFOLLOW)
    except FileNotFoundError:
        raise UserError(f"missing frame file: {path}") from None
    except OSError as exc:
        raise UserError(f"cannot read frame file ({exc.strerror}): {path}") from None
    with os.fdopen(fd, "rb") as f:
        _regular(os.fstat(f.fileno()), path, limit)
        data = f.read(limit + 1)
    if len(data) > limit:
        raise UserError(f"frame file grew beyond {limit} bytes while it was read: {path}")
    return data


def decode_frame(data: bytes, path: Path, kind: str, width: int, height: int):
    """The frame's pixels as stored ((H, W) or (H, W, C), BGR order for colour), or a one-line
    UserError naming the file when it is not a complete PNG of that size, channels and dtype."""
    import cv2
    import numpy as np

    header = parse_png_header(data[:PNG_HEAD_BYTES], data[-PNG_HEAD_BYTES:], path)
    channels, dtype, what = FRAME_FORMATS[kind]
    expected = f"a {width}x{height} {what} PNG"
    if (header.width, header.height) != (width, height):
        raise UserError(f"corrupt {kind} frame (expected {expected}, it is "
                        f"{header.width}x{header.height}): {path}")
    image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise UserError(f"corrupt {kind} frame (cannot decode {expected}): {path}")
    shapes = {(height, width)} if channels == (1,) else {(height, width, c) for c in channels}
    if image.shape not in shapes or image.dtype != dtype:
        raise UserError(f"corrupt {kind} frame (expected {expected}, it decodes to "
                        f"{'x'.join(map(str, image.shape))} {image.dtype}): {path}")
    return image


def read_frame(seq, kind: str, i: int):
    """Frame i's `kind` file of `seq` (rgb, depth, instance) checked (read_frame_bytes,
    decode_frame): its bytes and its pixels as stored. The dataset is the sequence's folder's
    parent, the scene folder."""
    cam = seq.camera
    path = seq.stream_path(kind, i)
    data = read_frame_bytes(path, seq.folder.parent, frame_byte_limit(cam.width, cam.height))
    return data, decode_frame(data, path, kind, cam.width, cam.height)


def frame_depth_m(seq, i: int):
    """Frame i's depth in metres (float32, 0 = no reading), from the checked file."""
    import numpy as np

    return read_frame(seq, "depth", i)[1].astype(np.float32) / seq.camera.depth_scale


# ---------------------------------------------------------------------------------------------
# Geometry (pure functions of arrays)


def backproject(mask, depth_m, k, pose):
    """World points (N, 3) of the mask's pixels with a depth reading (OpenCV camera,
    camera-to-world pose, pixel centres at integer coordinates)."""
    import numpy as np

    vs, us = np.nonzero(mask & (depth_m > 0))
    z = depth_m[vs, us].astype(np.float64)
    cam = np.stack([(us - k[0, 2]) * z / k[0, 0], (vs - k[1, 2]) * z / k[1, 1], z], axis=1)
    return cam @ pose[:3, :3].T + pose[:3, 3]


def voxel_down(points, voxel: float):
    """One point per occupied voxel (the first in input order), in voxel order."""
    import numpy as np

    if len(points) == 0:
        return points.reshape(0, 3)
    cells = np.floor(points / voxel).astype(np.int64)
    _, first = np.unique(cells, axis=0, return_index=True)
    return points[np.sort(first)]


def instance_colour(scene_instance: dict) -> tuple[int, int, int]:
    colour = scene_instance.get("colour") or (0.6, 0.6, 0.6)
    return tuple(int(round(255 * min(max(float(c), 0.0), 1.0))) for c in colour[:3])


def oracle_object_map(dataset, sequence: str, every: int = MAP_EVERY,
                      min_pixels: int = MAP_MIN_PIXELS, voxel: float = MAP_VOXEL
                      ) -> list[MapObject]:
    """The object map of `sequence` from its ground-truth masks (see the module docstring)."""
    import numpy as np

    seq = dataset.sequence(sequence)
    instances = dataset.instances()
    clouds: dict[int, list] = {}
    for i in range(0, len(seq), every):
        ids = read_frame(seq, "instance", i)[1]
        depth = frame_depth_m(seq, i)
        labels, counts = np.unique(ids[ids > 0], return_counts=True)
        for iid, n in zip(labels.tolist(), counts.tolist(), strict=True):
            if n >= min_pixels:
                clouds.setdefault(iid, []).append(backproject(ids == iid, depth, seq.camera.k,
                                                              seq.poses[i]))
    objects = []
    for iid in sorted(clouds):
        inst = instances.get(iid, {})
        points = voxel_down(np.concatenate(clouds[iid]), voxel)
        objects.append(MapObject(iid, f"{inst.get('class', '?')} #{iid}", points,
                                 instance_colour(inst)))
    return objects


# ---------------------------------------------------------------------------------------------
# Logging


def log_object_map(rec, objects: list[MapObject], root: str = "world/map") -> None:
    """Log an object map (static) as one point cloud per object."""
    rr = import_rerun()
    import numpy as np

    for obj in objects:
        rec.log(f"{root}/object_{obj.object_id:04d}",
                rr.Points3D(np.asarray(obj.points, dtype=np.float32), colors=[obj.colour],
                            labels=[obj.label], radii=0.01), static=True)


def log_scene(rec, scene: dict) -> None:
    rr = import_rerun()
    import numpy as np

    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    instances = sorted(scene.get("instances", []), key=lambda i: i["id"])
    rec.log("world", rr.AnnotationContext(
        [(0, "structure", (90, 90, 90))]
        + [(int(i["id"]), f"{i['class']} #{i['id']}", instance_colour(i)) for i in instances]),
        static=True)
    if instances:
        lo = np.array([i["aabb"][0] for i in instances], dtype=np.float64)
        hi = np.array([i["aabb"][1] for i in instances], dtype=np.float64)
        rec.log("world/objects", rr.Boxes3D(
            centers=(lo + hi) / 2, half_sizes=(hi - lo) / 2,
            labels=[f"{i['class']} #{i['id']}" for i in instances],
            colors=[instance_colour(i) for i in instances]), static=True)


def log_sequence(rec, seq, every: int, progress: bool) -> int:
    """Log one sequence: pinhole, trajectory, and per frame pose, colour, depth and masks."""
    rr = import_rerun()
    import numpy as np

    from simgen.io.progress import progress_bar

    root = f"world/{seq.name}"
    cam = seq.camera
    rec.log(f"{root}/trajectory", rr.LineStrips3D([seq.poses[:, :3, 3]]), static=True)
    rec.log(f"{root}/camera", rr.Pinhole(image_from_camera=cam.k, resolution=[cam.width, cam.height],
                                         camera_xyz=rr.ViewCoordinates.RDF), static=True)
    frames = range(0, len(seq), every)
    for i in progress_bar(frames, desc=f"view {seq.name}", unit="frame", disable=not progress):
        record = seq.frames[i] if i < len(seq.frames) else {}
        rec.set_time("frame", sequence=int(record.get("index", i)))
        rec.set_time("sensor_time", duration=float(seq.timestamps[i]))
        pose = seq.poses[i]
        rec.log(f"{root}/camera", rr.Transform3D(translation=pose[:3, 3], mat3x3=pose[:3, :3]))
        rec.log(f"{root}/camera/rgb", rr.EncodedImage(contents=read_frame(seq, "rgb", i)[0],
                                                      media_type="image/png"))
        rec.log(f"{root}/camera/depth", rr.EncodedDepthImage(
            read_frame(seq, "depth", i)[0], media_type="image/png", meter=float(cam.depth_scale)))
        ids = read_frame(seq, "instance", i)[1]
        rec.log(f"{root}/camera/instance",
                rr.SegmentationImage(ids.astype(np.uint8) if ids.max(initial=0) < 256 else ids))
    return len(frames)


def _check_out(out: Path, overwrite: bool) -> None:
    """Refuse an --out that exists as a folder, or as a file without --overwrite."""
    if out.exists() and (out.is_dir() or not overwrite):
        raise UserError(f"output exists: {out}"
                        + ("" if out.is_dir() else " (use --overwrite to replace it)"))


def _record(dataset, out: Path, every: int, objects: list[MapObject] | None,
            progress: bool) -> dict[str, int]:
    """Write the recording of `dataset` to `out` atomically; the frames logged per sequence. The
    recording is made in memory and its bytes written through simgen.io.atomic, so a full disk
    is one line naming `out` (rerun's own file sink prints a traceback from its writer thread,
    or blocks in flush)."""
    from simgen.io.atomic import write_bytes_atomic

    rr = import_rerun()
    sequences = [dataset.sequence(name) for name in dataset.sequence_names]
    rec = rr.RecordingStream("simgen", recording_id=f"simgen-{dataset.folder.name}",
                             send_properties=False)
    rec.set_log_time_enabled(False)
    rec.set_log_tick_enabled(False)
    stream = rec.binary_stream()
    data = None
    try:
        log_scene(rec, dataset.scene)
        logged = {seq.name: log_sequence(rec, seq, every, progress) for seq in sequences}
        if objects is not None:
            log_object_map(rec, objects)
        data = stream.read()  # flushes first; read once (a second read is not a valid .rrd)
    finally:
        if data is None:  # an error on the way: drain, or rerun warns of data dropped unread
            with contextlib.suppress(Exception):
                stream.read()
        rec.disconnect()
    write_bytes_atomic(out, data)
    return logged


def write_recording(folder: Path, out: Path, *, every: int = 1, with_map: bool = False,
                    map_sequence: str | None = None, map_every: int = MAP_EVERY,
                    overwrite: bool = False, progress: bool = True) -> dict:
    """Write the recording of a built scene to `out` (.rrd); returns a summary. One writer of
    `out` at a time (simgen.io.staging.file_output_lock); the temporaries that writers of it
    killed mid-write left are removed first."""
    from simgen.io.dataset import open_scene
    from simgen.io.staging import file_output_lock, remove_dead_temporaries

    import_rerun()
    out = Path(out)
    for flag, value in (("--every", every), ("--map-every", map_every)):
        if isinstance(value, bool) or not isinstance(value, int) or not 1 <= value <= 100_000:
            raise UserError(f"{flag}: {value!r} is outside 1..100000")
    if out.suffix != ".rrd":
        raise UserError(f"--out: {out} must end in .rrd")
    _check_out(out, overwrite)
    if not out.parent.is_dir():
        raise UserError(f"--out: folder {out.parent} does not exist")
    with file_output_lock(out, VIEW_WRITER):
        _check_out(out, overwrite)  # again: another writer may have finished it meanwhile
        remove_dead_temporaries(out)
        dataset = open_scene(Path(folder))
        objects = None
        if with_map:
            map_sequence = map_sequence or dataset.sequence_names[0]
            if map_sequence not in dataset.sequence_names:
                raise UserError(f"--map-sequence: no {map_sequence!r} in {dataset.folder} "
                                f"(have: {', '.join(dataset.sequence_names)})")
            objects = oracle_object_map(dataset, map_sequence, map_every)
        logged = _record(dataset, out, every, objects, progress)
    return {"out": str(out), "frames": logged,
            "map_objects": len(objects) if with_map else None, "map_sequence": map_sequence,
            "bytes": out.stat().st_size}
