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
    R/.simgen-reid   simgen's marker ("simgen-reid-export/1"): this folder's export made it

Train and test identities are disjoint (instances are split, stratified by class). A test identity's
query crops come from the query sequences and its gallery crops from the others, so they differ in
viewpoint and lighting; one seen on one side only goes to the gallery as a distractor.

Before it writes anything, the export checks the headers of every sampled frame image (present,
complete, right size and bit depth: simgen.export.reid_sources). It writes into the hidden, locked
sibling folder .R.partial and renames that to R at the end, so an interrupted export never leaves
a folder that looks complete, and a second writer of R is refused naming the first; what a killed
export left (marked simgen's: simgen.export.reid_folders) is cleared by the next export to the
same place. A source rebuilt while the export reads it is an error, not a set mixing two builds.

The export's modules, each using only those above it:
    reid_format    crop names, splits, reading a set
    reid_crops     mask boxes, padding, the projected 3-D box
    reid_sources   opening and checking the built scenes
    reid_config    ReidExportConfig (the options) and the seed's check
    reid_extract   cutting the crops into the staging folder, moving them to their split
    reid_splits    identity splits and triplets (pure functions)
    reid_tables    crops.csv, triplets.csv, meta.json's content
    reid_folders   --out checks, the locked staging folder, the swap, killed exports
    reid           export_reid: the steps in order (this module)
"""

from __future__ import annotations

import time
from collections import Counter
from pathlib import Path

import numpy as np

from simgen.errors import UserError
from simgen.export.reid_config import (
    FORMATS,
    MAX_QUERY_SEQUENCES,
    SEED_RANGE,
    ReidExportConfig,
    check_seed,
)
from simgen.export.reid_extract import Crop, extract_crops, move_crops
from simgen.export.reid_folders import (
    check_output,
    clean_stale,
    make_parents,
    open_stage,
    process_alive,
    publish,
    remove_stage,
)
from simgen.export.reid_format import MARKET_DIR, SPLITS
from simgen.export.reid_sources import (
    Identity,
    SceneSource,
    check_market_limits,
    check_unchanged,
    open_datasets,
    source_snapshot,
)
from simgen.export.reid_splits import (
    assign_test_views,
    held_out_count,
    make_triplets,
    split_crops_of,
    split_identities,
)
from simgen.export.reid_tables import build_meta, write_crops_csv, write_triplets_csv
from simgen.io.atomic import write_json_atomic, writing
from simgen.options import check_options
from simgen.pipeline.corpus import expand_corpora

__all__ = [
    "FORMATS", "MAX_QUERY_SEQUENCES", "SEED_RANGE", "Crop", "Identity", "ReidExportConfig",
    "assign_test_views", "check_seed", "clean_stale", "export_reid", "format_summary",
    "held_out_count", "make_triplets", "open_sources", "process_alive", "split_identities",
]

TRAIN, QUERY, GALLERY = SPLITS
STAGING = "_staging"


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


def no_crops_message(dropped: Counter) -> str:
    """The error when every sampled view was dropped, naming the flags that would keep some."""
    return (f"no crops: every sampled view was dropped ({dropped['min_pixels']} below "
            f"--min-pixels, {dropped['border_cut']} beyond --max-border-cut); lower them, use a "
            "smaller --frame-step or other datasets")


def _write_set(stage: Path, sources: list[SceneSource], config: ReidExportConfig, seed: int,
               snapshot: dict, progress: bool) -> dict:
    """Cut, split and describe the set in the locked `stage`; returns its meta.json content.
    The sources are checked unchanged after the last crop is read (`snapshot`): a rebuild of
    one of them meanwhile is a UserError, whatever else reading it raised."""
    identities = {i.pid: i for src in sources for i in src.identities}
    split_rng, triplet_rng = (np.random.default_rng(s)
                              for s in np.random.SeedSequence(seed).spawn(2))
    crops_dir = stage / STAGING
    crops_dir.mkdir()
    try:
        crops, dropped = extract_crops(sources, crops_dir, config, progress)
    except (UserError, OSError):
        check_unchanged(snapshot)  # a build swapped in mid-read: say that, not its symptom
        raise
    check_unchanged(snapshot)
    if not crops:
        raise UserError(no_crops_message(dropped))
    split_crops, distractors = split_crops_of(crops, identities, config, split_rng)
    move_crops(crops_dir, stage, split_crops, config)
    crops_dir.rmdir()

    triplets = make_triplets(split_crops[TRAIN], identities, config.triplets_per_anchor,
                             triplet_rng)
    with writing(stage / "triplets.csv"):
        write_triplets_csv(stage / "triplets.csv", triplets)
    with writing(stage / "crops.csv"):
        write_crops_csv(stage / "crops.csv", split_crops, identities)
    meta = build_meta(sources, config, seed, split_crops, identities, distractors, dropped,
                      triplets)
    # meta.json last: a folder with it is a finished set.
    write_json_atomic(stage / "meta.json", meta, indent=2)
    return meta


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
    scenes = expand_corpora([Path(d) for d in datasets])
    snapshot = source_snapshot(scenes)
    sources = open_sources(scenes, config)

    created = make_parents(out.parent)
    try:
        stage, lock, _ = open_stage(out, datasets, overwrite)
    except BaseException:
        remove_created(created)
        raise
    try:
        meta = _write_set(stage, sources, config, seed, snapshot, progress)
        publish(stage, out)
    except BaseException:
        remove_stage(stage)
        remove_created(created)
        raise
    finally:
        lock.release()
    return {
        "out": str(out),
        "splits": meta["counts"]["splits"],
        "distractors": len(meta["identities"]["distractors"]),
        "triplets": meta["triplets"]["count"],
        "dropped": meta["dropped"],
        "market": MARKET_DIR.as_posix() if config.market else None,
        "seconds": round(time.perf_counter() - started, 2),
    }


def remove_created(created: list[Path]) -> None:
    """Remove the parent folders this export made (innermost first), as far as they are empty."""
    for folder in reversed(created):
        try:
            folder.rmdir()
        except OSError:
            break


def format_summary(summary: dict) -> str:
    """export_reid's summary as the one line `simgen reid` prints."""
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

