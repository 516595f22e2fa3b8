"""DATOR checkpoint files: atomic writes, validated reads, and `--overwrite` that loses nothing.

A checkpoint is a torch.save'd dict (loaded with weights_only=True):

    format "dator-checkpoint", format_version, config_name, config (full dict), num_classes,
    model (state dict), optimizer, scheduler, epoch (0-based epoch in progress), step_in_epoch,
    global_step, seed, best_map, rng (how the data randomness is derived: nothing mutable),
    and since they were added (older checkpoints lack them and still load):
    backbone (dator.backbone.BackboneWeights as a dict), run (the run's other options:
    eval_every, random_backbone) and schedule (total_steps, warmup_steps of the LR schedule).
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import torch

from dator.config import DatorConfig, config_from_dict, config_to_dict
from simgen.errors import UserError
from simgen.io.atomic import atomic_path

FORMAT = "dator-checkpoint"
FORMAT_VERSION = 1
LAST = "last.pt"
BEST = "best.pt"
LOG = "log.jsonl"


def save_atomic(state: dict, path: Path) -> None:
    """torch.save to a temporary name, then rename: a crash never leaves a half file. The
    temporary name keeps no extension of its own: torch.save records the file's name less its
    last extension inside the file, so the bytes do not depend on the PID."""
    with atomic_path(path, keep_extension=False) as tmp:
        torch.save(state, tmp)


def copy_atomic(source: Path, path: Path) -> None:
    """A byte copy of `source` at `path`, written atomically."""
    with atomic_path(path) as tmp:
        shutil.copyfile(source, tmp)


# What reading a checkpoint needs: for inference, and for resuming its training.
INFERENCE_KEYS = {"config": dict, "num_classes": int, "model": dict}
RESUME_KEYS = {**INFERENCE_KEYS, "optimizer": dict, "scheduler": dict, "epoch": int,
               "step_in_epoch": int, "global_step": int, "best_map": float, "seed": int}


def check_keys(state: dict, required: dict[str, type], path: Path) -> None:
    """UserError naming the first missing or mistyped entry of a checkpoint."""
    missing = [key for key in required if key not in state]
    if missing:
        raise UserError(f"checkpoint {path} lacks {', '.join(repr(k) for k in missing)}: "
                        "not a complete DATOR checkpoint")
    for key, kind in required.items():
        value = state[key]
        ok = isinstance(value, kind) and not (kind is int and isinstance(value, bool))
        if kind is float:
            ok = isinstance(value, int | float) and not isinstance(value, bool)
        if not ok:
            raise UserError(f"checkpoint {path}: {key!r} should be {kind.__name__}, got "
                            f"{type(value).__name__}")


def read_checkpoint(path: Path, required: dict[str, type] = INFERENCE_KEYS) -> dict:
    path = Path(path)
    if not path.is_file():
        raise UserError(f"DATOR checkpoint not found: {path}")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # any unreadable file is the user's input error
        name = type(exc).__name__
        raise UserError(f"not a DATOR checkpoint (unreadable: {name}): {path}") from None
    if not isinstance(state, dict) or state.get("format") != FORMAT:
        raise UserError(f"not a DATOR checkpoint (no '{FORMAT}' marker): {path}")
    if state.get("format_version") != FORMAT_VERSION:
        raise UserError(
            f"DATOR checkpoint format version {state.get('format_version')} is not supported "
            f"(expected {FORMAT_VERSION}): {path}"
        )
    check_keys(state, required, path)
    return state


def _first_detail(exc: Exception) -> str:
    """The first informative line of a torch loading error (its first line is a header)."""
    lines = [line.strip() for line in str(exc).splitlines() if line.strip()]
    return (lines[1] if len(lines) > 1 else lines[0]) if lines else type(exc).__name__


def load_model_state(model: torch.nn.Module, weights: dict, path: Path) -> None:
    """model.load_state_dict(weights), or a UserError naming the first key that does not fit."""
    try:
        result = model.load_state_dict(weights, strict=False)
    except (RuntimeError, TypeError, AttributeError, ValueError) as exc:
        raise UserError(f"checkpoint {path} does not match its own config: "
                        f"{_first_detail(exc)}") from None
    problems = [f"missing {k}" for k in result.missing_keys]
    problems += [f"unexpected {k}" for k in result.unexpected_keys]
    if problems:
        raise UserError(f"checkpoint {path} does not match its own config: {problems[0]} "
                        f"({len(problems)} key(s) in all)")


def load_training_state(optimizer, scheduler, state: dict, path: Path) -> None:
    """Optimizer and scheduler state from a checkpoint, or a one-line UserError."""
    try:
        optimizer.load_state_dict(state["optimizer"])
        scheduler.load_state_dict(state["scheduler"])
    except (RuntimeError, ValueError, KeyError, TypeError, AttributeError) as exc:
        raise UserError(f"checkpoint {path}: its optimizer / scheduler state does not fit the "
                        f"model: {_first_detail(exc)}") from None


def checkpoint_config(state: dict) -> DatorConfig:
    return config_from_dict(state["config"])


# Fields a run sets besides its config: the epoch count (a run option of its own, --epochs) and
# the colour statistics (from the backbone weights' family).
RUN_FIELDS = (("train", "epochs"), ("data", "rgb_mean"), ("data", "rgb_std"))


def _without_run_fields(config: DatorConfig) -> dict:
    data = config_to_dict(config)
    for section, key in RUN_FIELDS:
        data[section].pop(key)
    return data


def check_same_config(state: dict, config: DatorConfig, path: Path) -> None:
    """UserError unless the checkpoint was made with `config` (RUN_FIELDS aside)."""
    stored = checkpoint_config(state)
    if stored.name != config.name:
        raise UserError(
            f"checkpoint {path} is from config {stored.name!r}, not {config.name!r}"
        )
    if _without_run_fields(stored) != _without_run_fields(config):
        stored_dict, wanted = _without_run_fields(stored), _without_run_fields(config)
        changed = [
            f"{section}.{key}"
            for section in ("model", "data", "train")
            for key in stored_dict[section]
            if stored_dict[section][key] != wanted[section][key]
        ]
        raise UserError(
            f"checkpoint {path} is from a different {config.name!r} config "
            f"(differs in {', '.join(changed)})"
        )


def checkpoint_state(model, optimizer, scheduler, config: DatorConfig, num_classes: int, progress,
                     run, schedule: dict) -> dict:
    """The checkpoint dict of a run (the format above): progress is dator.train.Progress, run
    dator.run_options.RunOptions."""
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
