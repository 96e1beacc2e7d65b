"""Top-k pseudo-actions: a frozen teacher labels the unlabelled frames and the student trains on
the most confident fraction of each batch (a quantile threshold instead of a fixed one, so the
share of frames used stays the same however confident the head is)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import torch

from harness.api import METHODS, Method, PseudoLabels, UsageError, pseudo_batch, sigmoid_rampup


@dataclass
class TopKConfig:
    """Warm-up share, kept fraction, unlabelled weight and its ramp."""

    warmup_fraction: float = 0.3
    keep_fraction: float = 0.5  # of each unlabelled batch, by the teacher's confidence
    lambda_u: float = 1.0
    rampup_fraction: float = 0.2
    PROFILES: ClassVar[dict] = {"smoke": {"keep_fraction": 0.75}}

    def validate(self) -> None:
        if not 0.0 < self.keep_fraction <= 1.0:
            raise UsageError(f"method.keep_fraction {self.keep_fraction:g} must be in (0, 1]")
        if not 0.0 <= self.warmup_fraction < 1.0:
            raise UsageError(f"method.warmup_fraction {self.warmup_fraction:g} must be in [0, 1)")


def top_fraction(score: torch.Tensor, fraction: float) -> torch.Tensor:
    """(B,) bool: the ceil(fraction * B) highest scores (ties broken by position)."""
    k = max(1, int(-(-fraction * score.shape[0] // 1)))
    keep = torch.zeros_like(score, dtype=torch.bool)
    keep[torch.topk(score, k).indices] = True
    return keep


@METHODS.register("topk-pseudo")
class TopKPseudo(Method):
    """TopKPseudo: a frozen teacher's pseudo-actions, the most confident fraction of each batch (example plug-in)."""

    Config = TopKConfig
    uses_unlabeled = True

    def __init__(self, student, cfg: TopKConfig, optim) -> None:
        super().__init__(student, cfg, optim)
        self.warmup_steps = int(round(cfg.warmup_fraction * optim.total_steps))
        self.rampup_steps = int(round(cfg.rampup_fraction * optim.total_steps))
        self.teacher = None

    def _label(self, unlabeled: dict) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        pred = self.teacher.predict(unlabeled)
        n = pred.actions.shape[0]
        score = pred.confidence if pred.confidence is not None else torch.ones(n, device=pred.actions.device)
        return pred.actions, top_fraction(score, self.cfg.keep_fraction), score

    def train_step(self, labeled: dict, unlabeled: dict | None, step: int) -> dict[str, float]:
        if step >= self.warmup_steps and self.teacher is None:
            self.teacher = self.frozen_copy(self.student)
        if self.teacher is None or unlabeled is None:
            return self.supervised_plus_pseudo(labeled, None, 0.0)
        actions, keep, _ = self._label(unlabeled)
        weight = self.cfg.lambda_u * sigmoid_rampup(step - self.warmup_steps, self.rampup_steps)
        # frame weights: a dropped frame still counts in the denominator, so the unlabelled term's
        # scale does not grow when fewer frames are kept
        out = {"accept_ratio": float(keep.float().mean())}
        return self.supervised_plus_pseudo(labeled, pseudo_batch(unlabeled, actions), weight, out, keep.float())

    def pseudo_actions(self, unlabeled: dict) -> PseudoLabels | None:
        if self.teacher is None:
            return None
        actions, keep, score = self._label(unlabeled)
        return PseudoLabels(actions[:, 0], keep, score)

    def extra_state(self) -> dict[str, Any]:
        return {"teacher": None if self.teacher is None else self.teacher.state_dict()}

    def load_extra_state(self, state: dict[str, Any]) -> None:
        if state.get("teacher") is not None:
            self.teacher = self.frozen_copy(self.student)
            self.teacher.load_state_dict(state["teacher"])
