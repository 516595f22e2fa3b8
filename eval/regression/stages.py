"""The stages of a suite: build the scenes, export the ReID set, train DATOR, localize in each
scene, evaluate ReID, then the held-out sets; each through the stage cache. The only part of
simgen_eval.regression that imports simgen_dator and simgen's build."""

from __future__ import annotations

import dataclasses
import functools
import json
import os
import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from simgen.errors import UserError
from simgen.pipeline.executors import local_slots
from simgen_eval.localize_cmd import LocalizeOptions
from simgen_eval.regression.cache import Stage, StageCache, StageRecord, code_fingerprint
from simgen_eval.regression.figures import jsonable, round_figure, write_json
from simgen_eval.regression.seeds import (
    expand,
    mean_over_seeds,
    seed_run,
    seeded,
    split_embedder,
    training_config,
    training_seeds,
)
from simgen_eval.regression.suite import (
    FAMILY_EMBEDDER,
    DatorSpec,
    FamilySpec,
    Fault,
    HeldoutSpec,
    SceneSpec,
    Suite,
    trained_embedder,
)


def check_stages(suite: Suite) -> None:
    """What the stages know and the suite file cannot: dator's config names."""
    if suite.dator is None:
        return
    from simgen_dator.config import CONFIGS

    if suite.dator.config not in CONFIGS:
        raise UserError(f"[dator] config: unknown {suite.dator.config!r} "
                        f"(known: {', '.join(CONFIGS)})")


def build_scene(spec: SceneSpec, seed: int, folder: Path, progress: bool, log,
                sensor: str | None = None) -> None:
    """One scene of the suite; `sensor` (a family's) replaces the preset's sensor model."""
    from simgen.config import BuildOptions, SensorConfig, parse_size
    from simgen.pipeline.build import build

    preset = scene_preset(spec)
    if sensor is not None:
        preset = dataclasses.replace(preset, sensor=SensorConfig(name=sensor))
    width, height = parse_size(spec.size)
    workers = spec.workers or min(spec.sequences, os.cpu_count() or 1)
    options = BuildOptions(rooms=preset.rooms if spec.rooms is None else spec.rooms, seed=seed,
                           sequences=spec.sequences, frames=spec.frames, width=width,
                           height=height, workers=workers)
    build(preset, options, folder, resume=False, overwrite=True, progress=progress, log=log)


def scene_preset(spec: SceneSpec):
    """The preset a SceneSpec builds with: its preset, with the spec's [randomise] if it has one."""
    from simgen.config import load_preset

    preset = load_preset(spec.preset)
    if spec.randomise is None:
        return preset
    return dataclasses.replace(preset, randomise=spec.randomise)


def scene_stage_config(spec: SceneSpec, seed: int) -> dict:
    from simgen.config import to_dict

    config = {k: v for k, v in jsonable(spec).items() if k not in ("seeds", "workers")
              and not (k == "randomise" and v is None)}  # the preset's: the key it had before
    return {**config, "seed": seed, "preset_resolved": to_dict(scene_preset(spec))}


def train_dator(spec: DatorSpec, reid_root: Path, folder: Path, progress: bool) -> None:
    from simgen_dator.train import train

    # eval_every=0: no model selection on the test split; the figures use last.pt.
    summary = train(reid_root, spec.config, folder, epochs=spec.epochs, max_steps=spec.max_steps,
                    eval_every=0, overwrite=True, seed=spec.seed, progress=progress,
                    threads=spec.threads)
    write_json(folder / "train_summary.json",
               {k: summary[k] for k in ("config", "epochs_done", "global_step", "images_per_s")})


def _link_or_copy(source: str, target: str) -> None:
    """A hard link (no bytes copied, and inside the view: a dataset's readers refuse symbolic
    links that lead out of it), or a copy where the two folders are on different disks."""
    try:
        os.link(source, target)
    except OSError:
        shutil.copy2(source, target)


def faulted_view(scene: Path, fault: Fault, folder: Path) -> Path:
    """A scene folder whose files are hard links to `scene`'s, except each sequence's
    camera.json, rewritten with the fault (fx * fx_scale)."""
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
                elif sub.is_dir():
                    shutil.copytree(sub, target / sub.name, copy_function=_link_or_copy)
                else:
                    _link_or_copy(sub, target / sub.name)
        elif item.is_dir():
            shutil.copytree(item, target, copy_function=_link_or_copy)
        else:
            _link_or_copy(item, target)
    return folder


EMBEDDER_NAMES = "embedder_names.json"  # in a localize stage: embedder spec -> suite name


def localize_stage(scene: Path, options: LocalizeOptions, fault: Fault,
                   checkpoint: Path | dict[str, Path] | None, folder: Path, progress: bool) -> dict:
    """Localize in one scene (through a faulted view when the suite has a fault); returns the
    results.json of `simgen localize` with the embedder names of the suite. `checkpoint`: the
    suite's DATOR (embedder 'dator'), or a mapping of suite embedder names (dator,
    dator-family) to checkpoints."""
    from simgen_eval.localize_cmd import localize_dataset

    checkpoints = checkpoint if isinstance(checkpoint, dict) else \
        ({} if checkpoint is None else {"dator": checkpoint})
    dataset = faulted_view(scene, fault, folder / "faulted_scene") if fault.active else scene
    for name in options.embedders:
        if name in ("dator", FAMILY_EMBEDDER) and checkpoints.get(name) is None:
            raise UserError(f"embedder {name!r} needs a trained checkpoint")
    specs = tuple(f"dator:{checkpoints[name]}" if name in checkpoints else name
                  for name in options.embedders)
    # plain LocalizeOptions: a SuiteLocalize refuses the 'dator:PATH' specs it is given here
    plain = LocalizeOptions(**{f.name: getattr(options, f.name)
                               for f in dataclasses.fields(LocalizeOptions)})
    results = localize_dataset(dataset, dataclasses.replace(plain, embedders=specs), folder,
                               overwrite=True, progress=progress, echo=progress)
    names = {spec: name for spec, name in zip(specs, options.embedders, strict=True)
             if spec != name}
    write_json(folder / EMBEDDER_NAMES, names)
    return suite_embedder_names(results, names)


def suite_embedder_names(results: dict, names: dict[str, str] | None = None) -> dict:
    """results.json with each embedder spec 'dator:PATH' replaced by the suite's name for it
    (`names`: spec -> name, as the stage recorded them; without it every 'dator:' spec is
    'dator'): PATH depends on where the output folder is, which the figures must not."""
    def fix(row: dict) -> dict:
        name = row["embedder"]
        if names is not None and name in names:
            name = names[name]
        elif name.startswith("dator:"):
            name = "dator"
        return {**row, "embedder": name}

    return {**results, "summaries": [fix(s) for s in results["summaries"]],
            "queries": [fix(q) for q in results["queries"]]}


def localize_figures(query_records: list[dict], options: LocalizeOptions
                     ) -> dict[str, float | None]:
    """Success rate and median TE / RE per protocol x embedder, over the queries of all scenes."""
    from simgen_eval.pose_metrics import summarize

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


def reid_figures(reid_root: Path, embedders: tuple[str, ...],
                 checkpoint: Path | dict[str, Path] | None
                 ) -> tuple[dict[str, float | None], list[dict]]:
    """mAP per embedder on the ReID set's query vs gallery (Market-1501 protocol), and rows
    (embedder, mAP, rank-1) for the report. `checkpoint` as for localize_stage."""
    from simgen_eval.reid_table import DATOR_ROWS, dator_rows, embedder_rows

    checkpoints = checkpoint if isinstance(checkpoint, dict) else \
        ({} if checkpoint is None else {"dator": checkpoint})
    dators = {name for name in embedders
              if trained_embedder(name) or split_embedder(name) is not None}
    for name in dators:
        if checkpoints.get(name) is None:
            raise UserError(f"ReID figure of {name!r} needs a trained checkpoint")
    others = [name for name in embedders if name not in dators]  # baselines and ceilings
    other_rows = dict(zip(others, embedder_rows(reid_root, others), strict=True))
    figures, rows = {}, []
    for name in embedders:
        if name in dators:
            row = next(r for r in dator_rows(reid_root, checkpoints[name])[0]
                       if r.method == DATOR_ROWS["full"])
        else:
            row = other_rows[name]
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
    # family name -> {"localize": {seed: results.json}, "reid": rows}, figures family.<name>.*
    families: dict[str, dict] = dataclasses.field(default_factory=dict)
    # figure -> {training seed: value}, for the figures that are means over [dator] seeds
    seed_figures: dict[str, dict[int, float | None]] = dataclasses.field(default_factory=dict)
    heldout: dict[str, list[dict]] = dataclasses.field(default_factory=dict)  # name -> ReID rows
    # the data-scaling curve's points: embedder dator-n<N>-<schedule> -> its training steps
    scaling_steps: dict[str, int] = dataclasses.field(default_factory=dict)


@dataclass(frozen=True)
class _SceneSetRun:
    """The figures of one set of scenes (the suite's, or a family's), unprefixed."""

    figures: dict[str, float | None]
    localize: dict[int, dict]
    reid: list[dict]
    dators: dict[str, tuple[Path, dict]]  # suite embedder name -> (checkpoint, its stage config)
    scenes: dict[int, Path] = dataclasses.field(default_factory=dict)  # seed -> built scene
    scene_configs: dict[int, dict] = dataclasses.field(default_factory=dict)
    reid_root: Path | None = None


def _run_scene_set(suite: Suite, cache: StageCache, family: FamilySpec | None,
                   ideal_dators: dict[str, tuple[Path, dict]], progress: bool,
                   log: Callable[[str], None]) -> _SceneSetRun:
    """Scenes, ReID export, DATOR, localization and ReID evaluation for the suite's scenes
    (family None) or a family's: the same scenes through the family's sensor, stage names
    prefixed with the family's name, the suite's DATOR as `dator` and, with train_dator, one
    trained on the family's ReID set as `dator-family`."""
    prefix = "" if family is None else f"{family.name}-"
    scenes, scene_configs = _scene_stages(suite, cache, family, prefix, progress, log)
    reid_root, dators = None, dict(ideal_dators)
    if suite.reid is not None:
        reid_root, trained = _reid_and_dator_stages(suite, cache, family, prefix, scenes,
                                                    scene_configs, progress, log)
        dators.update(trained)
    if suite.uses_dator() and suite.dator.threads is not None:
        import torch

        # Inference with the thread count of training, also when training came from the cache:
        # a different count changes the embeddings' last bits, and with them, rarely, a figure.
        torch.set_num_threads(suite.dator.threads)
    options = suite.localize
    embedders = options.embedders if family is None else \
        suite.family_embedders(family, options.embedders)
    options = dataclasses.replace(options, embedders=expand(embedders,
                                                            training_seeds(suite.dator)))
    checkpoints = {name: checkpoint for name, (checkpoint, _) in dators.items()}
    localize_results = _localize_stages(suite, cache, family, prefix, options, scenes,
                                        scene_configs, dators, progress)
    queries = [q for seed in suite.localized_seeds() for q in localize_results[seed]["queries"]]
    figures = localize_figures(queries, options)
    reid_rows: list[dict] = []
    if suite.reid is not None and suite.reid.evaluate:
        reid_fig, reid_rows = _reid_eval_stage(suite, cache, family, prefix, reid_root,
                                               checkpoints, log)
        figures.update(reid_fig)
    return _SceneSetRun(figures, localize_results, reid_rows, dators, scenes, scene_configs,
                        reid_root)


def _scene_stages(suite: Suite, cache: StageCache, family: FamilySpec | None, prefix: str,
                  progress: bool, log: Callable[[str], None]) -> tuple[dict, dict]:
    """The built scene folder and the stage config of each of the suite's seeds."""
    sensor = None if family is None else family.sensor
    simgen_code = code_fingerprint("simgen")
    scenes, scene_configs = {}, {}
    for seed in suite.scenes.seeds:
        config = scene_stage_config(suite.scenes, seed)
        if family is not None:
            config = {**config, "sensor": family.sensor}
        scene_configs[seed] = config
        scenes[seed] = cache.run(
            f"{prefix}scene-s{seed}", config, simgen_code,
            lambda folder, seed=seed: build_scene(suite.scenes, seed, folder, progress, log, sensor))
    return scenes, scene_configs


def _reid_and_dator_stages(suite: Suite, cache: StageCache, family: FamilySpec | None,
                           prefix: str, scenes: dict, scene_configs: dict, progress: bool,
                           log: Callable[[str], None]) -> tuple[Path, dict]:
    """The ReID set exported from the scenes, and the DATOR trained on it when the suite (or
    the family) trains one: (reid_root, {embedder name: (checkpoint, stage config)})."""
    reid_root, reid_config = _reid_stage(suite, cache, f"{prefix}reid", scenes, scene_configs,
                                         suite.scenes.seeds, progress, log)
    if suite.dator is None or (family is not None and not family.train_dator):
        return reid_root, {}
    name = "dator" if family is None else FAMILY_EMBEDDER
    return reid_root, _train(suite, cache, [(f"{prefix}dator", name, reid_root, reid_config,
                                             suite.dator.epochs, suite.dator.max_steps)],
                             progress)


def _reid_stage(suite: Suite, cache: StageCache, stage: str, scenes: dict, scene_configs: dict,
                seeds: tuple[int, ...], progress: bool, log: Callable[[str], None]
                ) -> tuple[Path, dict]:
    """The ReID set of the scenes of `seeds`, with [reid]'s options: (its folder, its config)."""
    reid_config = {"scenes": [scene_configs[s] for s in seeds],
                   "export": jsonable(suite.reid.export_config()),
                   "seed": suite.reid.seed}

    def export(folder: Path) -> None:
        from simgen.export.reid import export_reid, format_summary

        summary = export_reid([scenes[s] for s in seeds], folder, suite.reid.export_config(),
                              seed=suite.reid.seed, overwrite=True, progress=progress)
        log(format_summary(summary))

    return cache.run(stage, reid_config, code_fingerprint("simgen"), export), reid_config


# (stage name, embedder name, ReID set, its stage config, epochs, max_steps)
Training = tuple[str, str, Path, dict, int | None, int | None]


def _train(suite: Suite, cache: StageCache, trainings: list[Training], progress: bool
           ) -> dict[str, tuple[Path, dict]]:
    """Each training once per [dator] seed ({embedder name: (last checkpoint, stage config)},
    `name@SEED` with several seeds). They run at once where the CPUs allow it at their thread
    count, each in a process of its own (the same bytes as here; no progress bars from there)."""
    seeds, code = training_seeds(suite.dator), code_fingerprint("simgen_dator", "simgen")
    slots = local_slots(len(trainings) * len(seeds), suite.dator.threads or os.cpu_count() or 1)
    named = []
    for stage, name, reid_root, reid_config, epochs, max_steps in trainings:
        for seed in seeds:
            spec = suite.dator if len(seeds) == 1 else seed_run(suite.dator, seed)
            spec = dataclasses.replace(spec, epochs=epochs, max_steps=max_steps)
            named.append((name if len(seeds) == 1 else seeded(name, seed), Stage(
                stage if len(seeds) == 1 else f"{stage}-t{seed}",
                {"reid": reid_config, "dator": training_config(spec)}, code,
                functools.partial(train_dator, spec, reid_root,
                                  progress=progress and slots == 1))))
    folders = cache.run_parallel([stage for _, stage in named], slots)
    return {name: (folder / "last.pt", stage.config)
            for (name, stage), folder in zip(named, folders, strict=True)}


def _scaling_stages(suite: Suite, cache: StageCache, ideal: _SceneSetRun, progress: bool,
                    log: Callable[[str], None]) -> dict[str, tuple[Path, dict]]:
    """The data-scaling curve's trainings ([scaling]) on the ReID set of the first N scenes.
    [dator] trains E epochs of S PK batches (the suite's training split), cut at M steps; a
    point's split has s batches an epoch. Equal steps: E S / s epochs (an LR schedule as many
    steps long), cut at M. Equal epochs: E epochs, cut at M s / S (as much of the schedule)."""
    if suite.scaling is None:
        return {}
    from simgen_dator.config import get_config

    epochs = suite.dator.epochs or get_config(suite.dator.config).train.epochs
    full = _steps_per_epoch(suite, ideal.reid_root)
    trainings: list[Training] = []
    for n in sorted(suite.scaling.scenes):
        reid_root, reid_config = _reid_stage(suite, cache, f"scaling-n{n}-reid", ideal.scenes,
                                             ideal.scene_configs, suite.scenes.seeds[:n],
                                             progress, log)
        ratio = _steps_per_epoch(suite, reid_root) / full
        schedule_of = {"steps": (max(1, round(epochs / ratio)), suite.dator.max_steps),
                       "epochs": (epochs, max(1, round(suite.dator.max_steps * ratio)))}
        trainings += [(f"dator-n{n}-{schedule}", f"dator-n{n}-{schedule}", reid_root,
                       reid_config, *schedule_of[schedule])
                      for schedule in suite.scaling.schedules]
    return _train(suite, cache, trainings, progress)


def _steps_per_epoch(suite: Suite, reid_root: Path) -> int:
    """The PK batches of an epoch of the ReID set's training split, with [dator]'s config."""
    import numpy as np

    from simgen.export.reid_format import list_split
    from simgen_dator.config import get_config
    from simgen_dator.schedule import nominal_steps_per_epoch

    train = get_config(suite.dator.config).train
    pids = np.array([r.key.pid for r in list_split(reid_root, "bounding_box_train")])
    return nominal_steps_per_epoch(pids, train.ids_per_batch, train.views_per_id)


def _trained_config(dators: dict[str, tuple[Path, dict]], name: str) -> dict | list | None:
    """The training stage config of embedder `name` (its seeds' in seed order), for a key."""
    if name in dators:
        return dators[name][1]
    runs = sorted((split_embedder(n)[1], config) for n, (_, config) in dators.items()
                  if split_embedder(n) is not None and split_embedder(n)[0] == name)
    return [config for _, config in runs] or None


def _localize_stages(suite: Suite, cache: StageCache, family: FamilySpec | None, prefix: str,
                     options, scenes: dict, scene_configs: dict,
                     dators: dict[str, tuple[Path, dict]], progress: bool) -> dict[int, dict]:
    """results.json of each localized seed, its embedders under the suite's names."""
    checkpoints = {name: checkpoint for name, (checkpoint, _) in dators.items()}
    eval_code = code_fingerprint("simgen_eval", "simgen_dator", "simgen")
    plugin_code = plugin_code_identities(options.embedders)
    localize_results = {}
    for seed in suite.localized_seeds():
        config = {"scene": scene_configs[seed], "localize": jsonable(suite.localize),
                  "fault": str(suite.fault),
                  "dator": _trained_config(dators, "dator")}
        if family is not None:
            config = {**config, "embedders": list(options.embedders),
                      FAMILY_EMBEDDER: _trained_config(dators, FAMILY_EMBEDDER)}
        if plugin_code:
            config = {**config, "embedder_code": plugin_code}
        folder = cache.run(
            f"{prefix}localize-s{seed}", config, eval_code,
            lambda folder, seed=seed: localize_stage(scenes[seed], options, suite.fault,
                                                     checkpoints, folder, progress))
        names_file = folder / EMBEDDER_NAMES
        names = json.loads(names_file.read_text()) if names_file.is_file() else None
        localize_results[seed] = suite_embedder_names(
            json.loads((folder / "results.json").read_text()), names)
    return localize_results


def plugin_code_identities(embedders: tuple[str, ...]) -> list[dict]:
    """The code identity (simgen_eval.embedders.embedder_code_identity) of each embedder from outside
    simgen: a localize stage's key changes with their code. Empty for simgen's own, which
    keeps the keys of suites without plugins as they were."""
    from simgen_eval.embedders import embedder_code_identity

    identities = (embedder_code_identity(name) for name in embedders
                  if name != FAMILY_EMBEDDER and split_embedder(name) is None)
    return [identity for identity in identities if identity is not None]


def _reid_eval_stage(suite: Suite, cache: StageCache, family: FamilySpec | None, prefix: str,
                     reid_root: Path, checkpoints: dict[str, Path],
                     log: Callable[[str], None]) -> tuple[dict, list[dict]]:
    """The ReID figures and table rows of the suite's (or the family's) evaluated embedders,
    timed as a stage of its own (never cached)."""
    evaluate = suite.reid.evaluate if family is None else \
        suite.family_embedders(family, suite.reid.evaluate)
    evaluate = expand(evaluate, training_seeds(suite.dator))
    log(f"{prefix}reid-eval: running")
    eval_started = time.perf_counter()
    reid_fig, reid_rows = reid_figures(reid_root, evaluate, checkpoints)
    cache.records.append(StageRecord(f"{prefix}reid-eval", reid_root, False,
                                     time.perf_counter() - eval_started))
    log(f"{prefix}reid-eval: done in {cache.records[-1].seconds:.1f} s")
    return reid_fig, reid_rows


def _heldout_scenes(suite: Suite, heldout: HeldoutSpec, cache: StageCache, progress: bool,
                    log: Callable[[str], None]) -> tuple[list[Path], list[dict]]:
    """Each held-out scene built through the cache: (folders, stage configs), in seed order."""
    spec, code = heldout.scenes(suite.scenes), code_fingerprint("simgen")
    folders, configs = [], []
    for seed in spec.seeds:
        config = scene_stage_config(spec, seed)
        if heldout.sensor is not None:
            config = {**config, "sensor": heldout.sensor}
        configs.append(config)
        folders.append(cache.run(
            f"heldout-{heldout.name}-scene-s{seed}", config, code,
            lambda folder, seed=seed: build_scene(spec, seed, folder, progress, log,
                                                  heldout.sensor)))
    return folders, configs


def _run_heldout(suite: Suite, heldout: HeldoutSpec, cache: StageCache,
                 checkpoints: dict[str, Path], progress: bool, log: Callable[[str], None]
                 ) -> tuple[dict[str, float | None], list[dict]]:
    """A held-out set ([[heldout]]): its scenes, exported as a ReID set of query and gallery only
    (the suite's [reid] options, every identity tested), and the ReID figures there
    (reid.<embedder>.mAP, unprefixed) of its embedders, the suite's DATOR per training seed."""
    folders, configs = _heldout_scenes(suite, heldout, cache, progress, log)
    export_config = dataclasses.replace(suite.reid.export_config(), test_fraction=1.0)
    reid_config = {"scenes": configs, "export": jsonable(export_config), "seed": suite.reid.seed}

    def export(folder: Path) -> None:
        from simgen.export.reid import export_reid, format_summary

        summary = export_reid(folders, folder, export_config, seed=suite.reid.seed,
                              overwrite=True, progress=progress)
        log(format_summary(summary))

    reid_root = cache.run(f"heldout-{heldout.name}-reid", reid_config,
                          code_fingerprint("simgen"), export)
    log(f"heldout-{heldout.name}-eval: running")
    started = time.perf_counter()
    figures, rows = reid_figures(reid_root, expand(suite.heldout_embedders(heldout),
                                                   training_seeds(suite.dator)), checkpoints)
    cache.records.append(StageRecord(f"heldout-{heldout.name}-eval", reid_root, False,
                                     time.perf_counter() - started))
    log(f"heldout-{heldout.name}-eval: done in {cache.records[-1].seconds:.1f} s")
    return figures, rows


def run_suite(suite: Suite, cache_root: Path, *, progress: bool = True,
              log: Callable[[str], None] = print) -> SuiteRun:
    """Run every stage of the suite (reusing cached ones) and collect its figures: the suite's
    scenes, then each family's (figures family.<name>.<figure>)."""
    check_stages(suite)
    started = time.perf_counter()
    cache = StageCache(cache_root, log)
    ideal = _run_scene_set(suite, cache, None, {}, progress, log)
    figures = dict(ideal.figures)
    families = {}
    for family in suite.families:
        run = _run_scene_set(suite, cache, family, ideal.dators, progress, log)
        figures.update({family.prefix() + name: value for name, value in run.figures.items()})
        families[family.name] = {"sensor": family.sensor, "localize": run.localize,
                                 "reid": run.reid}
    scaling = _scaling_stages(suite, cache, ideal, progress, log)
    scaling_steps = {(split_embedder(name) or (name,))[0]: config["dator"]["max_steps"]
                     for name, (_, config) in scaling.items()}
    checkpoints = {name: checkpoint for name, (checkpoint, _) in {**ideal.dators,
                                                                  **scaling}.items()}
    heldout = {}
    for spec in suite.heldout:
        found, rows = _run_heldout(suite, spec, cache, checkpoints, progress, log)
        figures.update({spec.prefix() + name: value for name, value in found.items()})
        heldout[spec.name] = rows
    means, per_seed = mean_over_seeds(figures)
    rounded = {name: round_figure(value) for name, value in sorted(means.items())}
    seed_figures = {name: {seed: round_figure(v) for seed, v in values.items()}
                    for name, values in per_seed.items()}
    return SuiteRun(rounded, ideal.localize, ideal.reid, list(cache.records),
                    time.perf_counter() - started, families, seed_figures, heldout, scaling_steps)
