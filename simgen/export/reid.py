"""`simgen reid DATASET... --out R`: a Market-1501 style ReID set from built scenes.

docs/formats.md ("ReID set") describes every file and field.

Identities are object instances, global across scenes: pid 1, 2, ... in the order the scenes are
given and, inside a scene, by instance id (pid 0 is Market-1501's "distractor" label, so it is
never used). A corpus folder (simgen build --scenes) stands for its scenes in order, so instances
of different scenes are different identities, even twins of one model and material. Every
visible instance of every n-th frame gives one crop: the instance mask's bounding box padded by a
margin, as a colour, a 16-bit depth and an 8-bit mask crop of the same box.

    R/bounding_box_train/  R/query/  R/bounding_box_test/   crops (names: simgen.export.reid_format)
    R/triplets.csv   anchor,positive,negative (train split, hard negatives first)
    R/crops.csv      one row per crop: split, source frame, box, pixel count, lighting
    R/meta.json      counts, identities per split, pid map, resolved config, sources (with
                     each sequence's camera intrinsics)
    R/market1501/Market-1501-v15.09.15/   with --format market: the colour crops as .jpg in
                     Market-1501's own layout and names (pid <= 1501, cameras c1 ... c6)

Train and test identities are disjoint (instances are split, stratified by class). A test identity's
query crops come from the query sequences and its gallery crops from the others, so they differ in
viewpoint and lighting; one seen on one side only goes to the gallery as a distractor.

Before it writes anything, the export checks the headers of every sampled frame image (present,
complete, right size and bit depth: simgen.export.reid_sources). It writes into a hidden sibling folder
and renames that to R at the end, so an interrupted export never leaves a folder that looks
complete; the hidden folders of an export that was killed are removed by the next export to the
same place.
"""

from __future__ import annotations

import argparse
import csv
import glob
import json
import os
import re
import shutil
import tempfile
import time
from collections import Counter, defaultdict
from dataclasses import asdict, dataclass, fields
from pathlib import Path

import numpy as np

from simgen.errors import UserError
from simgen.export.reid_crops import (
    CROP_MARGIN,
    Box,
    border_cut_fraction,
    mask_boxes,
    padded_box,
    projected_aabb,
    sequence_number,
)
from simgen.export.reid_format import MARKET_DIR, SPLITS, CropKey
from simgen.export.reid_sources import (
    FrameRef,
    Identity,
    SceneSource,
    SequenceSource,
    check_market_limits,
    open_datasets,
)
from simgen.limits import BUILD_LIMITS, SEED_MAX
from simgen.options import OptionError, check_options, load_options, option
from simgen.pipeline.corpus import expand_corpora

TRAIN, QUERY, GALLERY = SPLITS
STAGING = "_staging"
FORMAT_VERSION = 2  # 2: 1-based camera numbers in the names (c1 = seq_00)
FORMATS = ("simgen", "market")
JPEG_QUALITY = 95


# Documented bounds of the export's numbers (also in --help and docs/reid.md).
SEED_RANGE = (0, SEED_MAX)
MAX_MIN_PIXELS = BUILD_LIMITS["width"][1] * BUILD_LIMITS["height"][1]  # the largest image
MAX_FRAME_STEP = BUILD_LIMITS["frames"][1]  # the longest sequence
MAX_TRIPLETS_PER_ANCHOR = 100
MAX_QUERY_SEQUENCES = 100  # seq_00 ... seq_99


@dataclass(frozen=True)
class ReidExportConfig:
    """Every knob of the export; the resolved values are recorded in meta.json.

    Validated by simgen.options (`load_options`, `check_options`): on the command line the fields
    are the flags named below (`config_from_args`), in the bench suites the keys of [reid];
    `export_reid` checks one built in Python."""

    margin: float = option(CROP_MARGIN, range=(0.0, 2.0), flag="--margin",
                           help="padding per side, fraction of the mask box's width / height")
    min_pixels: int = option(400, range=(1, MAX_MIN_PIXELS), flag="--min-pixels",
                             help="fewer visible instance pixels than this: no crop")
    # Fraction of the instance's projected 3-D box (world AABB) that lies outside the image;
    # above this the instance is cut off by the image border and gives no crop.
    max_border_cut: float = option(0.25, range=(0.0, 1.0), flag="--max-border-cut",
                                   help="largest fraction of the projected 3-D box outside the "
                                        "image")
    frame_step: int = option(5, range=(1, MAX_FRAME_STEP), flag="--frame-step",
                             help="use frames 0, n, 2n, ... of each sequence")
    test_fraction: float = option(0.5, range=(0.0, 1.0), flag="--test-fraction",
                                  help="share of each class's instances that become test "
                                       "identities, strictly between 0 and 1")
    query_sequences: tuple[str, ...] = option(("seq_01",), length=(1, MAX_QUERY_SEQUENCES),
                                              flag="--query-seq",
                                              help="test crops from these sequences are queries")
    mask_depth: bool = option(False, flag="--mask-depth",
                              help="zero depth pixels outside the instance mask (0 = no reading)")
    write_masks: bool = option(True, flag="--no-masks",
                               help="also write {stem}_mask.png (8-bit, 255 = instance)")
    triplets_per_anchor: int = option(1, range=(0, MAX_TRIPLETS_PER_ANCHOR),
                                      flag="--triplets-per-anchor", help="triplets per train crop")
    market: bool = option(False, flag="--format",
                          help="also write the colour crops in Market-1501's layout (.jpg)")

    def check(self) -> None:
        if not 0.0 < self.test_fraction < 1.0:
            raise OptionError("test_fraction", f"{self.test_fraction} is not strictly between "
                                               "0 and 1")
        for name in self.query_sequences:
            try:
                sequence_number(name)
            except UserError as exc:
                raise OptionError("query_sequences", str(exc)) from None


def check_seed(seed: object, name: str = "seed") -> int:
    """The export seed, an integer in SEED_RANGE (UserError naming `name` otherwise)."""
    lo, hi = SEED_RANGE
    if isinstance(seed, bool) or not isinstance(seed, int):
        raise UserError(f"{name}: expected an integer {lo}..{hi}, got {seed!r}")
    if not lo <= seed <= hi:
        raise UserError(f"{name}: {seed} is outside {lo}..{hi}")
    return seed


def open_sources(datasets: list[Path], config: ReidExportConfig) -> list[SceneSource]:
    """Open and check every dataset (scene.json, sequences, sampled frame headers) and the
    export's needs of them (query sequences, Market-1501 limits); no decoding."""
    sources = open_datasets(datasets, config.frame_step)
    if config.market:
        check_market_limits(sources)
    if not any(seq.name in config.query_sequences for src in sources for seq in src.sequences):
        have = sorted({seq.name for src in sources for seq in src.sequences})
        raise UserError(f"no dataset has a query sequence {', '.join(config.query_sequences)} "
                        f"(have: {', '.join(have)}); choose others with --query-seq")
    return sources

# ---------------------------------------------------------------------------------------------
# Crops


@dataclass(frozen=True)
class Crop:
    key: CropKey
    instance_id: int
    sequence: str
    box: Box
    pixels: int
    border_cut: float
    lighting: object


def read_image(path: Path, flags: int, dtype: type) -> np.ndarray:
    import cv2

    image = cv2.imread(str(path), flags)
    if image is None:
        raise UserError(f"corrupt frame image (cannot decode): {path}")
    if image.dtype != dtype:
        raise UserError(f"frame image has {image.dtype} pixels, expected {np.dtype(dtype)}: {path}")
    return image


def frame_crops(mask: np.ndarray, frame: FrameRef, seq: SequenceSource, pids: dict[int, int],
                aabbs: dict[int, tuple[np.ndarray, np.ndarray]], config: ReidExportConfig,
                dropped: Counter) -> list[Crop]:
    """The crops one frame gives, after the min-pixel and border rules (counted in `dropped`)."""
    crops = []
    for found in mask_boxes(mask):
        if found.instance_id not in pids:
            raise UserError(f"instance mask has id {found.instance_id}, which scene.json does "
                            f"not list: {frame.instance}")
        if found.pixels < config.min_pixels:
            dropped["min_pixels"] += 1
            continue
        extent = projected_aabb(*aabbs[found.instance_id], frame.pose, seq.k)
        cut = border_cut_fraction(extent, seq.width, seq.height)
        if cut > config.max_border_cut:
            dropped["border_cut"] += 1
            continue
        # One crop per instance and frame, so k is always 0 (the name field exists for exports
        # that take several crops of one view).
        key = CropKey(pid=pids[found.instance_id], seq=seq.number, scene=seq.scene,
                      frame=frame.index, k=0)
        crops.append(Crop(key, found.instance_id, seq.name,
                          padded_box(found.box, config.margin, seq.width, seq.height),
                          found.pixels, round(cut, 4), frame.lighting))
    return crops


def write_crop_images(folder: Path, crop: Crop, rgb_bgr: np.ndarray, depth_raw: np.ndarray,
                      mask: np.ndarray, config: ReidExportConfig) -> None:
    import cv2

    b = crop.box
    inside = mask[b.y0:b.y1, b.x0:b.x1] == crop.instance_id
    depth = depth_raw[b.y0:b.y1, b.x0:b.x1]
    if config.mask_depth:
        depth = np.where(inside, depth, 0).astype(np.uint16)
    images = [(crop.key.rgb_name(), rgb_bgr[b.y0:b.y1, b.x0:b.x1]),
              (crop.key.depth_name(), depth)]
    if config.write_masks:
        images.append((mask_name(crop.key), inside.astype(np.uint8) * 255))
    if config.market:
        images.append((crop.key.market_name(), rgb_bgr[b.y0:b.y1, b.x0:b.x1]))
    for name, image in images:
        # Full-resolution chroma (4:4:4): small crops with sharp colour edges lose too much
        # to the default 4:2:0 subsampling.
        params = ([cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY, cv2.IMWRITE_JPEG_SAMPLING_FACTOR,
                   cv2.IMWRITE_JPEG_SAMPLING_FACTOR_444] if name.endswith(".jpg")
                  else [cv2.IMWRITE_PNG_COMPRESSION, 1])
        if not cv2.imwrite(str(folder / name), np.ascontiguousarray(image), params):
            raise OSError(f"could not write {folder / name}")


def mask_name(key: CropKey) -> str:
    return key.stem() + "_mask.png"


def extract_crops(sources: list[SceneSource], staging: Path, config: ReidExportConfig,
                  progress: bool) -> tuple[list[Crop], Counter]:
    """Cut every kept crop of every sampled frame into `staging`; returns them in source order."""
    import cv2
    from tqdm import tqdm

    crops: list[Crop] = []
    dropped: Counter = Counter()
    for src in sources:
        pids = {ident.instance_id: ident.pid for ident in src.identities}
        for seq in src.sequences:
            label = f"reid {src.dataset.folder.name}/{seq.name}"
            for frame in tqdm(seq.frames, desc=label, unit="frame", disable=not progress):
                mask = read_image(frame.instance, cv2.IMREAD_UNCHANGED, np.uint16)
                kept = frame_crops(mask, frame, seq, pids, src.aabbs, config, dropped)
                if not kept:
                    continue
                rgb = read_image(frame.rgb, cv2.IMREAD_COLOR, np.uint8)
                depth = read_image(frame.depth, cv2.IMREAD_UNCHANGED, np.uint16)
                for crop in kept:
                    write_crop_images(staging, crop, rgb, depth, mask, config)
                crops.extend(kept)
    return crops, dropped


# ---------------------------------------------------------------------------------------------
# Splits and triplets (pure functions of identities, crops and an rng)


def held_out_count(n: int, fraction: float) -> int:
    """How many of a class's n >= 2 identities go to the held-out side: round(fraction x n),
    at least one and at most n - 1, so both sides have the class."""
    return min(max(int(np.floor(fraction * n + 0.5)), 1), n - 1)


def split_identities(identities: list[Identity], test_fraction: float,
                     rng: np.random.Generator) -> frozenset[int]:
    """Test pids: per class, round(test_fraction x n) random instances, at least one and at most
    n - 1, so both sides have every class that has two or more instances."""
    by_class: dict[str, list[int]] = defaultdict(list)
    for ident in sorted(identities, key=lambda i: i.pid):
        by_class[ident.object_class].append(ident.pid)
    test: list[int] = []
    for object_class in sorted(by_class):
        pids = by_class[object_class]
        if len(pids) == 1:
            n_test = int(rng.random() < test_fraction)
        else:
            n_test = held_out_count(len(pids), test_fraction)
        test.extend(int(p) for p in rng.permutation(pids)[:n_test])
    return frozenset(test)


def assign_test_views(crops: list[Crop], query_sequences: tuple[str, ...]
                      ) -> tuple[list[Crop], list[Crop]]:
    """(query, gallery) crops of one test identity: queries from the query sequences, gallery from
    the others; an identity seen on one side only goes to the gallery whole, as a distractor."""
    query = [c for c in crops if c.sequence in query_sequences]
    gallery = [c for c in crops if c.sequence not in query_sequences]
    if not query or not gallery:
        return [], list(crops)
    return query, gallery


@dataclass(frozen=True)
class Triplet:
    anchor: Crop
    positive: Crop
    negative: Crop
    tier: str  # how hard the negative is: model+material, model, class or any


NEGATIVE_TIERS = ("model+material", "model", "class", "any")


def negative_tier(anchor: Identity, candidates: list[Identity]) -> tuple[str, list[int]]:
    """The hardest non-empty group of other identities: same model and material, same model,
    same class, any."""
    tests = (
        lambda o: o.model == anchor.model and o.material == anchor.material,
        lambda o: o.model == anchor.model,
        lambda o: o.object_class == anchor.object_class,
        lambda o: True,
    )
    others = [o for o in candidates if o.pid != anchor.pid]
    for tier, test in zip(NEGATIVE_TIERS, tests, strict=True):
        pids = [o.pid for o in others if test(o)]
        if pids:
            return tier, pids
    return "any", []


def make_triplets(train_crops: list[Crop], identities: dict[int, Identity], per_anchor: int,
                  rng: np.random.Generator) -> list[Triplet]:
    """`per_anchor` triplets for every train crop whose identity has another crop."""
    by_pid: dict[int, list[Crop]] = defaultdict(list)
    for crop in sorted(train_crops, key=lambda c: c.key):
        by_pid[crop.key.pid].append(crop)
    present = [identities[p] for p in sorted(by_pid)]
    tiers = {ident.pid: negative_tier(ident, present) for ident in present}
    triplets = []
    for pid, crops in by_pid.items():
        tier, negatives = tiers[pid]
        if len(crops) < 2 or not negatives:
            continue
        for n, anchor in enumerate(crops):
            others = crops[:n] + crops[n + 1:]
            for _ in range(per_anchor):
                positive = others[rng.integers(len(others))]
                negative_crops = by_pid[negatives[rng.integers(len(negatives))]]
                negative = negative_crops[rng.integers(len(negative_crops))]
                triplets.append(Triplet(anchor, positive, negative, tier))
    return triplets


# ---------------------------------------------------------------------------------------------
# Writing the set


def lighting_profile(lighting: object) -> str:
    """The named lighting profile of a frame's lighting state, '' when it has none."""
    if isinstance(lighting, str):
        return lighting
    if isinstance(lighting, dict):
        for key in ("profile", "name", "preset"):
            if isinstance(lighting.get(key), str):
                return lighting[key]
    return ""


def rel_path(split: str, crop: Crop) -> str:
    return f"{split}/{crop.key.rgb_name()}"


def write_crops_csv(path: Path, split_crops: dict[str, list[Crop]],
                    identities: dict[int, Identity]) -> None:
    with open(path, "w", newline="") as f:
        writer = csv.writer(f, lineterminator="\n")
        writer.writerow(["file", "split", "pid", "scene", "seq", "frame", "k", "instance_id",
                         "class", "model", "material", "x0", "y0", "x1", "y1", "pixels",
                         "border_cut", "lighting_profile", "lighting"])
        for split in SPLITS:
            for crop in split_crops[split]:
                ident, k, b = identities[crop.key.pid], crop.key, crop.box
                writer.writerow([
                    rel_path(split, crop), split, k.pid, k.scene, crop.sequence, k.frame, k.k,
                    crop.instance_id, ident.object_class, ident.model, ident.material,
                    b.x0, b.y0, b.x1, b.y1, crop.pixels, crop.border_cut,
                    lighting_profile(crop.lighting),
                    json.dumps(crop.lighting, sort_keys=True, separators=(",", ":"))])


def write_triplets_csv(path: Path, triplets: list[Triplet]) -> None:
    with open(path, "w", newline="") as f:
        writer = csv.writer(f, lineterminator="\n")
        writer.writerow(["anchor", "positive", "negative"])
        for t in triplets:
            writer.writerow([rel_path(TRAIN, t.anchor), rel_path(TRAIN, t.positive),
                             rel_path(TRAIN, t.negative)])


def split_counts(split_crops: dict[str, list[Crop]], identities: dict[int, Identity]) -> dict:
    counts: dict = {split: {"identities": len({c.key.pid for c in crops}), "crops": len(crops)}
                    for split, crops in split_crops.items()}
    per_class: dict = {}
    for split, crops in split_crops.items():
        for crop in crops:
            entry = per_class.setdefault(identities[crop.key.pid].object_class, {
                s: {"identities": set(), "crops": 0} for s in SPLITS})
            entry[split]["identities"].add(crop.key.pid)
            entry[split]["crops"] += 1
    for entry in per_class.values():
        for split in SPLITS:
            entry[split]["identities"] = len(entry[split]["identities"])
    return {"splits": counts, "per_class": dict(sorted(per_class.items()))}


def camera_entry(seq: SequenceSource) -> dict:
    """The pinhole intrinsics a crop's pixels need to be back-projected (OpenCV K, pixels)."""
    k = np.asarray(seq.k, dtype=np.float64)
    return {"fx": float(k[0, 0]), "fy": float(k[1, 1]), "cx": float(k[0, 2]),
            "cy": float(k[1, 2]), "width": seq.width, "height": seq.height}


def build_meta(sources: list[SceneSource], config: ReidExportConfig, seed: int,
               split_crops: dict[str, list[Crop]], identities: dict[int, Identity],
               distractors: list[int], dropped: Counter, triplets: list[Triplet]) -> dict:
    from simgen import __version__

    split_of = {c.key.pid: split for split in (TRAIN, GALLERY) for c in split_crops[split]}
    lighting = {split: dict(sorted(Counter(lighting_profile(c.lighting) for c in crops).items()))
                for split, crops in split_crops.items()}
    return {
        "format": "simgen-reid",
        "format_version": FORMAT_VERSION,
        "simgen_version": __version__,
        "config": asdict(config),
        "seed": seed,
        "sources": [{"scene": src.index, "path": str(src.dataset.folder),
                     "scene_seed": src.dataset.scene.get("seed"),
                     "sequences": [seq.name for seq in src.sequences],
                     "cameras": {seq.name: camera_entry(seq) for seq in src.sequences}}
                    for src in sources],
        "depth_scale": sources[0].sequences[0].depth_scale,
        "counts": split_counts(split_crops, identities),
        "identities": {TRAIN: sorted({c.key.pid for c in split_crops[TRAIN]}),
                       QUERY: sorted({c.key.pid for c in split_crops[QUERY]}),
                       GALLERY: sorted({c.key.pid for c in split_crops[GALLERY]}),
                       "distractors": sorted(distractors)},
        "pids": {str(pid): {"scene": identities[pid].scene,
                            "instance_id": identities[pid].instance_id,
                            "class": identities[pid].object_class,
                            "model": identities[pid].model,
                            "material": identities[pid].material,
                            "split": "train" if split_of[pid] == TRAIN else "test"}
                 for pid in sorted(split_of)},
        "dropped": {"min_pixels": dropped["min_pixels"], "border_cut": dropped["border_cut"]},
        "lighting_profiles": lighting,
        "triplets": {"file": "triplets.csv", "count": len(triplets),
                     "negative_tiers": {tier: sum(t.tier == tier for t in triplets)
                                        for tier in NEGATIVE_TIERS}},
        "crops_file": "crops.csv",
        "masks": config.write_masks,
        "market": ({"folder": MARKET_DIR.as_posix(),
                    "images": {split: len(crops) for split, crops in split_crops.items()}}
                   if config.market else None),
    }


def check_output(out: Path, datasets: list[Path], overwrite: bool) -> None:
    resolved = out.resolve()
    for dataset in datasets:
        ds = Path(dataset).resolve()
        if resolved == ds or resolved in ds.parents:
            raise UserError(f"output {out} would contain or replace the input dataset {dataset}")
    if out.exists() or out.is_symlink():
        if not overwrite:
            raise UserError(f"output exists: {out} (use --overwrite to replace it)")
        if not out.is_dir() or not ((out / "meta.json").is_file() or not any(out.iterdir())):
            raise UserError(f"refusing to overwrite {out}: it is not a ReID set (no meta.json)")


def replace_folder(tmp: Path, out: Path) -> None:
    """Move the finished `tmp` to `out`; an existing `out` goes only once `tmp` is in place."""
    if not out.exists():
        os.replace(tmp, out)
        return
    backup = out.with_name(f".{out.name}.old-{os.getpid()}")
    if backup.exists():
        shutil.rmtree(backup)
    os.replace(out, backup)
    try:
        os.replace(tmp, out)
    except OSError:
        os.replace(backup, out)
        raise
    shutil.rmtree(backup)


_OWNED = re.compile(r"^\.(?P<name>.+)\.(?P<kind>partial|old)-(?P<pid>\d+)(?:-.*)?$")


def process_alive(pid: int) -> bool:
    """Whether process `pid` runs (a zombie, killed but not yet reaped, counts as dead)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return True
    return stat.rpartition(")")[2].split()[:1] != ["Z"]


def clean_stale(out: Path) -> list[Path]:
    """Remove the hidden folders that killed exports to `out` left: `.R.partial-PID-*` (half a
    set) and `.R.old-PID` (the previous set, moved aside for the swap: put back if `out` is
    gone). Folders of running processes are left alone. Returns what was removed or restored."""
    if not out.parent.is_dir():
        return []
    done = []
    for path in sorted(out.parent.glob(f".{glob.escape(out.name)}.*")):
        m = _OWNED.match(path.name)
        if m is None or m["name"] != out.name or not path.is_dir():
            continue
        if process_alive(int(m["pid"])):
            continue
        if m["kind"] == "old" and not out.exists() and (path / "meta.json").is_file():
            os.replace(path, out)
        else:
            shutil.rmtree(path)
        done.append(path)
    return done


def make_parents(folder: Path) -> list[Path]:
    """mkdir -p `folder`; returns the folders it created, outermost first."""
    created = []
    for parent in reversed([folder, *folder.parents]):
        if not parent.exists():
            created.append(parent)
    folder.mkdir(parents=True, exist_ok=True)
    return created


def no_crops_message(dropped: Counter) -> str:
    return (f"no crops: every sampled view was dropped ({dropped['min_pixels']} below "
            f"--min-pixels, {dropped['border_cut']} beyond --max-border-cut); lower them, use a "
            "smaller --frame-step or other datasets")


def move_crops(staging: Path, tmp: Path, split_crops: dict[str, list[Crop]],
               config: ReidExportConfig) -> None:
    """Move every crop's files from `staging` to its split folder (and the Market copy)."""
    for split, split_list in split_crops.items():
        (tmp / split).mkdir()
        if config.market:
            (tmp / MARKET_DIR / split).mkdir(parents=True)
        for crop in split_list:
            names = [crop.key.rgb_name(), crop.key.depth_name()]
            names += [mask_name(crop.key)] if config.write_masks else []
            for name in names:
                os.replace(staging / name, tmp / split / name)
            if config.market:
                name = crop.key.market_name()
                os.replace(staging / name, tmp / MARKET_DIR / split / name)


def split_crops_of(crops: list[Crop], identities: dict[int, Identity], config: ReidExportConfig,
                   rng: np.random.Generator) -> tuple[dict[str, list[Crop]], list[int]]:
    """Crops by split (sorted by key) and the distractor pids."""
    crops_by_pid: dict[int, list[Crop]] = defaultdict(list)
    for crop in crops:
        crops_by_pid[crop.key.pid].append(crop)
    seen = [identities[pid] for pid in sorted(crops_by_pid)]
    test_pids = split_identities(seen, config.test_fraction, rng)
    split_crops: dict[str, list[Crop]] = {split: [] for split in SPLITS}
    distractors = []
    for pid in sorted(crops_by_pid):
        if pid not in test_pids:
            split_crops[TRAIN].extend(crops_by_pid[pid])
            continue
        query, gallery = assign_test_views(crops_by_pid[pid], config.query_sequences)
        if not query:
            distractors.append(pid)
        split_crops[QUERY].extend(query)
        split_crops[GALLERY].extend(gallery)
    for split_list in split_crops.values():
        split_list.sort(key=lambda c: c.key)
    return split_crops, distractors


def export_reid(datasets: list[Path], out: Path, config: ReidExportConfig, *, seed: int = 0,
                overwrite: bool = False, progress: bool = True) -> dict:
    """Write the ReID set of `datasets` to `out`; returns the summary (counts, seconds).
    `config` and `seed` are checked first (UserError naming the field), before any work."""
    started = time.perf_counter()
    config = check_options(config)
    seed = check_seed(seed)
    out = Path(out)
    clean_stale(out)
    check_output(out, datasets, overwrite)
    sources = open_sources(expand_corpora([Path(d) for d in datasets]), config)
    identities = {i.pid: i for src in sources for i in src.identities}
    split_rng, triplet_rng = (np.random.default_rng(s)
                              for s in np.random.SeedSequence(seed).spawn(2))

    created = make_parents(out.parent)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.partial-{os.getpid()}-", dir=out.parent))
    try:
        staging = tmp / STAGING
        staging.mkdir()
        crops, dropped = extract_crops(sources, staging, config, progress)
        if not crops:
            raise UserError(no_crops_message(dropped))
        split_crops, distractors = split_crops_of(crops, identities, config, split_rng)
        move_crops(staging, tmp, split_crops, config)
        staging.rmdir()

        triplets = make_triplets(split_crops[TRAIN], identities, config.triplets_per_anchor,
                                 triplet_rng)
        write_triplets_csv(tmp / "triplets.csv", triplets)
        write_crops_csv(tmp / "crops.csv", split_crops, identities)
        meta = build_meta(sources, config, seed, split_crops, identities, distractors, dropped,
                          triplets)
        # meta.json last: a folder with it is a finished set.
        (tmp / "meta.json").write_text(json.dumps(meta, indent=2) + "\n")
        replace_folder(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        for folder in reversed(created):
            try:
                folder.rmdir()
            except OSError:
                break
        raise
    return {
        "out": str(out),
        "splits": meta["counts"]["splits"],
        "distractors": len(distractors),
        "triplets": len(triplets),
        "dropped": meta["dropped"],
        "market": MARKET_DIR.as_posix() if config.market else None,
        "seconds": round(time.perf_counter() - started, 2),
    }


def format_summary(summary: dict) -> str:
    s = summary["splits"]
    return (f"ReID set {summary['out']}: "
            + ", ".join(f"{name} {s[split]['identities']} identities / {s[split]['crops']} crops"
                        for name, split in (("train", TRAIN), ("query", QUERY),
                                            ("gallery", GALLERY)))
            + f" ({summary['distractors']} distractors); {summary['triplets']} triplets; "
            f"dropped {summary['dropped']['min_pixels']} small and "
            f"{summary['dropped']['border_cut']} border-cut views"
            + (f"; Market-1501 copy in {summary['market']}/" if summary.get("market") else "")
            + f"; {summary['seconds']} s")


# ---------------------------------------------------------------------------------------------
# CLI glue (simgen/cli.py wires these into `simgen reid`)


def _bounds(name: str) -> str:
    lo, hi = next(f.metadata["range"] for f in fields(ReidExportConfig) if f.name == name)
    return f"{lo} to {hi}"


def _seed(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"invalid integer {text!r}") from None
    lo, hi = SEED_RANGE
    if not lo <= value <= hi:
        raise argparse.ArgumentTypeError(f"{value} is outside {lo}..{hi}")
    return value


def add_reid_arguments(parser: argparse.ArgumentParser) -> None:
    d = {f.name: f.default for f in fields(ReidExportConfig)}
    parser.add_argument("datasets", nargs="+", type=Path, metavar="DATASET",
                        help="built scene folders (simgen build) or corpora (simgen build "
                             "--scenes: all their scenes, in order); pids follow this order")
    parser.add_argument("--out", type=Path, required=True, help="ReID set folder to write")
    parser.add_argument("--margin", type=float, default=d["margin"],
                        help="box padding per side, fraction of the mask box, "
                             f"{_bounds('margin')} (default %(default)s)")
    parser.add_argument("--min-pixels", type=int, default=d["min_pixels"],
                        help="skip views with fewer visible pixels, "
                             f"{_bounds('min_pixels')} (default %(default)s)")
    parser.add_argument("--max-border-cut", type=float, default=d["max_border_cut"],
                        help="skip views whose projected 3-D box is more than this fraction "
                             f"outside the image, {_bounds('max_border_cut')} "
                             "(default %(default)s)")
    parser.add_argument("--frame-step", type=int, default=d["frame_step"],
                        help=f"use every n-th frame, {_bounds('frame_step')} "
                             "(default %(default)s)")
    parser.add_argument("--test-fraction", type=float, default=d["test_fraction"],
                        help="share of each class's instances used as test identities, "
                             "strictly between 0 and 1 (default %(default)s)")
    parser.add_argument("--query-seq", action="append", dest="query_sequences", metavar="SEQ",
                        help="sequence whose test crops are queries; repeatable, at most "
                             f"{MAX_QUERY_SEQUENCES} (default {' '.join(d['query_sequences'])})")
    parser.add_argument("--mask-depth", action="store_true",
                        help="zero depth outside the instance mask (default: keep)")
    parser.add_argument("--no-masks", action="store_true", help="do not write _mask.png crops")
    parser.add_argument("--triplets-per-anchor", type=int, default=d["triplets_per_anchor"],
                        help=f"triplets per train crop, {_bounds('triplets_per_anchor')} "
                             "(default %(default)s)")
    parser.add_argument("--seed", type=_seed, default=0,
                        help=f"split and triplet seed, {SEED_RANGE[0]} to {SEED_RANGE[1]} "
                             "(default 0)")
    parser.add_argument("--format", choices=FORMATS, default="simgen",
                        help="'market' also writes the colour crops as .jpg in Market-1501's own "
                             "layout (R/market1501/Market-1501-v15.09.15/) for torchreid and "
                             "fast-reid; needs pids <= 1501 and sequences seq_00..seq_05 "
                             "(default %(default)s)")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing ReID set")
    parser.add_argument("--quiet", action="store_true", help="no progress bars")
    parser.add_argument("--no-progress", action="store_true", dest="quiet", help=argparse.SUPPRESS)


def config_from_args(args: argparse.Namespace) -> ReidExportConfig:
    """ReidExportConfig from parsed flags; a bad value is a one-line error naming its flag."""
    values = {"margin": args.margin, "min_pixels": args.min_pixels,
              "max_border_cut": args.max_border_cut, "frame_step": args.frame_step,
              "test_fraction": args.test_fraction, "mask_depth": args.mask_depth,
              "write_masks": not args.no_masks, "triplets_per_anchor": args.triplets_per_anchor,
              "market": args.format == "market"}
    if args.query_sequences:
        values["query_sequences"] = list(args.query_sequences)
    return load_options(ReidExportConfig, values, flags=True)


def run_reid(args: argparse.Namespace) -> int:
    """`simgen reid`: raises UserError on bad input (the CLI prints it and exits 2)."""
    summary = export_reid(args.datasets, args.out, config_from_args(args), seed=args.seed,
                          overwrite=args.overwrite, progress=not args.quiet)
    print(format_summary(summary))
    return 0

