"""A validation ReID set carved out of another set's training identities, for tuning DATOR
without looking at the test split.

    python -m bench.reid_val_split R --out R_val [--fraction 0.3] [--seed 0]

Per class, `fraction` of R's training identities are held out: their crops from R's query
sequences become R_val/query, the rest R_val/bounding_box_test (an identity seen on one side
only goes to the gallery whole, as in `simgen reid`). The other training identities form
R_val/bounding_box_train. Crops are symbolic links to R's files; R's test split is not used.
R's crops.csv rows go into R_val/crops.csv with each crop's new place, so that the ground-truth
ceilings (simgen_eval.oracles) can run on the validation split too.
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import os
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np

from bench import common
from simgen.errors import UserError
from simgen.export.reid import held_out_count
from simgen.export.reid_crops import sequence_number
from simgen.export.reid_format import CropRecord, list_split, read_meta


def held_out_pids(records: list[CropRecord], pid_class: dict[int, str], fraction: float,
                  seed: int) -> set[int]:
    """Per class, round(fraction x n) random identities (at least one, at most n - 1)."""
    by_class: dict[str, list[int]] = defaultdict(list)
    for pid in sorted({r.key.pid for r in records}):
        by_class[pid_class[pid]].append(pid)
    rng = np.random.default_rng([seed, 0x7A1])
    held: set[int] = set()
    for name in sorted(by_class):
        pids = by_class[name]
        if len(pids) < 2:
            continue
        n = held_out_count(len(pids), fraction)
        held.update(int(p) for p in rng.permutation(pids)[:n])
    return held


def split_validation(records: list[CropRecord], held: set[int], query_seqs: set[int]
                     ) -> dict[str, list[CropRecord]]:
    splits: dict[str, list[CropRecord]] = {"bounding_box_train": [], "query": [],
                                           "bounding_box_test": []}
    by_pid: dict[int, list[CropRecord]] = defaultdict(list)
    for record in records:
        by_pid[record.key.pid].append(record)
    for pid, crops in sorted(by_pid.items()):
        if pid not in held:
            splits["bounding_box_train"].extend(crops)
            continue
        query = [c for c in crops if c.key.seq in query_seqs]
        gallery = [c for c in crops if c.key.seq not in query_seqs]
        if not query or not gallery:
            query, gallery = [], crops
        splits["query"].extend(query)
        splits["bounding_box_test"].extend(gallery)
    return splits


def link_crops(out: Path, splits: dict[str, list[CropRecord]]) -> None:
    for split, crops in splits.items():
        folder = out / split
        folder.mkdir(parents=True)
        for record in crops:
            sources = [record.rgb_path, record.depth_path,
                       record.rgb_path.with_name(record.key.stem() + "_mask.png")]
            for source in sources:
                if source.is_file():
                    os.symlink(source.resolve(), folder / source.name)


def crop_table(root: Path, splits: dict[str, list[CropRecord]]) -> str | None:
    """R's crops.csv with each linked crop's row, its file and split those of R_val; None when R
    has no crops.csv."""
    from simgen.io.dataset_paths import TABLE_FILE_LIMIT, read_regular_text

    path = root / "crops.csv"
    if not os.path.lexists(path):
        return None
    reader = csv.DictReader(io.StringIO(read_regular_text(path, TABLE_FILE_LIMIT, "crops.csv"),
                                        newline=""))
    rows = {row.get("file"): row for row in reader}
    if not reader.fieldnames or "file" not in reader.fieldnames:
        raise UserError(f"crops.csv has no file column: {path}")
    out = io.StringIO(newline="")
    writer = csv.DictWriter(out, reader.fieldnames, lineterminator="\n")
    writer.writeheader()
    for split, crops in splits.items():
        for record in crops:
            name = f"{record.rgb_path.parent.name}/{record.rgb_path.name}"
            if name not in rows:
                raise UserError(f"crops.csv has no row for {name}: {path}")
            row = {**rows[name], "file": f"{split}/{record.rgb_path.name}"}
            if "split" in row:
                row["split"] = split
            writer.writerow(row)
    return out.getvalue()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("reid_root", type=Path, metavar="R")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--fraction", type=float, default=0.3)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)

    def run() -> int:
        if args.out.exists():
            raise UserError(f"output exists: {args.out}")
        if not 0 < args.fraction < 1:
            raise UserError(f"--fraction must be in (0, 1), got {args.fraction}")
        meta = read_meta(args.reid_root)
        records = list_split(args.reid_root, "bounding_box_train")
        pid_class = {int(pid): entry["class"] for pid, entry in meta["pids"].items()}
        query_seqs = {sequence_number(name) for name in meta["config"]["query_sequences"]}
        held = held_out_pids(records, pid_class, args.fraction, args.seed)
        splits = split_validation(records, held, query_seqs)
        table = crop_table(args.reid_root, splits)
        link_crops(args.out, splits)
        if table is not None:
            (args.out / "crops.csv").write_text(table)
        doc = dict(meta, validation_of=str(args.reid_root.resolve()),
                   validation={"fraction": args.fraction, "seed": args.seed,
                               "counts": {s: len(c) for s, c in splits.items()},
                               "held_out_pids": sorted(held)})
        (args.out / "meta.json").write_text(json.dumps(doc, indent=2) + "\n")
        print(f"{args.out}: " + ", ".join(f"{s} {len(c)} crops" for s, c in splits.items()))
        return 0

    return common.run_main("bench/reid_val_split.py", run)


if __name__ == "__main__":
    sys.exit(main())
