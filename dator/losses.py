"""Losses: label-smoothed cross-entropy (through the BNNeck classifier) + batch-hard triplet."""

from __future__ import annotations

import torch
import torch.nn.functional as F


def batch_hard_triplet_loss(
    features: torch.Tensor, labels: torch.Tensor, margin: float
) -> torch.Tensor:
    """Hermans et al.: per anchor, the farthest positive and the closest negative (Euclidean)."""
    squared = features.pow(2).sum(dim=1)
    gram = features @ features.t()
    # Clamped before the sqrt: its gradient at 0 (the diagonal) would be infinite.
    distances = (squared[:, None] + squared[None, :] - 2 * gram).clamp_min(1e-12).sqrt()
    same = labels[:, None] == labels[None, :]
    hardest_positive = (distances * same).amax(dim=1)
    hardest_negative = distances.masked_fill(same, float("inf")).amin(dim=1)
    valid = torch.isfinite(hardest_negative)  # an anchor with no negative in the batch adds 0
    if not valid.any():
        return features.sum() * 0.0
    losses = F.relu(hardest_positive - hardest_negative + margin)
    return losses[valid].mean()


def reid_loss(
    logits: torch.Tensor,
    features: torch.Tensor,
    labels: torch.Tensor,
    *,
    label_smoothing: float,
    margin: float,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(total, ce, triplet); the paper's L = L_CE + L_triplet."""
    ce = F.cross_entropy(logits.float(), labels, label_smoothing=label_smoothing)
    triplet = batch_hard_triplet_loss(features.float(), labels, margin)
    return ce + triplet, ce, triplet
