"""Self-supervised pretraining of DATOR's two backbones on generated crops: masked image
modelling as in SimMIM (Xie et al., CVPR 2022). Each crop is augmented as training augments it
(random erasing off), a random share of its patches is replaced by a learned mask token before
the ViT, and a linear head on the ViT's output tokens predicts the masked patches' normalised
inputs, scored by L1 over the masked patches only. RGB and depth each have their own ViT, mask
token and head; a crop's two inputs share one mask. No label is read: any ReID set's training
crops serve (not the scenes a model is later tested on).

    simgen pretrain R [R ...] --out backbones.pt [--config tiny] [--steps 1500] [--seed 0]
    simgen train R --backbone-weights backbones.pt ...

The file (simgen_dator.backbone.PRETRAINED_FORMAT) holds each path's ViT state dict in timm's
key layout, without LoRA adapters, the colour statistics the inputs were normalised with (the
config's), and what made it: the config, the sets, the options and the loss every
LOSS_EVERY steps. Deterministic by seed on a given thread count.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np
import torch
from torch import nn

from simgen.errors import UserError
from simgen.options import options_to_dict
from simgen_dator.backbone import PATHS, PRETRAINED_FORMAT
from simgen_dator.checkpoint import save_atomic
from simgen_dator.config import DEFAULT_CONFIG, DatorConfig, PretrainOptions, get_config
from simgen_dator.data import CropSet, augment_sample, load_split, sample_rng
from simgen_dator.model import make_backbone
from simgen_dator.schedule import lr_factor
from simgen_dator.vit import VisionTransformer

LOSS_EVERY = 10
WARMUP_FRACTION = 0.05  # of the steps, when --warmup-steps is not given
WARMUP_FACTOR = 0.01


def patchify(x: torch.Tensor, patch: int) -> torch.Tensor:
    """(B, C, H, W) -> (B, N, patch * patch * C), patches in the ViT's row-major order."""
    b, c, h, w = x.shape
    x = x.reshape(b, c, h // patch, patch, w // patch, patch)
    return x.permute(0, 2, 4, 3, 5, 1).reshape(b, (h // patch) * (w // patch), patch * patch * c)


def masked_l1(pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean absolute error over the masked patches' values (mask (B, N) bool)."""
    per_patch = (pred - target).abs().mean(dim=-1)
    weights = mask.to(per_patch.dtype)
    return (per_patch * weights).sum() / weights.sum().clamp(min=1.0)


def draw_mask(rng: np.random.Generator, patches: int, ratio: float) -> np.ndarray:
    """(patches,) bool with round(ratio * patches) True, at least one and at most all but one."""
    count = min(max(1, round(ratio * patches)), max(1, patches - 1))
    mask = np.zeros(patches, dtype=bool)
    mask[rng.choice(patches, size=count, replace=False)] = True
    return mask


class MaskedImageModel(nn.Module):
    """One path's ViT with a mask token and a linear head to its patches' input values."""

    def __init__(self, vit: VisionTransformer) -> None:
        super().__init__()
        self.vit = vit
        self.mask_token = nn.Parameter(torch.zeros(1, 1, vit.embed_dim))
        self.head = nn.Linear(vit.embed_dim, vit.patch_size * vit.patch_size * vit.in_chans)

    def init_weights(self, generator: torch.Generator) -> None:
        self.vit.init_weights(generator)
        nn.init.trunc_normal_(self.mask_token, std=0.02, a=-0.04, b=0.04, generator=generator)
        nn.init.trunc_normal_(self.head.weight, std=0.02, a=-0.04, b=0.04, generator=generator)
        nn.init.zeros_(self.head.bias)

    def encode(self, x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """(B, N, D) output patch tokens with the masked patches' embeddings replaced."""
        tokens = self.vit.patch_embed(x)
        tokens = torch.where(mask[..., None], self.mask_token.to(tokens.dtype), tokens)
        return self.vit.encode_patches(tokens, self.vit.grid_of(x))[:, 1:]

    def forward(self, x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """The masked-patch L1 loss of reconstructing x."""
        pred = self.head(self.encode(x, mask))
        return masked_l1(pred, patchify(x, self.vit.patch_size), mask)


def build_models(config: DatorConfig, seed: int) -> dict[str, MaskedImageModel]:
    generator = torch.Generator().manual_seed(seed)
    models = {"rgb": MaskedImageModel(make_backbone(config, 3, lora=False)),
              "depth": MaskedImageModel(make_backbone(config, config.data.depth_channels,
                                                      lora=False))}
    for path in PATHS:
        models[path].init_weights(generator)
    return models


def pick_crops(sizes: list[int], batch_size: int, seed: int, step: int) -> list[tuple[int, int]]:
    """(set, crop) of each sample of a step, uniform over every crop of every set."""
    total = sum(sizes)
    rng = np.random.default_rng([seed, step, 0x5EED])
    flat = rng.choice(total, size=batch_size, replace=batch_size > total)
    starts = np.cumsum([0, *sizes])
    sets = np.searchsorted(starts, flat, side="right") - 1
    return [(int(s), int(f - starts[s])) for s, f in zip(sets, flat, strict=True)]


def make_batch(sets: list[CropSet], picks: list[tuple[int, int]], config: DatorConfig,
               mask_ratio: float, seed: int, step: int
               ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Augmented RGB (B, 3, H, W), depth (B, C, H, W) and the shared patch masks (B, N)."""
    patches = config.grid[0] * config.grid[1]
    rgb, depth, masks = [], [], []
    for position, (s, i) in enumerate(picks):
        crops = sets[s]
        rng = sample_rng(seed, 0, step, position)
        steps = None if crops.ray_steps is None else crops.ray_steps[i]
        r, d = augment_sample(crops.rgb[i], crops.depth_metres(np.array([i]))[0], config.data,
                              rng, steps)
        rgb.append(r)
        depth.append(d)
        masks.append(draw_mask(rng, patches, mask_ratio))
    return (torch.from_numpy(np.stack(rgb)), torch.from_numpy(np.stack(depth)),
            torch.from_numpy(np.stack(masks)))


def step_batch(sets: list[CropSet], config: DatorConfig, options: PretrainOptions, step: int):
    picks = pick_crops([len(s) for s in sets], options.batch_size, options.seed, step)
    return make_batch(sets, picks, config, options.mask_ratio, options.seed, step)


def pretrain_config(config: str | DatorConfig | None) -> DatorConfig:
    """The config whose backbones and inputs are pretrained, random erasing off: the target is
    the input itself, and an erased box is noise."""
    return get_config(DEFAULT_CONFIG if config is None else config).replace(data={"erase_p": 0.0})


def check_output(out: Path, overwrite: bool) -> None:
    if out.is_dir():
        raise UserError(f"--out {out} is a folder: give the weights file's path")
    if out.exists() and not overwrite:
        raise UserError(f"{out} exists: pass --overwrite to replace it")
    if not out.parent.is_dir():
        raise UserError(f"--out's folder does not exist: {out.parent}")


def pretrain(roots: list[Path], out: Path, options: PretrainOptions,
             config: DatorConfig | None = None, progress: bool = True) -> dict:
    """Pretrain both backbones on the training crops of `roots` and write them to `out`
    (atomically, at the end). config: a DatorConfig in place of options.config. Returns the
    summary the file's "pretrain" records."""
    out = Path(out)
    check_output(out, options.overwrite)
    cfg = pretrain_config(config if config is not None else options.config)
    if options.threads is not None:
        torch.set_num_threads(options.threads)
    sets = [load_split(Path(r), "bounding_box_train", cfg.data, progress=progress) for r in roots]
    models = build_models(cfg, options.seed)
    params = [p for m in models.values() for p in m.parameters()]
    optimizer = torch.optim.AdamW(params, lr=options.lr, weight_decay=options.weight_decay)
    warmup = (round(WARMUP_FRACTION * options.steps) if options.warmup_steps is None
              else min(options.warmup_steps, options.steps))
    scheduler = torch.optim.lr_scheduler.LambdaLR(
        optimizer, lambda s: lr_factor(s, options.steps, warmup, WARMUP_FACTOR))
    losses, window, started = [], [], time.time()
    bar = _bar(options.steps, progress)
    for step in range(options.steps):
        rgb, depth, mask = step_batch(sets, cfg, options, step)
        per_path = [models["rgb"](rgb, mask), models["depth"](depth, mask)]
        loss = per_path[0] + per_path[1]
        values = [v.detach().item() for v in per_path]
        if not all(math.isfinite(v) for v in values):
            raise UserError(f"pretraining diverged at step {step + 1} (losses {values}): "
                            "lower --lr")
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        scheduler.step()
        window.append(values)
        if len(window) == LOSS_EVERY or step == options.steps - 1:
            mean = np.mean(window, axis=0)
            losses.append({"step": step + 1, "rgb": float(mean[0]), "depth": float(mean[1])})
            window = []
            if bar is not None:
                bar.set_postfix(rgb=f"{mean[0]:.3f}", depth=f"{mean[1]:.3f}")
        if bar is not None:
            bar.update(1)
    if bar is not None:
        bar.close()
    summary = {"config": cfg.name, "sets": [Path(r).name for r in roots],
               "crops": int(sum(len(s) for s in sets)), "options": options_to_dict(options),
               "warmup_steps": warmup, "losses": losses,
               "seconds": round(time.time() - started, 1)}
    state = {"format": PRETRAINED_FORMAT, "mean": list(cfg.data.rgb_mean),
             "std": list(cfg.data.rgb_std), "pretrain": summary,
             **{path: {k: v.detach().clone() for k, v in models[path].vit.state_dict().items()}
                for path in PATHS}}
    save_atomic(state, out)
    return summary


def _bar(steps: int, progress: bool):
    if not progress:
        return None
    from simgen.io.progress import progress_bar

    return progress_bar(total=steps, desc="pretrain", unit="step")
