"""A Vision Transformer in plain torch.nn whose state-dict keys match timm's VisionTransformer.

timm and torchvision do not import with our CPU torch, so the ViT is written here. Keys
(`patch_embed.proj`, `cls_token`, `pos_embed`, `blocks.{i}.norm1`, `blocks.{i}.attn.qkv`,
`blocks.{i}.attn.proj`, `blocks.{i}.norm2`, `blocks.{i}.mlp.fc1`, `blocks.{i}.mlp.fc2`, `norm`)
are timm's, so a local timm checkpoint loads with `load_timm_weights` (pos_embed interpolated to
this model's grid, the patch embedding averaged over colour channels for a 1-channel input).
No dropout and no drop-path: the forward pass draws no random numbers.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path

import torch
import torch.nn.functional as F
from torch import nn

from simgen.errors import UserError

LAYER_NORM_EPS = 1e-6  # timm's ViT value


class PatchEmbed(nn.Module):
    def __init__(self, patch_size: int, in_chans: int, embed_dim: int) -> None:
        super().__init__()
        self.patch_size = patch_size
        self.proj = nn.Conv2d(in_chans, embed_dim, kernel_size=patch_size, stride=patch_size)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.proj(x).flatten(2).transpose(1, 2)  # (B, N, D), row-major over the grid


class Attention(nn.Module):
    def __init__(self, dim: int, num_heads: int) -> None:
        super().__init__()
        self.num_heads = num_heads
        self.qkv = nn.Linear(dim, dim * 3)
        self.proj = nn.Linear(dim, dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        batch, tokens, dim = x.shape
        qkv = self.qkv(x).reshape(batch, tokens, 3, self.num_heads, dim // self.num_heads)
        q, k, v = qkv.permute(2, 0, 3, 1, 4).unbind(0)
        x = F.scaled_dot_product_attention(q, k, v)
        return self.proj(x.transpose(1, 2).reshape(batch, tokens, dim))


class Mlp(nn.Module):
    def __init__(self, dim: int, hidden: int) -> None:
        super().__init__()
        self.fc1 = nn.Linear(dim, hidden)
        self.act = nn.GELU()
        self.fc2 = nn.Linear(hidden, dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.fc2(self.act(self.fc1(x)))


class Block(nn.Module):
    def __init__(self, dim: int, num_heads: int, mlp_ratio: float) -> None:
        super().__init__()
        self.norm1 = nn.LayerNorm(dim, eps=LAYER_NORM_EPS)
        self.attn = Attention(dim, num_heads)
        self.norm2 = nn.LayerNorm(dim, eps=LAYER_NORM_EPS)
        self.mlp = Mlp(dim, int(dim * mlp_ratio))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = x + self.attn(self.norm1(x))
        return x + self.mlp(self.norm2(x))


class VisionTransformer(nn.Module):
    """Pre-norm ViT with a class token; `forward_features` returns all tokens after `norm`."""

    def __init__(
        self,
        img_size: tuple[int, int] = (224, 224),
        patch_size: int = 16,
        in_chans: int = 3,
        embed_dim: int = 384,
        depth: int = 12,
        num_heads: int = 6,
        mlp_ratio: float = 4.0,
    ) -> None:
        super().__init__()
        height, width = img_size
        if height % patch_size or width % patch_size:
            raise UserError(f"ViT input {height}x{width} is not a multiple of patch {patch_size}")
        self.img_size = (height, width)
        self.patch_size = patch_size
        self.in_chans = in_chans
        self.embed_dim = embed_dim
        self.grid = (height // patch_size, width // patch_size)
        self.patch_embed = PatchEmbed(patch_size, in_chans, embed_dim)
        self.cls_token = nn.Parameter(torch.zeros(1, 1, embed_dim))
        self.pos_embed = nn.Parameter(torch.zeros(1, 1 + self.grid[0] * self.grid[1], embed_dim))
        self.blocks = nn.ModuleList(Block(embed_dim, num_heads, mlp_ratio) for _ in range(depth))
        self.norm = nn.LayerNorm(embed_dim, eps=LAYER_NORM_EPS)
        # Like every torch.nn constructor this draws from the global RNG (callers may seed it in
        # torch.random.fork_rng); DATOR re-initialises with an explicit generator.
        self.init_weights(None)

    def init_weights(self, generator: torch.Generator | None) -> None:
        """timm's init (truncated normal, std 0.02), drawn from `generator`."""
        nn.init.trunc_normal_(self.pos_embed, std=0.02, a=-0.04, b=0.04, generator=generator)
        nn.init.trunc_normal_(self.cls_token, std=0.02, a=-0.04, b=0.04, generator=generator)
        for module in self.modules():
            if isinstance(module, nn.Linear | nn.Conv2d):
                nn.init.trunc_normal_(module.weight, std=0.02, a=-0.04, b=0.04, generator=generator)
                nn.init.zeros_(module.bias)
            elif isinstance(module, nn.LayerNorm):
                nn.init.ones_(module.weight)
                nn.init.zeros_(module.bias)

    def pos_embed_for(self, grid: tuple[int, int]) -> torch.Tensor:
        if grid == self.grid:
            return self.pos_embed
        return interpolate_pos_embed(self.pos_embed, self.grid, grid)

    def forward_features(self, x: torch.Tensor) -> torch.Tensor:
        """(B, C, H, W) -> (B, 1 + N, D): class token first, then patches in row-major order."""
        return self.encode_patches(self.patch_embed(x), self.grid_of(x))

    def grid_of(self, x: torch.Tensor) -> tuple[int, int]:
        return x.shape[-2] // self.patch_size, x.shape[-1] // self.patch_size

    def encode_patches(self, tokens: torch.Tensor, grid: tuple[int, int]) -> torch.Tensor:
        """Patch embeddings (B, N, D) of a `grid` -> (B, 1 + N, D), as forward_features; masked
        image modelling (simgen_dator.pretrain) swaps some embeddings before this."""
        cls = self.cls_token.expand(tokens.shape[0], -1, -1)
        tokens = torch.cat([cls, tokens], dim=1) + self.pos_embed_for(grid)
        for block in self.blocks:
            tokens = block(tokens)
        return self.norm(tokens)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.forward_features(x)


def interpolate_pos_embed(
    pos_embed: torch.Tensor, old_grid: tuple[int, int], new_grid: tuple[int, int]
) -> torch.Tensor:
    """Bicubic resize of the patch part of a (1, 1 + N, D) position embedding; cls kept."""
    cls_pos, patch_pos = pos_embed[:, :1], pos_embed[:, 1:]
    dim = pos_embed.shape[-1]
    patch_pos = patch_pos.reshape(1, old_grid[0], old_grid[1], dim).permute(0, 3, 1, 2)
    patch_pos = F.interpolate(
        patch_pos.float(), size=new_grid, mode="bicubic", align_corners=False
    ).to(pos_embed.dtype)
    patch_pos = patch_pos.permute(0, 2, 3, 1).reshape(1, new_grid[0] * new_grid[1], dim)
    return torch.cat([cls_pos, patch_pos], dim=1)


def _square_or_known_grid(tokens: int, target: tuple[int, int]) -> tuple[int, int]:
    """The grid of a checkpoint's pos_embed: square (timm's ImageNet models) or our own grid."""
    if tokens == target[0] * target[1]:
        return target
    side = math.isqrt(tokens)
    if side * side != tokens:
        raise UserError(f"backbone weights: pos_embed has {tokens} patch tokens, not a square grid")
    return side, side


def _unwrap_state_dict(obj: object) -> Mapping[str, torch.Tensor]:
    """Accept a bare state dict or one nested under 'model' / 'state_dict', 'module.' prefixed."""
    for key in ("model", "state_dict", "model_state"):
        if isinstance(obj, Mapping) and key in obj and isinstance(obj[key], Mapping):
            obj = obj[key]
    if not isinstance(obj, Mapping) or not all(isinstance(v, torch.Tensor) for v in obj.values()):
        raise UserError("backbone weights are not a state dict of tensors")
    return {k.removeprefix("module."): v for k, v in obj.items()}


def adapt_timm_state_dict(
    state: Mapping[str, torch.Tensor], vit: VisionTransformer
) -> dict[str, torch.Tensor]:
    """A timm ViT state dict reshaped to fit `vit`: pos_embed grid, patch-embed channels.

    Keys outside the ViT body (head, fc_norm, ...) are dropped. A shape that cannot be adapted
    raises UserError naming the key.
    """
    own = vit.state_dict()
    adapted: dict[str, torch.Tensor] = {}
    for key, value in state.items():
        if key not in own:
            continue
        target = own[key]
        if key == "pos_embed" and value.shape != target.shape:
            if value.shape[-1] != target.shape[-1]:
                raise UserError(
                    f"backbone weights: pos_embed width {value.shape[-1]} != {target.shape[-1]}"
                )
            old_grid = _square_or_known_grid(value.shape[1] - 1, vit.grid)
            value = interpolate_pos_embed(value, old_grid, vit.grid)
        elif key == "patch_embed.proj.weight" and value.shape[1] != target.shape[1]:
            if target.shape[1] != 1:
                raise UserError(
                    f"backbone weights: patch embedding has {value.shape[1]} input channels, "
                    f"cannot adapt to {target.shape[1]}"
                )
            value = value.mean(dim=1, keepdim=True)  # colour filters -> one grey/depth filter
        if value.shape != target.shape:
            raise UserError(
                f"backbone weights do not fit this model: {key} has shape {tuple(value.shape)}, "
                f"expected {tuple(target.shape)}"
            )
        adapted[key] = value.to(target.dtype)
    return adapted


def load_timm_weights(vit: VisionTransformer, source: Path | Mapping[str, torch.Tensor]) -> list:
    """Load timm-style weights into `vit` in place; returns the ViT keys the weights lacked."""
    if isinstance(source, str | Path):
        path = Path(source)
        if not path.is_file():
            raise UserError(f"backbone weights file not found: {path}")
        try:
            source = torch.load(path, map_location="cpu", weights_only=True)
        except Exception as exc:  # any unreadable file is the user's input error
            raise UserError(f"cannot read backbone weights {path}: {type(exc).__name__}") from None
    adapted = adapt_timm_state_dict(_unwrap_state_dict(source), vit)
    if not any(k.startswith("blocks.") for k in adapted):
        raise UserError("backbone weights contain no ViT blocks (not a timm-style ViT state dict)")
    result = vit.load_state_dict(adapted, strict=False)
    return [k for k in result.missing_keys if "lora_" not in k]
