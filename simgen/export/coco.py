"""`simgen export coco OUT`: COCO instance annotations of a built scene, one JSON per sequence.

    OUT/coco/seq_XX.json   (or --out DIR/seq_XX.json)

Each file is a COCO "instances" file: `images` (one per frame, file_name rgb/NNNNNN.png relative
to the sequence folder OUT/seq_XX), `categories` (the catalog's furniture classes, sorted by name,
ids from 1), `annotations` (one per visible instance per frame: a compressed RLE mask equal to the
instance PNG, area = its pixel count = frames.jsonl's "visible" count, bbox [x, y, w, h] in pixel
edges, iscrowd 0, and simgen's instance id as `instance_id`, a track id across frames).
docs/formats.md ("COCO export") has every field.

The RLE encoder is COCO's own algorithm (column-major runs starting with background, then
pycocotools' 6-bit ASCII compression), so pycocotools is not needed to write the files.

A sequence folder or a frame file that links outside the dataset folder is refused in one line
naming it, before anything is written (simgen.io.dataset_paths, the policy of every reader).
One export writes a folder at a time (OUT/.lock, simgen.io.staging.output_lock): another one
meanwhile exits 2 naming the first's pid.
"""

from __future__ import annotations

from pathlib import Path

from simgen.errors import UserError
from simgen.export import export_format
from simgen.io.dataset_paths import inside_dataset

COCO_WRITER = "simgen coco export"  # how the output lock's messages name this writer

# ---------------------------------------------------------------------------------------------
# RLE (pure functions of arrays)


def mask_runs(mask) -> list[int]:
    """Run lengths of a binary (H, W) mask in column-major order, starting with a (possibly
    empty) run of zeros: COCO's uncompressed RLE counts."""
    import numpy as np

    flat = np.asarray(mask, dtype=bool).ravel(order="F")
    if flat.size == 0:
        return []
    change = np.flatnonzero(flat[1:] != flat[:-1]) + 1
    bounds = np.concatenate([[0], change, [flat.size]])
    runs = np.diff(bounds).tolist()
    return [0, *runs] if flat[0] else runs


def compress_runs(runs: list[int]) -> str:
    """pycocotools' rleToString: each count (minus the count two before it, from the fourth
    on) as little-endian 5-bit groups with a continuation bit, offset by 48 into ASCII."""
    out = []
    for i, count in enumerate(runs):
        x = int(count) - (int(runs[i - 2]) if i > 2 else 0)
        more = True
        while more:
            c = x & 0x1F
            x >>= 5
            more = x != -1 if c & 0x10 else x != 0
            if more:
                c |= 0x20
            out.append(chr(c + 48))
    return "".join(out)


def decompress_runs(text: str) -> list[int]:
    """The inverse of compress_runs (pycocotools' rleFrString)."""
    runs: list[int] = []
    p = 0
    while p < len(text):
        x, k, more = 0, 0, True
        while more:
            c = ord(text[p]) - 48
            x |= (c & 0x1F) << (5 * k)
            more = bool(c & 0x20)
            p += 1
            k += 1
            if not more and c & 0x10:
                x |= -1 << (5 * k)
        if len(runs) > 2:
            x += runs[-2]
        runs.append(x)
    return runs


def encode_mask(mask) -> dict:
    """COCO compressed RLE of a binary (H, W) mask: {"size": [H, W], "counts": str}."""
    import numpy as np

    m = np.asarray(mask)
    return {"size": [int(m.shape[0]), int(m.shape[1])], "counts": compress_runs(mask_runs(m))}


def decode_mask(rle: dict):
    """(H, W) uint8 mask of a compressed RLE (for checks; pycocotools' decode does the same)."""
    import numpy as np

    h, w = rle["size"]
    flat = np.zeros(h * w, np.uint8)
    pos, value = 0, 0
    for run in decompress_runs(rle["counts"]):
        flat[pos:pos + run] = value
        pos += run
        value ^= 1
    return flat.reshape((h, w), order="F")


def instance_rle(ids, instance_id: int, box: tuple[int, int, int, int]) -> dict:
    """RLE of one instance of an id image, computed on the columns of its box only."""
    h, w = ids.shape
    x0, _, x1, _ = box
    runs = mask_runs(ids[:, x0:x1] == instance_id)  # starts with zeros, ends with any
    runs[0] += x0 * h
    tail = (w - x1) * h
    if tail:
        if len(runs) % 2 == 0:  # the last run is ones: background follows
            runs.append(tail)
        else:
            runs[-1] += tail
    return {"size": [int(h), int(w)], "counts": compress_runs(runs)}


# ---------------------------------------------------------------------------------------------
# The COCO files


def categories(scene: dict) -> list[dict]:
    """The catalog's classes sorted by name (ids 1..n), then any other class in scene.json."""
    from simgen.catalog import CLASSES

    names = sorted(CLASSES)
    extra = sorted({str(i.get("class")) for i in scene.get("instances", [])} - set(names))
    return [{"id": n + 1, "name": name, "supercategory": "furniture"}
            for n, name in enumerate(names + extra)]


def sequence_coco(dataset, name: str, category_ids: dict[str, int], classes: dict[int, str],
                  cats: list[dict], progress: bool) -> dict:
    """The COCO dict of one sequence; checks every mask against frames.jsonl's pixel counts."""
    from simgen import __version__
    from simgen.export.reid_crops import mask_boxes
    from simgen.io.progress import progress_bar

    inside_dataset(dataset.folder / name, dataset.folder, "sequence folder")
    seq = dataset.sequence(name)
    images, annotations = [], []
    for i in progress_bar(range(len(seq)), desc=f"coco {name}", unit="frame", disable=not progress):
        for stream in ("rgb", "depth", "instance"):  # the files the annotations name
            inside_dataset(seq.stream_path(stream, i), dataset.folder)
        record = seq.frames[i] if i < len(seq.frames) else {}
        index = int(record.get("index", i))
        ids = seq.instance(i)
        if ids.shape != (seq.camera.height, seq.camera.width):
            raise UserError(f"instance mask is {ids.shape[1]}x{ids.shape[0]}, camera.json says "
                            f"{seq.camera.width}x{seq.camera.height}: {seq.folder} frame {i}")
        image_id = index + 1
        images.append({"id": image_id, "file_name": seq.rgb_files[i],
                       "depth_file_name": seq.depth_files[i],
                       "instance_file_name": f"instance/{Path(seq.rgb_files[i]).name}",
                       "width": seq.camera.width, "height": seq.camera.height,
                       "frame": index, "timestamp": float(seq.timestamps[i])})
        visible = record.get("visible")
        found = mask_boxes(ids)
        if isinstance(visible, dict):
            counts = {int(k): int(v) for k, v in visible.items()}
            got = {m.instance_id: m.pixels for m in found}
            if counts != got:
                raise UserError(f"frames.jsonl 'visible' disagrees with the instance mask of "
                                f"frame {index} in {seq.folder} (pixel counts per id)")
        for m in found:
            if m.instance_id not in classes:
                raise UserError(f"instance mask has id {m.instance_id}, which scene.json does "
                                f"not list: {seq.folder} frame {index}")
            b = m.box
            annotations.append({
                "id": len(annotations) + 1, "image_id": image_id,
                "category_id": category_ids[classes[m.instance_id]],
                "segmentation": instance_rle(ids, m.instance_id, (b.x0, b.y0, b.x1, b.y1)),
                "area": m.pixels, "bbox": [b.x0, b.y0, b.width, b.height], "iscrowd": 0,
                "instance_id": m.instance_id})
    return {
        "info": {"description": f"simgen scene {dataset.folder.name}, sequence {name}",
                 "version": __version__, "simgen_scene_seed": dataset.scene.get("seed"),
                 "image_root": f"the sequence folder {name}/"},
        "licenses": [],
        "images": images,
        "annotations": annotations,
        "categories": cats,
    }


def export_coco(dataset_folder: Path, out: Path | None = None, *, overwrite: bool = False,
                progress: bool = True) -> dict:
    """Write OUT/coco/seq_XX.json (or `out`/seq_XX.json) for every sequence; returns a summary.
    One writer of the folder at a time (simgen.io.staging.output_lock, OUT/.lock)."""
    from simgen.io.dataset import open_scene
    from simgen.io.staging import output_lock

    dataset = open_scene(Path(dataset_folder))
    out = Path(out) if out is not None else dataset.folder / "coco"
    if out.exists() and not out.is_dir():
        raise UserError(f"--out: {out} exists and is not a folder")
    targets = [out / f"{name}.json" for name in dataset.sequence_names]
    _check_targets(targets, overwrite)
    with output_lock(out, COCO_WRITER):
        _check_targets(targets, overwrite)  # again: another writer may have finished meanwhile
        cats = categories(dataset.scene)
        category_ids = {c["name"]: c["id"] for c in cats}
        classes = {int(i["id"]): str(i["class"]) for i in dataset.scene["instances"]}
        # Everything is computed (and checked) before anything is written.
        files = {path: sequence_coco(dataset, name, category_ids, classes, cats, progress)
                 for path, name in zip(targets, dataset.sequence_names, strict=True)}
        _write_files(files)
    return {"out": str(out), "files": [p.name for p in files],
            "images": sum(len(d["images"]) for d in files.values()),
            "annotations": sum(len(d["annotations"]) for d in files.values())}


def _check_targets(targets: list[Path], overwrite: bool) -> None:
    existing = [p for p in targets if p.exists()]
    if existing and not overwrite:
        raise UserError(f"output exists: {existing[0]} (use --overwrite to replace it)")


def _write_files(files: dict[Path, dict]) -> None:
    """Write each COCO file atomically; when one fails, those this call wrote new are removed
    (a file it replaced is left replaced: the old one is gone)."""
    from simgen.io.atomic import write_json_atomic

    new = [path for path in files if not path.exists()]
    try:
        for path, data in files.items():
            write_json_atomic(path, data, separators=(",", ":"))
    except BaseException:
        for path in new:
            path.unlink(missing_ok=True)
        raise


@export_format("coco", help="COCO instance annotations, one JSON per sequence",
               out_help="folder for seq_XX.json (default OUT/coco)")
def write_coco(dataset: Path, out: Path | None, *, overwrite: bool, progress: bool) -> str:
    """`simgen export coco`: export_coco, and the line it prints."""
    summary = export_coco(dataset, out, overwrite=overwrite, progress=progress)
    return (f"COCO annotations {summary['out']}: {', '.join(summary['files'])}; "
            f"{summary['images']} images, {summary['annotations']} instance masks")
