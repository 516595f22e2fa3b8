"""Losses: label-smoothed cross-entropy (through the BNNeck classifier) + batch-hard triplet,
the optional auxiliary per-path version of both, the label heads' cross-entropy (see
simgen_dator.model) and the class-margin triplet."""

from __future__ import annotations

import torch
import torch.nn.functional as F


def _distances(features: torch.Tensor) -> torch.Tensor:
    squared = features.pow(2).sum(dim=1)
    gram = features @ features.t()
    # Clamped before the sqrt: its gradient at 0 (the diagonal) would be infinite.
    return (squared[:, None] + squared[None, :] - 2 * gram).clamp_min(1e-12).sqrt()


def batch_hard_triplet_loss(
    features: torch.Tensor, labels: torch.Tensor, margin: float
) -> torch.Tensor:
    """Hermans et al.: per anchor, the farthest positive and the closest negative (Euclidean)."""
    same = labels[:, None] == labels[None, :]
    return _hardest_hinge(features, same, ~same, margin)


def _hardest_hinge(features: torch.Tensor, positive: torch.Tensor, negative: torch.Tensor,
                   margin: float) -> torch.Tensor:
    """Mean over anchors of relu(farthest positive - nearest negative + margin) (Euclidean;
    (B, B) masks); an anchor with no negative in the batch adds 0."""
    distances = _distances(features)
    hardest_positive = (distances * positive).amax(dim=1)
    hardest_negative = distances.masked_fill(~negative, float("inf")).amin(dim=1)
    valid = torch.isfinite(hardest_negative)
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


def path_loss(
    logits: torch.Tensor,
    features: torch.Tensor,
    labels: torch.Tensor,
    keep: torch.Tensor,
    *,
    label_smoothing: float,
    margin: float,
) -> torch.Tensor:
    """CE + triplet of one path's auxiliary head over the samples whose modality was kept.

    A sample whose modality was dropped carries no information on this path, so it adds nothing
    (every row still goes through the head, so all its parameters join the graph, as DDP needs).
    """
    keep = keep.to(torch.bool)
    per_sample = F.cross_entropy(logits.float(), labels, label_smoothing=label_smoothing,
                                 reduction="none")
    ce = (per_sample * keep).sum() / keep.sum().clamp_min(1)
    if int(keep.sum()) < 2:  # no pair to mine
        return ce + features.float().sum() * 0.0
    triplet = batch_hard_triplet_loss(features.float()[keep], labels[keep], margin)
    return ce + triplet


def label_loss(logits: tuple[torch.Tensor, ...], attributes: torch.Tensor, *,
               label_smoothing: float) -> torch.Tensor:
    """The summed CE of the label heads: logits[i] against column i of attributes (B, heads)."""
    return sum(F.cross_entropy(head.float(), attributes[:, i], label_smoothing=label_smoothing)
               for i, head in enumerate(logits))


def class_margin_loss(features: torch.Tensor, labels: torch.Tensor, classes: torch.Tensor,
                      margin: float) -> torch.Tensor:
    """Per anchor, its farthest crop of the same identity against its closest crop of another
    class (Euclidean), hinged at `margin`: other classes ranked behind the anchor's own
    instance, with no pull between instances of one class (twins stay apart)."""
    return _hardest_hinge(features, labels[:, None] == labels[None, :],
                          classes[:, None] != classes[None, :], margin)
