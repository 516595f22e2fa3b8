"""The embedding API: `simgen_dator.load(checkpoint).embed(rgb_crops, depth_crops, mode)`.

The embedding is the config's retrieval feature (model.retrieval_feature: the pooled fused
feature, or its BNNeck output; see simgen_dator.model), L2-normalised, so cosine distance = 1 - dot
product.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from simgen.errors import UserError
from simgen_dator.checkpoint import (
    check_same_config,
    checkpoint_config,
    load_model_state,
    read_checkpoint,
)
from simgen_dator.config import DataConfig, DatorConfig, get_config
from simgen_dator.data import CropSet, eval_inputs, prepare_inputs
from simgen_dator.model import MODES, Dator, retrieval_embedding

EMBED_BATCH = 64


@torch.no_grad()
def _embed_batches(model: Dator, batches, mode: str, device) -> np.ndarray:
    """batches: iterable of normalised (rgb, depth) numpy pairs -> (N, E) float32 unit rows."""
    was_training = model.training
    model.eval()
    out = []
    try:
        for rgb, depth in batches:
            r = torch.from_numpy(np.ascontiguousarray(rgb)).to(device)
            d = torch.from_numpy(np.ascontiguousarray(depth)).to(device)
            feats = retrieval_embedding(model, model(r, d, mode=mode)).float()
            out.append(torch.nn.functional.normalize(feats, dim=1).cpu().numpy())
    finally:
        model.train(was_training)
    if not out:
        return np.zeros((0, model.embed_dim), dtype=np.float32)
    return np.concatenate(out).astype(np.float32)


def embed_arrays(
    model: Dator,
    rgb: np.ndarray,
    depth: np.ndarray,
    mode: str = "full",
    device: torch.device | str = "cpu",
    batch_size: int = EMBED_BATCH,
) -> np.ndarray:
    """Normalised inputs (N, 3, H, W), (N, 1, H, W) -> (N, E) float32 unit rows."""
    starts = range(0, len(rgb), batch_size)
    batches = ((rgb[i : i + batch_size], depth[i : i + batch_size]) for i in starts)
    return _embed_batches(model, batches, mode, device)


def embed_crop_set(
    model: Dator,
    crops: CropSet,
    data: DataConfig,
    mode: str = "full",
    device: torch.device | str = "cpu",
    batch_size: int = EMBED_BATCH,
) -> np.ndarray:
    """A cached split -> (N, E); inputs are normalised batch by batch, never all at once."""
    starts = range(0, len(crops), batch_size)
    batches = (eval_inputs(crops, np.arange(i, min(i + batch_size, len(crops))), data)
               for i in starts)
    return _embed_batches(model, batches, mode, device)


class Embedder:
    """A trained DATOR model in eval mode with its preprocessing."""

    def __init__(self, model: Dator, config: DatorConfig, device: torch.device | str = "cpu"):
        self.model = model.to(device).eval()
        self.config = config
        self.device = torch.device(device)
        self.dim = model.embed_dim

    @property
    def needs_focal(self) -> bool:
        """Whether embed() needs focal_px (the depth path sees metric X, Y, Z)."""
        return self.config.data.depth_encoding == "xyz"

    def embed(
        self,
        rgb_crops: list[np.ndarray],
        depth_crops: list[np.ndarray],
        mode: str = "full",
        focal_px=None,
    ) -> np.ndarray:
        """rgb_crops: (h, w, 3) uint8 in RGB order; depth_crops: (h, w) float32 metres, 0 = no
        reading; any sizes (resized here). focal_px: the camera's focal length in pixels (fx,
        (fx, fy), or one (fx, fy) per crop), needed when the model's depth encoding is "xyz"
        (`needs_focal`). Returns (N, E) float32, unit L2 norm per row."""
        if mode not in MODES:
            raise UserError(f"unknown embedding mode {mode!r} (one of {', '.join(MODES)})")
        if not rgb_crops and not depth_crops:
            return np.zeros((0, self.dim), dtype=np.float32)
        rgb, depth = prepare_inputs(rgb_crops, depth_crops, self.config.data, focal_px)
        return embed_arrays(self.model, rgb, depth, mode, self.device)


def load(
    path: str | Path, config: str | DatorConfig | None = None, device: str = "cpu"
) -> Embedder:
    """Embedder from a training checkpoint (last.pt / best.pt).

    With `config`, a checkpoint made with another config is a UserError.
    """
    path = Path(path)
    state = read_checkpoint(path)
    stored = checkpoint_config(state)
    if config is not None:
        check_same_config(state, get_config(config), path)
    model = Dator(stored, state["num_classes"])
    load_model_state(model, state["model"], path)
    return Embedder(model, stored, device)
