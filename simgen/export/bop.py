"""`simgen export bop OUT`: a built scene in the BOP format (bop_toolkit's "scenewise" layout),
the benchmark format of 6D object pose estimation:

    BOP/camera.json                        the camera (fx fy cx cy width height depth_scale)
    BOP/models/obj_NNNNNN.ply              one model per object, mm, vertex normals and colours
    BOP/models/models_info.json            diameter, min_x/y/z, size_x/y/z per obj_id (mm)
    BOP/train/SSSSSS/                      one BOP scene per sequence (seq_XX: scene XX)
      rgb/IIIIII.png  depth/IIIIII.png     the sequence's frames (hard links, or copies)
      mask/IIIIII_GGGGGG.png               the amodal mask of annotation GGGGGG (255 inside)
      mask_visib/IIIIII_GGGGGG.png         its visible part (the instance mask)
      scene_camera.json scene_gt.json scene_gt_info.json
    BOP/simgen_ids.json                    obj_id -> model, material, variation; gt_id -> instance

(default BOP = OUT/bop). What an obj_id is: simgen.export.bop_models. The annotations of an
image are the instances of its frames.jsonl `amodal` record (every instance drawn alone with a
pixel in the image, fully occluded ones included), gt_id 0.. in ascending instance id; the
masks come from the build's amodal stream, so a build without it is refused (rebuild with
`--streams amodal`). docs/formats.md ("BOP export") has every field and unit.

The export is written into a hidden `.BOP.partialPID` folder beside BOP (marked as simgen's by
STAGE_MARKER) and renamed onto BOP when complete; an error leaves nothing. BOP that exists is
replaced only with --overwrite, and only when it is a BOP export simgen wrote (its
simgen_ids.json says so): it is moved to `.BOP.oldPID` first and removed after. One writer of
BOP at a time (simgen.io.staging.file_output_lock, `.BOP.lock` beside it): another one meanwhile
exits 2 naming the first's pid. What a killed writer left is dealt with by the next one: its
marked staging folder removed, and its old export put back where BOP is missing (it died
between the two renames) or removed.
"""

from __future__ import annotations

import os
import re
import shutil
from pathlib import Path
from typing import TYPE_CHECKING

from simgen.errors import UserError
from simgen.export import export_format
from simgen.export.bop_models import MM_PER_M, BopObject, bop_json_text

if TYPE_CHECKING:
    import numpy as np

SPLIT = "train"  # bop_toolkit's "train_pbr" means JPEG colour images; simgen's are PNG
MAPPING_FILE = "simgen_ids.json"
MAPPING_FORMAT = "simgen-bop/1"
NO_BOX = [-1, -1, -1, -1]  # bop_toolkit's box of an annotation with no visible pixel
BOP_WRITER = "simgen bop export"  # how the output lock's messages name this writer
STAGE_MARKER = ".simgen-bop"  # in every folder the export makes: "simgen made this"
STAGE_MARKER_TEXT = "simgen-bop-export/1\n"


# ---------------------------------------------------------------------------------------------
# Geometry and per-annotation numbers (pure functions of arrays)


def world_to_camera_mm(pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """R_w2c and t_w2c (mm) of a camera-to-world pose (metres)."""
    import numpy as np

    r = np.asarray(pose, dtype=np.float64)[:3, :3].T
    return r, -r @ np.asarray(pose, dtype=np.float64)[:3, 3] * MM_PER_M


def model_to_camera_mm(pose: np.ndarray, object_pose: np.ndarray, centre_m: np.ndarray
                       ) -> tuple[np.ndarray, np.ndarray]:
    """R_m2c and t_m2c (mm) of a BOP model (simgen's object frame moved to its box centre
    `centre_m`) posed by `object_pose` (object-to-world), seen from the camera-to-world `pose`."""
    import numpy as np

    r_w2c, t_w2c = world_to_camera_mm(pose)
    obj = np.asarray(object_pose, dtype=np.float64)
    r = r_w2c @ obj[:3, :3]
    return r, r_w2c @ (obj[:3, :3] @ centre_m + obj[:3, 3]) * MM_PER_M + t_w2c


def mask_box(mask: np.ndarray) -> list[int]:
    """bop_toolkit's calc_2d_bbox of a mask's pixels: [x_min, y_min, x_max - x_min,
    y_max - y_min] (its width and height are the spans between pixel centres)."""
    import numpy as np

    ys, xs = np.nonzero(mask)
    return [int(xs.min()), int(ys.min()), int(xs.max() - xs.min()), int(ys.max() - ys.min())]


def gt_info(amodal: np.ndarray, visible: np.ndarray, depth_valid: np.ndarray) -> dict:
    """scene_gt_info.json's entry of one annotation: its amodal and visible masks and where the
    depth image has a reading. Both boxes are [-1, -1, -1, -1] when nothing is visible, as
    bop_toolkit's calc_gt_info writes them."""
    import numpy as np

    px_all = int(np.count_nonzero(amodal))
    px_visib = int(np.count_nonzero(visible))
    return {"bbox_obj": mask_box(amodal) if px_visib else NO_BOX,
            "bbox_visib": mask_box(visible) if px_visib else NO_BOX,
            "px_count_all": px_all,
            "px_count_valid": int(np.count_nonzero(amodal & depth_valid)),
            "px_count_visib": px_visib,
            "visib_fract": px_visib / px_all if px_all else 0.0}


def camera_entry(camera, pose: np.ndarray, depth_scale_mm: float) -> dict:
    """scene_camera.json's entry of one image."""
    r, t = world_to_camera_mm(pose)
    return {"cam_K": [float(v) for v in camera.k.ravel()], "depth_scale": depth_scale_mm,
            "cam_R_w2c": [float(v) for v in r.ravel()], "cam_t_w2c": [float(v) for v in t]}


def mask_png(mask: np.ndarray) -> bytes:
    """An 8-bit grey PNG of a mask, 255 inside."""
    import numpy as np

    from simgen.io.png import deflate_runs, encode_png

    return encode_png(np.asarray(mask, dtype=np.uint8) * np.uint8(255), deflate_runs)


# ---------------------------------------------------------------------------------------------
# Reading the build (every file a regular file inside the dataset: simgen.io.dataset_paths,
# simgen.export.viewer's checked reads)


def require_amodal(dataset) -> None:
    """A UserError naming the fix when a sequence lacks the amodal stream (BOP's mask/), or
    naming a sequence folder that links outside the dataset."""
    from simgen.io.dataset_paths import inside_dataset

    for name in dataset.sequence_names:
        inside_dataset(dataset.folder / name, dataset.folder, "sequence folder")
        seq = dataset.sequence(name)
        if not seq.has_stream("amodal") or any("amodal" not in f for f in seq.frames) \
                or len(seq.frames) != len(seq):
            raise UserError(f"{seq.folder} has no amodal masks (BOP's mask/ needs them): rebuild "
                            f"it with `simgen build ... --streams amodal`")


def read_amodal(seq, i: int, ids: list[int]) -> np.ndarray:
    """Frame i's amodal masks (K, H, W) bool, checked: K = len(ids), each mask's pixels equal to
    frames.jsonl's count."""
    import numpy as np

    from simgen.export.viewer import FRAME_SLACK_BYTES, decode_frame, read_frame_bytes

    cam = seq.camera
    path = seq.stream_path("amodal", i)
    rows = max(len(ids), 1) * cam.height
    data = read_frame_bytes(path, seq.folder.parent, 2 * rows * (cam.width + 1) + FRAME_SLACK_BYTES)
    grey = decode_frame(data, path, "amodal", cam.width, rows)
    stack = (grey > 0).reshape(-1, cam.height, cam.width)[:len(ids)]
    counts = seq.frames[i]["amodal"]
    for k, inst_id in enumerate(ids):
        if int(np.count_nonzero(stack[k])) != int(counts[str(inst_id)]):
            raise UserError(f"amodal mask of instance {inst_id} disagrees with frames.jsonl's "
                            f"'amodal' count: {path}")
    return stack


def place_frame_file(source: Path, data: bytes, target: Path) -> None:
    """`target` the same bytes as the checked `data` read from `source`: a hard link when the
    two are on one filesystem and the link holds those bytes, a copy otherwise."""
    from simgen.io.atomic import atomic_path

    with atomic_path(target) as tmp:
        try:
            os.link(source.resolve(), tmp)
            if tmp.read_bytes() == data:
                return
            tmp.unlink()
        except OSError:
            pass
        tmp.write_bytes(data)


# ---------------------------------------------------------------------------------------------
# Writing


def write_models(folder: Path, objects: dict[tuple, BopObject], instances: dict[int, dict]
                 ) -> None:
    """models/obj_NNNNNN.ply and models/models_info.json; sets each object's centre_m."""
    from simgen.export.bop_models import model_arrays, model_info, object_mesh, ply_bytes
    from simgen.io.atomic import write_bytes_atomic, write_text_atomic

    folder.mkdir()
    info = {}
    for obj in objects.values():
        points, normals, colours, faces, obj.centre_m = model_arrays(
            object_mesh(instances[obj.instances[0]]))
        comments = (f"simgen model {obj.model} material {obj.material}",)
        write_bytes_atomic(folder / f"obj_{obj.obj_id:06d}.ply",
                           ply_bytes(points, normals, colours, faces, comments))
        info[obj.obj_id] = model_info(points)
    write_text_atomic(folder / "models_info.json", bop_json_text(info))


def write_image(seq, i: int, scene_dir: Path, obj_of: dict[int, BopObject],
                instances: dict[int, dict]) -> tuple[int, dict, list, list, list[int]]:
    """One frame as BOP image im_id: its rgb, depth and masks written; returns im_id and its
    scene_camera, scene_gt and scene_gt_info entries and the instance id of each gt_id."""
    import numpy as np

    from simgen.export.viewer import read_frame
    from simgen.io.atomic import write_bytes_atomic

    record = seq.frames[i]
    im_id = int(record.get("index", i))
    rgb_data, _ = read_frame(seq, "rgb", i)
    depth_data, depth = read_frame(seq, "depth", i)
    ids = read_frame(seq, "instance", i)[1]
    place_frame_file(seq.stream_path("rgb", i), rgb_data, scene_dir / "rgb" / f"{im_id:06d}.png")
    place_frame_file(seq.stream_path("depth", i), depth_data,
                     scene_dir / "depth" / f"{im_id:06d}.png")
    gt_ids = sorted(int(k) for k in record["amodal"])
    unknown = [g for g in gt_ids if g not in obj_of]
    if unknown:
        raise UserError(f"frames.jsonl's amodal has instance {unknown[0]}, which scene.json does "
                        f"not list: {seq.folder} frame {im_id}")
    stack = read_amodal(seq, i, gt_ids)
    gts, infos = [], []
    for gt_id, (inst_id, amodal) in enumerate(zip(gt_ids, stack, strict=True)):
        visible = ids == inst_id
        if np.any(visible & ~amodal):
            raise UserError(f"instance {inst_id}'s visible pixels lie outside its amodal mask: "
                            f"{seq.folder} frame {im_id}")
        obj = obj_of[inst_id]
        r, t = model_to_camera_mm(seq.poses[i], np.asarray(instances[inst_id]["pose"]),
                                  obj.centre_m)
        gts.append({"cam_R_m2c": [float(v) for v in r.ravel()],
                    "cam_t_m2c": [float(v) for v in t], "obj_id": obj.obj_id})
        infos.append(gt_info(amodal, visible, depth > 0))
        name = f"{im_id:06d}_{gt_id:06d}.png"
        write_bytes_atomic(scene_dir / "mask" / name, mask_png(amodal))
        write_bytes_atomic(scene_dir / "mask_visib" / name, mask_png(visible))
    camera = camera_entry(seq.camera, seq.poses[i], MM_PER_M / seq.camera.depth_scale)
    return im_id, camera, gts, infos, gt_ids


def write_scene(seq, scene_dir: Path, obj_of: dict[int, BopObject], instances: dict[int, dict],
                progress: bool) -> dict:
    """One sequence as a BOP scene folder; returns its simgen_ids.json entry."""
    from simgen.io.atomic import write_text_atomic
    from simgen.io.progress import progress_bar

    for sub in ("rgb", "depth", "mask", "mask_visib"):
        (scene_dir / sub).mkdir(parents=True)
    cameras, gts, infos, gt_instances = {}, {}, {}, {}
    for i in progress_bar(range(len(seq)), desc=f"bop {seq.name}", unit="frame", disable=not progress):
        im_id, cameras[im_id], gts[im_id], infos[im_id], gt_instances[im_id] = write_image(
            seq, i, scene_dir, obj_of, instances)
    for name, content in (("scene_camera", cameras), ("scene_gt", gts), ("scene_gt_info", infos)):
        write_text_atomic(scene_dir / f"{name}.json", bop_json_text(content))
    return {"sequence": seq.name, "images": len(cameras),
            "annotations": sum(len(g) for g in gts.values()),
            "gt_instances": {str(k): v for k, v in sorted(gt_instances.items())}}


def scene_id(name: str, position: int) -> int:
    """A sequence's BOP scene id: XX of seq_XX (its position among the sequences otherwise)."""
    tail = name.removeprefix("seq_")
    return int(tail) if tail.isdigit() else position


def mapping(dataset, objects: dict[tuple, BopObject], scenes: dict[int, dict]) -> dict:
    """simgen_ids.json: how the export's ids map back to the build."""
    from simgen import __version__

    return {"format": MAPPING_FORMAT, "simgen_version": __version__,
            "source": str(dataset.folder.resolve()), "scene_seed": dataset.scene.get("seed"),
            "split": SPLIT,
            "objects": {str(o.obj_id): {"model": o.model, "material": o.material,
                                        "variation": o.variation, "class": o.cls,
                                        "instances": o.instances,
                                        "origin_in_object_frame_m": [float(c) for c in o.centre_m]}
                        for o in objects.values()},
            "scenes": {str(k): v for k, v in sorted(scenes.items())}}


def write_bop(dataset, stage: Path, progress: bool) -> dict:
    """The whole export into the (new) folder `stage`; returns simgen_ids.json's content."""
    from simgen.export.bop_models import object_key, scene_objects
    from simgen.io.atomic import write_json_atomic

    instances = dataset.instances()
    objects = scene_objects(list(instances.values()))
    obj_of = {inst_id: objects[object_key(inst)] for inst_id, inst in instances.items()}
    stage.mkdir()
    (stage / STAGE_MARKER).write_text(STAGE_MARKER_TEXT)
    write_models(stage / "models", objects, instances)
    first = dataset.sequence(dataset.sequence_names[0]).camera
    write_json_atomic(stage / "camera.json", {
        "cx": first.cx, "cy": first.cy, "depth_scale": MM_PER_M / first.depth_scale,
        "fx": first.fx, "fy": first.fy, "height": first.height, "width": first.width},
        indent=2, sort_keys=True)
    scenes = {}
    for position, name in enumerate(dataset.sequence_names):
        sid = scene_id(name, position)
        scenes[sid] = write_scene(dataset.sequence(name), stage / SPLIT / f"{sid:06d}", obj_of,
                                  instances, progress)
    content = mapping(dataset, objects, scenes)
    write_json_atomic(stage / MAPPING_FILE, content, indent=1)
    return content


# ---------------------------------------------------------------------------------------------
# The output folder


def is_bop_export(folder: Path) -> bool:
    """True for a folder (not a link) whose simgen_ids.json is a simgen BOP export's."""
    import json

    path = folder / MAPPING_FILE
    if folder.is_symlink() or not folder.is_dir() or path.is_symlink() or not path.is_file():
        return False
    try:
        return json.loads(path.read_text()).get("format") == MAPPING_FORMAT
    except (OSError, ValueError, AttributeError):
        return False


def check_out(out: Path, dataset_folder: Path, overwrite: bool) -> None:
    """A UserError when `out` may not be written: the dataset itself, a folder holding it or one
    of its sequences, an existing path without --overwrite, or one that is no BOP export."""
    real, data = out.resolve(), dataset_folder.resolve()
    inside = real.relative_to(data).parts if real.is_relative_to(data) else ()
    if data.is_relative_to(real) or (inside and inside[0].startswith("seq_")):
        raise UserError(f"--out: {out} would overwrite the dataset {dataset_folder}; "
                        f"choose a folder beside it or its default {dataset_folder / 'bop'}")
    if out.exists() or out.is_symlink():
        if not overwrite:
            raise UserError(f"output exists: {out} (use --overwrite to replace it)")
        if not is_bop_export(out):
            raise UserError(f"--overwrite replaces only a BOP export simgen wrote, and {out} has "
                            f"no simgen {MAPPING_FILE}: remove it yourself or choose another --out")


def publish(stage: Path, out: Path) -> None:
    """Rename the complete `stage` onto `out`, an old export moved aside first and removed."""
    old = out.parent / f".{out.name}.old{os.getpid()}"
    if out.exists():
        out.rename(old)
    try:
        stage.rename(out)
    except BaseException:
        if old.exists() and not out.exists():
            old.rename(out)
        raise
    shutil.rmtree(old, ignore_errors=True)


def _has_stage_marker(folder: Path) -> bool:
    marker = folder / STAGE_MARKER
    try:
        return not marker.is_symlink() and marker.is_file() and marker.read_text() == STAGE_MARKER_TEXT
    except (OSError, UnicodeDecodeError):
        return False


def clean_leftovers(out: Path) -> list[Path]:
    """What killed writers of `out` left beside it, dealt with (module docstring): folders named
    `.OUT.partialPID` or `.OUT.oldPID` of a pid that no longer runs, the first holding
    STAGE_MARKER, the second a BOP export simgen wrote. Any other name, a link, or a folder
    without those marks stays. Returns the folders removed or put back."""
    from simgen.io.staging import dead_writers_leftovers

    pattern = re.compile(rf"\.{re.escape(out.name)}\.(?P<kind>partial|old)(?P<pid>[1-9][0-9]*)")
    dealt = []
    for path, match in dead_writers_leftovers(out, pattern, "folder"):
        if match["kind"] == "partial" and _has_stage_marker(path):
            shutil.rmtree(path)
        elif match["kind"] == "old" and is_bop_export(path):
            if out.exists() or out.is_symlink():
                shutil.rmtree(path)
            else:
                path.rename(out)
        else:
            continue
        dealt.append(path)
    return dealt


def export_bop(dataset_folder: Path, out: Path | None = None, *, overwrite: bool = False,
               progress: bool = True) -> dict:
    """Write the BOP export of a built scene to `out` (default DATASET/bop); returns a summary.
    One writer of `out` at a time (simgen.io.staging.file_output_lock)."""
    from simgen.io.dataset import open_scene
    from simgen.io.staging import file_output_lock

    dataset = open_scene(Path(dataset_folder))
    out = Path(out) if out is not None else dataset.folder / "bop"
    check_out(out, dataset.folder, overwrite)
    require_amodal(dataset)
    out.parent.mkdir(parents=True, exist_ok=True)
    with file_output_lock(out, BOP_WRITER):
        clean_leftovers(out)
        check_out(out, dataset.folder, overwrite)  # again, now that no other writer runs
        content = _write_staged(dataset, out, progress)
    scenes = content["scenes"].values()
    return {"out": str(out), "objects": len(content["objects"]), "scenes": len(scenes),
            "images": sum(s["images"] for s in scenes),
            "annotations": sum(s["annotations"] for s in scenes)}


def _write_staged(dataset, out: Path, progress: bool) -> dict:
    stage = out.parent / f".{out.name}.partial{os.getpid()}"
    if stage.exists() or stage.is_symlink():
        raise UserError(f"a staging folder of this process exists already: {stage}")
    try:
        content = write_bop(dataset, stage, progress)
        publish(stage, out)
    except BaseException:
        shutil.rmtree(stage, ignore_errors=True)
        raise
    return content


@export_format("bop", help="BOP 6D pose dataset: models (mm), one scene per sequence, amodal "
                           "and visible masks (needs a build with --streams amodal)",
               out_help="folder of the BOP dataset (default OUT/bop)")
def write_bop_export(dataset: Path, out: Path | None, *, overwrite: bool, progress: bool) -> str:
    """`simgen export bop`: export_bop, and the line it prints."""
    s = export_bop(dataset, out, overwrite=overwrite, progress=progress)
    return (f"BOP dataset {s['out']}: {s['objects']} objects in models/, {s['scenes']} scenes in "
            f"{SPLIT}/, {s['images']} images, {s['annotations']} annotations")
