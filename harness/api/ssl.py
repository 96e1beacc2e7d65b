"""Machinery shared by the semi-supervised methods: ramp-ups, EMA, thresholds, stages."""

from __future__ import annotations

import math

import torch
from torch import nn


def sigmoid_rampup(step: int, length: int) -> float:
    """exp(-5 (1 - t)^2) for t = step / length in [0, 1] (Laine & Aila); 1 after ``length``."""
    if length <= 0:
        return 1.0
    t = min(max(step / length, 0.0), 1.0)
    return math.exp(-5.0 * (1.0 - t) ** 2)


@torch.no_grad()
def ema_update(teacher: nn.Module, student: nn.Module, decay: float) -> None:
    """teacher <- decay * teacher + (1 - decay) * student, parameters and float buffers."""
    for t, s in zip(teacher.parameters(), student.parameters()):
        if not s.requires_grad:
            continue  # frozen (possibly 4-bit packed) weights are the same in both
        t.mul_(decay).add_(s.detach(), alpha=1 - decay)
    for t, s in zip(teacher.buffers(), student.buffers()):
        if t.dtype.is_floating_point:
            t.copy_(s)  # normalisation statistics follow the student exactly


def confidence_mask(
    confidence: torch.Tensor | None, threshold: float, n: int, device: torch.device | str = "cpu"
) -> torch.Tensor:
    """1 where the confidence reaches the threshold; all ones (on ``device``) when the head has no confidence."""
    if confidence is None:
        return torch.ones(n, device=device)
    return (confidence >= threshold).float()


def weighted_mean(per_sample: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
    """sum(w * l) / n: samples with weight 0 count in the denominator (the paper's 1/|B_u|)."""
    return (per_sample * weight).sum() / max(per_sample.shape[0], 1)


def pseudo_batch(unlabeled: dict, actions: torch.Tensor, horizon: int | None = None) -> dict:
    """An unlabelled batch carrying pseudo-actions (B, k, A) as if they were labels.

    With ``horizon`` > k (a labeller that gives one step for a chunk head), the chunk is padded
    with the last step and the padding is masked out of the loss.
    """
    actions = actions.detach()
    b, k = actions.shape[:2]
    mask = torch.ones(b, k, dtype=torch.bool, device=actions.device)
    if horizon is not None and horizon > k:
        actions = torch.cat([actions, actions[:, -1:].expand(-1, horizon - k, -1)], 1)
        mask = torch.cat([mask, torch.zeros(b, horizon - k, dtype=torch.bool, device=actions.device)], 1)
    out = dict(unlabeled)
    out["actions"], out["action_mask"] = actions, mask
    return out
