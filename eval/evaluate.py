"""`simgen evaluate SET [SET ...] --embedder E [--embedder E ...]`: ReID figures of any embedder
on any ReID set, without a bench script.

    simgen train A --config tiny --out ckpt          # train on one set ...
    simgen evaluate B C --embedder dator:ckpt/last.pt --embedder colorhist --embedder oracle

Each embedder (a registered one, dator:CKPT, a plugin: simgen_eval.embedders) embeds each set's query
and bounding_box_test crops; the Market-1501 metrics (simgen_dator.metrics: mAP, rank-1/5/10, mINP) come
overall, per class, per lighting-profile pair and per crop size, and what each query ranks first
(twin, same model, same class, other class: simgen_eval.evaluate_tables). OUT/table.md holds them
as Markdown tables, OUT/results.json the same numbers with each set's path and content digest,
each embedder's identity and the seeds.

Several sets are evaluated one by one, never pooled: pids are numbered per export, so the same
pid in two sets is two unrelated objects, and a union's figure would depend on which sets happen
to be pooled. Default OUT: runs/evaluate/<set name> (names joined by '+'), never inside a simgen
build or a ReID set; one writer at a time (simgen_eval.runs.output_lock).
"""

from __future__ import annotations

import argparse
import hashlib
import os
import sys
from pathlib import Path

import numpy as np

from simgen.errors import UserError
from simgen.io.dataset_paths import file_sha256
from simgen_eval.defaults import SEED

EVALUATE_WRITER = "simgen evaluate"
QUERY, GALLERY = "query", "bounding_box_test"
SEED_MAX = 2**32 - 1


def default_evaluate_out(sets: list[Path]) -> Path:
    """runs/evaluate/<set name>, the names of several sets joined by '+'."""
    import os

    from simgen_eval.runs import RUNS_DIR

    return RUNS_DIR / "evaluate" / "+".join(Path(os.path.abspath(s)).name for s in sets)


def _seed(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if not 0 <= value <= SEED_MAX:
        raise argparse.ArgumentTypeError(f"{value} is outside [0, {SEED_MAX}]")
    return value


def add_evaluate_arguments(p: argparse.ArgumentParser) -> None:
    from simgen_dator.metrics import TIE_SEED
    from simgen_eval.embedders import embedder_help
    from simgen_eval.localize_cmd import add_device_argument
    from simgen_eval.reid_table import BASELINES, CEILINGS

    defaults = ", ".join([*BASELINES, *CEILINGS])
    p.add_argument("sets", nargs="+", type=Path, metavar="SET", help="ReID sets (simgen reid)")
    p.add_argument("--embedder", action="append", default=None, metavar="E",
                   help=f"an embedder, repeatable (default: {defaults}). {embedder_help()}")
    p.add_argument("--out", type=Path, default=None,
                   help="output folder, outside simgen builds and ReID sets (default "
                        "runs/evaluate/SET under the current folder)")
    p.add_argument("--overwrite", action="store_true", help="replace existing results in --out")
    p.add_argument("--seed", type=_seed, default=SEED,
                   help=f"seed of the embedders that draw random numbers (default {SEED})")
    p.add_argument("--tie-seed", type=_seed, default=TIE_SEED,
                   help="seed of the random gallery order that breaks distance ties "
                        f"(default {TIE_SEED})")
    add_device_argument(p)
    p.add_argument("--quiet", action="store_true", help="no progress on stderr")


def check_set(folder: Path) -> None:
    """`folder` is a ReID set simgen wrote, with query and gallery crops."""
    from simgen.export.reid_format import is_reid_set, list_split

    if not Path(folder).is_dir() or not is_reid_set(folder):
        raise UserError(f"not a ReID set (no simgen-reid meta.json): {folder}")
    for split in (QUERY, GALLERY):
        if not list_split(folder, split):
            raise UserError(f"ReID set has no crops in {split}/: {folder}")


def check_out_folder(out: Path, overwrite: bool) -> None:
    """--out outside every simgen build and ReID set, a folder, without results unless
    overwrite (simgen_eval.localize_cmd.check_out)."""
    from simgen.export.reid_format import is_reid_set
    from simgen_eval.localize_cmd import check_out

    check_out(out, overwrite)
    folder = Path(out).resolve()
    for candidate in (folder, *folder.parents):
        if candidate.is_dir() and is_reid_set(candidate):
            where = "is" if candidate == folder else "is inside"
            raise UserError(f"--out: {out} {where} the ReID set {candidate}; choose a folder "
                            "outside it (e.g. runs/)")


def embedder_identity(spec: str) -> dict:
    """What a figure of `spec` depends on: its spec, registry label, whether it reads ground
    truth, a plugin's code identity, a checkpoint's path and digest."""
    from simgen_eval.embedders import embedder_code_identity, embedder_info, list_embedders, split_spec

    name, argument = split_spec(spec)
    registered = name in list_embedders()
    info = embedder_info(name) if registered else None
    identity = {"spec": spec, "label": info.label if info else spec,
                "ground_truth": bool(info and info.ground_truth),
                "code": embedder_code_identity(spec)}
    if registered and info.argument == "CKPT" and argument:
        path = Path(argument)
        identity["checkpoint"] = {"path": str(path.resolve()),
                                  "sha256": file_sha256(path)}
    return identity


def _embed(embedder, spec: str, crops, log) -> np.ndarray:
    from simgen_eval.embedders import check_finite_embeddings

    log(f"embedding {len(crops.observations)} crops with {spec}")
    rows = check_finite_embeddings(embedder.embed(crops.observations), crops.observations, spec)
    rows = np.asarray(rows, dtype=np.float32)
    if rows.ndim != 2 or rows.shape[0] != len(crops.observations):
        raise UserError(f"embedder {spec} returned shape {rows.shape} for "
                        f"{len(crops.observations)} crops")
    return rows


def evaluate_set(folder: Path, embedders: dict, tie_seed: int, log) -> dict:
    """One set's entry of results.json: path, digest, sizes and each embedder's figures."""
    from simgen.io.dataset_paths import TABLE_FILE_LIMIT, read_regular_bytes
    from simgen_dator.metrics import pairwise_distance
    from simgen_eval.evaluate_tables import breakdown
    from simgen_eval.reid_table import read_split

    digest = hashlib.sha256()
    for name in ("meta.json", "crops.csv"):
        if os.path.lexists(folder / name):  # anything but a regular file there: refused
            digest.update(name.encode() + b"\0" + read_regular_bytes(
                folder / name, TABLE_FILE_LIMIT, name))
    log(f"reading {folder}")
    query, gallery = read_split(folder, QUERY, digest), read_split(folder, GALLERY, digest)
    results = {}
    for spec, embedder in embedders.items():
        q, g = _embed(embedder, spec, query, log), _embed(embedder, spec, gallery, log)
        if q.shape[1] != g.shape[1]:
            raise UserError(f"embedder {spec} gave {q.shape[1]}-D query and {g.shape[1]}-D "
                            "gallery embeddings")
        results[spec] = breakdown(pairwise_distance(q, g), query, gallery, tie_seed)
    return {"name": folder.resolve().name, "path": str(folder.resolve()),
            "digest": digest.hexdigest(), "queries": len(query.keys),
            "gallery": len(gallery.keys), "results": results}


def evaluate_sets(sets: list[Path], specs: list[str], *, seed: int = SEED,
                  tie_seed: int | None = None, log=lambda line: None,
                  device: str | None = None) -> dict:
    """The results.json document of `specs` on `sets` (each checked first, nothing written);
    `device`: the torch device of the torch embedders."""
    from simgen import __version__
    from simgen_dator.metrics import TIE_SEED
    from simgen_eval.embedders import check_embedder, make_embedder

    tie_seed = TIE_SEED if tie_seed is None else tie_seed
    sets = [Path(s) for s in sets]
    for folder in sets:
        check_set(folder)
    for spec in specs:
        check_embedder(spec)
    embedders = {spec: make_embedder(spec, seed=seed, device=device) for spec in dict.fromkeys(specs)}
    return {"command": EVALUATE_WRITER, "simgen_version": __version__, "seed": seed,
            "tie_seed": tie_seed, "metric": "cosine",
            "embedders": [embedder_identity(spec) for spec in embedders],
            "sets": [evaluate_set(folder, embedders, tie_seed, log) for folder in sets]}


def write_results(out: Path, doc: dict) -> str:
    """OUT/results.json and OUT/table.md (each atomically); the table's text."""
    from simgen.io.atomic import write_json_atomic, write_text_atomic
    from simgen_eval.evaluate_tables import format_report

    table = format_report(doc)
    write_json_atomic(out / "results.json", doc, indent=1)
    write_text_atomic(out / "table.md", table)
    return table


def run_evaluate(args: argparse.Namespace) -> int:
    """`simgen evaluate`: check everything, evaluate, write OUT under its lock."""
    from simgen_dator.run_options import resolve_device
    from simgen_eval.reid_table import BASELINES, CEILINGS
    from simgen_eval.runs import output_lock

    specs = list(args.embedder) if args.embedder else [*BASELINES, *CEILINGS]
    device = resolve_device(args.device)
    out = args.out if args.out is not None else default_evaluate_out(args.sets)
    check_out_folder(out, args.overwrite)
    for folder in args.sets:  # bad input fails before the lock makes OUT
        check_set(folder)
    log = (lambda line: None) if args.quiet else \
        (lambda line: print(f"simgen evaluate: {line}", file=sys.stderr, flush=True))
    with output_lock(out, EVALUATE_WRITER):
        check_out_folder(out, args.overwrite)  # again, under the lock: another writer may be done
        doc = evaluate_sets(args.sets, specs, seed=args.seed, tie_seed=args.tie_seed, log=log,
                            device=device)
        print(write_results(out, doc), end="")
    print(f"wrote {out / 'table.md'}, {out / 'results.json'}")
    return 0
