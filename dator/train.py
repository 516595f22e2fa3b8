"""DATOR training: PK batches, CE + batch-hard triplet, modality dropout, evaluation, checkpoints.

    train(reid_root, "tiny", out_dir)          one process (CPU or one GPU)
    torchrun --nproc_per_node N -m dator.cli R --config tiny --out DIR     DDP (gloo / nccl)

Determinism and resume: every random draw of the data pipeline derives from (seed, epoch, step,
sample) (see dator.data) and the model has no dropout, so last.pt (model, optimizer, scheduler,
epoch, step) is all the state there is; a resumed run takes exactly the step an uninterrupted
one would. Under DDP all ranks build the same global PK batch and each takes its own identities.
The LR schedule (warm-up, then cosine to 0) spans the steps the PK sampler really yields in
`epochs` epochs (never `max_steps`, which only stops early); it is recorded in the checkpoint, so
stopping and resuming does not change it. A resume takes every run option from the checkpoint.

Outputs in out_dir: log.jsonl (one line per epoch, rank 0), last.pt (every epoch and when
stopping), best.pt (copy of last.pt at the best full-mode mAP). With overwrite, the old ones are
kept until the new run has written its first checkpoint, and put back if it ends before.
"""

from __future__ import annotations

import json
import math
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

from dator.backbone import BackboneWeights, backbone_from_state, describe_backbone, file_sha256
from dator.checkpoint import (
    BEST,
    FORMAT,
    FORMAT_VERSION,
    LAST,
    LOG,
    RESUME_KEYS,
    check_same_config,
    checkpoint_config,
    copy_atomic,
    load_model_state,
    load_training_state,
    read_checkpoint,
    save_atomic,
)
from dator.config import (
    DEFAULT_CONFIG,
    DEFAULT_EVAL_EVERY,
    DEFAULT_SEED,
    DatorConfig,
    TrainOptions,
    config_to_dict,
    get_config,
)
from dator.data import CropSet, load_split, make_train_batch, pk_epoch_batches
from dator.data import shard_batch as shard_pk_batch
from dator.embed import embed_crop_set
from dator.model import MODES, Dator, build_model, format_parameter_summary, parameter_counts
from dator.step import PathThreads, as_batch, cpu_has_bf16, serial_step, to_memory_format
from dator.vit import load_timm_weights
from simgen.errors import UserError
from simgen.options import check_options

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


# ---------------------------------------------------------------- optimiser and schedule


def lr_factor(step: int, total_steps: int, warmup_steps: int, warmup_factor: float) -> float:
    """Linear warm-up from warmup_factor to 1, then cosine from 1 to 0 at total_steps."""
    if step < warmup_steps:
        return warmup_factor + (1 - warmup_factor) * step / warmup_steps
    progress = min(1.0, (step - warmup_steps) / max(1, total_steps - warmup_steps))
    return 0.5 * (1 + math.cos(math.pi * progress))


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


def nominal_steps_per_epoch(pids: np.ndarray, ids_per_batch: int, views_per_id: int) -> int:
    """PK batches per epoch if no identity ran out early: the schedule's unit in checkpoints made
    before the schedule was recorded (a resume of one keeps it)."""
    chunks = sum(max(1, int((pids == pid).sum()) // views_per_id) for pid in np.unique(pids))
    return max(1, chunks // ids_per_batch)


# ---------------------------------------------------------------- evaluation


@dataclass(frozen=True)
class EvalSets:
    query: CropSet
    gallery: CropSet


def evaluate_model(model: Dator, sets: EvalSets, config: DatorConfig, device) -> dict:
    """mAP / rank-1 / ... (Market-1501 protocol, cosine distance) for the three modes."""
    from dator.metrics import evaluate

    results = {}
    for mode in MODES:
        q = embed_crop_set(model, sets.query, config.data, mode, device)
        g = embed_crop_set(model, sets.gallery, config.data, mode, device)
        metrics = evaluate(
            1.0 - q @ g.T, sets.query.pids, sets.gallery.pids, sets.query.seqs, sets.gallery.seqs
        )
        results[mode] = {k: float(metrics[k]) for k in ("mAP", "rank1", "rank5", "mINP")}
    return results


# ---------------------------------------------------------------- run options and checks


def resolve_device(device: str | None) -> str | None:
    """--device checked against this torch: UserError for a bogus name or a missing GPU."""
    if device is None:
        return None
    try:
        dev = torch.device(device)
    except (RuntimeError, TypeError):
        raise UserError(f"--device {device!r} is not a torch device (cpu, cuda, cuda:N)") from None
    if dev.type == "cuda":
        if not torch.cuda.is_available():
            why = "a CPU-only build" if torch.version.cuda is None else "no GPU visible"
            raise UserError(f"--device {device}: this torch has no CUDA ({why}); use --device cpu")
        if dev.index is not None and dev.index >= torch.cuda.device_count():
            raise UserError(f"--device {device}: only {torch.cuda.device_count()} GPU(s) "
                            f"(cuda:0..cuda:{torch.cuda.device_count() - 1})")
    elif dev.type != "cpu":
        raise UserError(f"--device {device!r}: only cpu and cuda[:N] are supported")
    return device


def check_out_dir(out_dir: Path) -> None:
    """--out must be a folder, or a path under a writable folder (UserError otherwise)."""
    if out_dir.exists() and not out_dir.is_dir():
        raise UserError(f"--out {out_dir} is a file, not a folder")
    parent = out_dir
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    if not parent.is_dir():
        raise UserError(f"--out {out_dir} is under {parent}, which is a file")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise UserError(f"--out {out_dir}: {parent} is not writable")


def prepare_out_dir(out_dir: Path, resume: bool, overwrite: bool) -> Path | None:
    """The checkpoint to resume from, or None; raises before anything on disk is touched."""
    check_out_dir(out_dir)
    last = out_dir / LAST
    existing = [p for p in (out_dir / LAST, out_dir / BEST) if p.exists()]
    if resume:
        if not last.is_file():
            raise UserError(f"nothing to resume: no {LAST} in {out_dir}")
        return last
    if existing and not overwrite:
        raise UserError(
            f"{out_dir} already holds checkpoints ({', '.join(p.name for p in existing)}); "
            "use --resume to continue or --overwrite to start again"
        )
    return None


@dataclass(frozen=True)
class RunOptions:
    """Everything a run is made of besides the data: what a resume takes from the checkpoint."""

    config: DatorConfig  # with train.epochs and the backbone's colour statistics applied
    seed: int
    eval_every: int
    backbone: BackboneWeights
    random_backbone: bool

    def to_dict(self) -> dict:
        return {"eval_every": self.eval_every, "random_backbone": self.random_backbone}


def fresh_run(config: str | DatorConfig | None, epochs: int | None, seed: int | None,
              eval_every: int | None, weights: Path | None, family: str | None,
              random_backbone: bool) -> RunOptions:
    """The options of a new run, with the paper's frozen backbone refused without weights."""
    config = get_config(DEFAULT_CONFIG if config is None else config)
    if epochs is not None:
        config = config.replace(train={"epochs": epochs})
    if random_backbone and weights is not None:
        raise UserError("--random-backbone and --backbone-weights contradict each other")
    backbone = describe_backbone(weights, family, config.data)
    if not config.model.train_backbone and backbone.is_random and not random_backbone:
        raise UserError(
            f"config {config.name!r} freezes its backbones (model.train_backbone = false): pass "
            "--backbone-weights PATH (a local timm-style ViT state dict), or --random-backbone "
            "to train only LoRA and the fusion layers on a frozen random ViT"
        )
    config = config.replace(data=backbone.data_changes())
    return RunOptions(config, DEFAULT_SEED if seed is None else seed,
                      DEFAULT_EVAL_EVERY if eval_every is None else eval_every, backbone,
                      random_backbone)


def _differs(flag: str, given, stored, path: Path) -> UserError:
    if isinstance(given, str):
        given, stored = repr(given), repr(stored)
    return UserError(f"{flag} {given} differs from the checkpoint's {stored} ({path}); a resumed "
                     f"run takes its options from the checkpoint: leave {flag} out")


def resumed_run(state: dict, path: Path, config: str | DatorConfig | None, epochs: int | None,
                seed: int | None, eval_every: int | None, weights: Path | None,
                family: str | None, random_backbone: bool) -> RunOptions:
    """The options stored in `state`; an explicit option that differs is a UserError naming it."""
    stored = checkpoint_config(state)
    if config is not None:
        check_same_config(state, get_config(config), path)
    stored_epochs = stored.train.epochs
    if epochs is not None and epochs != stored_epochs:
        raise _differs("--epochs", epochs, stored_epochs, path)
    if seed is not None and seed != state["seed"]:
        raise _differs("--seed", seed, state["seed"], path)
    run = state.get("run") or {}
    if "eval_every" in run:
        stored_eval = int(run["eval_every"])
        if eval_every is not None and eval_every != stored_eval:
            raise _differs("--eval-every", eval_every, stored_eval, path)
    else:  # a checkpoint from before run options were recorded: nothing to differ from
        stored_eval = DEFAULT_EVAL_EVERY if eval_every is None else eval_every
    backbone = backbone_from_state(state, stored.data)
    if family is not None and family != backbone.family:
        raise _differs("--backbone-family", family, backbone.family, path)
    if weights is not None:
        if not Path(weights).is_file():
            raise UserError(f"backbone weights file not found: {weights}")
        if file_sha256(Path(weights)) != backbone.sha256:
            was = "a random backbone" if backbone.is_random else f"weights {backbone.file}"
            raise UserError(f"--backbone-weights {weights} are not what the checkpoint started "
                            f"from ({was}, {path}): leave --backbone-weights out")
    stored_random = bool(run.get("random_backbone", random_backbone))
    if random_backbone and not stored_random:
        raise UserError(f"--random-backbone: the checkpoint's run did not use it ({path}); a "
                        "resumed run takes its options from the checkpoint: leave it out")
    return RunOptions(stored, int(state["seed"]), stored_eval, backbone, stored_random)


# ---------------------------------------------------------------- the LR schedule's length


def epoch_step_counts(pids: np.ndarray, ids_per_batch: int, views_per_id: int, seed: int,
                      epochs: int) -> list[int]:
    """The PK batches the sampler really yields in each epoch (it ends an epoch once fewer than
    P identities have crops left, so epochs differ and fall short of the nominal count)."""
    return [len(pk_epoch_batches(pids, ids_per_batch, views_per_id, seed, epoch))
            for epoch in range(epochs)]


def schedule_steps(counts: list[int], warmup_epochs: float) -> tuple[int, int]:
    """(total_steps, warmup_steps) of the LR schedule over epochs of `counts` steps."""
    total = max(1, sum(counts))
    whole = min(int(warmup_epochs), len(counts))
    warmup = sum(counts[:whole])
    if whole < len(counts):
        # Half up (Python's round() takes 2.5 steps to 2 but 3.5 to 4).
        warmup += math.floor((warmup_epochs - whole) * counts[whole] + 0.5)
    return total, min(warmup, total)


# ---------------------------------------------------------------- --overwrite without loss


class OverwriteGuard:
    """`--overwrite` that loses nothing: the old last.pt, best.pt and log.jsonl are set aside
    under hidden names, deleted once the new run has written its first checkpoint (commit), and
    put back if the run ends before that (an error, Ctrl-C)."""

    NAMES = (LAST, BEST, LOG)

    def __init__(self, out_dir: Path, active: bool) -> None:
        self.out_dir = out_dir
        self.active = active
        self.aside: list[tuple[Path, Path]] = []

    def _aside_name(self, path: Path) -> Path:
        return path.with_name(f".{path.name}.overwritten-{os.getpid()}")

    def __enter__(self) -> OverwriteGuard:
        if not self.active:
            return self
        try:
            for name in self.NAMES:
                path = self.out_dir / name
                if path.exists():
                    aside = self._aside_name(path)
                    os.replace(path, aside)
                    self.aside.append((path, aside))
        except BaseException:  # an interrupt half way: put back what was set aside
            self._restore()
            raise
        return self

    def _restore(self) -> None:
        for path, aside in self.aside:
            path.unlink(missing_ok=True)
            os.replace(aside, path)
        self.aside = []

    def commit(self) -> None:
        for _, aside in self.aside:
            aside.unlink(missing_ok=True)
        self.aside = []

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.commit()
            return
        if self.aside:  # no new checkpoint yet: drop the new run's files, put the old ones back
            for name in self.NAMES:
                (self.out_dir / name).unlink(missing_ok=True)
            self._restore()


# ---------------------------------------------------------------- the loop


@dataclass
class Progress:
    epoch: int = 0  # 0-based epoch in progress
    step_in_epoch: int = 0
    global_step: int = 0
    best_map: float = -1.0


def _checkpoint_state(model, optimizer, scheduler, config, num_classes, progress, run: RunOptions,
                      schedule: dict) -> dict:
    return {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "config_name": config.name,
        "config": config_to_dict(config),
        "num_classes": num_classes,
        "model": model.state_dict(),
        "optimizer": optimizer.state_dict(),
        "scheduler": scheduler.state_dict(),
        "epoch": progress.epoch,
        "step_in_epoch": progress.step_in_epoch,
        "global_step": progress.global_step,
        "best_map": progress.best_map,
        "seed": run.seed,
        "backbone": run.backbone.to_dict(),
        "run": run.to_dict(),
        "schedule": dict(schedule),
        "rng": {"scheme": "numpy default_rng([seed, epoch, step, sample]); no mutable state"},
    }


def _reduce_sums(values: list[float], ctx: DistContext) -> list[float]:
    if not ctx.distributed:
        return values
    tensor = torch.tensor(values, dtype=torch.float64, device=ctx.device)
    dist.all_reduce(tensor)
    return tensor.tolist()


def _log(message: str, ctx: DistContext, progress: bool) -> None:
    if ctx.is_main and progress:
        from tqdm import tqdm

        tqdm.write(message, file=sys.stderr)


def _epoch_summary(record: dict, metrics: dict | None) -> str:
    text = (f"epoch {record['epoch']}: loss {record['loss']:.4f} (ce {record['ce']:.3f}, "
            f"triplet {record['triplet']:.3f}), {record['images_per_s']:.1f} img/s")
    if metrics is not None:
        text += "; " + ", ".join(
            f"{m} mAP {r['mAP']:.1f} R1 {r['rank1']:.1f}" for m, r in metrics.items()
        )
    return text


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
    paths: PathThreads | None = None  # the encoders in two threads (dator.step), else serial

    def run(self, state: Progress, guard: OverwriteGuard) -> tuple[dict | None, float]:
        """Train until the last epoch or max_steps; returns (last evaluation, images/s)."""
        t, ctx = self.config.train, self.ctx
        seed = self.run_options.seed
        batch_size = self.ids_per_batch * t.views_per_id
        last_eval, images_per_s = None, 0.0
        reached_max_steps = False
        while state.epoch < t.epochs and not reached_max_steps:
            epoch = state.epoch
            batches = pk_epoch_batches(self.train_set.pids, self.ids_per_batch, t.views_per_id,
                                       seed, epoch)
            sums, done_steps, started = [0.0, 0.0, 0.0, 0.0], 0, time.perf_counter()
            steps = range(state.step_in_epoch, len(batches))
            bar = None
            if ctx.is_main and self.progress:
                from tqdm import tqdm

                bar = tqdm(steps, desc=f"epoch {epoch + 1}/{t.epochs}", unit="step", leave=False)
            self.train_model.train()

            def make_batch(step: int, epoch=epoch, batches=batches):
                local = shard_pk_batch(batches[step], t.views_per_id, ctx.rank, ctx.world)
                positions = np.arange(len(local)) + ctx.rank * len(local)
                return make_train_batch(
                    self.train_set, local, positions, self.labels, data=self.config.data,
                    train=t, seed=seed, epoch=epoch, step=step,
                )

            upcoming = None
            for step in bar if bar is not None else steps:
                batch = make_batch(step) if upcoming is None else as_batch(upcoming)
                if self.paths is None:
                    losses = serial_step(self.train_model, batch, self.optimizer,
                                         self.scheduler, self.config, ctx.device)
                else:
                    last = step + 1 >= len(batches) or (
                        self.max_steps is not None and state.global_step + 1 >= self.max_steps)
                    losses, upcoming = self.paths.step(
                        self.model, batch, self.optimizer, self.scheduler, self.config,
                        ctx.device, None if last else partial(make_batch, step + 1))
                sums = [s + v for s, v in zip(sums, losses, strict=True)]
                done_steps += 1
                state.step_in_epoch = step + 1
                state.global_step += 1
                if bar is not None:
                    bar.set_postfix(loss=f"{losses[0]:.3f}")
                if self.max_steps is not None and state.global_step >= self.max_steps:
                    reached_max_steps = True
                    break
            if bar is not None:
                bar.close()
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
                record = {
                    "epoch": epoch + 1,
                    "steps": done_steps,
                    "global_step": state.global_step,
                    "complete": epoch_complete,
                    "loss": mean_losses[0],
                    "ce": mean_losses[1],
                    "triplet": mean_losses[2],
                    "path_loss": mean_losses[3],
                    "lr": self.optimizer.param_groups[0]["lr"],
                    "images_per_s": images_per_s,
                    "seconds": seconds,
                }
                if evaluate_now:
                    last_eval = evaluate_model(self.model, self.eval_sets, self.config,
                                               ctx.device)
                    record["eval"] = {m: {k: r[k] for k in ("mAP", "rank1")}
                                      for m, r in last_eval.items()}
                self._write(record, last_eval if evaluate_now else None, state, guard)
            _barrier(ctx)
        return last_eval, images_per_s

    def _write(self, record: dict, metrics: dict | None, state: Progress,
               guard: OverwriteGuard) -> None:
        improved = metrics is not None and metrics["full"]["mAP"] > state.best_map
        if improved:
            state.best_map = metrics["full"]["mAP"]
        out_dir = self.out_dir
        with open(out_dir / LOG, "a") as log:
            log.write(json.dumps(record) + "\n")
        save_atomic(
            _checkpoint_state(self.model, self.optimizer, self.scheduler, self.config,
                              self.num_classes, state, self.run_options, self.schedule),
            out_dir / LAST,
        )
        if improved:
            copy_atomic(out_dir / LAST, out_dir / BEST)
        guard.commit()  # the new run has a checkpoint: the overwritten one may go
        _log(_epoch_summary(record, metrics), self.ctx, self.progress)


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
    epochs: override the config's epoch count (the LR schedule spans it); max_steps: stop after
    this many optimiser steps in total (a stop, not a shorter schedule); eval_every: evaluate on
    query vs bounding_box_test every this many epochs (0 = never; default 1); seed: default 0;
    backbone_weights / backbone_family: a local timm-style ViT state dict for both backbones and
    its family (dator.backbone, default google-vit), which sets the colour normalisation;
    random_backbone: accept a frozen backbone (the paper config) without weights. A resume takes
    config, epochs, seed, eval_every and the backbone from the checkpoint; one given explicitly
    that differs is a UserError. threads: torch intra-op threads (on our shared, busy 2-core
    machines 1 thread trained tiny at ~125 images/s, 2 threads at 8-21: oversubscribed OpenMP
    threads wait on each other). path_threads: 2 runs the RGB and the depth encoder in two
    threads (dator.step; the next batch is built meanwhile), 1 one after the other; default 2 for
    a single CPU process on a machine with >= 2 cores, with one intra-op thread each unless
    `threads` says otherwise. Runs are bit-reproducible for a fixed seed and intra-op thread
    count, and give the same bits with 1 or 2 path threads.
    """
    reid_root, out_dir = Path(reid_root), Path(out_dir)
    check_options(TrainOptions(
        epochs=epochs, max_steps=max_steps, eval_every=eval_every, seed=seed, threads=threads,
        path_threads=path_threads, device=device, random_backbone=random_backbone,
        backbone_weights=None if backbone_weights is None else str(backbone_weights),
        backbone_family=backbone_family, resume=resume, overwrite=overwrite,
        quiet=not progress), flags=True)  # every number in its range, before any work
    device = resolve_device(device)
    resume_from = prepare_out_dir(out_dir, resume, overwrite)
    state = None
    if resume_from is not None:
        state = read_checkpoint(resume_from, RESUME_KEYS)
        run = resumed_run(state, resume_from, config, epochs, seed, eval_every,
                          backbone_weights, backbone_family, random_backbone)
    else:
        run = fresh_run(config, epochs, seed, eval_every, backbone_weights, backbone_family,
                        random_backbone)
    config, seed, eval_every = run.config, run.seed, run.eval_every
    ctx = setup_distributed(device)
    if path_threads is None:
        path_threads = 2 if (ctx.device.type == "cpu" and not ctx.distributed
                             and (os.cpu_count() or 1) >= 2) else 1
    if path_threads == 2 and (ctx.device.type != "cpu" or ctx.distributed):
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

    train_set = load_split(reid_root, "bounding_box_train", config.data, progress=progress)
    eval_sets = None
    if eval_every > 0:
        eval_sets = EvalSets(
            load_split(reid_root, "query", config.data, progress=progress),
            load_split(reid_root, "bounding_box_test", config.data, progress=progress),
        )
    class_of_pid = {int(pid): i for i, pid in enumerate(np.unique(train_set.pids))}
    labels = np.array([class_of_pid[int(p)] for p in train_set.pids], dtype=np.int64)
    num_classes = len(class_of_pid)
    t = config.train
    ids_per_batch = min(t.ids_per_batch, num_classes) // ctx.world * ctx.world
    if ids_per_batch < 2 * ctx.world:  # batch-hard mining needs a negative on every rank
        raise UserError(
            f"ReID set has {num_classes} training identities: too few for PK batches over "
            f"{ctx.world} process(es) (need >= {2 * ctx.world})"
        )
    if ids_per_batch != t.ids_per_batch:
        _log(f"only {num_classes} training identities: P = {ids_per_batch}", ctx, progress)
    if state is not None and state["num_classes"] != num_classes:
        raise UserError(
            f"checkpoint {resume_from} was trained with {state['num_classes']} identities, "
            f"this ReID set has {num_classes}"
        )

    model = build_model(config, num_classes, seed=seed)
    if backbone_weights is not None and state is None:
        for backbone in (model.rgb_backbone, model.depth_backbone):
            missing = load_timm_weights(backbone, Path(backbone_weights))
            if missing:
                _log(f"backbone weights lack {len(missing)} keys: {missing[:4]}", ctx, progress)
    to_memory_format(model.to(ctx.device), config)
    optimizer = make_optimizer(model, config)
    if state is not None and "schedule" in state:
        total_steps = int(state["schedule"]["total_steps"])
        warmup_steps = int(state["schedule"]["warmup_steps"])
    elif state is not None:  # a checkpoint from before the schedule was recorded
        nominal = nominal_steps_per_epoch(train_set.pids, ids_per_batch, t.views_per_id)
        # round() as those runs computed it when they started
        total_steps, warmup_steps = t.epochs * nominal, round(t.warmup_epochs * nominal)
    else:
        counts = epoch_step_counts(train_set.pids, ids_per_batch, t.views_per_id, seed, t.epochs)
        total_steps, warmup_steps = schedule_steps(counts, t.warmup_epochs)
    schedule = {"total_steps": total_steps, "warmup_steps": warmup_steps}
    scheduler = torch.optim.lr_scheduler.LambdaLR(
        optimizer, lambda s: lr_factor(s, total_steps, warmup_steps, t.warmup_factor)
    )
    progress_state = Progress()
    if state is not None:
        load_model_state(model, state["model"], resume_from)
        load_training_state(optimizer, scheduler, state, resume_from)
        progress_state = Progress(
            state["epoch"], state["step_in_epoch"], state["global_step"], state["best_map"]
        )
    elif ctx.is_main:
        out_dir.mkdir(parents=True, exist_ok=True)
    _barrier(ctx)

    counts = parameter_counts(model)
    _log(f"DATOR config {config.name!r}, {num_classes} identities, {len(train_set)} crops, "
         f"{total_steps} steps in {t.epochs} epochs, world {ctx.world}\n"
         f"{format_parameter_summary(model)}", ctx, progress)

    train_model = model
    if ctx.distributed:
        train_model = torch.nn.parallel.DistributedDataParallel(
            model, device_ids=[ctx.device.index] if ctx.device.type == "cuda" else None
        )
    loop = TrainLoop(train_model, model, optimizer, scheduler, config, train_set, labels,
                     eval_sets, ids_per_batch, ctx, out_dir, num_classes, run, schedule,
                     max_steps, progress)
    paths = PathThreads() if path_threads == 2 else nullcontext()
    with OverwriteGuard(out_dir, active=state is None and ctx.is_main) as guard, paths:
        loop.paths = paths if isinstance(paths, PathThreads) else None
        last_eval, images_per_s = loop.run(progress_state, guard)

    return {
        "out_dir": str(out_dir),
        "is_main": ctx.is_main,
        "config": config.name,
        "epochs_done": progress_state.epoch,
        "global_step": progress_state.global_step,
        "best_mAP": progress_state.best_map,
        "last_eval": last_eval,
        "images_per_s": images_per_s,
        "parameters": counts,
        "total_steps": total_steps,
    }
