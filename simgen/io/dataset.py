"""Readers and writers of a built scene folder (every file and field: docs/formats.md); a leaf
everyone may use.

    scene.json, scene.glb, preview.png
    seq_XX/ rgb/ depth/ instance/ rgb.txt depth.txt groundtruth.txt camera.json frames.jsonl

Depth is 16-bit PNG, value / depth_scale = metres, 0 = no reading (TUM convention). Instance masks
are 16-bit PNG, 0 = structure or background. Poses are camera-to-world, quaternions scalar-last.
The readers refuse what they cannot trust with a one-line UserError naming the file, the line and
the field: non-finite or out-of-range numbers, text that is not UTF-8, malformed rows, and list
entries that point outside the sequence folder. Every file is read under the path policy of
simgen.io.dataset_paths: a regular file of bounded size (a FIFO, a device or a folder in its place
is refused before it is opened), inside the dataset folder when the reader knows that folder.
"""

from __future__ import annotations

import json
import math
import os
import time
from dataclasses import dataclass
from pathlib import Path, PurePosixPath

import numpy as np

from simgen.errors import UserError
from simgen.geometry import make_pose, matrix_from_quat, quat_from_matrix
from simgen.io.dataset_paths import JSON_FILE_LIMIT, TABLE_FILE_LIMIT, read_regular_bytes, read_regular_text
from simgen.io.png import DEPTH_SCALE, encode_depth, encode_png  # noqa: F401 (re-exported)
from simgen.io.png import deflate_rows as deflate_rows  # noqa: F401
from simgen.io.png import deflate_runs as deflate_runs  # noqa: F401
from simgen.render.streams import STREAM_DEFLATE as STREAM_DEFLATE  # noqa: F401
from simgen.render.streams import FrameData, Stream, frame_streams, get_stream

FRAME_RATE_HZ = 30.0


@dataclass(frozen=True)
class CameraModel:
    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int
    depth_scale: float = DEPTH_SCALE

    @property
    def k(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @classmethod
    def from_fov(cls, width: int, height: int, hfov_deg: float) -> CameraModel:
        f = 0.5 * width / np.tan(np.radians(hfov_deg) / 2)
        return cls(fx=float(f), fy=float(f), cx=(width - 1) / 2, cy=(height - 1) / 2,
                   width=width, height=height)

    def to_dict(self) -> dict:
        """camera.json: simgen's keys plus open3d's PinholeCameraIntrinsic keys (width, height
        and intrinsic_matrix, the 3x3 K column-major), so open3d.io.read_pinhole_camera_intrinsic
        reads the same calibration."""
        k_column_major = [self.fx, 0.0, 0.0, 0.0, self.fy, 0.0, self.cx, self.cy, 1.0]
        return {"fx": self.fx, "fy": self.fy, "cx": self.cx, "cy": self.cy, "width": self.width,
                "height": self.height, "depth_scale": self.depth_scale,
                "intrinsic_matrix": k_column_major}

    @classmethod
    def from_dict(cls, d: dict, where: str = "camera.json") -> CameraModel:
        """Checked: every field present, a finite number in its range (CAMERA_RANGES)."""
        if not isinstance(d, dict):
            raise UserError(f"{where}: expected a JSON object, got {type(d).__name__}")
        values = {}
        for name, (kind, lo, hi) in CAMERA_RANGES.items():
            if name not in d:
                raise UserError(f"{where}: missing field {name!r}")
            values[name] = _checked_number(d[name], kind, lo, hi, f"{where}: {name}")
        matrix = d.get("intrinsic_matrix")
        if matrix is not None and not (isinstance(matrix, list) and len(matrix) == 9):
            raise UserError(f"{where}: intrinsic_matrix: expected 9 numbers (column-major K)")
        for j, v in enumerate(matrix or []):
            _checked_number(v, float, -math.inf, math.inf, f"{where}: intrinsic_matrix[{j}]")
        return cls(**values)


# camera.json fields: (type, lowest, highest); fx, fy and depth_scale must also be > 0.
CAMERA_RANGES = {"fx": (float, 0.0, 1e6), "fy": (float, 0.0, 1e6), "cx": (float, -1e6, 1e6),
                 "cy": (float, -1e6, 1e6), "width": (int, 1, 65535), "height": (int, 1, 65535),
                 "depth_scale": (float, 0.0, 1e6)}
_POSITIVE = {"fx", "fy", "depth_scale"}


def _checked_number(value, kind: type, lo: float, hi: float, where: str):
    """A finite JSON number of the kind asked for, inside [lo, hi] (> lo when lo is 0)."""
    is_number = isinstance(value, int | float) and not isinstance(value, bool)
    if is_number and isinstance(value, float) and not math.isfinite(value):
        raise UserError(f"{where}: {value!r} is not finite")
    if not is_number or (kind is int and isinstance(value, float) and not value.is_integer()):
        expected = "an integer" if kind is int else "a number"
        raise UserError(f"{where}: {value!r} is not {expected}")
    if not (lo <= value <= hi) or (lo == 0 and value <= 0):
        bound = f"(0, {hi:g}]" if lo == 0 else f"[{lo:g}, {hi:g}]"
        raise UserError(f"{where}: {value!r} is outside {bound}")
    return kind(value)


def _reject_constant(token: str):
    raise ValueError(f"non-finite number {token}")


def read_text(path: Path, limit: int = TABLE_FILE_LIMIT, root: Path | None = None) -> str:
    """A UTF-8 text file of at most `limit` bytes (inside the dataset folder `root`, when given),
    or a one-line UserError naming it (simgen.io.dataset_paths.read_regular_text)."""
    return read_regular_text(Path(path), limit, Path(path).name, root)


def loads_json(text: str, where: str):
    """JSON without NaN / Infinity (Python's json accepts them; they are not JSON)."""
    try:
        return json.loads(text, parse_constant=_reject_constant)
    except json.JSONDecodeError as exc:
        raise UserError(f"{where}: malformed JSON at line {exc.lineno} ({exc.msg})") from None
    except ValueError as exc:
        raise UserError(f"{where}: {exc}") from None


def read_json(path: Path, root: Path | None = None):
    """A JSON document of at most JSON_FILE_LIMIT bytes, read as read_text reads."""
    return loads_json(read_text(path, JSON_FILE_LIMIT, root), str(path))


def frame_name(index: int) -> str:
    return f"{index:06d}.png"


def frame_timestamp(index: int, fps: float = FRAME_RATE_HZ, stride: int = 1) -> float:
    """Seconds on the sensor clock of saved frame `index` when every `stride`-th frame of an
    `fps` clock is kept: index * stride / fps (frame 0 at 0)."""
    return index * stride / fps


def pose_to_tum(timestamp: float, pose: np.ndarray) -> str:
    t = pose[:3, 3]
    q = quat_from_matrix(pose[:3, :3])
    return f"{timestamp:.6f} " + " ".join(f"{v:.9f}" for v in (*t, *q))


def tum_to_pose(fields: list[str]) -> tuple[float, np.ndarray]:
    values = [float(v) for v in fields]
    return values[0], make_pose(matrix_from_quat(np.array(values[4:8])), np.array(values[1:4]))


GROUNDTRUTH_FIELDS = ("timestamp", "tx", "ty", "tz", "qx", "qy", "qz", "qw")


def read_tum_rows(path: Path, root: Path | None = None) -> list[tuple[int, list[str]]]:
    """(line number, fields) of the non-comment lines of a TUM text file (read as read_text
    reads)."""
    if not os.path.lexists(path):
        raise UserError(f"missing file: {path}")
    rows = []
    for number, line in enumerate(read_text(path, root=root).splitlines(), start=1):
        line = line.strip()
        if line and not line.startswith("#"):
            rows.append((number, line.split()))
    return rows


def read_tum_list(path: Path) -> list[list[str]]:
    """Non-comment lines of a TUM text file, split on whitespace."""
    return [fields for _, fields in read_tum_rows(path)]


def _finite_field(text: str, where: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise UserError(f"{where}: {text!r} is not a number") from None
    if not math.isfinite(value):
        raise UserError(f"{where}: {text!r} is not finite")
    return value


def read_groundtruth(path: Path, root: Path | None = None) -> list[tuple[float, np.ndarray]]:
    """groundtruth.txt rows as (timestamp, camera-to-world pose); every value finite, every
    quaternion of non-zero length."""
    parsed = []
    for number, fields in read_tum_rows(path, root):
        if len(fields) != len(GROUNDTRUTH_FIELDS):
            raise UserError(f"{path} line {number}: expected 8 fields "
                            f"({' '.join(GROUNDTRUTH_FIELDS)}), got {len(fields)}")
        values = [_finite_field(text, f"{path} line {number}: {name}")
                  for name, text in zip(GROUNDTRUTH_FIELDS, fields, strict=True)]
        q = np.array(values[4:8])
        if np.linalg.norm(q) < 1e-6:
            raise UserError(f"{path} line {number}: qx qy qz qw: the quaternion has zero length")
        parsed.append((values[0], make_pose(matrix_from_quat(q / np.linalg.norm(q)),
                                            np.array(values[1:4]))))
    return parsed


def read_image_list(path: Path, root: Path | None = None) -> list[tuple[float, str]]:
    """rgb.txt / depth.txt rows as (timestamp, filename relative to the sequence folder);
    names that could point outside it (absolute, or with a '..' part) are refused."""
    rows = []
    for number, fields in read_tum_rows(path, root):
        if len(fields) < 2:
            raise UserError(f"{path} line {number}: expected 'timestamp filename'")
        stamp = _finite_field(fields[0], f"{path} line {number}: timestamp")
        name = fields[1]
        parts = PurePosixPath(name.replace("\\", "/")).parts
        if name.startswith(("/", "\\")) or ".." in parts or (parts and ":" in parts[0]):
            raise UserError(f"{path} line {number}: filename {name!r} points outside the "
                            "sequence folder")
        rows.append((stamp, name))
    return rows


def read_frames_jsonl(path: Path, root: Path | None = None) -> list[dict]:
    """frames.jsonl records: one JSON object per line with an integer 'index'."""
    records = []
    for number, line in enumerate(read_text(path, root=root).splitlines(), start=1):
        where = f"{path} line {number}"
        record = loads_json(line, where)
        if not isinstance(record, dict):
            raise UserError(f"{where}: expected a JSON object, got {type(record).__name__}")
        index = record.get("index")
        if isinstance(index, bool) or not isinstance(index, int) or index != len(records):
            raise UserError(f"{where}: index: {index!r}, expected {len(records)}")
        records.append(record)
    return records


def _is_complete_record(record, position: int) -> bool:
    """A frames.jsonl record a writer finished: the expected index, a finite timestamp and a
    finite 4x4 pose."""
    if not isinstance(record, dict) or record.get("index") != position:
        return False
    stamp, pose = record.get("timestamp"), record.get("pose")
    if not isinstance(stamp, float) or not math.isfinite(stamp):
        return False
    try:
        matrix = np.array(pose, dtype=float)
    except (TypeError, ValueError):
        return False
    return matrix.shape == (4, 4) and bool(np.isfinite(matrix).all())


class SequenceWriter:
    """Writes one sequence frame by frame; the TUM index files are written by `finish`.

    frames.jsonl is appended after each frame's images are on disk, so after an interruption it
    lists exactly the frames that are complete; `completed_frames` reads it back for --resume.
    `sensor` (simgen.sensors.SensorModel.to_dict(); None for the ideal sensor, whose camera.json
    has no "sensor") goes into camera.json as "sensor";
    The frame files are simgen.render.streams' registry: `depth_gt=True` adds its "sensor"
    streams (depth_gt/, the exact depth beside a sensor's, and its depth_gt.txt list), `streams`
    names optional ones to add (an unknown name is a UserError); `scene` (scene.json's record) is
    what a stream computed from the scene's instances reads.
    """

    def __init__(self, folder: Path, camera: CameraModel, sensor: dict | None = None,
                 depth_gt: bool = False, streams: tuple[str, ...] = (), scene: dict | None = None):
        self.folder = Path(folder)
        self.camera = camera
        self.scene = scene
        self._streams: tuple[Stream, ...] = frame_streams(depth_gt, streams)
        self.streams = tuple(s.name for s in self._streams)
        self._files = tuple(s for s in self._streams if s.has_files)
        for s in self._files:
            (self.folder / s.folder).mkdir(parents=True, exist_ok=True)
        record = camera.to_dict() if sensor is None else {**camera.to_dict(), "sensor": sensor}
        (self.folder / "camera.json").write_text(json.dumps(record, indent=2) + "\n")
        self._records = None  # frames.jsonl, open for appending

    def completed_frames(self, limit: int | None = None) -> list[dict]:
        """The consistent prefix of frames.jsonl: records 0, 1, 2, ... in order, each complete
        and with its three images on disk, at most `limit` of them. Anything after it (a torn
        last line, a duplicate from a second writer, a frame past the end) is cut, and the file
        rewritten to match when it differs."""
        self.close()
        path = self.folder / "frames.jsonl"
        if not os.path.lexists(path):
            return []
        raw = read_regular_bytes(path, TABLE_FILE_LIMIT, "frames.jsonl")
        lines = raw.decode("utf-8", errors="replace").splitlines()
        kept: list[dict] = []
        for line in lines[:limit]:
            try:
                record = json.loads(line, parse_constant=_reject_constant)
            except ValueError:
                break  # a torn last line from an interruption
            name = frame_name(len(kept))
            if not _is_complete_record(record, len(kept)) or not all(
                    (self.folder / f.folder / name).is_file() for f in self._files):
                break
            kept.append(record)
        text = "".join(json.dumps(r) + "\n" for r in kept)
        if text.encode() != raw:
            path.write_text(text)
        return kept

    def write_frame(self, index: int, timestamp: float, rgb: np.ndarray, depth_m: np.ndarray,
                    instance: np.ndarray, pose: np.ndarray, info: dict,
                    depth_gt: np.ndarray | None = None, record: bool = True,
                    extras: dict | None = None) -> dict:
        """The frame's PNGs, then its frames.jsonl line. With `record=False` the line is left
        to `append_record`, called in frame order once the images are on disk; frames may then
        be written on several threads at once (each touches only its own files). `extras`: the
        FrameData fields optional streams need (surface, next_pose, amodal, object_boxes).
        Returns the seconds spent {"encode": ..., "write": ...}."""
        name = frame_name(index)
        if (depth_gt is not None) != ("depth_gt" in self.streams):
            raise ValueError("depth_gt must be given exactly when the writer has the depth_gt stream")
        t0 = time.perf_counter()
        frame = self.frame_data(rgb, depth_m, instance, pose, depth_gt, extras)
        files = [(s.folder, s.encode(s.compute(frame), self.camera)) for s in self._files]
        t1 = time.perf_counter()
        for sub, data in files:
            with open(self.folder / sub / name, "wb") as f:
                f.write(data)
        if record:
            self.append_record(index, timestamp, pose, info)
        return {"encode": t1 - t0, "write": time.perf_counter() - t1}

    def frame_data(self, rgb: np.ndarray, depth_m: np.ndarray, instance: np.ndarray,
                   pose: np.ndarray, depth_gt: np.ndarray | None = None,
                   extras: dict | None = None) -> FrameData:
        """What the streams of one frame are computed from."""
        return FrameData(rgb, depth_m, depth_m if depth_gt is None else depth_gt, instance, pose,
                         self.camera, self.scene, **(extras or {}))

    def frame_record(self, frame: FrameData) -> dict:
        """The frames.jsonl keys the writer's streams add (Stream.record) for one frame."""
        out: dict = {}
        for s in self._streams:
            if s.record is not None:
                out.update(s.record(frame))
        return out

    def append_record(self, index: int, timestamp: float, pose: np.ndarray, info: dict) -> None:
        """frames.jsonl's line for a frame whose images are on disk."""
        record = {"index": index, "timestamp": round(timestamp, 6),
                  "pose": pose.tolist(), **info}
        if self._records is None:  # kept open: an open per frame cost a third of a millisecond
            self._records = open(self.folder / "frames.jsonl", "a")
        self._records.write(json.dumps(record) + "\n")
        self._records.flush()  # on disk (in the OS's hands) before the next frame, as before

    def close(self) -> None:
        """Close frames.jsonl (append_record opens it again when needed)."""
        if self._records is not None:
            self._records.close()
            self._records = None

    def finish(self, limit: int | None = None) -> None:
        records = self.completed_frames(limit)
        header = f"# simgen sequence {self.folder.name}\n# timestamp filename\n"
        for s in self._streams:
            if s.listed:  # rgb.txt, depth.txt (TUM's), depth_gt.txt
                rows = "".join(f"{r['timestamp']:.6f} {s.folder}/{frame_name(r['index'])}\n"
                               for r in records)
                (self.folder / f"{s.folder}.txt").write_text(header + rows)
        gt = "".join(pose_to_tum(r["timestamp"], np.array(r["pose"])) + "\n" for r in records)
        (self.folder / "groundtruth.txt").write_text(
            "# simgen ground truth, camera-to-world\n# timestamp tx ty tz qx qy qz qw\n" + gt)


@dataclass
class Sequence:
    """A posed RGB-D sequence read back from disk."""

    folder: Path
    camera: CameraModel
    timestamps: np.ndarray  # (N,)
    poses: np.ndarray  # (N, 4, 4) camera-to-world
    rgb_files: list[str]
    depth_files: list[str]
    frames: list[dict]  # frames.jsonl records (lighting, visible instances)
    sensor: dict | None = None  # camera.json's "sensor" (simgen.sensors.SensorModel.to_dict())

    @property
    def name(self) -> str:
        return self.folder.name

    def __len__(self) -> int:
        return len(self.timestamps)

    def stream_path(self, name: str, i: int) -> Path:
        """Frame i's file of the registered stream `name`: rgb and depth as rgb.txt and depth.txt
        list them, the others in their folder under the name of the list they follow."""
        stream = get_stream(name)
        lists = {"rgb": self.rgb_files, "depth": self.depth_files}
        if stream.name in lists:
            return self.folder / lists[stream.name][i]
        return self.folder / stream.folder / Path(lists[stream.named_after][i]).name

    def stream(self, name: str, i: int) -> np.ndarray:
        """Frame i of the registered stream `name`, read back to the values it was computed as
        (simgen.render.streams); a missing or unreadable file is a one-line UserError."""
        stream = get_stream(name)
        if not stream.has_files:
            raise UserError(f"stream {name!r} has no files: it is frames.jsonl's record "
                            f"(sequence.frames[{i}])")
        path = self.stream_path(name, i)
        if stream.missing and not path.is_file():
            raise UserError(stream.missing.format(path=path))
        return stream.read(path, self.camera)

    def has_stream(self, name: str) -> bool:
        """True when the sequence has the folder of the registered stream `name`."""
        return (self.folder / get_stream(name).folder).is_dir()

    def rgb(self, i: int) -> np.ndarray:
        """(H, W, 3) uint8 RGB."""
        return self.stream("rgb", i)

    def depth(self, i: int) -> np.ndarray:
        """(H, W) float32 metres, 0 = no reading."""
        return self.stream("depth", i)

    @property
    def has_depth_gt(self) -> bool:
        """True when the sequence keeps the exact depth beside a sensor model's (depth_gt/)."""
        return self.has_stream("depth_gt")

    def depth_gt(self, i: int) -> np.ndarray:
        """(H, W) float32 metres, the renderer's exact depth (sequences of a sensor model that is
        not `ideal`; an ideal sequence's depth() is exact already)."""
        return self.stream("depth_gt", i)

    def instance(self, i: int) -> np.ndarray:
        """(H, W) uint16 instance ids, 0 = structure or background."""
        return self.stream("instance", i)


def _file_in_folder(folder: Path, what: str, name: str, missing: str) -> Path:
    """folder / name, once the folder (a `what` folder) and the file are there; `missing` is the
    error when the folder is there but the file is not."""
    if not folder.is_dir():
        raise UserError(f"{what} folder does not exist: {folder}")
    path = folder / name
    if not os.path.lexists(path):  # anything else in its place: the reader says what it is
        raise UserError(missing)
    return path


def open_sequence(folder: Path) -> Sequence:
    """The sequence in `folder`; its files are read inside the dataset that holds it (the folder
    above: a file linked out of it is refused)."""
    folder = Path(folder)
    root = folder.parent
    cam_path = _file_in_folder(folder, "sequence", "camera.json", f"missing camera.json in {folder}")
    camera_doc = read_json(cam_path, root)
    camera = CameraModel.from_dict(camera_doc, str(cam_path))
    sensor = camera_doc.get("sensor")
    if sensor is not None and not (isinstance(sensor, dict) and isinstance(sensor.get("name"), str)):
        raise UserError(f"{cam_path}: sensor: expected an object with a 'name', got {sensor!r}")
    rgb_rows = read_image_list(folder / "rgb.txt", root)
    depth_rows = read_image_list(folder / "depth.txt", root)
    parsed = read_groundtruth(folder / "groundtruth.txt", root)
    if not (len(rgb_rows) == len(depth_rows) == len(parsed)):
        raise UserError(f"rgb.txt, depth.txt and groundtruth.txt disagree in length in {folder} "
                        f"({len(rgb_rows)}, {len(depth_rows)} and {len(parsed)} rows)")
    if not parsed:
        raise UserError(f"sequence has no frames: {folder}")
    frames_path = folder / "frames.jsonl"
    frames = read_frames_jsonl(frames_path, root) if os.path.lexists(frames_path) else []
    if os.path.lexists(frames_path) and len(frames) != len(parsed):
        raise UserError(f"frames.jsonl holds {len(frames)} records for the {len(parsed)} frames of "
                        f"groundtruth.txt (truncated?): {frames_path}")
    # frames.jsonl holds each pose exactly as rendered; groundtruth.txt the same to 9 decimals
    poses = (np.array([f["pose"] for f in frames], dtype=float) if len(frames) == len(parsed)
             else np.stack([p for _, p in parsed]))
    return Sequence(
        folder=folder,
        camera=camera,
        timestamps=np.array([t for t, _ in parsed]),
        poses=poses,
        rgb_files=[name for _, name in rgb_rows],
        depth_files=[name for _, name in depth_rows],
        frames=frames,
        sensor=sensor,
    )


@dataclass
class SceneDataset:
    """A built scene folder: scene.json plus its sequences."""

    folder: Path
    scene: dict
    sequence_names: list[str]

    def sequence(self, name: str) -> Sequence:
        if name not in self.sequence_names:
            raise UserError(f"no sequence {name!r} in {self.folder} "
                            f"(has: {', '.join(self.sequence_names)})")
        return open_sequence(self.folder / name)

    def instances(self) -> dict[int, dict]:
        return {inst["id"]: inst for inst in self.scene["instances"]}


def open_scene(folder: Path) -> SceneDataset:
    folder = Path(folder)
    scene_path = _file_in_folder(folder, "dataset", "scene.json",
                                 f"not a simgen dataset (no scene.json): {folder}")
    scene = read_json(scene_path, folder)
    if not isinstance(scene, dict):
        raise UserError(f"{scene_path}: expected a JSON object, got {type(scene).__name__}")
    instances = scene.get("instances")
    if not isinstance(instances, list) or not all(
            isinstance(i, dict) and isinstance(i.get("id"), int) for i in instances):
        raise UserError(f"{scene_path}: instances: expected a list of objects with an integer id")
    names = sorted(p.name for p in folder.glob("seq_*") if p.is_dir())
    if not names:
        raise UserError(f"dataset has no seq_* folders: {folder}")
    return SceneDataset(folder=folder, scene=scene, sequence_names=names)
