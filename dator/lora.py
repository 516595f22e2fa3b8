"""LoRA adapters for the ViT's linear layers, trainable (the reference code froze them).

`LoRALinear` subclasses nn.Linear, so the wrapped layer keeps its `weight` / `bias` keys and a
timm checkpoint still loads; the adapter adds `lora_A` (rank x in) and `lora_B` (out x rank).
B starts at zero (standard LoRA), so an adapted model equals its base at step 0; gradients reach
B at once and A from the second step on.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn


class LoRALinear(nn.Linear):
    def __init__(self, in_features: int, out_features: int, rank: int, alpha: float) -> None:
        super().__init__(in_features, out_features)
        self.rank = rank
        self.scale = alpha / rank
        self.lora_A = nn.Parameter(torch.zeros(rank, in_features))
        self.lora_B = nn.Parameter(torch.zeros(out_features, rank))

    @classmethod
    def from_linear(cls, linear: nn.Linear, rank: int, alpha: float) -> LoRALinear:
        layer = cls(linear.in_features, linear.out_features, rank, alpha)
        with torch.no_grad():
            layer.weight.copy_(linear.weight)
            layer.bias.copy_(linear.bias)
        return layer

    def init_lora(self, generator: torch.Generator) -> None:
        bound = 1.0 / math.sqrt(self.in_features)  # nn.Linear's kaiming-uniform(a=sqrt(5)) bound
        with torch.no_grad():
            self.lora_A.uniform_(-bound, bound, generator=generator)
            self.lora_B.zero_()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        base = F.linear(x, self.weight, self.bias)
        return base + F.linear(F.linear(x, self.lora_A), self.lora_B) * self.scale

    def extra_repr(self) -> str:
        return f"{super().extra_repr()}, rank={self.rank}, scale={self.scale:g}"


def add_lora(
    vit: nn.Module, last_blocks: int, rank: int, alpha: float, targets: tuple[str, ...]
) -> list[LoRALinear]:
    """Replace attn.qkv / attn.proj of the last `last_blocks` blocks with LoRALinear, in place."""
    adapted = []
    blocks = list(vit.blocks)
    for block in blocks[len(blocks) - last_blocks :]:
        for name in targets:
            layer = LoRALinear.from_linear(getattr(block.attn, name), rank, alpha)
            setattr(block.attn, name, layer)
            adapted.append(layer)
    return adapted


def is_lora_parameter(name: str) -> bool:
    return name.rsplit(".", 1)[-1] in ("lora_A", "lora_B")
