"""DATOR checkpoint files: atomic writes, validated reads.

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

FORMAT = "dator-checkpoint"
FORMAT_VERSION = 1
LAST = "last.pt"
BEST = "best.pt"
LOG = "log.jsonl"


def _temp_name(path: Path) -> Path:
    return path.with_name(f".{path.name}.tmp{os.getpid()}")


def save_atomic(state: dict, path: Path) -> None:
    """torch.save to a temporary name, then rename: a crash never leaves a half file."""
    tmp = _temp_name(path)
    torch.save(state, tmp)
    os.replace(tmp, path)


def copy_atomic(source: Path, path: Path) -> None:
    tmp = _temp_name(path)
    shutil.copyfile(source, tmp)
    os.replace(tmp, path)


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
