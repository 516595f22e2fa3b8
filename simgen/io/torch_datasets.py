"""Map-style datasets for PyTorch over simgen's outputs: the frames of a built scene or a corpus,
and the crops of a ReID set (docs/api.md, "Datasets for PyTorch").

    from torch.utils.data import DataLoader
    from simgen.io.torch_datasets import FrameDataset
    loader = DataLoader(FrameDataset("corpus/"), batch_size=8, num_workers=2)

Both have `len()` and `dataset[i]`, and item i is always the same dict of numpy arrays and plain
values (a DataLoader's default collate turns them into tensors): nothing is random, no global
random state is read. They need no torch themselves, so simgen imports without it; `loader()`
imports torch when called.

FrameDataset item (H, W the frame size):

    rgb         (H, W, 3) uint8, or (3, H, W) float32 in [0, 1] with rgb="float"
    depth       (H, W) float32 metres, 0 = no reading
    instance    (H, W) int32 instance ids (scene.json's), 0 = structure or background
    pose        (4, 4) float32 camera-to-world (OpenCV camera axes, world z-up)
    K           (3, 3) float32 intrinsics
    timestamp   float seconds on the sensor clock
    scene, sequence, frame    the scene folder's name, seq_XX, the frame's index in it
    index       the item's position in the dataset
    + every optional stream all its sequences have (depth_gt, normals, ...), by its name, as
      simgen.io.dataset.Sequence.stream reads it

ReIDDataset item (h, w a crop's size: crops differ in size unless `size` is given):

    rgb         (h, w, 3) uint8, or (3, h, w) float32 in [0, 1] with rgb="float"
    depth       (h, w) float32 metres, 0 = no reading
    mask        (h, w) bool, True on the object (only when the set has masks)
    pid, camera, sequence, scene, frame, k   the crop's name fields (simgen.export.reid_format;
                camera is Market-1501's 1-based camera, sequence = camera - 1)
    index       the item's position in the dataset
"""

from __future__ import annotations

from bisect import bisect_right
from collections.abc import Callable, Iterable
from pathlib import Path

import numpy as np

from simgen.errors import UserError
from simgen.io.dataset import DEPTH_SCALE, Sequence, open_scene
from simgen.render.streams import check_streams, optional_streams

RGB_FORMATS = ("uint8", "float")
# `simgen reid` splits by the names users know them by.
REID_SPLITS = {"train": "bounding_box_train", "query": "query", "gallery": "bounding_box_test"}
# Streams every sequence has: their values are the item's fixed keys.
BASE_STREAMS = ("rgb", "depth", "instance")


def _check_rgb_format(rgb: str) -> str:
    if rgb not in RGB_FORMATS:
        raise UserError(f"rgb: {rgb!r} is not one of {', '.join(RGB_FORMATS)}")
    return rgb


def convert_rgb(image: np.ndarray, rgb: str) -> np.ndarray:
    """(H, W, 3) uint8 as asked: as it is ("uint8") or (3, H, W) float32 in [0, 1] ("float")."""
    if rgb == "uint8":
        return image
    return np.ascontiguousarray(image.transpose(2, 0, 1), dtype=np.float32) / np.float32(255)


def scene_folders_of(root: Path) -> tuple[str, list[Path]]:
    """("scene", [root]) for a built scene, ("corpus", its scene folders) for a corpus."""
    from simgen.pipeline.corpus import is_corpus, scene_folders

    root = Path(root)
    if (root / "scene.json").is_file():
        return "scene", [root]
    if not is_corpus(root):
        raise UserError(f"not a simgen scene (no scene.json) nor a corpus (no manifest.jsonl): "
                        f"{root}")
    scenes = scene_folders(root)
    if not scenes:
        raise UserError(f"corpus {root} has no finished scene yet")
    return "corpus", scenes


def _count(n: int, noun: str) -> str:
    return f"{n} {noun}" if n == 1 else f"{n} {noun}s"


def _checked_index(index, n: int, what: str) -> int:
    """`index` as a position in 0..n-1 (a negative one counts from the end); IndexError outside."""
    if isinstance(index, bool) or not isinstance(index, int | np.integer) or not -n <= index < n:
        valid = f"outside 0..{n - 1}" if n else "out of range: the dataset is empty"
        raise IndexError(f"{what} index {index!r} is {valid}")
    return int(index) % n


class _MapDataset:
    """What both datasets share: a DataLoader over them."""

    def loader(self, **options):
        """A torch.utils.data.DataLoader over this dataset (DataLoader's keyword options)."""
        from torch.utils.data import DataLoader

        return DataLoader(self, **options)


# Streams whose per-frame array changes shape from frame to frame (amodal: one mask per instance
# in view, stacked), which a default DataLoader cannot collate: left out unless asked for.
RAGGED_STREAMS = ("amodal",)


def _common_streams(sequences: list[Sequence], asked: Iterable[str] | None) -> tuple[str, ...]:
    """The optional streams of the items: `asked` (each must be in every sequence), or, when
    None, every one that all the sequences have (so that items of one dataset collate), but the
    RAGGED_STREAMS."""
    if asked is None:
        return tuple(n for n in dict.fromkeys(("depth_gt", *optional_streams()))
                     if n not in RAGGED_STREAMS and all(s.has_stream(n) for s in sequences))
    names = check_streams(asked, "streams")
    for name in names:
        lacking = [str(s.folder) for s in sequences if not s.has_stream(name)]
        if name in BASE_STREAMS or lacking:
            where = "is always in the item" if name in BASE_STREAMS else f"missing in {lacking[0]}"
            raise UserError(f"streams: {name!r} {where}")
    return names


class FrameDataset(_MapDataset):
    """The frames of a built scene folder or of every scene of a corpus, in order (scenes by
    name, their sequences by name, frames by index); the item is described in the module
    docstring.

    rgb: "uint8" (H, W, 3) or "float" (3, H, W) in [0, 1]; sequences: the names to keep (e.g.
    ("seq_00",), default all); streams: the optional streams to add (default: those every kept
    sequence has); transform: a function of the item dict, applied last.
    """

    def __init__(self, root: str | Path, *, rgb: str = "uint8", sequences: Iterable[str] | None = None,
                 streams: Iterable[str] | None = None, transform: Callable[[dict], dict] | None = None):
        self.root = Path(root)
        self.rgb = _check_rgb_format(rgb)
        self.transform = transform
        self.kind, folders = scene_folders_of(self.root)
        wanted = None if sequences is None else list(sequences)
        self.sequences: list[tuple[str, Sequence]] = []
        for folder in folders:
            dataset = open_scene(folder)
            names = dataset.sequence_names if wanted is None else wanted
            self.sequences += [(folder.name, dataset.sequence(n)) for n in names]
        self.scene_count = len(folders)
        self.streams = _common_streams([s for _, s in self.sequences], streams)
        self._starts = np.cumsum([0] + [len(s) for _, s in self.sequences]).tolist()

    def __len__(self) -> int:
        return self._starts[-1]

    def __repr__(self) -> str:
        scenes = "" if self.kind == "scene" else f"{_count(self.scene_count, 'scene')}, "
        return (f"FrameDataset({self.kind} {self.root.name!r}, {scenes}"
                f"{_count(len(self.sequences), 'sequence')}, {_count(len(self), 'frame')})")

    def locate(self, index: int) -> tuple[str, Sequence, int]:
        """(scene folder name, sequence, frame index) of item `index` (negative: from the end)."""
        index = _checked_index(index, len(self), "FrameDataset")
        k = bisect_right(self._starts, index) - 1
        scene, seq = self.sequences[k]
        return scene, seq, index - self._starts[k]

    def __getitem__(self, index: int) -> dict:
        index = _checked_index(index, len(self), "FrameDataset")
        scene, seq, i = self.locate(index)
        item = {
            "rgb": convert_rgb(seq.rgb(i), self.rgb),
            "depth": seq.depth(i),
            "instance": seq.instance(i).astype(np.int32),
            "pose": seq.poses[i].astype(np.float32),
            "K": seq.camera.k.astype(np.float32),
            "timestamp": float(seq.timestamps[i]),
            "scene": scene,
            "sequence": seq.name,
            "frame": i,
            "index": index,
        }
        for name in self.streams:
            item[name] = seq.stream(name, i)
        return item if self.transform is None else self.transform(item)


def _reid_split(split: str) -> str:
    if split not in REID_SPLITS:
        raise UserError(f"split: {split!r} is not one of {', '.join(REID_SPLITS)}")
    return REID_SPLITS[split]


def mask_path(record) -> Path:
    """The mask crop beside a simgen.export.reid_format.CropRecord's colour crop."""
    return record.rgb_path.with_name(record.key.stem() + "_mask.png")


def _check_size(size) -> tuple[int, int] | None:
    if size is None:
        return None
    if (not isinstance(size, list | tuple) or len(size) != 2
            or not all(isinstance(v, int) and not isinstance(v, bool) and 1 <= v <= 4096 for v in size)):
        raise UserError(f"size: expected (width, height), two integers in 1..4096, got {size!r}")
    return int(size[0]), int(size[1])


class ReIDDataset(_MapDataset):
    """The crops of one split ("train", "query" or "gallery") of a ReID set (`simgen reid`
    output), sorted by their name fields; the item is described in the module docstring.

    rgb: "uint8" (h, w, 3) or "float" (3, h, w) in [0, 1]; size: (width, height) to resize every
    crop to, so that crops collate (colour by area; depth and mask by nearest neighbour, which
    mixes no reading with a hole); transform: a function of the item dict, applied last.
    """

    def __init__(self, root: str | Path, split: str = "train", *, rgb: str = "uint8",
                 size: tuple[int, int] | None = None,
                 transform: Callable[[dict], dict] | None = None):
        from simgen.export.reid_format import list_split, read_meta

        self.root = Path(root)
        self.split = split
        self.rgb = _check_rgb_format(rgb)
        self.size = _check_size(size)
        self.transform = transform
        self.depth_scale = float(read_meta(self.root).get("depth_scale", DEPTH_SCALE))
        self.records = list_split(self.root, _reid_split(split))
        self.masks = bool(self.records) and mask_path(self.records[0]).is_file()

    def __len__(self) -> int:
        return len(self.records)

    def __repr__(self) -> str:
        pids = len({r.key.pid for r in self.records})
        return (f"ReIDDataset({self.root.name!r} {self.split}, {_count(len(self), 'crop')}, "
                f"{pids} {'identity' if pids == 1 else 'identities'})")

    def _resized(self, image: np.ndarray) -> np.ndarray:
        import cv2

        return image if self.size is None else cv2.resize(image, self.size,
                                                          interpolation=cv2.INTER_NEAREST)

    def __getitem__(self, index: int) -> dict:
        import cv2

        from simgen.export.reid_format import read_crop_image, read_crop_pair

        index = _checked_index(index, len(self), "ReIDDataset")
        record = self.records[index]
        bgr, depth = read_crop_pair(record.rgb_path, record.depth_path)
        rgb = bgr[..., ::-1]
        if self.size is not None:
            rgb = cv2.resize(rgb, self.size, interpolation=cv2.INTER_AREA)
        key = record.key
        item = {"rgb": convert_rgb(np.ascontiguousarray(rgb), self.rgb),
                "depth": self._resized(depth).astype(np.float32) / np.float32(self.depth_scale),
                "pid": key.pid, "camera": key.cam, "sequence": key.seq, "scene": key.scene,
                "frame": key.frame, "k": key.k, "index": index}
        if self.masks:
            mask = read_crop_image(mask_path(record), cv2.IMREAD_UNCHANGED)[0]
            item["mask"] = self._resized(mask) > 127
        return item if self.transform is None else self.transform(item)
