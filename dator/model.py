"""The DATOR dual-path RGB-D transformer (paper section 3.1).

    f_rgb_enc, f_depth_enc = ViT_rgb(rgb), ViT_depth(depth)           (B, N, E) patch tokens
    q_R, v_R = Wq_R f_rgb_enc, Wv_R f_rgb_enc;  q_D, v_D likewise on depth
    f_R = f_rgb_enc   + Attn_R2R(q_R, v_R) + Attn_D2R(q_D, v_R)
    f_D = f_depth_enc + Attn_D2D(q_D, v_D) + Attn_R2D(q_R, v_D)
    alpha = sigmoid(CNN([f_rgb_enc, f_depth_enc]))                    (B, 1, H, W)
    f = alpha * f_R + (1 - alpha) * f_D;  feat = mean over positions  (B, E)
    BNNeck: bn_feat = BatchNorm1d(feat) (bias frozen); logits = Linear(bn_feat)

Attn_X2Y(q_X, v_Y) is deformable attention: each query position of path X predicts K offsets
around its own grid position and samples path Y's value map there, so the output lands on
path Y (whose residual it joins) with the sampling steered by path X.

The retrieval embedding is a config field (model.retrieval_feature): "pre_bn", the pooled fused
feature itself (the paper's GAP embedding, the one the triplet loss shapes; TransReID tests with
it too), or "bn", the BN-necked feature the classifier was trained on (per-channel normalised).

Modality dropout follows the paper's equation: it zeroes a sample's *encoder features*
f_RGB^enc or f_depth^enc (keep_rgb / keep_depth masks), not its input image (a zero image still
gives a ViT a non-zero feature map: position embeddings, biases). Single-modality inference
("rgb" / "depth") does exactly the same for every sample, and skips the unused backbone.

Optional auxiliary per-path heads (train.path_loss_weight > 0, not in the paper): pooled f_R and
f_D each get their own BNNeck classifier for an extra ID loss in training; inference ignores them.
Likewise the label heads (train.label_loss_weight > 0): three BNNeck classifiers on the pooled
fused feature, for the crop's class, model and model + material (simgen_dator.data.ATTRIBUTES).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import nn

from simgen_dator.config import DEFAULT_CONFIG, DEFAULT_SEED, DatorConfig, ModelConfig
from simgen_dator.lora import LoRALinear, add_lora, is_lora_parameter
from simgen_dator.vit import VisionTransformer

MODES = ("full", "rgb", "depth")
LABEL_HEADS = 3  # class, model, appearance: simgen_dator.data.ATTRIBUTES


def reference_points(grid: tuple[int, int], device: torch.device) -> torch.Tensor:
    """(N, 2) x, y of every grid cell centre in cell units, row-major like the ViT's patches."""
    ys, xs = torch.meshgrid(
        torch.arange(grid[0], device=device, dtype=torch.float32),
        torch.arange(grid[1], device=device, dtype=torch.float32),
        indexing="ij",
    )
    return torch.stack([xs.reshape(-1), ys.reshape(-1)], dim=-1)


class DeformableAttention(nn.Module):
    """Single-scale multi-head deformable attention (Zhu et al., Deformable DETR).

    Offsets (in grid cells) and attention weights (softmax over the K points) are linear
    functions of the query feature; values are bilinearly sampled with grid_sample.
    """

    def __init__(self, dim: int, heads: int, points: int) -> None:
        super().__init__()
        self.heads = heads
        self.points = points
        self.sampling_offsets = nn.Linear(dim, heads * points * 2)
        self.attention_weights = nn.Linear(dim, heads * points)
        self.output_proj = nn.Linear(dim, dim)

    def init_weights(self, generator: torch.Generator) -> None:
        # Deformable DETR's init, biases that spread each head's K points along its own
        # direction at growing distances (0.5, 1, 1.5, ... cells), except that the offset and
        # attention weight matrices are small rather than zero: at zero, the query projections
        # would get no gradient at the first step.
        nn.init.normal_(self.sampling_offsets.weight, std=1e-3, generator=generator)
        angles = torch.arange(self.heads, dtype=torch.float32) * (2 * math.pi / self.heads)
        directions = torch.stack([angles.cos(), angles.sin()], dim=-1)
        directions = directions / directions.abs().max(dim=-1, keepdim=True).values
        distances = 0.5 * torch.arange(1, self.points + 1, dtype=torch.float32)
        bias = directions[:, None, :] * distances[None, :, None]  # (heads, K, 2)
        with torch.no_grad():
            self.sampling_offsets.bias.copy_(bias.reshape(-1))
        nn.init.normal_(self.attention_weights.weight, std=1e-3, generator=generator)
        nn.init.zeros_(self.attention_weights.bias)
        nn.init.xavier_uniform_(self.output_proj.weight, generator=generator)
        nn.init.zeros_(self.output_proj.bias)

    def forward(self, query: torch.Tensor, value: torch.Tensor, grid: tuple[int, int]):
        """query (B, N, E) from the steering path, value (B, N, E) of the sampled path."""
        batch, tokens, dim = query.shape
        heads, points = self.heads, self.points
        offsets = self.sampling_offsets(query).view(batch, tokens, heads, points, 2)
        weights = self.attention_weights(query).view(batch, tokens, heads, points).softmax(-1)

        locations = reference_points(grid, query.device)[None, :, None, None, :] + offsets
        size = torch.tensor([grid[1], grid[0]], device=query.device, dtype=locations.dtype)
        sample_grid = (locations + 0.5) / size * 2 - 1  # cell centres -> align_corners=False
        sample_grid = sample_grid.permute(0, 2, 1, 3, 4).reshape(batch * heads, tokens, points, 2)

        value_map = value.transpose(1, 2).reshape(batch * heads, dim // heads, grid[0], grid[1])
        sampled = F.grid_sample(
            value_map, sample_grid.to(value_map.dtype), mode="bilinear",
            padding_mode="zeros", align_corners=False,
        )  # (B * heads, E / heads, N, K)
        weights = weights.permute(0, 2, 1, 3).reshape(batch * heads, 1, tokens, points)
        out = (sampled * weights.to(sampled.dtype)).sum(-1)  # (B * heads, E / heads, N)
        out = out.view(batch, dim, tokens).transpose(1, 2)
        return self.output_proj(out)


class DualPathFusion(nn.Module):
    """The four deformable modules and the per-path query / value projections they share."""

    def __init__(self, dim: int, heads: int, points: int) -> None:
        super().__init__()
        self.query_rgb = nn.Linear(dim, dim)
        self.value_rgb = nn.Linear(dim, dim)
        self.query_depth = nn.Linear(dim, dim)
        self.value_depth = nn.Linear(dim, dim)
        self.r2r = DeformableAttention(dim, heads, points)
        self.d2r = DeformableAttention(dim, heads, points)
        self.d2d = DeformableAttention(dim, heads, points)
        self.r2d = DeformableAttention(dim, heads, points)

    def init_weights(self, generator: torch.Generator) -> None:
        for proj in (self.query_rgb, self.value_rgb, self.query_depth, self.value_depth):
            nn.init.xavier_uniform_(proj.weight, generator=generator)
            nn.init.zeros_(proj.bias)
        for attn in (self.r2r, self.d2r, self.d2d, self.r2d):
            attn.init_weights(generator)

    def forward(self, f_rgb: torch.Tensor, f_depth: torch.Tensor, grid: tuple[int, int]):
        q_r, v_r = self.query_rgb(f_rgb), self.value_rgb(f_rgb)
        q_d, v_d = self.query_depth(f_depth), self.value_depth(f_depth)
        f_r = f_rgb + self.r2r(q_r, v_r, grid) + self.d2r(q_d, v_r, grid)
        f_d = f_depth + self.d2d(q_d, v_d, grid) + self.r2d(q_r, v_d, grid)
        return f_r, f_d


class WeighingNet(nn.Module):
    """A small CNN on the concatenated encoder maps -> per-position alpha in (0, 1)."""

    def __init__(self, dim: int, hidden: int) -> None:
        super().__init__()
        self.layers = nn.Sequential(
            nn.Conv2d(2 * dim, hidden, kernel_size=1),
            nn.ReLU(inplace=True),
            nn.Conv2d(hidden, hidden, kernel_size=3, padding=1),
            nn.ReLU(inplace=True),
            nn.Conv2d(hidden, 1, kernel_size=1),
        )

    def init_weights(self, generator: torch.Generator) -> None:
        for conv in self.layers:
            if isinstance(conv, nn.Conv2d):
                nn.init.kaiming_normal_(conv.weight, nonlinearity="relu", generator=generator)
                nn.init.zeros_(conv.bias)
        nn.init.normal_(self.layers[-1].weight, std=0.01, generator=generator)  # alpha ~ 0.5

    def forward(self, f_rgb: torch.Tensor, f_depth: torch.Tensor, grid: tuple[int, int]):
        maps = torch.cat([f_rgb, f_depth], dim=-1).transpose(1, 2)
        maps = maps.reshape(maps.shape[0], maps.shape[1], grid[0], grid[1])
        alpha = torch.sigmoid(self.layers(maps))  # (B, 1, H, W)
        return alpha.flatten(2).transpose(1, 2)  # (B, N, 1)


class BNNeckHead(nn.Module):
    def __init__(self, dim: int, num_classes: int) -> None:
        super().__init__()
        self.bnneck = nn.BatchNorm1d(dim)
        self.bnneck.bias.requires_grad_(False)  # BNNeck: no shift, so the BN feature stays centred
        self.classifier = nn.Linear(dim, num_classes, bias=False)

    def init_weights(self, generator: torch.Generator) -> None:
        nn.init.ones_(self.bnneck.weight)
        nn.init.zeros_(self.bnneck.bias)
        nn.init.normal_(self.classifier.weight, std=0.001, generator=generator)


class DatorOutput(NamedTuple):
    feat: torch.Tensor  # (B, E) pooled fused feature, pre-BN: the triplet loss acts here
    bn_feat: torch.Tensor  # (B, E) after BNNeck: the classifier's input
    logits: torch.Tensor  # (B, num_classes)
    alpha: torch.Tensor  # (B, N, 1) weighing-network map
    # Auxiliary per-path outputs ((rgb, depth) pairs) when the model has path heads, else None:
    path_feats: tuple[torch.Tensor, torch.Tensor] | None = None  # pooled f_R, f_D (B, E)
    path_logits: tuple[torch.Tensor, torch.Tensor] | None = None  # (B, num_classes) each
    # Class, model and appearance logits when the model has label heads, else None:
    label_logits: tuple[torch.Tensor, torch.Tensor, torch.Tensor] | None = None


def make_backbone(config: DatorConfig, in_chans: int, lora: bool = True) -> VisionTransformer:
    """One path's ViT as the config sizes it, with its LoRA adapters unless `lora` is False."""
    m = config.model
    vit = VisionTransformer(
        img_size=(config.data.height, config.data.width),
        patch_size=m.patch_size,
        in_chans=in_chans,
        embed_dim=m.embed_dim,
        depth=m.depth,
        num_heads=m.num_heads,
        mlp_ratio=m.mlp_ratio,
    )
    if lora:
        add_lora(vit, m.lora_blocks, m.lora_rank, m.lora_alpha, m.lora_targets)
    return vit


def zero_modalities(f_rgb, f_depth, keep_rgb: torch.Tensor, keep_depth: torch.Tensor):
    """Per-sample zeroing of (B, N, E) encoder features (modality dropout); keep_* are (B,) bool."""
    f_rgb = f_rgb * keep_rgb.to(f_rgb.dtype).view(-1, 1, 1)
    f_depth = f_depth * keep_depth.to(f_depth.dtype).view(-1, 1, 1)
    return f_rgb, f_depth


class Dator(nn.Module):
    def __init__(self, config: DatorConfig, num_classes: int) -> None:
        super().__init__()
        m: ModelConfig = config.model
        self.grid = config.grid
        self.embed_dim = m.embed_dim
        self.num_classes = num_classes
        self.retrieval_feature = m.retrieval_feature
        self.rgb_backbone = make_backbone(config, in_chans=3)
        self.depth_backbone = make_backbone(config, in_chans=config.data.depth_channels)
        self.fusion = DualPathFusion(m.embed_dim, m.deform_heads, m.deform_points)
        self.weighing = WeighingNet(m.embed_dim, m.weighing_hidden)
        self.head = BNNeckHead(m.embed_dim, num_classes)
        self.path_heads = None
        if config.train.path_loss_weight > 0:
            self.path_heads = nn.ModuleList(
                [BNNeckHead(m.embed_dim, num_classes), BNNeckHead(m.embed_dim, num_classes)]
            )
        self.label_heads = None
        if config.train.label_loss_weight > 0:
            # As wide as the identity count, which bounds each label's count: the model, and so
            # a checkpoint's shapes, stay a function of the config and num_classes alone.
            self.label_heads = nn.ModuleList(
                [BNNeckHead(m.embed_dim, num_classes) for _ in range(LABEL_HEADS)]
            )
        self.set_trainable(train_backbone=m.train_backbone)

    def aux_heads(self) -> list[BNNeckHead]:
        """The training-only heads: per path, then per label."""
        return [*(self.path_heads or ()), *(self.label_heads or ())]

    def init_weights(self, generator: torch.Generator) -> None:
        for backbone in (self.rgb_backbone, self.depth_backbone):
            backbone.init_weights(generator)
            for module in backbone.modules():
                if isinstance(module, LoRALinear):
                    module.init_lora(generator)
        self.fusion.init_weights(generator)
        self.weighing.init_weights(generator)
        self.head.init_weights(generator)
        for head in self.aux_heads():
            head.init_weights(generator)

    def set_trainable(self, train_backbone: bool) -> None:
        for backbone in (self.rgb_backbone, self.depth_backbone):
            for name, param in backbone.named_parameters():
                param.requires_grad_(train_backbone or is_lora_parameter(name))
        for head in (self.head, *self.aux_heads()):
            head.bnneck.bias.requires_grad_(False)

    def forward(
        self,
        rgb: torch.Tensor,
        depth: torch.Tensor,
        mode: str = "full",
        keep_rgb: torch.Tensor | None = None,
        keep_depth: torch.Tensor | None = None,
    ) -> DatorOutput:
        """rgb (B, 3, H, W) and depth (B, 1, H, W), both normalised; mode full | rgb | depth.

        keep_rgb / keep_depth (B,) bool: modality dropout, zeroing those samples' encoder
        features (training); mode rgb / depth zeroes one modality's features for all samples.
        """
        if mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
        f_rgb = None if mode == "depth" else self.encode_rgb(rgb)
        f_depth = None if mode == "rgb" else self.encode_depth(depth)
        return self.fuse(f_rgb, f_depth, self.grid_of(rgb), keep_rgb, keep_depth)

    def grid_of(self, rgb: torch.Tensor) -> tuple[int, int]:
        return (rgb.shape[-2] // self.rgb_backbone.patch_size,
                rgb.shape[-1] // self.rgb_backbone.patch_size)

    def encode_rgb(self, rgb: torch.Tensor) -> torch.Tensor:
        """(B, 3, H, W) -> f_rgb^enc (B, N, E), the RGB backbone's patch tokens."""
        return self.rgb_backbone.forward_features(rgb)[:, 1:]

    def encode_depth(self, depth: torch.Tensor) -> torch.Tensor:
        """(B, C, H, W) -> f_depth^enc (B, N, E), the depth backbone's patch tokens."""
        return self.depth_backbone.forward_features(depth)[:, 1:]

    def fuse(
        self,
        f_rgb: torch.Tensor | None,
        f_depth: torch.Tensor | None,
        grid: tuple[int, int],
        keep_rgb: torch.Tensor | None = None,
        keep_depth: torch.Tensor | None = None,
    ) -> DatorOutput:
        """Everything after the backbones: modality dropout, fusion, weighing, pooling, heads
        (a None modality is all zeros). The two encoders share nothing, so training may run them
        in two threads (simgen_dator.step) and call this on their outputs."""
        f_rgb = torch.zeros_like(f_depth) if f_rgb is None else f_rgb
        f_depth = torch.zeros_like(f_rgb) if f_depth is None else f_depth
        if keep_rgb is not None or keep_depth is not None:
            ones = torch.ones(f_rgb.shape[0], dtype=torch.bool, device=f_rgb.device)
            f_rgb, f_depth = zero_modalities(
                f_rgb, f_depth,
                ones if keep_rgb is None else keep_rgb,
                ones if keep_depth is None else keep_depth,
            )
        f_r, f_d = self.fusion(f_rgb, f_depth, grid)
        alpha = self.weighing(f_rgb, f_depth, grid)
        fused = alpha * f_r + (1 - alpha) * f_d
        feat = fused.mean(dim=1)
        bn_feat = self.head.bnneck(feat.float())
        logits = self.head.classifier(bn_feat)
        path_feats = path_logits = None
        if self.path_heads is not None:
            path_feats = (f_r.mean(dim=1).float(), f_d.mean(dim=1).float())
            path_logits = tuple(
                head.classifier(head.bnneck(f))
                for head, f in zip(self.path_heads, path_feats, strict=True)
            )
        label_logits = None
        if self.label_heads is not None:
            label_logits = tuple(head.classifier(head.bnneck(feat.float()))
                                 for head in self.label_heads)
        return DatorOutput(feat.float(), bn_feat, logits, alpha, path_feats, path_logits,
                           label_logits)


def retrieval_embedding(model: Dator, out: DatorOutput) -> torch.Tensor:
    """The (B, E) feature retrieval compares (model.retrieval_feature), not yet L2-normalised."""
    return out.feat if model.retrieval_feature == "pre_bn" else out.bn_feat


def build_model(config: DatorConfig, num_classes: int, seed: int = DEFAULT_SEED) -> Dator:
    """A DATOR model initialised deterministically from `seed` (an explicit generator)."""
    model = Dator(config, num_classes)
    model.init_weights(torch.Generator().manual_seed(seed))
    return model


PARTS = ("rgb backbone", "depth backbone", "lora", "deformable modules", "weighing net", "head")


def part_of(name: str) -> str:
    if is_lora_parameter(name):
        return "lora"
    prefix = name.split(".", 1)[0]
    return {
        "rgb_backbone": "rgb backbone",
        "depth_backbone": "depth backbone",
        "fusion": "deformable modules",
        "weighing": "weighing net",
        "head": "head",
        "path_heads": "head",
        "label_heads": "head",
    }[prefix]


def parameter_counts(model: nn.Module) -> dict[str, tuple[int, int]]:
    """Per part: (total, trainable) parameter counts."""
    counts = {part: [0, 0] for part in PARTS}
    for name, param in model.named_parameters():
        entry = counts[part_of(name)]
        entry[0] += param.numel()
        entry[1] += param.numel() if param.requires_grad else 0
    return {part: (total, trainable) for part, (total, trainable) in counts.items()}


def format_parameter_summary(model: nn.Module) -> str:
    counts = parameter_counts(model)
    lines = [f"{'part':<20}{'params':>14}{'trainable':>14}"]
    for part, (total, trainable) in counts.items():
        lines.append(f"{part:<20}{total:>14,}{trainable:>14,}")
    total = sum(c[0] for c in counts.values())
    trainable = sum(c[1] for c in counts.values())
    lines.append(f"{'total':<20}{total:>14,}{trainable:>14,}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """`python -m simgen_dator.model CONFIG [NUM_CLASSES]`: print the parameter summary."""
    import sys

    from simgen.errors import UserError
    from simgen_dator.config import get_config

    args = sys.argv[1:] if argv is None else argv
    try:
        config = get_config(args[0] if args else DEFAULT_CONFIG)
    except UserError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return exc.exit_code
    num_classes = int(args[1]) if len(args) > 1 else 100
    model = Dator(config, num_classes)
    print(f"DATOR config {config.name!r}, {num_classes} classes, input "
          f"{config.data.height}x{config.data.width}, grid {config.grid[0]}x{config.grid[1]}")
    print(format_parameter_summary(model))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
