"""`simgen stats OUT...`: dataset statistics of built scenes, as in the paper's Table 1 (sequence
count, mean sequence length, classes, mean instances per class) plus instances per room, the share
of frames that show enough objects to localize from, and the share of instances with a same-model
twin. A table on stdout, or JSON with `--json`.

Each OUT is one dataset (one row): a built scene (a folder holding scene.json) or a corpus (a
folder whose subfolders hold scene.json: `simgen build --scenes N`; hidden folders, such as an
interrupted build's staging folder, are skipped). With several OUTs a last row covers them all
(a scene two OUTs share counts once).

Definitions (every count is read from scene.json and each sequence's frames.jsonl):
- sequences: seq_* folders; mean length: frames per sequence (frames.jsonl records);
- classes: distinct instance classes; instances per class: instances / classes (Table 1's mean);
- instances per room: instances / rooms;
- frames with >= K objects: the share of frames whose `visible` map has at least K instances of
  at least P pixels each (K = --min-objects, 3: the localizer's minimum; P = --min-pixels, 400);
- twin share: the share of instances that have another instance of the same model in their scene.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import asdict, dataclass
from pathlib import Path

from simgen.errors import UserError

MIN_PIXELS = 400
MIN_OBJECTS = 3


@dataclass(frozen=True)
class SceneCounts:
    """What one scene contributes (sums, so scenes add up)."""

    rooms: int
    instances: int
    classes: frozenset[str]
    twins: int  # instances with a same-model twin in the scene
    sequence_frames: tuple[int, ...]  # frames per sequence
    frames_with_objects: int  # frames showing >= min_objects instances of >= min_pixels


@dataclass(frozen=True)
class DatasetStats:
    path: str
    scenes: int
    rooms: int
    sequences: int
    frames: int
    mean_sequence_length: float | None
    classes: int
    instances: int
    instances_per_class: float | None
    instances_per_room: float | None
    share_frames_min_objects: float | None
    share_twins: float | None


def _ratio(a: float, b: float) -> float | None:
    return a / b if b else None


def count_visible(record: dict, where: str, min_pixels: int) -> int:
    """How many instances a frames.jsonl record shows with at least `min_pixels` pixels."""
    visible = record.get("visible")
    if not isinstance(visible, dict):
        raise UserError(f"{where}: visible: expected an object of instance id -> pixels")
    n = 0
    for key, pixels in visible.items():
        if isinstance(pixels, bool) or not isinstance(pixels, int) or pixels < 0:
            raise UserError(f"{where}: visible.{key}: {pixels!r} is not a pixel count")
        n += pixels >= min_pixels
    return n


def scene_counts(folder: Path, min_pixels: int = MIN_PIXELS,
                 min_objects: int = MIN_OBJECTS) -> SceneCounts:
    from simgen.io.dataset import open_scene, read_frames_jsonl

    dataset = open_scene(folder)
    scene = dataset.scene
    rooms = scene.get("rooms")
    if not isinstance(rooms, list):
        raise UserError(f"{folder / 'scene.json'}: rooms: expected a list")
    instances = scene["instances"]
    for inst in instances:
        if not isinstance(inst.get("class"), str) or not isinstance(inst.get("model"), str):
            raise UserError(f"{folder / 'scene.json'}: instance {inst['id']}: class and model "
                            "must be strings")
    per_model = Counter(inst["model"] for inst in instances)
    lengths, good = [], 0
    for name in dataset.sequence_names:
        path = folder / name / "frames.jsonl"
        if not path.is_file():
            raise UserError(f"missing frames.jsonl in {folder / name}")
        records = read_frames_jsonl(path)
        if not records:
            raise UserError(f"frames.jsonl holds no frame record: {path}")
        lengths.append(len(records))
        good += sum(count_visible(r, f"{path} line {k + 1}", min_pixels) >= min_objects
                    for k, r in enumerate(records))
    return SceneCounts(rooms=len(rooms), instances=len(instances),
                       classes=frozenset(inst["class"] for inst in instances),
                       twins=sum(n for n in per_model.values() if n >= 2),
                       sequence_frames=tuple(lengths), frames_with_objects=good)


def scene_folders(path: Path) -> list[Path]:
    """The scenes of OUT: itself when it holds scene.json, else its subfolders that do (a corpus,
    sorted by name; hidden ones skipped)."""
    path = Path(path)
    if not path.is_dir():
        raise UserError(f"{path}: no such folder")
    if (path / "scene.json").is_file():
        return [path]
    from simgen.pipeline.corpus import scene_folders as corpus_scenes  # the one reading of a corpus

    scenes = corpus_scenes(path)
    if not scenes:
        raise UserError(f"{path}: not a built scene (no scene.json) nor a corpus (no subfolder "
                        "holding a scene.json)")
    return scenes


def combine(path: str, counts: list[SceneCounts]) -> DatasetStats:
    lengths = [n for c in counts for n in c.sequence_frames]
    classes = frozenset().union(*(c.classes for c in counts))
    instances = sum(c.instances for c in counts)
    rooms = sum(c.rooms for c in counts)
    frames = sum(lengths)
    return DatasetStats(
        path=path, scenes=len(counts), rooms=rooms, sequences=len(lengths), frames=frames,
        mean_sequence_length=_ratio(frames, len(lengths)), classes=len(classes),
        instances=instances, instances_per_class=_ratio(instances, len(classes)),
        instances_per_room=_ratio(instances, rooms),
        share_frames_min_objects=_ratio(sum(c.frames_with_objects for c in counts), frames),
        share_twins=_ratio(sum(c.twins for c in counts), instances))


def dataset_stats(paths: list[Path], min_pixels: int = MIN_PIXELS,
                  min_objects: int = MIN_OBJECTS) -> tuple[list[DatasetStats], DatasetStats | None]:
    """One row per path, and a row over all of them when there are several (None otherwise; a
    scene that two paths share, a corpus and one of its scenes, counts once there)."""
    counted: dict[Path, SceneCounts] = {}
    rows = []
    for path in paths:
        folders = [f.resolve() for f in scene_folders(path)]
        for f in folders:
            if f not in counted:
                counted[f] = scene_counts(f, min_pixels, min_objects)
        rows.append(combine(str(path), [counted[f] for f in folders]))
    total = combine("all", list(counted.values())) if len(paths) > 1 else None
    return rows, total


COLUMNS = (  # (field, header, format)
    ("path", "dataset", "{}"), ("scenes", "scenes", "{}"), ("sequences", "sequences", "{}"),
    ("mean_sequence_length", "mean seq. length", "{:.1f}"), ("classes", "classes", "{}"),
    ("instances", "instances", "{}"), ("instances_per_class", "instances/class", "{:.2f}"),
    ("instances_per_room", "instances/room", "{:.2f}"),
    ("share_frames_min_objects", "frames >= {k} objects", "{:.1%}"),
    ("share_twins", "with a twin", "{:.1%}"),
)


def format_table(rows: list[DatasetStats], min_objects: int, min_pixels: int) -> str:
    headers = [h.format(k=min_objects) for _, h, _ in COLUMNS]
    body = [["-" if getattr(r, f) is None else fmt.format(getattr(r, f)) for f, _, fmt in COLUMNS]
            for r in rows]
    widths = [max(len(x) for x in col) for col in zip(headers, *body, strict=True)]

    def line(cells):
        return "  ".join(c.ljust(w) if i == 0 else c.rjust(w)
                         for i, (c, w) in enumerate(zip(cells, widths, strict=True)))

    note = f"(objects: instances of >= {min_pixels} px in a frame)"
    return "\n".join([line(headers), *(line(b) for b in body), note])


def stats_document(rows: list[DatasetStats], total: DatasetStats | None, min_pixels: int,
                   min_objects: int) -> dict:
    """The statistics as `simgen stats --json` prints them."""
    doc = {"min_pixels": min_pixels, "min_objects": min_objects,
           "datasets": [asdict(r) for r in rows]}
    if total is not None:
        doc["total"] = asdict(total)
    return doc
