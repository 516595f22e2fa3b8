"""The ReID set layout (Market-1501 style; docs/formats.md, "ReID set"): names, parsing, reading.

    R/bounding_box_train/  R/query/  R/bounding_box_test/  R/triplets.csv  R/crops.csv  R/meta.json
    {pid:05d}_c{cam}s{scene:04d}_{frame:06d}_{k:02d}_rgb.png   (+ _depth.png, _mask.png)

`cam` is Market-1501's 1-based camera number: sequence seq_00 is c1, seq_01 c2, ... (no leading
zeros, so the stock Market-1501 regex `([-\\d]+)_c(\\d)` reads cameras c1 ... c9 right). The depth
crop is a 16-bit PNG with the dataset's depth scale (value / depth_scale = metres, 0 = no reading).

`simgen reid --format market` also writes R/market1501/Market-1501-v15.09.15/ with the colour
crops as .jpg named exactly like Market-1501's: {pid:04d}_c{cam}s{scene + 1}_{frame:06d}_{k:02d}.jpg.
"""

from __future__ import annotations

import json
import math
import os
import re
from dataclasses import dataclass
from pathlib import Path

from simgen.errors import UserError
from simgen.io.dataset_paths import JSON_FILE_LIMIT, read_regular_bytes

SPLITS = ("bounding_box_train", "query", "bounding_box_test")
MAX_CAMERA = 100  # seq_00 ... seq_99
CROP_NAME_RE = re.compile(r"^(\d{5})_c([1-9]\d{0,2})s(\d{4})_(\d{6})_(\d{2})_rgb\.png$")
# Names of format_version 1 (0-based, zero-padded cameras c00, c01, ...): refused, not misread.
OLD_CROP_NAME_RE = re.compile(r"^\d{5}_c\d{2}s\d{4}_\d{6}_\d{2}_rgb\.png$")

# Market-1501's own layout, as torchreid's and fast-reid's Market1501 loaders read it.
MARKET_DIR = Path("market1501") / "Market-1501-v15.09.15"
MARKET_MAX_PID = 1501  # the loaders assert 0 <= pid <= 1501
MARKET_MAX_CAMERA = 6  # ... and 1 <= camid <= 6


@dataclass(frozen=True, order=True)
class CropKey:
    pid: int  # identity: one object instance, global across scenes
    seq: int  # the sequence number (seq_XX) the crop comes from; its Market camera is seq + 1
    scene: int
    frame: int
    k: int  # crop index within the frame (disambiguates repeated names)

    @property
    def cam(self) -> int:
        """Market-1501 camera number, 1-based."""
        return self.seq + 1

    def stem(self) -> str:
        return f"{self.pid:05d}_c{self.cam}s{self.scene:04d}_{self.frame:06d}_{self.k:02d}"

    def rgb_name(self) -> str:
        return self.stem() + "_rgb.png"

    def depth_name(self) -> str:
        return self.stem() + "_depth.png"

    def market_name(self) -> str:
        """The exact Market-1501 file name of the colour crop (pid <= 1501, camera <= 6)."""
        return f"{self.pid:04d}_c{self.cam}s{self.scene + 1}_{self.frame:06d}_{self.k:02d}.jpg"


def parse_crop_name(name: str) -> CropKey | None:
    m = CROP_NAME_RE.match(name)
    if m is None:
        return None
    pid, cam, scene, frame, k = (int(g) for g in m.groups())
    if cam > MAX_CAMERA:
        return None
    return CropKey(pid, cam - 1, scene, frame, k)


@dataclass(frozen=True)
class CropRecord:
    key: CropKey
    rgb_path: Path
    depth_path: Path


def list_split(root: Path, split: str) -> list[CropRecord]:
    """All crops of one split, sorted by key; every colour crop must have its depth crop."""
    if split not in SPLITS:
        raise UserError(f"unknown ReID split {split!r} (one of {', '.join(SPLITS)})")
    folder = Path(root) / split
    if not folder.is_dir():
        raise UserError(f"not a ReID set (no {split}/ folder): {root}")
    records = []
    for path in sorted(folder.glob("*_rgb.png")):
        key = parse_crop_name(path.name)
        if key is None:
            if OLD_CROP_NAME_RE.match(path.name):
                raise UserError(f"ReID set written by an older simgen (0-based camera numbers "
                                f"in its names): export it again with simgen reid: {root}")
            raise UserError(f"malformed crop name in ReID set: {path}")
        depth_path = path.with_name(key.depth_name())
        if not os.path.lexists(depth_path):  # anything else there: read_crop_image says what
            raise UserError(f"colour crop without its depth crop: {path}")
        records.append(CropRecord(key, path, depth_path))
    return sorted(records, key=lambda r: r.key)


def read_crop_image(path: Path, flags: int):
    """A crop PNG of a ReID set decoded with the cv2 imread `flags`, and its bytes. It is read
    only as a regular file of at most CROP_FILE_LIMIT bytes (simgen.io.dataset_paths; a link is
    followed: a set may be a view of another's crops) and decoded only when it is a complete
    PNG; a one-line UserError naming it otherwise."""
    import cv2
    import numpy as np

    from simgen.io.png import PNG_HEAD_BYTES, parse_png_header

    data = read_regular_bytes(path, CROP_FILE_LIMIT, "ReID crop")
    parse_png_header(data[:PNG_HEAD_BYTES], data[-PNG_HEAD_BYTES:], path, "ReID crop")
    image = cv2.imdecode(np.frombuffer(data, np.uint8), flags)
    if image is None:
        raise UserError(f"cannot decode ReID crop: {path}")
    return image, data


def read_crop_pair(rgb_path: Path, depth_path: Path):
    """A crop's colour (BGR, uint8) and depth (uint16, as stored) images, each read by
    read_crop_image; a UserError unless the depth is 16-bit single-channel of the colour's size."""
    import cv2
    import numpy as np

    bgr = read_crop_image(rgb_path, cv2.IMREAD_COLOR)[0]
    depth = read_crop_image(depth_path, cv2.IMREAD_UNCHANGED)[0]
    if depth.ndim != 2 or depth.dtype != np.uint16:
        raise UserError(f"depth crop is not a 16-bit single-channel PNG: {depth_path}")
    if depth.shape != bgr.shape[:2]:
        raise UserError(f"depth crop is {depth.shape[1]}x{depth.shape[0]}, its colour crop "
                        f"{bgr.shape[1]}x{bgr.shape[0]}: {depth_path}")
    return bgr, depth


CROP_FILE_LIMIT = JSON_FILE_LIMIT  # a crop PNG holds at most a frame's pixels: far less
REID_FORMAT = "simgen-reid"  # meta.json's "format" in every set simgen writes


def is_reid_set(folder: Path) -> bool:
    """True for a folder holding a ReID set simgen wrote: its meta.json (a regular file) parses
    as a JSON object whose "format" is simgen's and whose format_version is a positive integer.
    A meta.json of another program (any other content) does not make a folder simgen's."""
    path = Path(folder) / "meta.json"
    if path.is_symlink() or not path.is_file():
        return False
    try:
        meta = json.loads(read_regular_bytes(path, JSON_FILE_LIMIT, "meta.json").decode("utf-8"))
    except (UserError, UnicodeDecodeError, ValueError):
        return False
    if not isinstance(meta, dict) or meta.get("format") != REID_FORMAT:
        return False
    version = meta.get("format_version")
    return isinstance(version, int) and not isinstance(version, bool) and version >= 1


def _reject_constant(name: str) -> float:
    raise ValueError(f"non-finite number {name}")


def _finite_float(text: str) -> float:
    value = float(text)
    if not math.isfinite(value):
        raise ValueError(f"non-finite number {text}")
    return value


def read_meta(root: Path) -> dict:
    """meta.json of a ReID set, checked: an object, finite numbers, a positive depth_scale."""
    path = Path(root) / "meta.json"
    if not os.path.lexists(path):  # anything else in its place: the reader says what it is
        raise UserError(f"not a ReID set (no meta.json): {root}")
    raw = read_regular_bytes(path, JSON_FILE_LIMIT, "meta.json")
    try:
        meta = json.loads(raw.decode("utf-8"), parse_constant=_reject_constant,
                          parse_float=_finite_float)
    except UnicodeDecodeError:
        raise UserError(f"corrupt meta.json in ReID set (not UTF-8): {root}") from None
    except json.JSONDecodeError:
        raise UserError(f"corrupt meta.json in ReID set: {root}") from None
    except ValueError as exc:
        raise UserError(f"corrupt meta.json in ReID set ({exc}): {root}") from None
    if not isinstance(meta, dict):
        raise UserError(f"corrupt meta.json in ReID set (expected an object, got "
                        f"{type(meta).__name__}): {root}")
    if "depth_scale" in meta:
        scale = meta["depth_scale"]
        if (isinstance(scale, bool) or not isinstance(scale, int | float)
                or not math.isfinite(scale) or not 0 < scale <= 1e6):
            raise UserError(f"meta.json: depth_scale must be a number in (0, 1e6] (depth units "
                            f"per metre), got {scale!r}: {root}")
    if "sources" in meta and not isinstance(meta["sources"], list):
        raise UserError(f"meta.json: sources must be a list: {root}")
    for n, source in enumerate(meta.get("sources", [])):
        if not isinstance(source, dict) or not isinstance(source.get("cameras", {}), dict):
            raise UserError(f"meta.json: sources[{n}] must be an object with a 'cameras' "
                            f"object: {root}")
    return meta
