"""DATOR training: PK batches, CE + batch-hard triplet, modality dropout, evaluation, checkpoints.

    train(reid_root, "tiny", out_dir)          one process (CPU or one GPU)
    torchrun --nproc_per_node N -m dator.cli R --config tiny --out DIR     DDP (gloo / nccl)

Determinism and resume: every random draw of the data pipeline derives from (seed, epoch, step,
sample) (see dator.data) and the model has no dropout, so last.pt (model, optimizer, scheduler,
epoch, step) is all the state there is; a resumed run takes exactly the step an uninterrupted
one would. Under DDP all ranks build the same global PK batch and each takes its own identities.
The LR schedule spans `epochs` (never `max_steps`, which only stops early), so stopping and
resuming does not change it.

Outputs in out_dir: log.jsonl (one line per epoch, rank 0), last.pt (every epoch and when
stopping), best.pt (copy of last.pt at the best full-mode mAP).
"""

from __future__ import annotations

import json
import math
import os
import sys
import time
from contextlib import nullcontext
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist

from dator.checkpoint import (
    BEST,
    FORMAT,
    FORMAT_VERSION,
    LAST,
    LOG,
    check_same_config,
    copy_atomic,
    read_checkpoint,
    save_atomic,
)
from dator.config import DatorConfig, config_to_dict, get_config
from dator.data import CropSet, load_split, make_train_batch, pk_epoch_batches
from dator.data import shard_batch as shard_pk_batch
from dator.embed import embed_crop_set
from dator.losses import path_loss, reid_loss
from dator.model import MODES, Dator, build_model, format_parameter_summary, parameter_counts
from dator.vit import load_timm_weights
from simgen.errors import UserError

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
    return torch.optim.AdamW(groups, lr=t.lr)


def nominal_steps_per_epoch(pids: np.ndarray, ids_per_batch: int, views_per_id: int) -> int:
    """PK batches per epoch if no identity ran out early: the LR schedule's unit."""
    chunks = sum(max(1, int((pids == pid).sum()) // views_per_id) for pid in np.unique(pids))
    return max(1, chunks // ids_per_batch)


# ---------------------------------------------------------------- evaluation


@dataclass(frozen=True)
class EvalSets:
    query: CropSet
    gallery: CropSet


def evaluate_model(model: Dator, sets: EvalSets, config: DatorConfig, device) -> dict:
    """mAP / rank-1 / ... (Market-1501 protocol, cosine distance) for the three modes."""
    from simgen.reid_metrics import evaluate

    results = {}
    for mode in MODES:
        q = embed_crop_set(model, sets.query, config.data, mode, device)
        g = embed_crop_set(model, sets.gallery, config.data, mode, device)
        metrics = evaluate(
            1.0 - q @ g.T, sets.query.pids, sets.gallery.pids, sets.query.seqs, sets.gallery.seqs
        )
        results[mode] = {k: float(metrics[k]) for k in ("mAP", "rank1", "rank5", "mINP")}
    return results


# ---------------------------------------------------------------- output folder


def prepare_out_dir(out_dir: Path, resume: bool, overwrite: bool) -> Path | None:
    """The checkpoint to resume from, or None; raises before anything on disk is touched."""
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


def clear_outputs(out_dir: Path) -> None:
    for name in (LAST, BEST, LOG):
        (out_dir / name).unlink(missing_ok=True)


# ---------------------------------------------------------------- the loop


@dataclass
class Progress:
    epoch: int = 0  # 0-based epoch in progress
    step_in_epoch: int = 0
    global_step: int = 0
    best_map: float = -1.0


def _train_step(model, batch, optimizer, scheduler, config: DatorConfig, device) -> list[float]:
    rgb = torch.from_numpy(batch.rgb).to(device, non_blocking=True)
    depth = torch.from_numpy(batch.depth).to(device, non_blocking=True)
    keep_rgb = torch.from_numpy(batch.keep_rgb).to(device)
    keep_depth = torch.from_numpy(batch.keep_depth).to(device)
    labels = torch.from_numpy(batch.labels).to(device)
    t = config.train
    autocast = torch.autocast(device.type, dtype=torch.bfloat16) if t.bf16 else nullcontext()
    with autocast:
        out = model(rgb, depth, keep_rgb=keep_rgb, keep_depth=keep_depth)  # modality dropout
    loss, ce, triplet = reid_loss(
        out.logits, out.feat, labels, label_smoothing=t.label_smoothing, margin=t.triplet_margin
    )
    aux = torch.zeros((), device=loss.device)
    if out.path_logits is not None and t.path_loss_weight > 0:
        for logits, feat, keep in zip(out.path_logits, out.path_feats, (keep_rgb, keep_depth),
                                      strict=True):
            aux = aux + path_loss(logits, feat, labels, keep,
                                  label_smoothing=t.label_smoothing, margin=t.triplet_margin)
        loss = loss + t.path_loss_weight * aux
    optimizer.zero_grad(set_to_none=True)
    loss.backward()
    optimizer.step()
    scheduler.step()
    return [loss.item(), ce.item(), triplet.item(), aux.item()]


def _checkpoint_state(model, optimizer, scheduler, config, num_classes, progress, seed) -> dict:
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
        "seed": seed,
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


def train(
    reid_root: Path,
    config: str | DatorConfig,
    out_dir: Path,
    *,
    epochs: int | None = None,
    max_steps: int | None = None,
    eval_every: int = 1,
    resume: bool = False,
    overwrite: bool = False,
    seed: int = 0,
    backbone_weights: Path | None = None,
    progress: bool = True,
    device: str | None = None,
    threads: int | None = None,
) -> dict:
    """Train DATOR on a ReID set; returns a summary (see the module docstring for outputs).

    epochs: override the config's epoch count (the LR schedule spans it); max_steps: stop after
    this many optimiser steps in total (a stop, not a shorter schedule); eval_every: evaluate on
    query vs bounding_box_test every this many epochs (0 = never); threads: torch intra-op
    threads (on our shared, busy 2-core machines 1 thread trained tiny at ~125 images/s, 2 threads
    at 8-21: oversubscribed OpenMP threads wait on each other).
    Runs are bit-reproducible for a fixed seed and thread count.
    """
    reid_root, out_dir = Path(reid_root), Path(out_dir)
    config = get_config(config)
    if epochs is not None:
        if epochs < 1:
            raise UserError(f"--epochs must be >= 1, got {epochs}")
        config = config.replace(train={"epochs": epochs})
    if max_steps is not None and max_steps < 1:
        raise UserError(f"--max-steps must be >= 1, got {max_steps}")
    if eval_every < 0:
        raise UserError(f"--eval-every must be >= 0, got {eval_every}")
    if backbone_weights is not None and not Path(backbone_weights).is_file():
        raise UserError(f"backbone weights file not found: {backbone_weights}")
    if threads is not None:
        if threads < 1:
            raise UserError(f"--threads must be >= 1, got {threads}")
        torch.set_num_threads(threads)
    ctx = setup_distributed(device)
    if ctx.device.type == "cpu":
        # Near-zero weights and Adam moments produce subnormal floats, which the CPU computes
        # 20-50x slower (steps went from 0.15 s to 6 s on our machines). Flushing them is harmless.
        torch.set_flush_denormal(True)

    resume_from = prepare_out_dir(out_dir, resume, overwrite)
    state = None
    if resume_from is not None:
        state = read_checkpoint(resume_from)
        if epochs is None:
            config = config.replace(train={"epochs": state["config"]["train"]["epochs"]})
        check_same_config(state, config, resume_from)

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
    elif not config.model.train_backbone and state is None:
        _log("warning: frozen random backbone (no --backbone-weights): only LoRA and the "
             "fusion layers learn", ctx, progress)
    model.to(ctx.device)
    optimizer = make_optimizer(model, config)
    steps_per_epoch = nominal_steps_per_epoch(train_set.pids, ids_per_batch, t.views_per_id)
    total_steps = t.epochs * steps_per_epoch
    warmup_steps = round(t.warmup_epochs * steps_per_epoch)
    scheduler = torch.optim.lr_scheduler.LambdaLR(
        optimizer, lambda s: lr_factor(s, total_steps, warmup_steps, t.warmup_factor)
    )
    progress_state = Progress()
    if state is not None:
        model.load_state_dict(state["model"])
        optimizer.load_state_dict(state["optimizer"])
        scheduler.load_state_dict(state["scheduler"])
        progress_state = Progress(
            state["epoch"], state["step_in_epoch"], state["global_step"], state["best_map"]
        )
    elif ctx.is_main:
        out_dir.mkdir(parents=True, exist_ok=True)
        clear_outputs(out_dir)
    _barrier(ctx)

    counts = parameter_counts(model)
    _log(f"DATOR config {config.name!r}, {num_classes} identities, {len(train_set)} crops, "
         f"{steps_per_epoch} steps/epoch, world {ctx.world}\n{format_parameter_summary(model)}",
         ctx, progress)

    train_model = model
    if ctx.distributed:
        train_model = torch.nn.parallel.DistributedDataParallel(
            model, device_ids=[ctx.device.index] if ctx.device.type == "cuda" else None
        )
    batch_size = ids_per_batch * t.views_per_id
    last_eval, images_per_s = None, 0.0
    reached_max_steps = False
    while progress_state.epoch < t.epochs and not reached_max_steps:
        epoch = progress_state.epoch
        batches = pk_epoch_batches(train_set.pids, ids_per_batch, t.views_per_id, seed, epoch)
        sums, done_steps, started = [0.0, 0.0, 0.0, 0.0], 0, time.perf_counter()
        steps = range(progress_state.step_in_epoch, len(batches))
        bar = None
        if ctx.is_main and progress:
            from tqdm import tqdm

            bar = tqdm(steps, desc=f"epoch {epoch + 1}/{t.epochs}", unit="step", leave=False)
        train_model.train()
        for step in bar if bar is not None else steps:
            local = shard_pk_batch(batches[step], t.views_per_id, ctx.rank, ctx.world)
            positions = np.arange(len(local)) + ctx.rank * len(local)
            batch = make_train_batch(
                train_set, local, positions, labels, data=config.data, train=t,
                seed=seed, epoch=epoch, step=step,
            )
            losses = _train_step(train_model, batch, optimizer, scheduler, config, ctx.device)
            sums = [s + v for s, v in zip(sums, losses, strict=True)]
            done_steps += 1
            progress_state.step_in_epoch = step + 1
            progress_state.global_step += 1
            if bar is not None:
                bar.set_postfix(loss=f"{losses[0]:.3f}")
            if max_steps is not None and progress_state.global_step >= max_steps:
                reached_max_steps = True
                break
        if bar is not None:
            bar.close()
        seconds = time.perf_counter() - started
        images_per_s = done_steps * batch_size / max(seconds, 1e-9)
        mean_losses = [s / ctx.world / max(1, done_steps) for s in _reduce_sums(sums, ctx)]
        epoch_complete = progress_state.step_in_epoch >= len(batches)
        if epoch_complete:
            progress_state.epoch += 1
            progress_state.step_in_epoch = 0
        last_round = reached_max_steps or progress_state.epoch >= t.epochs
        evaluate_now = eval_sets is not None and (
            (epoch_complete and (epoch + 1) % eval_every == 0) or last_round
        )

        if ctx.is_main:
            record = {
                "epoch": epoch + 1,
                "steps": done_steps,
                "global_step": progress_state.global_step,
                "complete": epoch_complete,
                "loss": mean_losses[0],
                "ce": mean_losses[1],
                "triplet": mean_losses[2],
                "path_loss": mean_losses[3],
                "lr": optimizer.param_groups[0]["lr"],
                "images_per_s": images_per_s,
                "seconds": seconds,
            }
            improved = False
            if evaluate_now:
                last_eval = evaluate_model(model, eval_sets, config, ctx.device)
                record["eval"] = {m: {k: r[k] for k in ("mAP", "rank1")}
                                  for m, r in last_eval.items()}
                improved = last_eval["full"]["mAP"] > progress_state.best_map
                if improved:
                    progress_state.best_map = last_eval["full"]["mAP"]
            with open(out_dir / LOG, "a") as log:
                log.write(json.dumps(record) + "\n")
            save_atomic(
                _checkpoint_state(model, optimizer, scheduler, config, num_classes,
                                  progress_state, seed),
                out_dir / LAST,
            )
            if improved:
                copy_atomic(out_dir / LAST, out_dir / BEST)
            _log(_epoch_summary(record, last_eval if evaluate_now else None), ctx, progress)
        _barrier(ctx)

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
    }
