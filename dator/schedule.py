"""The LR schedule of a DATOR run: linear warm-up, then cosine to 0, over the steps the PK sampler
really yields in the run's epochs (never max_steps, which only stops early). A checkpoint records
it (total_steps, warmup_steps), so a resumed run keeps the schedule it began with."""

from __future__ import annotations

import math

import numpy as np
import torch

from simgen_dator.data import pk_epoch_batches


def lr_factor(step: int, total_steps: int, warmup_steps: int, warmup_factor: float) -> float:
    """Linear warm-up from warmup_factor to 1, then cosine from 1 to 0 at total_steps."""
    if step < warmup_steps:
        return warmup_factor + (1 - warmup_factor) * step / warmup_steps
    progress = min(1.0, (step - warmup_steps) / max(1, total_steps - warmup_steps))
    return 0.5 * (1 + math.cos(math.pi * progress))


def nominal_steps_per_epoch(pids: np.ndarray, ids_per_batch: int, views_per_id: int) -> int:
    """PK batches per epoch if no identity ran out early: the schedule's unit in checkpoints made
    before the schedule was recorded (a resume of one keeps it)."""
    chunks = sum(max(1, int((pids == pid).sum()) // views_per_id) for pid in np.unique(pids))
    return max(1, chunks // ids_per_batch)


def epoch_step_counts(pids: np.ndarray, ids_per_batch: int, views_per_id: int, seed: int,
                      epochs: int, twin_groups: float = 0.0, groups: np.ndarray | None = None
                      ) -> list[int]:
    """The PK batches the sampler really yields in each epoch (it ends an epoch once fewer than
    P identities have crops left, so epochs differ and fall short of the nominal count)."""
    return [len(pk_epoch_batches(pids, ids_per_batch, views_per_id, seed, epoch, twin_groups,
                                 groups))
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


def run_schedule(state: dict | None, pids: np.ndarray, ids_per_batch: int, t, seed: int,
                 groups: np.ndarray | None = None) -> dict:
    """total_steps and warmup_steps of the LR schedule: a resumed run's from its checkpoint
    `state`, a new run's (state None) from the steps the sampler yields in its epochs (`t`:
    the config's simgen_dator.config.TrainConfig; groups: each crop's twin group, for
    t.twin_groups)."""
    if state is not None and "schedule" in state:
        total_steps = int(state["schedule"]["total_steps"])
        warmup_steps = int(state["schedule"]["warmup_steps"])
    elif state is not None:  # a checkpoint from before the schedule was recorded
        nominal = nominal_steps_per_epoch(pids, ids_per_batch, t.views_per_id)
        # round() as those runs computed it when they started
        total_steps, warmup_steps = t.epochs * nominal, round(t.warmup_epochs * nominal)
    else:
        counts = epoch_step_counts(pids, ids_per_batch, t.views_per_id, seed, t.epochs,
                                   t.twin_groups, groups)
        total_steps, warmup_steps = schedule_steps(counts, t.warmup_epochs)
    return {"total_steps": total_steps, "warmup_steps": warmup_steps}


def lr_scheduler(optimizer: torch.optim.Optimizer, schedule: dict, warmup_factor: float
                 ) -> torch.optim.lr_scheduler.LambdaLR:
    """The optimizer's LambdaLR over `schedule` (run_schedule's), by lr_factor."""
    # A lambda, not a callable object: LambdaLR's state dict stores an object's __dict__ and
    # nothing for a function, and the checkpoint's stays what it was.
    total_steps, warmup_steps = schedule["total_steps"], schedule["warmup_steps"]
    return torch.optim.lr_scheduler.LambdaLR(
        optimizer, lambda s: lr_factor(s, total_steps, warmup_steps, warmup_factor)
    )

