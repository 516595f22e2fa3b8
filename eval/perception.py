"""Object observations from one RGB-D frame with instance masks, and a perception-noise model.

The simulator's instance masks stand in for the paper's RAM + Grounding DINO + SAM detector.
Each observation of a dataset's frame carries its instance's ground-truth labels (class, model,
material, from scene.json) for the ground-truth embedders (simgen_eval.oracles); nothing else reads them.
`PerceptionNoise` degrades them (erode / dilate, drop, merge neighbours) so a benchmark can show
robustness to imperfect detections without running a detector. The default is no noise.
"""

from __future__ import annotations

import functools
import os
import stat
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from simgen.errors import UserError
from simgen.export.reid_crops import CROP_MARGIN, Box, padded_box
from simgen.geometry import backproject_pixels
from simgen_eval.defaults import MIN_PIXELS

MAX_FRAME_BYTES = 64 * 2**20  # one frame file (a PNG) of a dataset; a 4K 16-bit PNG is ~16 MiB


@dataclass(frozen=True)
class CropLabels:
    """What the ground truth knows about an observed object besides its instance: a ReID set's
    crops.csv columns class, model, material, or a dataset's scene.json instance fields."""

    object_class: str
    model: str
    material: str


@dataclass(frozen=True, eq=False)
class ObjectObservation:
    """One detected object in one frame.

    points are world coordinates when the frame's pose was given (memory), camera coordinates
    (OpenCV frame) when it was not (queries). instance_id and labels are ground truth; only the
    ground-truth embedders (oracle, simgen_eval.oracles) and the diagnostics may look at them. labels is
    None where nothing records them."""

    instance_id: int
    frame: int
    sequence: str
    bbox: tuple[int, int, int, int]  # x0, y0, x1, y1 (exclusive) of the mask in the full image
    rgb: np.ndarray  # (h, w, 3) uint8 crop of the bbox padded by the crop margin (clipped)
    depth: np.ndarray  # (h, w) float32 metres, 0 = no reading: the same crop
    mask: np.ndarray  # (h, w) bool, the object's pixels in the same crop
    points: np.ndarray  # (N, 3) float64
    colors: np.ndarray  # (N, 3) float32 in [0, 1], the RGB of each point
    pixel_count: int  # mask pixels (with or without depth)
    focal_px: tuple[float, float] | None = None  # the camera's (fx, fy): metric size of the crop
    labels: CropLabels | None = None


@dataclass(frozen=True)
class PerceptionNoise:
    """Mask degradation; applied in this order: drop, erode/dilate, merge.

    drop_prob: each object is missed with this probability.
    erode_px / dilate_px: morphological erosion then dilation of each mask (square kernel of
        2 * px + 1); a dilated mask bleeds into whatever surrounds it (background structure
        or a neighbour, whose pixels it may then share), as a detector's masks do.
    merge_prob: each pair of objects whose masks lie within merge_px pixels of each other is
        merged into one detection with this probability (the larger object's id is kept).
    """

    drop_prob: float = 0.0
    erode_px: int = 0
    dilate_px: int = 0
    merge_prob: float = 0.0
    merge_px: int = 3

    def __post_init__(self):
        for name in ("drop_prob", "merge_prob"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise UserError(f"noise {name} must be in [0, 1], got {v}")
        for name in ("erode_px", "dilate_px", "merge_px"):
            v = getattr(self, name)
            if not (isinstance(v, int) and 0 <= v <= 50):
                raise UserError(f"noise {name} must be an integer in [0, 50], got {v}")

    @property
    def is_noiseless(self) -> bool:
        return (self.drop_prob == 0 and self.erode_px == 0 and self.dilate_px == 0
                and self.merge_prob == 0)

    @classmethod
    def parse(cls, spec: str | None) -> PerceptionNoise:
        """'drop=0.1,erode=2,dilate=0,merge=0.2,merge_px=3' (any subset); '' or 'none' = none."""
        if spec is None or spec.strip().lower() in ("", "none"):
            return cls()
        names = {"drop": "drop_prob", "erode": "erode_px", "dilate": "dilate_px",
                 "merge": "merge_prob", "merge_px": "merge_px"}
        kwargs: dict = {}
        for item in spec.split(","):
            key, sep, value = item.partition("=")
            key = key.strip()
            if not sep or key not in names:
                raise UserError(f"bad --noise item {item!r} (use key=value with keys "
                                f"{', '.join(names)})")
            field = names[key]
            try:
                kwargs[field] = int(value) if field.endswith("_px") else float(value)
            except ValueError:
                raise UserError(f"bad --noise value {item!r}: not a number") from None
        return cls(**kwargs)


NO_NOISE = PerceptionNoise()


def _instance_masks(instance: np.ndarray, min_pixels: int) -> dict[int, np.ndarray]:
    """Full-image boolean mask per instance id (> 0) with at least min_pixels pixels."""
    ids, counts = np.unique(instance, return_counts=True)
    return {int(i): instance == i for i, c in zip(ids, counts, strict=True)
            if i != 0 and c >= min_pixels}


Window = tuple[tuple[int, int], np.ndarray]  # (row, column) of its top-left pixel, the mask


def _instance_windows(instance: np.ndarray, min_pixels: int) -> dict[int, Window]:
    """Per instance id (> 0) with at least min_pixels pixels, its mask within its bounding box:
    one pass over the image for all boxes (`_instance_masks` compares the whole image once per
    instance)."""
    from scipy.ndimage import find_objects

    counts = np.bincount(instance.ravel())
    boxes = find_objects(instance)  # boxes[i - 1]: the slices of id i
    windows = {}
    for iid in np.flatnonzero(counts >= max(min_pixels, 1)):
        if iid == 0:
            continue
        rows, cols = boxes[iid - 1]
        windows[int(iid)] = ((rows.start, cols.start), instance[rows, cols] == iid)
    return windows


def _apply_noise(masks: dict[int, np.ndarray], noise: PerceptionNoise,
                 rng: np.random.Generator) -> dict[int, np.ndarray]:
    import cv2

    ids = sorted(masks)
    if noise.drop_prob > 0:
        keep = rng.random(len(ids)) >= noise.drop_prob
        ids = [i for i, k in zip(ids, keep, strict=True) if k]
    out = {i: masks[i] for i in ids}
    if noise.erode_px or noise.dilate_px:
        for i in ids:
            m = out[i].astype(np.uint8)
            if noise.erode_px:
                m = cv2.erode(m, np.ones((2 * noise.erode_px + 1,) * 2, np.uint8))
            if noise.dilate_px:
                m = cv2.dilate(m, np.ones((2 * noise.dilate_px + 1,) * 2, np.uint8))
            out[i] = m.astype(bool)
    if noise.merge_prob > 0 and len(ids) > 1:
        kernel = np.ones((2 * noise.merge_px + 1,) * 2, np.uint8)
        grown = {i: cv2.dilate(out[i].astype(np.uint8), kernel).astype(bool) for i in ids}
        parent = {i: i for i in ids}

        def find(i: int) -> int:
            while parent[i] != i:
                i = parent[i]
            return i

        for a_idx, a in enumerate(ids):
            for b in ids[a_idx + 1:]:
                if (grown[a] & out[b]).any() and rng.random() < noise.merge_prob:
                    ra, rb = find(a), find(b)
                    if ra != rb:
                        parent[max(ra, rb)] = min(ra, rb)
        groups: dict[int, list[int]] = {}
        for i in ids:
            groups.setdefault(find(i), []).append(i)
        merged = {}
        for members in groups.values():
            main = max(members, key=lambda i: (int(masks[i].sum()), -i))
            merged[main] = np.logical_or.reduce([out[i] for i in members])
        out = merged
    return out


def extract_objects(rgb: np.ndarray, depth: np.ndarray, instance: np.ndarray, k: np.ndarray,
                    pose: np.ndarray | None = None, *, frame: int = -1, sequence: str = "",
                    min_pixels: int = MIN_PIXELS, min_points: int = 50,
                    noise: PerceptionNoise = NO_NOISE, rng: np.random.Generator | None = None,
                    crop_margin: float = CROP_MARGIN,
                    labels: Mapping[int, CropLabels] | None = None) -> list[ObjectObservation]:
    """Observations of the visible instances of one frame, sorted by instance id.

    Crops are the mask's box padded by crop_margin x its size per side, like the ReID export's.
    labels: each instance id's ground-truth labels (scene_labels), given to its observation.

    pose: camera-to-world; None gives camera-frame points (queries). Instance 0 (structure,
    background) is ignored, as are masks under min_pixels pixels (before noise and after it)
    and objects with fewer than min_points depth readings. rng is required when noise is on."""
    if rgb.shape[:2] != depth.shape or depth.shape != instance.shape:
        raise UserError(f"frame {frame}: rgb {rgb.shape[:2]}, depth {depth.shape} and instance "
                        f"{instance.shape} sizes differ")
    if noise.is_noiseless:
        windows = _instance_windows(instance, min_pixels)
    else:
        if rng is None:
            raise UserError("a perception-noise model needs an rng (np.random.Generator)")
        noisy = _apply_noise(_instance_masks(instance, min_pixels), noise, rng)
        windows = {iid: ((0, 0), mask) for iid, mask in noisy.items()}
    cam_pose = np.eye(4) if pose is None else np.asarray(pose, dtype=np.float64)
    out = []
    for iid in sorted(windows):
        (top, left), mask = windows[iid]
        n_pix = int(mask.sum())
        if n_pix < min_pixels:
            continue
        here = (slice(top, top + mask.shape[0]), slice(left, left + mask.shape[1]))
        window_depth = depth[here]
        valid = mask & (window_depth > 0)
        if int(valid.sum()) < min_points:
            continue
        ys, xs = np.nonzero(mask)
        x0, x1 = left + int(xs.min()), left + int(xs.max()) + 1
        y0, y1 = top + int(ys.min()), top + int(ys.max()) + 1
        crop = padded_box(Box(x0, y0, x1, y1), crop_margin, depth.shape[1], depth.shape[0])
        rows, cols = slice(crop.y0, crop.y1), slice(crop.x0, crop.x1)
        v, u = np.nonzero(valid)  # row-major, as over the whole image
        points = backproject_pixels(v + top, u + left, window_depth[v, u], k, cam_pose)
        colors = rgb[here][valid].astype(np.float32) / 255.0  # the same order as the points
        out.append(ObjectObservation(
            instance_id=iid, frame=frame, sequence=sequence, bbox=(x0, y0, x1, y1),
            rgb=rgb[rows, cols].copy(), depth=depth[rows, cols].copy(),
            mask=_window_crop(mask, top, left, crop), points=points, colors=colors,
            pixel_count=n_pix, focal_px=(float(k[0, 0]), float(k[1, 1])),
            labels=None if labels is None else labels.get(iid)))
    return out


def _window_crop(mask: np.ndarray, top: int, left: int, crop: Box) -> np.ndarray:
    """The image-sized mask that `mask` (placed at row `top`, column `left`) stands for, cut to
    `crop`."""
    out = np.zeros((crop.y1 - crop.y0, crop.x1 - crop.x0), dtype=bool)
    r0, r1 = max(crop.y0, top), min(crop.y1, top + mask.shape[0])
    c0, c1 = max(crop.x0, left), min(crop.x1, left + mask.shape[1])
    if r0 < r1 and c0 < c1:
        out[r0 - crop.y0:r1 - crop.y0, c0 - crop.x0:c1 - crop.x0] = \
            mask[r0 - top:r1 - top, c0 - left:c1 - left]
    return out


def check_frame_file(path: Path, dataset: Path) -> None:
    """Refuse, in one line naming the file, a frame file that is not a regular file inside the
    `dataset` folder (after following links) of at most MAX_FRAME_BYTES: a FIFO would block the
    read forever, a device (/dev/zero) never ends. A missing file is left to the reader, whose
    message names it."""
    if not os.path.lexists(path):
        return
    target = Path(os.path.realpath(path))
    if not target.is_relative_to(os.path.realpath(dataset)):
        raise UserError(f"frame file {path} leads outside the dataset {dataset} (to {target})")
    try:
        info = os.stat(target)
    except FileNotFoundError:  # a dangling link: the reader says the file is missing
        return
    if not stat.S_ISREG(info.st_mode):
        raise UserError(f"frame file {path} is a {_file_kind(info.st_mode)}, not a regular file")
    if info.st_size > MAX_FRAME_BYTES:
        raise UserError(f"frame file {path} is {info.st_size} bytes, more than a frame may be "
                        f"({MAX_FRAME_BYTES})")


def _file_kind(mode: int) -> str:
    kinds = ((stat.S_ISDIR, "folder"), (stat.S_ISFIFO, "FIFO"), (stat.S_ISCHR, "character device"),
             (stat.S_ISBLK, "block device"), (stat.S_ISSOCK, "socket"))
    return next((name for test, name in kinds if test(mode)), "special file")


def read_frame_stream(seq, name: str, index: int) -> np.ndarray:
    """Frame `index` of stream `name` of a simgen.io.dataset.Sequence, once check_frame_file
    passed (the sequence's dataset is the folder that holds it)."""
    check_frame_file(seq.stream_path(name, index), seq.folder.parent)
    return seq.stream(name, index)


def labels_from_instances(instances: object) -> dict[int, CropLabels]:
    """Instance id -> CropLabels of scene.json's `instances`, the fields the ReID export reads
    (simgen.export.reid_sources.scene_identities: class, model, material or ''). An entry
    without an integer id or class and model strings gets no labels: the ground-truth embedders
    refuse its observations, the others never look."""
    out = {}
    for inst in instances if isinstance(instances, list) else ():
        iid = inst.get("id") if isinstance(inst, dict) else None
        if isinstance(iid, bool) or not isinstance(iid, int):
            continue
        if isinstance(inst.get("class"), str) and isinstance(inst.get("model"), str):
            out[iid] = CropLabels(inst["class"], inst["model"], str(inst.get("material", "")))
    return out


@functools.lru_cache(maxsize=8)
def _cached_scene_labels(path: str, mtime_ns: int, size: int) -> Mapping[int, CropLabels]:
    from types import MappingProxyType

    from simgen.io.dataset import read_json

    scene = read_json(Path(path))
    return MappingProxyType(labels_from_instances(
        scene.get("instances") if isinstance(scene, dict) else None))


def scene_labels(dataset: Path) -> Mapping[int, CropLabels]:
    """The ground-truth labels of a dataset's instances (labels_from_instances of its
    scene.json), read once per version of the file; empty without a scene.json."""
    path = Path(dataset) / "scene.json"
    if not path.is_file():
        return {}
    info = path.stat()
    return _cached_scene_labels(os.path.realpath(path), info.st_mtime_ns, info.st_size)


def sequence_frame_objects(seq, index: int, *, world: bool, min_pixels: int = MIN_PIXELS,
                           noise: PerceptionNoise = NO_NOISE,
                           rng: np.random.Generator | None = None) -> list[ObjectObservation]:
    """`extract_objects` for frame `index` of a simgen.io.dataset.Sequence (its files checked by
    check_frame_file), each observation labelled from the dataset's scene.json (scene_labels)."""
    if not 0 <= index < len(seq):
        raise UserError(f"frame {index} out of range for {seq.name} ({len(seq)} frames)")
    rgb, depth, instance = (read_frame_stream(seq, name, index)
                            for name in ("rgb", "depth", "instance"))
    return extract_objects(rgb, depth, instance, seq.camera.k,
                           seq.poses[index] if world else None, frame=index, sequence=seq.name,
                           min_pixels=min_pixels, noise=noise, rng=rng,
                           labels=scene_labels(seq.folder.parent))
