"""Readers and writers of a built scene folder (DESIGN.md section 4): a leaf everyone may use.

    scene.json, scene.glb, preview.png
    seq_XX/ rgb/ depth/ instance/ rgb.txt depth.txt groundtruth.txt camera.json frames.jsonl

Depth is 16-bit PNG, value / depth_scale = metres, 0 = no reading (TUM convention). Instance masks
are 16-bit PNG, 0 = structure or background. Poses are camera-to-world, quaternions scalar-last.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from simgen.errors import UserError
from simgen.geometry import make_pose, matrix_from_quat, quat_from_matrix

DEPTH_SCALE = 5000.0
FRAME_RATE_HZ = 30.0
_PNG_FAST = None  # cv2 flags, filled on first write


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
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> CameraModel:
        return cls(**{k: d[k] for k in ("fx", "fy", "cx", "cy", "width", "height", "depth_scale")})


def frame_name(index: int) -> str:
    return f"{index:06d}.png"


def encode_depth(depth_m: np.ndarray, scale: float = DEPTH_SCALE) -> np.ndarray:
    """Metres -> uint16 TUM depth; readings beyond the 16-bit range become 0 (no reading)."""
    raw = np.round(np.nan_to_num(depth_m, nan=0.0) * scale)
    raw[(raw < 0) | (raw > 65535)] = 0
    return raw.astype(np.uint16)


def _imwrite(path: Path, image: np.ndarray) -> None:
    import cv2

    ok = cv2.imwrite(str(path), image, [cv2.IMWRITE_PNG_COMPRESSION, 1])
    if not ok:
        raise OSError(f"could not write {path}")


def _imread(path: Path, flags: int) -> np.ndarray:
    import cv2

    image = cv2.imread(str(path), flags)
    if image is None:
        raise UserError(f"missing or corrupt image: {path}")
    return image


def pose_to_tum(timestamp: float, pose: np.ndarray) -> str:
    t = pose[:3, 3]
    q = quat_from_matrix(pose[:3, :3])
    return f"{timestamp:.6f} " + " ".join(f"{v:.9f}" for v in (*t, *q))


def tum_to_pose(fields: list[str]) -> tuple[float, np.ndarray]:
    values = [float(v) for v in fields]
    return values[0], make_pose(matrix_from_quat(np.array(values[4:8])), np.array(values[1:4]))


def read_tum_list(path: Path) -> list[list[str]]:
    """Non-comment lines of a TUM text file, split on whitespace."""
    if not path.is_file():
        raise UserError(f"missing file: {path}")
    rows = []
    for line in path.read_text().splitlines():
        line = line.strip()
        if line and not line.startswith("#"):
            rows.append(line.split())
    return rows


class SequenceWriter:
    """Writes one sequence frame by frame; the TUM index files are written by `finish`.

    frames.jsonl is appended after each frame's images are on disk, so after an interruption it
    lists exactly the frames that are complete; `completed_frames` reads it back for --resume.
    """

    def __init__(self, folder: Path, camera: CameraModel):
        self.folder = Path(folder)
        self.camera = camera
        for sub in ("rgb", "depth", "instance"):
            (self.folder / sub).mkdir(parents=True, exist_ok=True)
        (self.folder / "camera.json").write_text(json.dumps(camera.to_dict(), indent=2) + "\n")

    def completed_frames(self) -> list[dict]:
        path = self.folder / "frames.jsonl"
        if not path.exists():
            return []
        records = []
        for line in path.read_text().splitlines():
            try:
                records.append(json.loads(line))
            except json.JSONDecodeError:
                break  # a torn last line from an interruption
        # Keep only the prefix whose images all exist, and rewrite the file to match.
        kept = []
        for rec in records:
            name = frame_name(rec["index"])
            if not all((self.folder / sub / name).is_file() for sub in ("rgb", "depth", "instance")):
                break
            kept.append(rec)
        path.write_text("".join(json.dumps(r) + "\n" for r in kept))
        return kept

    def write_frame(self, index: int, timestamp: float, rgb: np.ndarray, depth_m: np.ndarray,
                    instance: np.ndarray, pose: np.ndarray, info: dict) -> None:
        name = frame_name(index)
        _imwrite(self.folder / "rgb" / name, np.ascontiguousarray(rgb[..., ::-1]))
        _imwrite(self.folder / "depth" / name, encode_depth(depth_m, self.camera.depth_scale))
        _imwrite(self.folder / "instance" / name, instance.astype(np.uint16))
        record = {"index": index, "timestamp": round(timestamp, 6),
                  "pose": np.round(pose, 9).tolist(), **info}
        with open(self.folder / "frames.jsonl", "a") as f:
            f.write(json.dumps(record) + "\n")

    def finish(self) -> None:
        records = self.completed_frames()
        header = f"# simgen sequence {self.folder.name}\n# timestamp filename\n"
        rgb = "".join(f"{r['timestamp']:.6f} rgb/{frame_name(r['index'])}\n" for r in records)
        depth = "".join(f"{r['timestamp']:.6f} depth/{frame_name(r['index'])}\n" for r in records)
        gt = "".join(pose_to_tum(r["timestamp"], np.array(r["pose"])) + "\n" for r in records)
        (self.folder / "rgb.txt").write_text(header + rgb)
        (self.folder / "depth.txt").write_text(header + depth)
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

    @property
    def name(self) -> str:
        return self.folder.name

    def __len__(self) -> int:
        return len(self.timestamps)

    def rgb(self, i: int) -> np.ndarray:
        """(H, W, 3) uint8 RGB."""
        import cv2

        return np.ascontiguousarray(_imread(self.folder / self.rgb_files[i], cv2.IMREAD_COLOR)[..., ::-1])

    def depth(self, i: int) -> np.ndarray:
        """(H, W) float32 metres, 0 = no reading."""
        import cv2

        raw = _imread(self.folder / self.depth_files[i], cv2.IMREAD_UNCHANGED)
        if raw.dtype != np.uint16:
            raise UserError(f"depth image is not 16-bit: {self.folder / self.depth_files[i]}")
        return raw.astype(np.float32) / self.camera.depth_scale

    def instance(self, i: int) -> np.ndarray:
        """(H, W) uint16 instance ids, 0 = structure or background."""
        import cv2

        path = self.folder / "instance" / Path(self.rgb_files[i]).name
        if not path.is_file():
            raise UserError(f"missing instance mask: {path} (not a simgen dataset with masks?)")
        raw = _imread(path, cv2.IMREAD_UNCHANGED)
        if raw.dtype != np.uint16:
            raise UserError(f"instance mask is not 16-bit: {path}")
        return raw


def open_sequence(folder: Path) -> Sequence:
    folder = Path(folder)
    if not folder.is_dir():
        raise UserError(f"sequence folder does not exist: {folder}")
    cam_path = folder / "camera.json"
    if not cam_path.is_file():
        raise UserError(f"missing camera.json in {folder}")
    try:
        camera = CameraModel.from_dict(json.loads(cam_path.read_text()))
    except (json.JSONDecodeError, KeyError, TypeError) as exc:
        raise UserError(f"corrupt camera.json in {folder}: {exc}") from None
    rgb_rows = read_tum_list(folder / "rgb.txt")
    depth_rows = read_tum_list(folder / "depth.txt")
    gt_rows = read_tum_list(folder / "groundtruth.txt")
    if not (len(rgb_rows) == len(depth_rows) == len(gt_rows)):
        raise UserError(f"rgb.txt, depth.txt and groundtruth.txt disagree in length in {folder}")
    if not gt_rows:
        raise UserError(f"sequence has no frames: {folder}")
    try:
        parsed = [tum_to_pose(r) for r in gt_rows]
    except (ValueError, IndexError):
        raise UserError(f"malformed groundtruth.txt in {folder}") from None
    frames = []
    if (folder / "frames.jsonl").is_file():
        frames = [json.loads(line) for line in (folder / "frames.jsonl").read_text().splitlines()]
    return Sequence(
        folder=folder,
        camera=camera,
        timestamps=np.array([t for t, _ in parsed]),
        poses=np.stack([p for _, p in parsed]),
        rgb_files=[r[1] for r in rgb_rows],
        depth_files=[r[1] for r in depth_rows],
        frames=frames,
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
    if not folder.is_dir():
        raise UserError(f"dataset folder does not exist: {folder}")
    scene_path = folder / "scene.json"
    if not scene_path.is_file():
        raise UserError(f"not a simgen dataset (no scene.json): {folder}")
    try:
        scene = json.loads(scene_path.read_text())
        scene["instances"]  # noqa: B018  (presence check)
    except (json.JSONDecodeError, KeyError, TypeError):
        raise UserError(f"corrupt scene.json in {folder}") from None
    names = sorted(p.name for p in folder.glob("seq_*") if p.is_dir())
    if not names:
        raise UserError(f"dataset has no seq_* folders: {folder}")
    return SceneDataset(folder=folder, scene=scene, sequence_names=names)
