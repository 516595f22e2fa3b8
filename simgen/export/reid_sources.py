"""The inputs of `simgen reid`: built scenes opened and checked before anything is decoded.

A scene's identities (its instances, pids given in the order the scenes come), the world boxes of
its instances, its sequences and the frames sampled from them, with every sampled frame image's
PNG header checked (present, complete, right size and bit depth). Each sequence folder and each
sampled frame file must lie inside its dataset folder once links are followed (the dataset path
policy, simgen.io.dataset_paths, as `simgen view` and `simgen localize` apply it).
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from simgen.errors import UserError
from simgen.export.reid_crops import sequence_number
from simgen.export.reid_format import MARKET_MAX_CAMERA, MARKET_MAX_PID
from simgen.io.dataset import SceneDataset, Sequence, open_scene, open_sequence
from simgen.io.dataset_paths import inside_dataset
from simgen.io.png import PNG_HEAD_BYTES, PNG_IEND, PngHeader, parse_png_header
from simgen.io.staging import BUILD_MARKER

MAX_PID = 99_999  # five digits in the crop name

# ---------------------------------------------------------------------------------------------
# Identities


@dataclass(frozen=True)
class Identity:
    pid: int
    scene: int  # index of the dataset in the order given
    instance_id: int
    object_class: str
    model: str
    material: str


def scene_identities(scene: dict, scene_index: int, first_pid: int, source: Path
                     ) -> list[Identity]:
    """The identities of one scene.json, pids from first_pid on, by instance id."""
    instances = scene.get("instances")
    if not isinstance(instances, list):
        raise UserError(f"corrupt scene.json in {source}: 'instances' is not a list")
    seen: set[int] = set()
    rows = []
    for n, inst in enumerate(instances):
        where = f"scene.json in {source}: instance #{n}"
        if not isinstance(inst, dict):
            raise UserError(f"{where} is not an object")
        iid = inst.get("id")
        if isinstance(iid, bool) or not isinstance(iid, int) or iid < 1:
            raise UserError(f"{where} has 'id' {iid!r}, expected an integer >= 1")
        if iid in seen:
            raise UserError(f"{where} repeats id {iid}")
        seen.add(iid)
        for field_name in ("class", "model"):
            if not isinstance(inst.get(field_name), str) or not inst[field_name]:
                raise UserError(f"{where} (id {iid}) has no '{field_name}' string")
        parse_aabb(inst.get("aabb"), f"{where} (id {iid})")
        rows.append(inst)
    rows.sort(key=lambda inst: inst["id"])
    return [Identity(pid=first_pid + n, scene=scene_index, instance_id=inst["id"],
                     object_class=inst["class"], model=inst["model"],
                     material=str(inst.get("material", "")))
            for n, inst in enumerate(rows)]


def parse_aabb(value: object, where: str) -> tuple[np.ndarray, np.ndarray]:
    """A world AABB as [[min xyz], [max xyz]], [6 numbers] or {"min": ..., "max": ...}."""
    try:
        if isinstance(value, dict):
            lo, hi = value["min"], value["max"]
        else:
            flat = np.asarray(value, dtype=float).reshape(-1)
            lo, hi = flat[:3], flat[3:]
        lo, hi = np.asarray(lo, dtype=float).reshape(3), np.asarray(hi, dtype=float).reshape(3)
    except (KeyError, TypeError, ValueError):
        raise UserError(f"{where} has no valid 'aabb' (expected [[min x,y,z], [max x,y,z]])"
                        ) from None
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(lo <= hi)):
        raise UserError(f"{where} has an 'aabb' with min > max or non-finite values")
    if np.all(lo == hi):
        # A point box would make every view look cut off by the border.
        raise UserError(f"{where} has an empty 'aabb' (min == max)")
    return lo, hi


# ---------------------------------------------------------------------------------------------
# Input checks that need no decoding

_PNG_GRAY, _PNG_RGB, _PNG_RGBA = 0, 2, 6


def read_png_header(path: Path) -> PngHeader:
    """IHDR of a PNG, after checking that the file is complete (ends with IEND)."""
    if not path.is_file():
        raise UserError(f"missing frame image: {path}")
    with open(path, "rb") as f:
        head = f.read(PNG_HEAD_BYTES)
        f.seek(0, os.SEEK_END)
        size = f.tell()
        f.seek(max(0, size - len(PNG_IEND)))
        tail = f.read()
    return parse_png_header(head, tail, path)


def check_frame_image(path: Path, kind: str, width: int, height: int) -> None:
    header = read_png_header(path)
    if (header.width, header.height) != (width, height):
        raise UserError(f"frame image is {header.width}x{header.height}, camera.json says "
                        f"{width}x{height}: {path}")
    if kind == "rgb":
        if header.bit_depth != 8 or header.colour_type not in (_PNG_RGB, _PNG_RGBA):
            raise UserError(f"colour image is not 8-bit RGB (bit depth {header.bit_depth}, "
                            f"colour type {header.colour_type}): {path}")
    elif header.bit_depth != 16 or header.colour_type != _PNG_GRAY:
        raise UserError(f"{kind} image is not 16-bit grayscale (bit depth {header.bit_depth}, "
                        f"colour type {header.colour_type}): {path}")


# ---------------------------------------------------------------------------------------------
# Sources: the datasets, their sequences and the frames to sample


@dataclass(frozen=True)
class FrameRef:
    position: int  # row in rgb.txt
    index: int  # frame number (frames.jsonl "index"), used in the crop name
    rgb: Path
    depth: Path
    instance: Path
    pose: np.ndarray
    lighting: object


@dataclass(frozen=True)
class SequenceSource:
    scene: int
    name: str
    number: int
    width: int
    height: int
    k: np.ndarray
    depth_scale: float
    frames: tuple[FrameRef, ...]  # the sampled frames only


@dataclass(frozen=True)
class SceneSource:
    index: int
    dataset: SceneDataset
    identities: tuple[Identity, ...]
    aabbs: dict[int, tuple[np.ndarray, np.ndarray]]  # instance id -> world AABB
    sequences: tuple[SequenceSource, ...]


def open_sequence_checked(dataset: SceneDataset, name: str) -> Sequence:
    """The sequence `name` of `dataset`, once its folder lies inside the dataset and its
    frames.jsonl lists every frame of rgb.txt."""
    inside_dataset(dataset.folder / name, dataset.folder, "sequence folder")
    try:
        seq = open_sequence(dataset.folder / name)
    except json.JSONDecodeError:
        raise UserError(f"corrupt frames.jsonl in {dataset.folder / name}") from None
    if not (seq.folder / "frames.jsonl").is_file():
        raise UserError(f"missing frames.jsonl in {seq.folder} (not a simgen sequence?)")
    if len(seq.frames) != len(seq):
        raise UserError(f"frames.jsonl lists {len(seq.frames)} frames, rgb.txt {len(seq)}: "
                        f"{seq.folder}")
    return seq


def sample_sequence(seq: Sequence, scene_index: int, frame_step: int) -> SequenceSource:
    frames = []
    for i in range(0, len(seq), frame_step):
        record = seq.frames[i]
        index = int(record.get("index", i))
        frames.append(FrameRef(
            position=i, index=index, rgb=seq.folder / seq.rgb_files[i],
            depth=seq.folder / seq.depth_files[i],
            instance=seq.folder / "instance" / Path(seq.rgb_files[i]).name,
            pose=seq.poses[i], lighting=record.get("lighting")))
    if frames and frames[-1].index > 999_999:
        raise UserError(f"frame index {frames[-1].index} does not fit the crop name: {seq.folder}")
    cam = seq.camera
    return SequenceSource(scene=scene_index, name=seq.name, number=sequence_number(seq.name),
                          width=cam.width, height=cam.height, k=cam.k,
                          depth_scale=cam.depth_scale, frames=tuple(frames))


def check_sampled_frames(seq: SequenceSource, root: Path) -> None:
    """Every sampled frame file of `seq` inside the dataset `root`, with a sound PNG header."""
    for frame in seq.frames:
        for kind, path in (("rgb", frame.rgb), ("depth", frame.depth), ("instance", frame.instance)):
            inside_dataset(path, root)
            check_frame_image(path, kind, seq.width, seq.height)


def open_datasets(datasets: list[Path], frame_step: int) -> list[SceneSource]:
    """Open and check every dataset (scene.json, sequences, the headers of the frames sampled every
    `frame_step`-th); no decoding. Identities get pids 1, 2, ... in the order given."""
    if not datasets:
        raise UserError("no dataset given")
    if len(datasets) > 10_000:
        raise UserError(f"at most 10000 datasets fit the crop name, got {len(datasets)}")
    resolved = [Path(d).resolve() for d in datasets]
    for n, path in enumerate(resolved):
        if path in resolved[:n]:
            raise UserError(f"dataset given twice: {datasets[n]}")
    sources, next_pid = [], 1
    for scene_index, folder in enumerate(resolved):
        dataset = open_scene(folder)
        identities = scene_identities(dataset.scene, scene_index, next_pid, folder)
        next_pid += len(identities)
        if next_pid - 1 > MAX_PID:
            raise UserError(f"more than {MAX_PID} instances in all: the pid has five digits")
        aabbs = {inst["id"]: parse_aabb(inst["aabb"], f"instance {inst['id']} in {folder}")
                 for inst in dataset.scene["instances"]}
        sequences = []
        for name in dataset.sequence_names:
            sequence_number(name)
            seq = sample_sequence(open_sequence_checked(dataset, name), scene_index, frame_step)
            check_sampled_frames(seq, folder)
            sequences.append(seq)
        sources.append(SceneSource(scene_index, dataset, tuple(identities), aabbs,
                                   tuple(sequences)))
    scales = sorted({seq.depth_scale for src in sources for seq in src.sequences})
    if len(scales) > 1:
        # Depth crops keep the raw 16-bit values, so one set needs one scale.
        raise UserError(f"datasets disagree in depth_scale ({', '.join(map(str, scales))}); "
                        "export them separately")
    return sources


def check_market_limits(sources: list[SceneSource]) -> None:
    """Market-1501's loaders accept pids 0..1501 and cameras c1..c6 only."""
    for src in sources:
        for seq in src.sequences:
            if seq.number + 1 > MARKET_MAX_CAMERA:
                raise UserError(f"--format market: {seq.name} in {src.dataset.folder} would be camera "
                                f"c{seq.number + 1}, but Market-1501 has cameras c1..c{MARKET_MAX_CAMERA} "
                                f"(seq_00..seq_{MARKET_MAX_CAMERA - 1:02d}); export without --format market")
    pids = [ident.pid for src in sources for ident in src.identities]
    if pids and max(pids) > MARKET_MAX_PID:
        raise UserError(f"--format market: {max(pids)} identities in all, but Market-1501 pids are "
                        f"1..{MARKET_MAX_PID}; export fewer datasets at once")


# ---------------------------------------------------------------------------------------------
# A consistent read: each scene's identity before the first read and after the last


def _stat_key(path: Path) -> tuple[int, int, int, int] | None:
    try:
        st = os.stat(path, follow_symlinks=False)
    except FileNotFoundError:
        return None
    return st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns


def scene_identity(folder: Path) -> tuple:
    """What tells one build of a scene folder from another: the folder itself (a build publishes
    by renaming its staging folder onto it, so a rebuild, or one being published, is another
    folder or none), its build marker's file and the sha256 of its scene.json."""
    folder = Path(folder)
    from simgen.errors import UserError
    from simgen.io.dataset_paths import JSON_FILE_LIMIT, read_regular_bytes

    try:
        digest = hashlib.sha256(read_regular_bytes(folder / "scene.json", JSON_FILE_LIMIT,
                                                   "scene.json")).hexdigest()
    except (OSError, UserError):  # missing or not a regular file: open_scene says which
        digest = None
    inode = _stat_key(folder)
    return (inode[:2] if inode else None, _stat_key(folder / BUILD_MARKER), digest)


def source_snapshot(folders: list[Path]) -> dict[Path, tuple]:
    """scene_identity of every scene folder, to compare before and after reading them."""
    return {Path(folder): scene_identity(folder) for folder in folders}


def check_unchanged(before: dict[Path, tuple]) -> None:
    """UserError naming the first scene folder whose identity is not what `before` recorded: it
    was rebuilt or replaced while the export read it, so the crops may mix two builds."""
    for folder, identity in before.items():
        if scene_identity(folder) != identity:
            raise UserError(f"dataset {folder} changed while it was read (rebuilt or replaced "
                            "meanwhile): nothing written; rerun once its build has finished")
