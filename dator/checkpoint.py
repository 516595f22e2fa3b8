"""DATOR checkpoint files: atomic writes, validated reads.

A checkpoint is a torch.save'd dict (loaded with weights_only=True):

    format "dator-checkpoint", format_version, config_name, config (full dict), num_classes,
    model (state dict), optimizer, scheduler, epoch (0-based epoch in progress), step_in_epoch,
    global_step, seed, best_map, rng (how the data randomness is derived: nothing mutable)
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


def read_checkpoint(path: Path) -> dict:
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
    return state


def checkpoint_config(state: dict) -> DatorConfig:
    return config_from_dict(state["config"])


def _without_epochs(config: DatorConfig) -> dict:
    data = config_to_dict(config)
    data["train"].pop("epochs")
    return data


def check_same_config(state: dict, config: DatorConfig, path: Path) -> None:
    """UserError unless the checkpoint was made with `config` (the epoch count may differ)."""
    stored = checkpoint_config(state)
    if stored.name != config.name:
        raise UserError(
            f"checkpoint {path} is from config {stored.name!r}, not {config.name!r}"
        )
    if _without_epochs(stored) != _without_epochs(config):
        stored_dict, wanted = _without_epochs(stored), _without_epochs(config)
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
