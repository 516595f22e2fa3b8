"""The stages of a suite: build the scenes, export the ReID set, train DATOR, localize in each
scene, evaluate ReID; each through the stage cache. The only part of eval.bench that imports
dator and simgen's build."""

from __future__ import annotations

import dataclasses
import json
import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from eval.bench.cache import StageCache, StageRecord, code_fingerprint
from eval.bench.figures import jsonable, round_figure, write_json
from eval.bench.suite import DatorSpec, Fault, SceneSpec, Suite
from eval.localize_cmd import LocalizeOptions
from simgen.errors import UserError


def check_stages(suite: Suite) -> None:
    """What the stages know and the suite file cannot: dator's config names."""
    if suite.dator is None:
        return
    from dator.config import CONFIGS

    if suite.dator.config not in CONFIGS:
        raise UserError(f"[dator] config: unknown {suite.dator.config!r} "
                        f"(known: {', '.join(CONFIGS)})")


def build_scene(spec: SceneSpec, seed: int, folder: Path, progress: bool, log) -> None:
    from simgen.build import build
    from simgen.config import BuildOptions, load_preset, parse_size

    preset = load_preset(spec.preset)
    width, height = parse_size(spec.size)
    workers = spec.workers or min(spec.sequences, os.cpu_count() or 1)
    options = BuildOptions(rooms=preset.rooms if spec.rooms is None else spec.rooms, seed=seed,
                           sequences=spec.sequences, frames=spec.frames, width=width,
                           height=height, workers=workers)
    build(preset, options, folder, resume=False, overwrite=True, progress=progress, log=log)


def scene_stage_config(spec: SceneSpec, seed: int) -> dict:
    from simgen.config import load_preset, to_dict

    config = {k: v for k, v in jsonable(spec).items() if k not in ("seeds", "workers")}
    return {**config, "seed": seed, "preset_resolved": to_dict(load_preset(spec.preset))}


def train_dator(spec: DatorSpec, reid_root: Path, folder: Path, progress: bool) -> None:
    from dator.train import train

    # eval_every=0: no model selection on the test split; the figures use last.pt.
    summary = train(reid_root, spec.config, folder, epochs=spec.epochs, max_steps=spec.max_steps,
                    eval_every=0, overwrite=True, seed=spec.seed, progress=progress,
                    threads=spec.threads)
    write_json(folder / "train_summary.json",
               {k: summary[k] for k in ("config", "epochs_done", "global_step", "images_per_s")})


def faulted_view(scene: Path, fault: Fault, folder: Path) -> Path:
    """A scene folder whose files are links to `scene`, except each sequence's camera.json,
    rewritten with the fault (fx * fx_scale)."""
    folder.mkdir(parents=True, exist_ok=True)
    for item in sorted(scene.iterdir()):
        target = folder / item.name
        if item.is_dir() and item.name.startswith("seq_"):
            target.mkdir()
            for sub in sorted(item.iterdir()):
                if sub.name == "camera.json":
                    camera = json.loads(sub.read_text())
                    camera["fx"] = camera["fx"] * fault.fx_scale
                    (target / sub.name).write_text(json.dumps(camera, indent=2) + "\n")
                else:
                    (target / sub.name).symlink_to(sub.resolve())
        else:
            target.symlink_to(item.resolve())
    return folder


def localize_stage(scene: Path, options: LocalizeOptions, fault: Fault, checkpoint: Path | None,
                   folder: Path, progress: bool) -> dict:
    """Localize in one scene (through a faulted view when the suite has a fault); returns the
    results.json of `simgen localize` with the embedder names of the suite."""
    from eval.localize_cmd import localize_dataset

    dataset = faulted_view(scene, fault, folder / "faulted_scene") if fault.active else scene
    if "dator" in options.embedders and checkpoint is None:
        raise UserError("embedder 'dator' needs a trained checkpoint")
    specs = tuple(f"dator:{checkpoint}" if name == "dator" else name
                  for name in options.embedders)
    results = localize_dataset(dataset, dataclasses.replace(options, embedders=specs), folder,
                               overwrite=True, progress=progress, echo=progress)
    return suite_embedder_names(results)


def suite_embedder_names(results: dict) -> dict:
    """results.json with the embedder spec 'dator:PATH' replaced by the suite's name 'dator'
    (PATH depends on where the output folder is, which the figures must not)."""
    def fix(row: dict) -> dict:
        name = "dator" if row["embedder"].startswith("dator:") else row["embedder"]
        return {**row, "embedder": name}

    return {**results, "summaries": [fix(s) for s in results["summaries"]],
            "queries": [fix(q) for q in results["queries"]]}


def localize_figures(query_records: list[dict], options: LocalizeOptions
                     ) -> dict[str, float | None]:
    """Success rate and median TE / RE per protocol x embedder, over the queries of all scenes."""
    from eval.pose_metrics import summarize

    figures: dict[str, float | None] = {}
    for protocol in options.protocols:
        for embedder in options.embedders:
            rows = [q for q in query_records
                    if q["protocol"] == protocol and q["embedder"] == embedder]
            if not rows:
                continue  # not produced: the comparison reports it as missing
            s = summarize(rows, options.thresholds())
            prefix = f"localize.{protocol}.{embedder}"
            figures[f"{prefix}.success_rate"] = s["success_rate"]
            figures[f"{prefix}.median_te"] = s["te_median"]
            figures[f"{prefix}.median_re"] = s["re_median"]
    return figures


def reid_figures(reid_root: Path, embedders: tuple[str, ...], checkpoint: Path | None
                 ) -> tuple[dict[str, float | None], list[dict]]:
    """mAP per embedder on the ReID set's query vs gallery (Market-1501 protocol), and rows
    (embedder, mAP, rank-1) for the report."""
    from eval.reid_table import DATOR_ROWS, baseline_rows, dator_rows

    figures, rows = {}, []
    for name in embedders:
        if name == "dator":
            if checkpoint is None:
                raise UserError("ReID figure of 'dator' needs a trained checkpoint")
            row = next(r for r in dator_rows(reid_root, checkpoint)[0]
                       if r.method == DATOR_ROWS["full"])
        else:
            (row,) = baseline_rows(reid_root, [name])
        figures[f"reid.{name}.mAP"] = row.map_pct
        rows.append({"embedder": name, "mAP": row.map_pct, "rank1": row.rank1_pct,
                     "note": row.note})
    return figures, rows


@dataclass(frozen=True)
class SuiteRun:
    figures: dict[str, float | None]
    localize: dict[int, dict]  # seed -> results.json of `simgen localize` (suite embedder names)
    reid: list[dict]
    stages: list[StageRecord]
    seconds: float


def run_suite(suite: Suite, cache_root: Path, *, progress: bool = True,
              log: Callable[[str], None] = print) -> SuiteRun:
    """Run every stage of the suite (reusing cached ones) and collect its figures."""
    check_stages(suite)
    started = time.perf_counter()
    cache = StageCache(cache_root, log)
    simgen_code = code_fingerprint("simgen", "scenes")
    scenes, scene_configs = {}, {}
    for seed in suite.scenes.seeds:
        config = scene_stage_config(suite.scenes, seed)
        scene_configs[seed] = config
        scenes[seed] = cache.run(
            f"scene-s{seed}", config, simgen_code,
            lambda folder, seed=seed: build_scene(suite.scenes, seed, folder, progress, log))

    reid_root = checkpoint = dator_config = None
    if suite.reid is not None:
        reid_config = {"scenes": [scene_configs[s] for s in suite.scenes.seeds],
                       "export": jsonable(suite.reid.export_config()),
                       "seed": suite.reid.seed}

        def export(folder: Path) -> None:
            from simgen.reid_export import export_reid, format_summary

            summary = export_reid([scenes[s] for s in suite.scenes.seeds], folder,
                                  suite.reid.export_config(), seed=suite.reid.seed,
                                  overwrite=True, progress=progress)
            log(format_summary(summary))

        reid_root = cache.run("reid", reid_config, simgen_code, export)
        if suite.dator is not None:
            dator_config = {"reid": reid_config, "dator": jsonable(suite.dator)}
            folder = cache.run("dator", dator_config, code_fingerprint("dator", "simgen"),
                               lambda folder: train_dator(suite.dator, reid_root, folder, progress))
            checkpoint = folder / "last.pt"

    if suite.uses_dator() and suite.dator.threads is not None:
        import torch

        # Inference with the thread count of training, also when training came from the cache:
        # a different count changes the embeddings' last bits, and with them, rarely, a figure.
        torch.set_num_threads(suite.dator.threads)
    figures: dict[str, float | None] = {}
    localize_results = {}
    eval_code = code_fingerprint("eval", "dator", "simgen")
    for seed in suite.localized_seeds():
        config = {"scene": scene_configs[seed], "localize": jsonable(suite.localize),
                  "fault": str(suite.fault),
                  "dator": None if checkpoint is None else dator_config}
        folder = cache.run(
            f"localize-s{seed}", config, eval_code,
            lambda folder, seed=seed: localize_stage(scenes[seed], suite.localize, suite.fault,
                                                     checkpoint, folder, progress))
        localize_results[seed] = suite_embedder_names(
            json.loads((folder / "results.json").read_text()))
    queries = [q for seed in suite.localized_seeds() for q in localize_results[seed]["queries"]]
    figures.update(localize_figures(queries, suite.localize))

    reid_rows: list[dict] = []
    if suite.reid is not None and suite.reid.evaluate:
        log("reid-eval: running")
        eval_started = time.perf_counter()
        reid_fig, reid_rows = reid_figures(reid_root, suite.reid.evaluate, checkpoint)
        figures.update(reid_fig)
        cache.records.append(StageRecord("reid-eval", reid_root, False,
                                         time.perf_counter() - eval_started))
        log(f"reid-eval: done in {cache.records[-1].seconds:.1f} s")
    rounded = {name: round_figure(value) for name, value in sorted(figures.items())}
    return SuiteRun(rounded, localize_results, reid_rows, list(cache.records),
                    time.perf_counter() - started)
