"""The options of a DATOR training run, resolved and checked before any work.

A new run takes them from the caller (with the defaults of simgen_dator.config); a resumed one from its
checkpoint, and an option given explicitly that differs from the checkpoint's is a UserError
naming it. Where a run stops (--max-steps, a global step counted from its start) is no run
option: each resume may give its own, and nothing_to_train says when it leaves none to take.
The output folder and the device are checked here too, before anything on disk is touched, and
`hold_out_dir` makes the run the one writer of its output folder.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import torch

from simgen.errors import UserError
from simgen.io.dataset_paths import file_sha256
from simgen.io.staging import output_lock
from simgen_dator.backbone import BackboneWeights, backbone_from_state, describe_backbone
from simgen_dator.checkpoint import (
    BEST,
    LAST,
    RESUME_KEYS,
    check_same_config,
    checkpoint_config,
    read_checkpoint,
    recover_checkpoints,
)
from simgen_dator.config import DEFAULT_CONFIG, DEFAULT_EVAL_EVERY, DEFAULT_SEED, DatorConfig, get_config

TRAIN_WRITER = "simgen train"  # how the output lock's messages name this writer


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


def is_main_process() -> bool:
    """The one process of a plain run, or rank 0 of a torchrun launch (read from the launcher's
    environment: the process group is joined later)."""
    return int(os.environ.get("WORLD_SIZE", "1")) <= 1 or int(os.environ.get("RANK", "0")) == 0


@contextmanager
def hold_out_dir(out_dir: Path, main: bool) -> Iterator[None]:
    """Be the one writer of `out_dir` for the block (the whole run: recovery, resume or overwrite,
    training, the last checkpoint): simgen.io.staging.output_lock on OUT/.lock, held by the main
    process (`main`; under torchrun the other ranks write nothing). A second run into the same
    folder is a one-line UserError naming the live writer's pid, before it touches anything; a
    lock left by a killed run is taken over; the lock goes when the block ends, Ctrl-C too."""
    check_out_dir(out_dir)
    if not main:
        yield
        return
    with output_lock(out_dir, writer=TRAIN_WRITER):
        yield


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


# What a resume may give anew: where it stops, and how this process runs (none is recorded).
RESUME_MAY_CHANGE = "--max-steps, --device, --threads, --path-threads, --quiet"


def _differs(flag: str, given, stored, path: Path) -> UserError:
    if isinstance(given, str):
        given, stored = repr(given), repr(stored)
    return UserError(f"{flag} {given} differs from the checkpoint's {stored} ({path}); a resumed "
                     f"run takes its options from the checkpoint ({RESUME_MAY_CHANGE} aside): "
                     f"leave {flag} out")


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


def nothing_to_train(state: dict, max_steps: int | None) -> str | None:
    """Why a resume of checkpoint `state` has no step to take, or None when it has one.
    --max-steps counts the run's steps from its start, not this resume's: at or past it, or at
    the end of the schedule (its epochs; the resume's default stop), nothing is trained."""
    step, epochs = state["global_step"], checkpoint_config(state).train.epochs
    if max_steps is not None and step >= max_steps:
        return (f"{LAST} is already at step {step} (--max-steps {max_steps} counts the run's "
                "steps from its start): nothing more to train")
    if state["epoch"] >= epochs:
        return (f"{LAST} is already at step {step}, the end of its {epochs} epoch"
                f"{'' if epochs == 1 else 's'}: nothing more to train")
    return None


@dataclass(frozen=True)
class ResolvedRun:
    """What a run starts from: its options, and the checkpoint it resumes (None: a new run)."""

    options: RunOptions
    state: dict | None = None  # the checkpoint's contents (RESUME_KEYS checked)
    resume_from: Path | None = None


def resolve_run(out_dir: Path, *, resume: bool, overwrite: bool, config: str | DatorConfig | None,
                epochs: int | None, seed: int | None, eval_every: int | None,
                weights: Path | None, family: str | None, random_backbone: bool,
                recover: bool = True) -> ResolvedRun:
    """The run's options: from the checkpoint in out_dir on resume, else from the arguments.
    With `recover` (the process holding out_dir's lock: hold_out_dir), what a killed run left in
    out_dir (torn temporaries, checkpoints set aside by --overwrite) is cleaned or put back
    first, one line on stderr each."""
    for note in recover_checkpoints(out_dir) if recover else []:
        print(note, file=sys.stderr)
    resume_from = prepare_out_dir(out_dir, resume, overwrite)
    if resume_from is None:
        return ResolvedRun(fresh_run(config, epochs, seed, eval_every, weights, family,
                                     random_backbone))
    state = read_checkpoint(resume_from, RESUME_KEYS)
    options = resumed_run(state, resume_from, config, epochs, seed, eval_every, weights, family,
                          random_backbone)
    return ResolvedRun(options, state, resume_from)
