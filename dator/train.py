"""DATOR training: PK batches, CE + batch-hard triplet, modality dropout, evaluation, checkpoints.

    train(reid_root, "tiny", out_dir)          one process (CPU or one GPU)
    torchrun --nproc_per_node N -m simgen_dator.cli R --config tiny --out DIR     DDP (gloo / nccl)

Determinism and resume: every random draw of the data pipeline derives from (seed, epoch, step,
sample) (see simgen_dator.data) and the model has no dropout, so last.pt (model, optimizer, scheduler,
epoch, step) is all the state there is; a resumed run takes exactly the step an uninterrupted
one would. Under DDP all ranks build the same global PK batch and each takes its own identities.
The LR schedule (simgen_dator.schedule: warm-up, then cosine to 0) spans the steps the PK sampler really
yields in `epochs` epochs (never `max_steps`, which only stops early); it is recorded in the
checkpoint, so stopping and resuming does not change it. A resume takes every run option from the
checkpoint (simgen_dator.run_options resolves and checks them before any work) and runs to the end of
the schedule, or to global step `max_steps` (counted from the run's start, so a checkpoint
already there trains nothing more: simgen_dator.run_options.nothing_to_train).

Outputs in out_dir: log.jsonl (one line per epoch, rank 0), last.pt (every epoch and when
stopping), best.pt (copy of last.pt at the best full-mode mAP; when no evaluation ran, the last
checkpoint, marked so: simgen_dator.checkpoint.save_best_as_last), loss.png (log.jsonl's losses,
drawn when the run ends: simgen_dator.loss_plot). With overwrite, the old last.pt, best.pt, log.jsonl
and loss.png are kept until the new run has written its first checkpoint, and put back if it ends
before (simgen_dator.checkpoint.OverwriteGuard; after a kill, by the next run's recovery). The run holds
out_dir's writer lock throughout (simgen_dator.run_options.hold_out_dir): a second run into it is
refused, naming the first's pid.
"""

from __future__ import annotations

import json
import os
import sys
import time
from contextlib import nullcontext
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist

from simgen.errors import UserError
from simgen.options import check_options
from simgen_dator.backbone import load_backbone_weights
from simgen_dator.checkpoint import (
    BEST,
    LAST,
    LOG,
    OverwriteGuard,
    best_choice,
    check_same_train_set,
    checkpoint_state,
    complete_best,
    copy_atomic,
    load_model_state,
    load_training_state,
    save_atomic,
    save_best_as_last,
    save_error,
    train_set_digest,
    trim_log,
)
from simgen_dator.config import DatorConfig, TrainOptions
from simgen_dator.data import (
    CropSet,
    class_labels,
    load_split,
    make_train_batch,
    pk_epoch_batches,
    training_attributes,
)
from simgen_dator.data import shard_batch as shard_pk_batch
from simgen_dator.embed import embed_crop_set
from simgen_dator.loss_plot import write_loss_plot
from simgen_dator.model import MODES, Dator, build_model, format_parameter_summary, parameter_counts
from simgen_dator.run_options import (
    ResolvedRun,
    RunOptions,
    hold_out_dir,
    is_main_process,
    nothing_to_train,
    resolve_device,
    resolve_run,
)
from simgen_dator.schedule import epoch_step_counts as epoch_step_counts  # re-exported, as the two below
from simgen_dator.schedule import lr_scheduler, run_schedule
from simgen_dator.schedule import nominal_steps_per_epoch as nominal_steps_per_epoch
from simgen_dator.schedule import schedule_steps as schedule_steps
from simgen_dator.step import PathThreads, as_batch, cpu_has_bf16, serial_step, to_memory_format
from simgen_dator.train_progress import epoch_summary, log_line, run_bar, run_end, run_summary

# ---------------------------------------------------------------- distributed context


@dataclass(frozen=True)
class DistContext:
    rank: int = 0
    world: int = 1
    device: torch.device = field(default_factory=lambda: torch.device("cpu"))

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    @property
    def distributed(self) -> bool:
        return self.world > 1


def setup_distributed(device: str | None) -> DistContext:
    """Join the torchrun process group when WORLD_SIZE > 1 (nccl on GPU, gloo on CPU)."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    use_cuda = torch.cuda.is_available() if device is None else device.startswith("cuda")
    if world <= 1:
        return DistContext(device=torch.device(device or ("cuda" if use_cuda else "cpu")))
    rank = int(os.environ["RANK"])
    local_rank = int(os.environ.get("LOCAL_RANK", rank))
    if not dist.is_initialized():
        dist.init_process_group(backend="nccl" if use_cuda else "gloo")
    if use_cuda:
        torch.cuda.set_device(local_rank)
        return DistContext(rank, world, torch.device("cuda", local_rank))
    return DistContext(rank, world, torch.device("cpu"))


def _barrier(ctx: DistContext) -> None:
    if ctx.distributed:
        dist.barrier()


# ---------------------------------------------------------------- optimiser


def make_optimizer(model: Dator, config: DatorConfig) -> torch.optim.Optimizer:
    """Weight decay on weight matrices only (not on norms, biases, tokens, position embeddings)."""
    decay, no_decay = [], []
    for name, param in model.named_parameters():
        if not param.requires_grad:
            continue
        skip = param.ndim < 2 or name.endswith(("pos_embed", "cls_token"))
        (no_decay if skip else decay).append(param)
    t = config.train
    groups = [
        {"params": decay, "weight_decay": t.weight_decay},
        {"params": no_decay, "weight_decay": 0.0},
    ]
    if t.optimizer == "sgd":
        return torch.optim.SGD(groups, lr=t.lr, momentum=t.momentum)
    # fused: one kernel per parameter rather than a dozen passes over it; the tiny config's step
    # takes 5 ms instead of 12 (bench/dator_speed.py). A checkpoint keeps the setting, so a run
    # resumed from one made before keeps the unfused step it began with.
    return torch.optim.AdamW(groups, lr=t.lr, fused=True)


# ---------------------------------------------------------------- evaluation


@dataclass(frozen=True)
class EvalSets:
    query: CropSet
    gallery: CropSet


def evaluate_model(model: Dator, sets: EvalSets, config: DatorConfig, device) -> dict:
    """mAP / rank-1 / ... (Market-1501 protocol, cosine distance) for the three modes."""
    from simgen_dator.metrics import evaluate

    results = {}
    for mode in MODES:
        q = embed_crop_set(model, sets.query, config.data, mode, device)
        g = embed_crop_set(model, sets.gallery, config.data, mode, device)
        metrics = evaluate(
            1.0 - q @ g.T, sets.query.pids, sets.gallery.pids, sets.query.seqs, sets.gallery.seqs
        )
        results[mode] = {k: float(metrics[k]) for k in ("mAP", "rank1", "rank5", "mINP")}
    return results


# ---------------------------------------------------------------- the loop


@dataclass
class Progress:
    epoch: int = 0  # 0-based epoch in progress
    step_in_epoch: int = 0
    global_step: int = 0
    best_map: float = -1.0


def _reduce_sums(values: list[float], ctx: DistContext) -> list[float]:
    if not ctx.distributed:
        return values
    tensor = torch.tensor(values, dtype=torch.float64, device=ctx.device)
    dist.all_reduce(tensor)
    return tensor.tolist()


LOSS_FIELDS = ("loss", "ce", "triplet", "path_loss", "label_loss", "class_margin_loss")


def _loss_fields(mean_losses: list[float], config: DatorConfig) -> dict:
    """log.jsonl's loss entries: the total and its parts, averaged over the epoch's steps
    (label_loss only when the label heads train, class_margin_loss only with a class margin)."""
    fields = dict(zip(LOSS_FIELDS, mean_losses, strict=True))
    if config.train.label_loss_weight <= 0:
        del fields["label_loss"]
    if config.train.class_margin <= 0:
        del fields["class_margin_loss"]
    return fields


@dataclass
class TrainLoop:
    """The epochs of one run (rank 0 writes log.jsonl, last.pt and best.pt)."""

    train_model: torch.nn.Module  # the model, or its DDP wrapper
    model: Dator
    optimizer: torch.optim.Optimizer
    scheduler: torch.optim.lr_scheduler.LRScheduler
    config: DatorConfig
    train_set: CropSet
    labels: np.ndarray
    eval_sets: EvalSets | None
    ids_per_batch: int
    ctx: DistContext
    out_dir: Path
    num_classes: int
    run_options: RunOptions
    schedule: dict
    max_steps: int | None
    progress: bool
    paths: PathThreads | None = None  # the encoders in two threads (simgen_dator.step), else serial
    bar: object | None = None  # the run's tqdm bar (rank 0, with progress)
    train_set_digest: str | None = None  # recorded in each checkpoint (simgen_dator.checkpoint)
    # (N, 3) class / model / appearance index per training crop (simgen_dator.data.ATTRIBUTES),
    # when twin sampling or the label heads need them
    attributes: np.ndarray | None = None

    @property
    def twin_of(self) -> np.ndarray | None:
        """Each training crop's twin group (its appearance index), or None."""
        return None if self.attributes is None else self.attributes[:, 2]

    def run(self, state: Progress, guard: OverwriteGuard) -> tuple[dict | None, float]:
        """Train until the last epoch or max_steps; returns (last evaluation, images/s)."""
        t, ctx = self.config.train, self.ctx
        batch_size = self.ids_per_batch * t.views_per_id
        last_eval, images_per_s = None, 0.0
        reached_max_steps = False
        self.bar = run_bar(self.schedule["total_steps"], self.max_steps, state.global_step,
                           ctx.is_main and self.progress)
        while state.epoch < t.epochs and not reached_max_steps:
            epoch = state.epoch
            batches = pk_epoch_batches(self.train_set.pids, self.ids_per_batch, t.views_per_id,
                                       self.run_options.seed, epoch, t.twin_groups, self.twin_of)
            started = time.perf_counter()
            sums, done_steps, reached_max_steps = self._train_epoch(state, epoch, batches)
            seconds = time.perf_counter() - started
            images_per_s = done_steps * batch_size / max(seconds, 1e-9)
            mean_losses = [s / ctx.world / max(1, done_steps) for s in _reduce_sums(sums, ctx)]
            epoch_complete = state.step_in_epoch >= len(batches)
            if epoch_complete:
                state.epoch += 1
                state.step_in_epoch = 0
            last_round = reached_max_steps or state.epoch >= t.epochs
            evaluate_now = self.eval_sets is not None and (
                (epoch_complete and (epoch + 1) % self.run_options.eval_every == 0) or last_round
            )
            if ctx.is_main:
                record = {"epoch": epoch + 1, "steps": done_steps,
                          "global_step": state.global_step, "complete": epoch_complete,
                          **_loss_fields(mean_losses, self.config),
                          "lr": self.optimizer.param_groups[0]["lr"],
                          "images_per_s": images_per_s, "seconds": seconds}
                if evaluate_now:
                    last_eval = evaluate_model(self.model, self.eval_sets, self.config,
                                               ctx.device)
                    record["eval"] = {m: {k: r[k] for k in ("mAP", "rank1")}
                                      for m, r in last_eval.items()}
                self._write(record, last_eval if evaluate_now else None, state, guard,
                            len(batches))
            _barrier(ctx)
        if self.bar is not None:
            self.bar.close()
        if ctx.is_main and state.best_map < 0:  # nothing evaluated: best.pt is the last checkpoint
            save_best_as_last(self._checkpoint(state), self.out_dir)
        log_line(run_end(state, t.epochs), ctx, self.progress)
        log_line(best_choice(state.best_map), ctx, self.progress)
        return last_eval, images_per_s

    def _train_epoch(self, state: Progress, epoch: int, batches: list
                     ) -> tuple[list[float], int, bool]:
        """The steps of one epoch from state.step_in_epoch on (state advances with each);
        returns (the losses' sums, steps done, whether max_steps was reached)."""
        steps = range(state.step_in_epoch, len(batches))
        bar = self.bar
        if bar is not None:
            bar.set_description(f"epoch {epoch + 1}/{self.config.train.epochs}", refresh=False)
        self.train_model.train()
        sums, done_steps, reached_max_steps = [0.0] * len(LOSS_FIELDS), 0, False
        upcoming = None  # the next batch, built by the path threads during this step
        for step in steps:
            batch = self._make_batch(batches, epoch, step) if upcoming is None else as_batch(upcoming)
            losses, upcoming = self._step(batch, batches, epoch, step, state)
            sums = [s + v for s, v in zip(sums, losses, strict=True)]
            done_steps += 1
            state.step_in_epoch = step + 1
            state.global_step += 1
            if bar is not None:
                bar.set_postfix(loss=f"{losses[0]:.3f}", refresh=False)
                bar.update()
            if self.max_steps is not None and state.global_step >= self.max_steps:
                reached_max_steps = True
                break
        return sums, done_steps, reached_max_steps

    def _make_batch(self, batches: list, epoch: int, step: int):
        """This rank's share of PK batch `step` of `epoch`, augmented (simgen_dator.data)."""
        t, ctx = self.config.train, self.ctx
        local = shard_pk_batch(batches[step], t.views_per_id, ctx.rank, ctx.world)
        positions = np.arange(len(local)) + ctx.rank * len(local)
        return make_train_batch(self.train_set, local, positions, self.labels,
                                data=self.config.data, train=t, seed=self.run_options.seed,
                                epoch=epoch, step=step, attributes=self.attributes)

    def _step(self, batch, batches: list, epoch: int, step: int, state: Progress):
        """One optimiser step: (losses, the next batch when the path threads built it)."""
        if self.paths is None:
            return serial_step(self.train_model, batch, self.optimizer, self.scheduler,
                               self.config, self.ctx.device), None
        last = step + 1 >= len(batches) or (
            self.max_steps is not None and state.global_step + 1 >= self.max_steps)
        upcoming = None if last else partial(self._make_batch, batches, epoch, step + 1)
        return self.paths.step(self.model, batch, self.optimizer, self.scheduler, self.config,
                               self.ctx.device, upcoming)

    def _checkpoint(self, state: Progress) -> dict:
        return checkpoint_state(self.model, self.optimizer, self.scheduler, self.config,
                                self.num_classes, state, self.run_options, self.schedule,
                                self.train_set_digest)

    def _write(self, record: dict, metrics: dict | None, state: Progress,
               guard: OverwriteGuard, epoch_steps: int) -> None:
        improved = metrics is not None and metrics["full"]["mAP"] > state.best_map
        if improved:
            state.best_map = metrics["full"]["mAP"]
        out_dir = self.out_dir
        try:
            with open(out_dir / LOG, "a") as log:
                log.write(json.dumps(record) + "\n")
        except OSError as exc:  # a full disk: one line, as for the checkpoints
            raise save_error(exc, out_dir / LOG) from None
        save_atomic(self._checkpoint(state), out_dir / LAST)
        if improved:
            copy_atomic(out_dir / LAST, out_dir / BEST)
        guard.commit()  # the new run has a checkpoint: the overwritten one may go
        log_line(epoch_summary(record, metrics, state.step_in_epoch, epoch_steps), self.ctx,
                 self.progress)


# ---------------------------------------------------------------- the steps of train()


def _configure_torch(ctx: DistContext, config: DatorConfig, threads: int | None,
                     path_threads: int | None) -> int:
    """The path thread count (default 2 for a single CPU process on >= 2 cores, else 1), once
    checked against the device; sets torch's intra-op threads and, on CPU, flushes subnormals."""
    single_cpu_process = ctx.device.type == "cpu" and not ctx.distributed
    if path_threads is None:
        path_threads = 2 if single_cpu_process and (os.cpu_count() or 1) >= 2 else 1
    if path_threads == 2 and not single_cpu_process:
        raise UserError("--path-threads 2 needs a single CPU process (one device queue, no DDP)")
    if config.train.bf16 and ctx.device.type == "cpu" and not cpu_has_bf16():
        raise UserError(f"config {config.name!r} sets train.bf16, but this CPU has no bf16 "
                        "instructions (avx512_bf16 / AMX): autocast would emulate them, slower "
                        "than fp32; set train.bf16 = false")
    if threads is None and path_threads == 2:
        threads = 1  # two threads in all on two cores, no OpenMP team waiting on itself
    if threads is not None:
        torch.set_num_threads(threads)
    if ctx.device.type == "cpu":
        # Near-zero weights and Adam moments produce subnormal floats, which the CPU computes
        # 20-50x slower (steps went from 0.15 s to 6 s on our machines). Flushing them is harmless.
        torch.set_flush_denormal(True)
    return path_threads


def _load_sets(reid_root: Path, config: DatorConfig, eval_every: int, progress: bool
               ) -> tuple[CropSet, EvalSets | None]:
    """The training split, and the evaluation splits when the run evaluates."""
    from simgen.export.reid_format import list_split

    train_set = load_split(reid_root, "bounding_box_train", config.data, progress=progress)
    if eval_every <= 0:
        return train_set, None
    for split in ("query", "bounding_box_test"):
        if not list_split(reid_root, split):
            raise UserError(f"ReID set has no crops in {split}/ to evaluate on: {reid_root} "
                            "(a training set, --test-fraction 0: train with --eval-every 0)")
    return train_set, EvalSets(
        load_split(reid_root, "query", config.data, progress=progress),
        load_split(reid_root, "bounding_box_test", config.data, progress=progress),
    )


def _ids_per_batch(run: ResolvedRun, num_classes: int, ctx: DistContext, progress: bool) -> int:
    """P of the PK batches: the config's, at most the identities, a multiple of the world size;
    UserError when too few identities (or not the checkpoint's count) are there."""
    wanted = run.options.config.train.ids_per_batch
    ids_per_batch = min(wanted, num_classes) // ctx.world * ctx.world
    if ids_per_batch < 2 * ctx.world:  # batch-hard mining needs a negative on every rank
        raise UserError(
            f"ReID set has {num_classes} training identities: too few for PK batches over "
            f"{ctx.world} process(es) (need >= {2 * ctx.world})"
        )
    if ids_per_batch != wanted:
        log_line(f"only {num_classes} training identities: P = {ids_per_batch}", ctx, progress)
    if run.state is not None and run.state["num_classes"] != num_classes:
        raise UserError(
            f"checkpoint {run.resume_from} was trained with {run.state['num_classes']} "
            f"identities, this ReID set has {num_classes}"
        )
    return ids_per_batch


def _build_model(config: DatorConfig, num_classes: int, seed: int, weights: Path | None,
                 ctx: DistContext, progress: bool) -> Dator:
    """The seeded model on the run's device; weights: a timm-style state dict for both
    backbones, or a `simgen pretrain` file with one per path (None: as built)."""
    model = build_model(config, num_classes, seed=seed)
    for missing in [] if weights is None else load_backbone_weights(model, Path(weights)):
        if missing:
            log_line(f"backbone weights lack {len(missing)} keys: {missing[:4]}", ctx, progress)
    to_memory_format(model.to(ctx.device), config)
    return model


def _start_progress(model: Dator, optimizer, scheduler, run: ResolvedRun, out_dir: Path,
                    ctx: DistContext) -> Progress:
    """A resumed run's model, optimizer, scheduler and progress from its checkpoint; a new
    run's output folder (rank 0) and progress from zero."""
    if run.state is None:
        if ctx.is_main:
            out_dir.mkdir(parents=True, exist_ok=True)
        return Progress()
    load_model_state(model, run.state["model"], run.resume_from)
    load_training_state(optimizer, scheduler, run.state, run.resume_from)
    if ctx.is_main:
        _complete_stopped_run(out_dir, run.state)
    return _progress_of(run.state)


def _progress_of(state: dict) -> Progress:
    return Progress(state["epoch"], state["step_in_epoch"], state["global_step"], state["best_map"])


def _complete_stopped_run(out_dir: Path, state: dict) -> None:
    """What a stopped or killed run may have left undone by its checkpoint `state` (last.pt):
    log lines past it dropped (simgen_dator.checkpoint.trim_log), best.pt when an evaluation chose
    it but it was not copied yet (simgen_dator.checkpoint.complete_best, whose line goes to stderr as
    the recovery's do)."""
    trim_log(out_dir / LOG, state["global_step"])
    note = complete_best(out_dir, state)
    if note is not None:
        print(note, file=sys.stderr)


def _finish_idle_resume(out_dir: Path, resolved: ResolvedRun, note: str, main: bool) -> dict:
    """A resume with no step to take (simgen_dator.run_options.nothing_to_train, whose `note` it
    prints): it trains nothing and writes only what the stopped run's end would have (the log
    trimmed to last.pt, best.pt where missing, loss.png), then sums up the checkpoint."""
    state, config = resolved.state, resolved.options.config
    if main:
        print(note, file=sys.stderr)
        _complete_stopped_run(out_dir, state)
        if state["best_map"] < 0 and not (out_dir / BEST).exists():
            save_best_as_last(state, out_dir)
        write_loss_plot(out_dir, f"DATOR {config.name}: {state['global_step']} steps")
    with torch.device("meta"):  # parameter counts only: no weights made
        counts = parameter_counts(Dator(config, state["num_classes"]))
    schedule = state.get("schedule", {"total_steps": None})  # not recorded by older checkpoints
    return run_summary(out_dir, main, config, _progress_of(state), None, 0.0, counts, schedule)


def _ddp_wrapped(model: Dator, ctx: DistContext) -> torch.nn.Module:
    """The module the steps run: the model, or its DDP wrapper under torchrun."""
    if not ctx.distributed:
        return model
    return torch.nn.parallel.DistributedDataParallel(
        model, device_ids=[ctx.device.index] if ctx.device.type == "cuda" else None
    )


def _checked_train_set(resolved, train_set) -> str:
    """The training set's digest; a resume refuses a set other than its checkpoint's."""
    digest = train_set_digest(train_set.pids, train_set.rgb, train_set.depth)
    if resolved.state is not None:
        check_same_train_set(resolved.state, digest, resolved.resume_from)
    return digest


def train(
    reid_root: Path,
    config: str | DatorConfig | None,
    out_dir: Path,
    *,
    epochs: int | None = None,
    max_steps: int | None = None,
    eval_every: int | None = None,
    resume: bool = False,
    overwrite: bool = False,
    seed: int | None = None,
    backbone_weights: Path | None = None,
    backbone_family: str | None = None,
    random_backbone: bool = False,
    progress: bool = True,
    device: str | None = None,
    threads: int | None = None,
    path_threads: int | None = None,
) -> dict:
    """Train DATOR on a ReID set; returns a summary (see the module docstring for outputs).

    config: a preset name or a DatorConfig (None: tiny, or the checkpoint's on resume);
    epochs: override the config's epoch count (the LR schedule spans it); max_steps: stop at
    this global step, counted from the run's start on resume too (a stop, not a shorter
    schedule; a resume already there trains nothing and returns the checkpoint's summary;
    without it a resume runs to the end of the schedule); eval_every: evaluate on
    query vs bounding_box_test every this many epochs (0 = never; default 1); seed: default 0;
    backbone_weights / backbone_family: a local timm-style ViT state dict for both backbones and
    its family (simgen_dator.backbone, default google-vit), which sets the colour normalisation;
    random_backbone: accept a frozen backbone (the paper config) without weights. A resume takes
    config, epochs, seed, eval_every and the backbone from the checkpoint; one given explicitly
    that differs is a UserError. threads: torch intra-op threads. path_threads: 2 runs the RGB
    and the depth encoder in two threads (simgen_dator.step; the next batch is built meanwhile), 1 one
    after the other; default 2 for a single CPU process on a machine with >= 2 cores, with one
    intra-op thread each unless `threads` says otherwise (oversubscribed OpenMP threads wait on
    each other). Runs are bit-reproducible for a fixed seed and intra-op thread count, and give
    the same bits with 1 or 2 path threads.
    """
    reid_root, out_dir = Path(reid_root), Path(out_dir)
    check_options(TrainOptions(
        epochs=epochs, max_steps=max_steps, eval_every=eval_every, seed=seed, threads=threads,
        path_threads=path_threads, device=device, random_backbone=random_backbone,
        backbone_weights=None if backbone_weights is None else str(backbone_weights),
        backbone_family=backbone_family, resume=resume, overwrite=overwrite,
        quiet=not progress), flags=True)  # every number in its range, before any work
    device = resolve_device(device)
    main = is_main_process()
    with hold_out_dir(out_dir, main):  # the one writer of out_dir, from before its recovery on
        resolved = resolve_run(out_dir, resume=resume, overwrite=overwrite, config=config,
                               epochs=epochs, seed=seed, eval_every=eval_every,
                               weights=backbone_weights, family=backbone_family,
                               random_backbone=random_backbone, recover=main)
        idle = None if resolved.state is None else nothing_to_train(resolved.state, max_steps)
        if idle is not None:
            return _finish_idle_resume(out_dir, resolved, idle, main)
        return _train_resolved(reid_root, out_dir, resolved, device, max_steps,
                               backbone_weights, progress, threads, path_threads)


def _train_resolved(reid_root: Path, out_dir: Path, resolved: ResolvedRun, device: str | None,
                    max_steps: int | None, backbone_weights: Path | None, progress: bool,
                    threads: int | None, path_threads: int | None) -> dict:
    """train() once its options are resolved and it holds out_dir: data, model, the loop."""
    run = resolved.options
    config, t = run.config, run.config.train
    ctx = setup_distributed(device)
    path_threads = _configure_torch(ctx, config, threads, path_threads)
    train_set, eval_sets = _load_sets(reid_root, config, run.eval_every, progress)
    labels, num_classes = class_labels(train_set.pids)
    attributes = training_attributes(reid_root, train_set.pids, config.train)
    ids_per_batch = _ids_per_batch(resolved, num_classes, ctx, progress)
    digest = _checked_train_set(resolved, train_set)
    model = _build_model(config, num_classes, run.seed,
                         backbone_weights if resolved.state is None else None, ctx, progress)
    optimizer = make_optimizer(model, config)
    schedule = run_schedule(resolved.state, train_set.pids, ids_per_batch, t, run.seed,
                            None if attributes is None else attributes[:, 2])
    scheduler = lr_scheduler(optimizer, schedule, t.warmup_factor)
    progress_state = _start_progress(model, optimizer, scheduler, resolved, out_dir, ctx)
    _barrier(ctx)

    counts = parameter_counts(model)
    log_line(f"DATOR config {config.name!r}, {num_classes} identities, {len(train_set)} crops, "
             f"{schedule['total_steps']} steps in {t.epochs} epochs, world {ctx.world}\n"
             f"{format_parameter_summary(model)}", ctx, progress)
    loop = TrainLoop(_ddp_wrapped(model, ctx), model, optimizer, scheduler, config, train_set,
                     labels, eval_sets, ids_per_batch, ctx, out_dir, num_classes, run, schedule,
                     max_steps, progress, train_set_digest=digest, attributes=attributes)
    paths = PathThreads() if path_threads == 2 else nullcontext()
    with OverwriteGuard(out_dir, active=resolved.state is None and ctx.is_main) as guard, paths:
        loop.paths = paths if isinstance(paths, PathThreads) else None
        last_eval, images_per_s = loop.run(progress_state, guard)
    if ctx.is_main:
        write_loss_plot(out_dir, f"DATOR {config.name}: {progress_state.global_step} steps")

    return run_summary(out_dir, ctx.is_main, config, progress_state, last_eval, images_per_s,
                       counts, schedule)
