"""Training and evaluation data: crop cache, PK sampler, augmentations, modality dropout.

Crops are decoded once with cv2, resized to the config's input size and kept in memory
(colour uint8 RGB, depth uint16 in the set's units), so an epoch costs no decoding.

Every random draw comes from a numpy Generator derived from (seed, epoch) for the sampler and
(seed, epoch, step, sample) for augmentation and modality dropout. Training state therefore holds
no mutable RNG: a resumed run, or a run on any number of DDP ranks, draws the same numbers.

Input normalisation: colour with the backbone's mean / std (DataConfig.rgb_mean / rgb_std, set
from the backbone weights' family, see simgen_dator.backbone; ImageNet's for a backbone trained from
scratch), optionally after a per-crop exposure / grey-world scaling (DataConfig.rgb_norm);
depth per crop as (metres - median of valid pixels) / depth_scale_m, clipped, 0 where there is no
reading, and with DataConfig.depth_encoding "xyz" also the pixel's lateral offsets X, Y from the
crop's centre ray in the same units (see encode_depth). Modality dropout only draws the
per-sample keep flags here; the model zeroes the dropped modality's encoder features
(simgen_dator.model).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from simgen.errors import UserError
from simgen.export.reid_crops import sequence_number
from simgen.export.reid_format import CropRecord, list_split, read_crop_pair, read_meta
from simgen_dator.config import DataConfig, TrainConfig

DEFAULT_DEPTH_UNITS_PER_M = 5000.0


# ---------------------------------------------------------------- decoding and the crop cache


@dataclass(frozen=True)
class CropSet:
    """One split, decoded and resized: rgb (N, H, W, 3) uint8 RGB, depth (N, H, W) uint16."""

    rgb: np.ndarray
    depth: np.ndarray
    pids: np.ndarray  # (N,) int64 identity
    seqs: np.ndarray  # (N,) int64 sequence ("camera" in the Market-1501 protocol)
    depth_units_per_m: float
    # (N, 2) float32 x, y: lateral metres per input pixel per metre of depth (the crop's original
    # width / (input width * fx), likewise y); None when the set records no camera intrinsics.
    ray_steps: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.pids)

    def depth_metres(self, indices: np.ndarray) -> np.ndarray:
        return self.depth[indices].astype(np.float32) / self.depth_units_per_m


def resize_rgb(rgb: np.ndarray, height: int, width: int) -> np.ndarray:
    shrink = rgb.shape[0] > height or rgb.shape[1] > width
    interp = cv2.INTER_AREA if shrink else cv2.INTER_LINEAR
    return cv2.resize(rgb, (width, height), interpolation=interp)


def resize_depth(depth: np.ndarray, height: int, width: int) -> np.ndarray:
    # Nearest neighbour: interpolating would blend "no reading" zeros and object/background depth.
    return cv2.resize(depth, (width, height), interpolation=cv2.INTER_NEAREST)


def ray_step(crop_width: int, crop_height: int, focal_px: tuple[float, float], data: DataConfig
             ) -> tuple[float, float]:
    """Lateral metres per input pixel per metre of depth once a crop is resized to the input."""
    fx, fy = focal_px
    return crop_width / (data.width * fx), crop_height / (data.height * fy)


def read_crop(record: CropRecord, height: int, width: int
              ) -> tuple[np.ndarray, np.ndarray, tuple[int, int]]:
    """Resized colour (RGB) and depth crops, and the crop's own (width, height); each file read
    as simgen.export.reid_format.read_crop_pair checks it."""
    bgr, depth = read_crop_pair(record.rgb_path, record.depth_path)
    rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
    size = (rgb.shape[1], rgb.shape[0])
    return resize_rgb(rgb, height, width), resize_depth(depth, height, width), size


def depth_units_per_metre(meta: dict) -> float:
    """Depth PNG units per metre of a ReID set (its meta.json's depth_scale)."""
    return float(meta.get("depth_scale", DEFAULT_DEPTH_UNITS_PER_M))


def focal_lengths(meta: dict) -> dict[tuple[int, int], tuple[float, float]]:
    """(scene, sequence number) -> (fx, fy) from meta.json's sources (empty if not recorded)."""
    out = {}
    for source in meta.get("sources", []):
        for name, camera in (source.get("cameras") or {}).items():
            seq = sequence_number(str(name))
            try:
                out[(int(source["scene"]), seq)] = (float(camera["fx"]), float(camera["fy"]))
            except (KeyError, TypeError, ValueError):
                raise UserError(f"malformed camera entry {name!r} in meta.json") from None
    return out


def crop_ray_steps(records: list[CropRecord], sizes: np.ndarray, meta: dict, data: DataConfig,
                   root: Path) -> np.ndarray | None:
    """(N, 2) ray steps of a split's crops; None if meta.json has no intrinsics and the depth
    encoding does not need them."""
    focal = focal_lengths(meta)
    if not focal:
        if data.depth_encoding == "xyz":
            raise UserError(f"ReID set has no camera intrinsics in meta.json (depth encoding "
                            f"'xyz' needs them; export it again with this simgen): {root}")
        return None
    steps = np.zeros((len(records), 2), np.float32)
    for i, record in enumerate(records):
        key = (record.key.scene, record.key.seq)
        if key not in focal:
            raise UserError(f"meta.json has no camera for scene {key[0]} sequence {key[1]}: "
                            f"{record.rgb_path}")
        steps[i] = ray_step(int(sizes[i, 0]), int(sizes[i, 1]), focal[key], data)
    return steps


def load_split(
    root: Path, split: str, data: DataConfig, *, progress: bool = False, required: bool = True
) -> CropSet:
    records = list_split(root, split)
    if required and not records:
        raise UserError(f"ReID set has no crops in {split}/: {root}")
    meta = read_meta(root)
    units = depth_units_per_metre(meta)
    rgb = np.zeros((len(records), data.height, data.width, 3), dtype=np.uint8)
    depth = np.zeros((len(records), data.height, data.width), dtype=np.uint16)
    sizes = np.zeros((len(records), 2), dtype=np.int64)
    iterator = records
    if progress:
        from simgen.io.progress import progress_bar

        iterator = progress_bar(records, desc=f"load {split}", unit="crop", leave=False)
    for i, record in enumerate(iterator):
        rgb[i], depth[i], sizes[i] = read_crop(record, data.height, data.width)
    pids = np.array([r.key.pid for r in records], dtype=np.int64)
    seqs = np.array([r.key.seq for r in records], dtype=np.int64)
    steps = crop_ray_steps(records, sizes, meta, data, root)
    return CropSet(rgb, depth, pids, seqs, units, steps)


# What a generator knows of each identity (meta.json's pids table): its class, its model and its
# model + material; identities sharing the last are twins.
ATTRIBUTES = ("class", "model", "appearance")


def identity_attributes(meta: dict, pids: np.ndarray) -> np.ndarray:
    """(N, 3) int64: each crop's class, model and appearance (model + material) index, each
    counted over the sorted distinct values among `pids`."""
    table = meta.get("pids")
    if not isinstance(table, dict):
        raise UserError("ReID set's meta.json has no pids table (each identity's class, model "
                        "and material)")
    keys = []
    for pid in pids:
        entry = table.get(str(int(pid)))
        if not isinstance(entry, dict) or not all(
                isinstance(entry.get(k), str) for k in ("class", "model", "material")):
            raise UserError(f"meta.json has no class, model and material for identity {pid}")
        keys.append((entry["class"], entry["model"], entry["material"]))
    columns = [[key[: i + 1] for key in keys] for i in range(len(ATTRIBUTES))]
    out = np.zeros((len(keys), len(ATTRIBUTES)), dtype=np.int64)
    for i, column in enumerate(columns):
        index = {value: j for j, value in enumerate(sorted(set(column)))}
        out[:, i] = [index[value] for value in column]
    return out


def load_attributes(root: Path, pids: np.ndarray) -> np.ndarray:
    """identity_attributes of a ReID set's crops (`pids` of one of its splits)."""
    return identity_attributes(read_meta(root), pids)


def training_attributes(root: Path, pids: np.ndarray, train: TrainConfig) -> np.ndarray | None:
    """The training crops' class / model / appearance indices when twin sampling, the label
    heads or the class margin use them, else None."""
    if train.twin_groups <= 0 and train.label_loss_weight <= 0 and train.class_margin <= 0:
        return None
    return load_attributes(root, pids)


def class_labels(pids: np.ndarray) -> tuple[np.ndarray, int]:
    """Each crop's class index (its identity's rank among the sorted ids) and the class count."""
    class_of_pid = {int(pid): i for i, pid in enumerate(np.unique(pids))}
    return np.array([class_of_pid[int(p)] for p in pids], dtype=np.int64), len(class_of_pid)


# ---------------------------------------------------------------- normalisation


RGB_NORM_LEVEL = 0.45  # the crop mean that "exposure" / "grey_world" normalisation scales to


def crop_colour_gains(rgb01: np.ndarray, data: DataConfig | None) -> np.ndarray:
    """(..., H, W, 3) -> (..., 1, 1, 3) factors of data.rgb_norm (ones for "imagenet")."""
    shape = rgb01.shape[:-3] + (1, 1, 3)
    if data is None or data.rgb_norm == "imagenet":
        return np.ones(shape, np.float32)
    mean = rgb01.astype(np.float32).mean(axis=(-3, -2), keepdims=True)  # (..., 1, 1, 3)
    if data.rgb_norm == "exposure":
        mean = np.broadcast_to(mean.mean(axis=-1, keepdims=True), shape)
    return (RGB_NORM_LEVEL / np.maximum(mean, 0.02)).astype(np.float32)


def normalize_rgb(
    rgb01: np.ndarray, data: DataConfig, gains: np.ndarray | None = None
) -> np.ndarray:
    """(..., H, W, 3) float in [0, 1] -> (..., 3, H, W) float32, (rgb - mean) / std with the
    backbone's data.rgb_mean / data.rgb_std.

    The crop is first scaled by its data.rgb_norm gains (computed here unless given: training
    computes them before padding the crop).
    """
    rgb01 = rgb01.astype(np.float32)
    if gains is None:
        gains = crop_colour_gains(rgb01, data)
    mean = np.asarray(data.rgb_mean, dtype=np.float32)
    std = np.asarray(data.rgb_std, dtype=np.float32)
    out = (rgb01 * gains - mean) / std
    return np.moveaxis(out, -1, -3)


def normalize_depth(depth_m: np.ndarray, data: DataConfig) -> np.ndarray:
    """(H, W) metres, 0 = no reading -> (H, W) float32, see the module docstring."""
    valid = depth_m > 0
    out = np.zeros(depth_m.shape, dtype=np.float32)
    if valid.any():
        values = depth_m[valid]
        out[valid] = np.clip(
            (values - np.median(values)) / data.depth_scale_m, -data.depth_clip, data.depth_clip
        )
    return out


def encode_depth(depth_m: np.ndarray, data: DataConfig,
                 step: tuple[float, float] | np.ndarray | None = None) -> np.ndarray:
    """(H, W) metres, 0 = no reading -> (C, H, W) float32 model input (DataConfig.depth_encoding).

    "relative": normalize_depth. "xyz": (X, Y, Z - median) / depth_scale_m, clipped, where
    X = (column + 0.5 - W / 2) * step_x * depth is the pixel's offset from the crop's centre ray
    in metres (Y likewise with rows), and every channel is 0 where there is no reading.
    """
    relative = normalize_depth(depth_m, data)
    if data.depth_encoding == "relative":
        return relative[None]
    if step is None:
        raise UserError("depth encoding 'xyz' needs the crop's focal length (focal_px)")
    height, width = depth_m.shape
    valid = depth_m > 0
    u = (np.arange(width, dtype=np.float32) + 0.5 - width / 2) * np.float32(step[0])
    v = (np.arange(height, dtype=np.float32) + 0.5 - height / 2) * np.float32(step[1])
    scale, clip = np.float32(data.depth_scale_m), data.depth_clip
    x = np.where(valid, np.clip(u[None, :] * depth_m / scale, -clip, clip), 0.0)
    y = np.where(valid, np.clip(v[:, None] * depth_m / scale, -clip, clip), 0.0)
    return np.stack([x, y, relative]).astype(np.float32)


def focal_per_crop(focal_px, count: int) -> list[tuple[float, float]] | None:
    """None, one (fx, fy) pair / one number for every crop, or one pair per crop."""
    if focal_px is None:
        return None
    values = np.asarray(focal_px, dtype=np.float64)
    if values.ndim == 0:
        values = np.full((count, 2), float(values))
    elif values.shape == (2,):
        values = np.broadcast_to(values, (count, 2))
    if values.shape != (count, 2) or not np.all(np.isfinite(values)) or np.any(values <= 0):
        raise UserError(f"focal_px must be fx, (fx, fy) or one (fx, fy) per crop with positive "
                        f"values; got shape {np.asarray(focal_px).shape} for {count} crops")
    return [(float(fx), float(fy)) for fx, fy in values]


def prepare_inputs(
    rgb_crops: list[np.ndarray], depth_crops_m: list[np.ndarray], data: DataConfig,
    focal_px=None,
) -> tuple[np.ndarray, np.ndarray]:
    """Unaugmented model inputs from raw crops: (N, 3, H, W) and (N, C, H, W) float32.

    focal_px (see focal_per_crop) is needed by the "xyz" depth encoding, ignored otherwise."""
    if len(rgb_crops) != len(depth_crops_m):
        raise UserError(f"{len(rgb_crops)} colour crops but {len(depth_crops_m)} depth crops")
    focal = focal_per_crop(focal_px, len(rgb_crops))
    if data.depth_encoding == "xyz" and focal is None:
        raise UserError("this model encodes depth as 'xyz' points: pass focal_px (the camera's "
                        "fx, fy in pixels)")
    for i, (rgb, depth) in enumerate(zip(rgb_crops, depth_crops_m, strict=True)):
        rgb, depth = np.asarray(rgb), np.asarray(depth)
        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
            raise UserError(f"colour crop {i} must be (h, w, 3) uint8, got {rgb.shape} {rgb.dtype}")
        if depth.shape != rgb.shape[:2]:
            raise UserError(f"depth crop {i} has shape {depth.shape}, its colour crop "
                            f"{rgb.shape[:2]}")
    rgb = np.stack([resize_rgb(np.asarray(c), data.height, data.width) for c in rgb_crops])
    depth = []
    for i, crop in enumerate(depth_crops_m):
        crop = np.asarray(crop, np.float32)
        step = None if focal is None else ray_step(crop.shape[1], crop.shape[0], focal[i], data)
        depth.append(encode_depth(resize_depth(crop, data.height, data.width), data, step))
    return normalize_rgb(rgb / 255.0, data), np.stack(depth)


def _steps(crops: CropSet, indices) -> list:
    if crops.ray_steps is None:
        return [None] * len(indices)
    return list(crops.ray_steps[indices])


def eval_inputs(crops: CropSet, indices: np.ndarray, data: DataConfig):
    depth_m = crops.depth_metres(indices)
    depth = np.stack([encode_depth(d, data, s)
                      for d, s in zip(depth_m, _steps(crops, indices), strict=True)])
    return normalize_rgb(crops.rgb[indices] / 255.0, data), depth


# ---------------------------------------------------------------- PK sampling


def twin_picks(available: list[int], group_of: dict[int, int], count: int,
               rng: np.random.Generator) -> list[int]:
    """Up to `count` of the `available` identities, drawn as whole groups of twins (identities
    of one group of `group_of`, at least two of a group, a random group at a time)."""
    pools: dict[int, list[int]] = {}
    for pid in available:
        pools.setdefault(group_of[pid], []).append(pid)
    chosen: list[int] = []
    while count - len(chosen) >= 2:
        eligible = sorted(g for g, members in pools.items() if len(members) >= 2)
        if not eligible:
            break
        members = pools.pop(eligible[int(rng.integers(len(eligible)))])
        take = min(len(members), count - len(chosen))
        chosen.extend(int(p) for p in rng.choice(members, size=take, replace=False))
    return chosen


def choose_identities(available: list[int], ids_per_batch: int, rng: np.random.Generator,
                      twin_groups: float = 0.0, group_of: dict[int, int] | None = None
                      ) -> np.ndarray:
    """The P identities of one batch: round(twin_groups * P) of them as groups of twins
    (twin_picks), the rest uniformly among the others."""
    if twin_groups <= 0 or group_of is None:
        return rng.choice(available, size=ids_per_batch, replace=False)
    twins = twin_picks(available, group_of, round(twin_groups * ids_per_batch), rng)
    taken = set(twins)
    others = [pid for pid in available if pid not in taken]
    rest = rng.choice(others, size=ids_per_batch - len(twins), replace=False)
    return np.concatenate([np.array(twins, dtype=np.int64), rest.astype(np.int64)])


def pk_epoch_batches(
    pids: np.ndarray, ids_per_batch: int, views_per_id: int, seed: int, epoch: int,
    twin_groups: float = 0.0, groups: np.ndarray | None = None,
) -> list[np.ndarray]:
    """One epoch of PK batches, each (P * K,) crop indices in K-long runs per identity.

    torchreid's RandomIdentitySampler: every identity's crops are shuffled and cut into chunks of
    K (an identity with fewer than K crops is sampled with replacement up to K); batches take one
    chunk from each of P distinct random identities until fewer than P identities have chunks.
    With twin_groups > 0 and groups ((N,) each crop's twin group, see identity_attributes), that
    fraction of each batch's identities comes in groups of twins (choose_identities), so that
    batch-hard mining sees twins as negatives.
    """
    if twin_groups > 0 and groups is None:
        raise UserError("twin sampling needs each crop's twin group (groups)")
    group_of = None if groups is None else {int(p): int(g) for p, g in zip(pids, groups,
                                                                         strict=True)}
    rng = np.random.default_rng([seed, epoch, 0x5A4D])
    chunks: dict[int, list[np.ndarray]] = {}
    for pid in np.unique(pids):
        members = np.flatnonzero(pids == pid)
        if len(members) < views_per_id:
            members = rng.choice(members, size=views_per_id, replace=True)
        members = rng.permutation(members)
        usable = len(members) // views_per_id * views_per_id
        chunks[int(pid)] = list(members[:usable].reshape(-1, views_per_id))
    batches = []
    while True:
        available = sorted(pid for pid, c in chunks.items() if c)
        if len(available) < ids_per_batch:
            break
        chosen = choose_identities(available, ids_per_batch, rng, twin_groups, group_of)
        batches.append(np.concatenate([chunks[int(pid)].pop(0) for pid in chosen]))
    return batches


def shard_batch(batch: np.ndarray, views_per_id: int, rank: int, world: int) -> np.ndarray:
    """This rank's identities of a PK batch (whole K-runs, so batch-hard mining still works)."""
    runs = batch.reshape(-1, views_per_id)
    if len(runs) % world:
        raise ValueError(f"{len(runs)} identities per batch do not split over {world} ranks")
    per_rank = len(runs) // world
    return runs[rank * per_rank : (rank + 1) * per_rank].reshape(-1)


# ---------------------------------------------------------------- augmentation


def sample_rng(seed: int, epoch: int, step: int, position: int) -> np.random.Generator:
    """The generator of one training sample: position = its index in the global batch."""
    return np.random.default_rng([seed, epoch, step, position])


def draw_modality_keep(rng: np.random.Generator, p_rgb: float, p_depth: float):
    """(keep_rgb, keep_depth) of the paper's modality dropout: colour only, (f_RGB, 0), with
    p_rgb; depth only, (0, f_depth), with p_depth; both otherwise (never neither)."""
    u = rng.random()
    if u < p_depth:  # drawn first: the order every checkpoint so far was trained with
        return False, True
    if u < p_depth + p_rgb:
        return True, False
    return True, True


def _flip_and_pad_crop(rgb, depth, data: DataConfig, rng: np.random.Generator):
    if rng.random() < data.flip_p:
        rgb, depth = rgb[:, ::-1], depth[:, ::-1]
    if data.pad > 0:
        p = data.pad
        rgb = np.pad(rgb, ((p, p), (p, p), (0, 0)))
        depth = np.pad(depth, ((p, p), (p, p)))  # 0 = no reading
        top, left = rng.integers(0, 2 * p + 1, size=2)
        rgb = rgb[top : top + data.height, left : left + data.width]
        depth = depth[top : top + data.height, left : left + data.width]
    return rgb, depth


def _colour_jitter(rgb01: np.ndarray, data: DataConfig, rng: np.random.Generator) -> np.ndarray:
    brightness, contrast, saturation = rng.uniform(-1, 1, size=3)
    out = rgb01 * (1 + data.brightness * brightness)
    grey = out @ np.array([0.299, 0.587, 0.114], dtype=np.float32)
    out = grey.mean() + (out - grey.mean()) * (1 + data.contrast * contrast)
    grey = out @ np.array([0.299, 0.587, 0.114], dtype=np.float32)
    out = grey[..., None] + (out - grey[..., None]) * (1 + data.saturation * saturation)
    out = np.clip(out, 0, 1)
    if data.channel_gain > 0:  # colour cast of the light (warm / cool)
        gains = 1 + data.channel_gain * rng.uniform(-1, 1, size=3)
        out = np.clip(out * gains.astype(np.float32), 0, 1)
    if data.gamma > 0:  # another exposure curve
        out = out ** np.float32(np.exp(rng.uniform(-data.gamma, data.gamma)))
    return out


def _scale_jitter(rgb01: np.ndarray, depth_m: np.ndarray, step, data: DataConfig,
                  rng: np.random.Generator):
    """DataConfig.scale and .resolution: (rgb01, depth_m, step) at the input size again."""
    height, width = depth_m.shape
    if data.scale > 0:
        zoom = float(np.exp(rng.uniform(-data.scale, data.scale)))
        h, w = max(1, round(height * zoom)), max(1, round(width * zoom))
        rgb01 = cv2.resize(rgb01, (w, h), interpolation=cv2.INTER_LINEAR)
        depth_m = resize_depth(depth_m, h, w)
        if step is not None:
            step = (step[0] * width / w, step[1] * height / h)
        rgb01, depth_m = _centre_fit(rgb01, height, width), _centre_fit(depth_m, height, width)
    if data.resolution > 1 and rng.random() < 0.5:
        factor = rng.uniform(1.0, data.resolution)
        h, w = max(1, round(height / factor)), max(1, round(width / factor))
        rgb01 = resize_rgb(resize_rgb(rgb01, h, w), height, width)
        depth_m = resize_depth(resize_depth(depth_m, h, w), height, width)
    return rgb01, depth_m, step


def _centre_fit(image: np.ndarray, height: int, width: int) -> np.ndarray:
    """Crop or zero-pad `image` about its centre to height x width."""
    out = np.zeros((height, width, *image.shape[2:]), image.dtype)
    h, w = image.shape[:2]
    src_top, dst_top = max(0, (h - height) // 2), max(0, (height - h) // 2)
    src_left, dst_left = max(0, (w - width) // 2), max(0, (width - w) // 2)
    rows, cols = min(h, height), min(w, width)
    out[dst_top : dst_top + rows, dst_left : dst_left + cols] = \
        image[src_top : src_top + rows, src_left : src_left + cols]
    return out


def _random_box(height: int, width: int, area: tuple[float, float], rng: np.random.Generator):
    """(top, left, h, w) of a rectangle with area fraction in `area`, aspect in [0.3, 3.3]."""
    target = rng.uniform(*area) * height * width
    aspect = np.exp(rng.uniform(np.log(0.3), np.log(3.3)))
    h = int(min(height, max(1, round(np.sqrt(target * aspect)))))
    w = int(min(width, max(1, round(np.sqrt(target / aspect)))))
    top = int(rng.integers(0, height - h + 1))
    left = int(rng.integers(0, width - w + 1))
    return top, left, h, w


def _depth_noise_and_holes(depth_m: np.ndarray, data: DataConfig, rng: np.random.Generator):
    valid = depth_m > 0
    noise = rng.normal(0.0, data.depth_noise_m, size=depth_m.shape).astype(np.float32)
    depth_m = np.where(valid, np.maximum(depth_m + noise, 1e-3), 0.0).astype(np.float32)
    if data.depth_holes_max > 0 and rng.random() < data.depth_holes_p:
        for _ in range(int(rng.integers(1, data.depth_holes_max + 1))):
            top, left, h, w = _random_box(*depth_m.shape, (0.01, 0.06), rng)
            depth_m[top : top + h, left : left + w] = 0.0
    return depth_m


def augment_sample(
    rgb: np.ndarray, depth_m: np.ndarray, data: DataConfig, rng: np.random.Generator,
    step: tuple[float, float] | np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Cached crop (H, W, 3) uint8, (H, W) metres -> normalised (3, H, W), (C, H, W) float32.

    Geometry (scale, flip, pad-crop) is shared by both modalities; colour jitter is colour only; noise
    and holes are depth only; random erasing hides the same rectangle in both (an occluder):
    colour gets Gaussian noise there, depth "no reading".
    """
    rgb01 = _colour_jitter(rgb.astype(np.float32) / 255.0, data, rng)
    gains = crop_colour_gains(rgb01, data)  # of the whole crop, before padding
    if data.scale > 0 or data.resolution > 1:
        rgb01, depth_m, step = _scale_jitter(rgb01, np.ascontiguousarray(depth_m, np.float32),
                                             step, data, rng)
    rgb01, depth_m = _flip_and_pad_crop(rgb01, depth_m, data, rng)
    depth_m = _depth_noise_and_holes(np.ascontiguousarray(depth_m, np.float32), data, rng)
    rgb_n = normalize_rgb(rgb01, data, gains=gains)
    depth_n = encode_depth(depth_m, data, step)
    if rng.random() < data.erase_p:
        top, left, h, w = _random_box(data.height, data.width, data.erase_area, rng)
        rgb_n[:, top : top + h, left : left + w] = rng.normal(size=(3, h, w))
        depth_n[:, top : top + h, left : left + w] = 0.0
    return rgb_n, depth_n


@dataclass(frozen=True)
class TrainBatch:
    rgb: np.ndarray  # (B, 3, H, W) float32, normalised, before modality dropout
    depth: np.ndarray  # (B, 1, H, W)
    labels: np.ndarray  # (B,) int64 class index
    keep_rgb: np.ndarray  # (B,) bool
    keep_depth: np.ndarray  # (B,) bool
    attributes: np.ndarray | None = None  # (B, 3) int64 class / model / appearance, label heads


def make_train_batch(
    crops: CropSet,
    indices: np.ndarray,
    positions: np.ndarray,
    labels: np.ndarray,
    *,
    data: DataConfig,
    train: TrainConfig,
    seed: int,
    epoch: int,
    step: int,
    attributes: np.ndarray | None = None,
) -> TrainBatch:
    """Augmented batch for `indices` (crop rows); positions = their places in the global batch;
    attributes: (N, 3) of every crop (identity_attributes), for the label heads."""
    rgb, depth, keep_rgb, keep_depth = [], [], [], []
    depth_m = crops.depth_metres(indices)
    steps = _steps(crops, indices)
    for row, (index, position) in enumerate(zip(indices, positions, strict=True)):
        rng = sample_rng(seed, epoch, step, int(position))
        keep = draw_modality_keep(rng, train.p_rgb, train.p_depth)
        r, d = augment_sample(crops.rgb[index], depth_m[row], data, rng, steps[row])
        rgb.append(r)
        depth.append(d)
        keep_rgb.append(keep[0])
        keep_depth.append(keep[1])
    return TrainBatch(
        np.stack(rgb),
        np.stack(depth),
        labels[indices],
        np.array(keep_rgb),
        np.array(keep_depth),
        None if attributes is None else attributes[indices],
    )
