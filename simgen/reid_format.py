"""The ReID set layout (Market-1501 style, DESIGN.md section 4): names, parsing and reading.

    R/bounding_box_train/  R/query/  R/bounding_box_test/  R/triplets.csv  R/meta.json
    {pid:05d}_c{seq:02d}s{scene:04d}_{frame:06d}_{k:02d}_rgb.png   (+ matching _depth.png)

The depth crop is 16-bit PNG with the dataset's depth scale (value / 5000 = metres).
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from pathlib import Path

from simgen.errors import UserError

SPLITS = ("bounding_box_train", "query", "bounding_box_test")
CROP_NAME_RE = re.compile(r"^(\d{5})_c(\d{2})s(\d{4})_(\d{6})_(\d{2})_rgb\.png$")


@dataclass(frozen=True, order=True)
class CropKey:
    pid: int  # identity: one object instance, global across scenes
    seq: int  # "camera" in Market-1501 terms: the sequence the crop comes from
    scene: int
    frame: int
    k: int  # crop index within the frame (disambiguates repeated names)

    def stem(self) -> str:
        return f"{self.pid:05d}_c{self.seq:02d}s{self.scene:04d}_{self.frame:06d}_{self.k:02d}"

    def rgb_name(self) -> str:
        return self.stem() + "_rgb.png"

    def depth_name(self) -> str:
        return self.stem() + "_depth.png"


def parse_crop_name(name: str) -> CropKey | None:
    m = CROP_NAME_RE.match(name)
    if m is None:
        return None
    return CropKey(*(int(g) for g in m.groups()))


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
            raise UserError(f"malformed crop name in ReID set: {path}")
        depth_path = path.with_name(key.depth_name())
        if not depth_path.is_file():
            raise UserError(f"colour crop without its depth crop: {path}")
        records.append(CropRecord(key, path, depth_path))
    return records


def read_meta(root: Path) -> dict:
    path = Path(root) / "meta.json"
    if not path.is_file():
        raise UserError(f"not a ReID set (no meta.json): {root}")
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError:
        raise UserError(f"corrupt meta.json in ReID set: {root}") from None
