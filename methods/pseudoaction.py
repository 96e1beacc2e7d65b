"""Pseudo-action self-training with a fixed teacher."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch

from harness.api.errors import UsageError
from harness.api.registry import METHODS
from methods.base import Method, PseudoLabels
from methods.ssl import confidence_mask, pseudo_batch


@dataclass
class PseudoActionConfig:
    """Warm-up length, unlabelled loss weight and an optional confidence threshold."""

    warmup_fraction: float = 0.4  # share of the steps spent on labelled data before the teacher is frozen
    lambda_u: float = 1.0
    confidence_threshold: float = 0.0  # 0 keeps every pseudo-action

    def validate(self) -> None:
        if not 0.0 <= self.warmup_fraction < 1.0:
            raise UsageError(f"method.warmup_fraction {self.warmup_fraction:g} must be in [0, 1)")
        if self.lambda_u < 0:
            raise UsageError(f"method.lambda_u {self.lambda_u:g} must be >= 0")


@METHODS.register("pseudoaction")
class PseudoAction(Method):
    """PseudoAction: warm up on labels, freeze a teacher, train on its pseudo-actions for unlabelled data."""

    Config = PseudoActionConfig
    uses_unlabeled = True

    def __init__(self, student, cfg: PseudoActionConfig, optim) -> None:
        super().__init__(student, cfg, optim)
        self.warmup_steps = int(round(cfg.warmup_fraction * optim.total_steps))
        self.teacher = None

    def _label(self, unlabeled: dict) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
        pred = self.teacher.predict(unlabeled)
        n = pred.actions.shape[0]
        return (
            pred.actions,
            confidence_mask(pred.confidence, self.cfg.confidence_threshold, n, pred.actions.device),
            pred.confidence,
        )

    def train_step(self, labeled: dict, unlabeled: dict | None, step: int) -> dict[str, float]:
        if step >= self.warmup_steps and self.teacher is None:
            self.teacher = self.frozen_copy(self.student)  # the fixed teacher: copied once, never updated
        if self.teacher is None or unlabeled is None:
            return self.supervised_plus_pseudo(labeled, None, 0.0)
        actions, keep, _ = self._label(unlabeled)
        # a rejected frame counts in the denominator, as in fixmatch and semivla (with the default
        # threshold 0 every frame is kept and this is the plain mean)
        out = {"accept_ratio": float(keep.mean())}
        return self.supervised_plus_pseudo(labeled, pseudo_batch(unlabeled, actions), self.cfg.lambda_u, out, keep)

    def pseudo_actions(self, unlabeled: dict) -> PseudoLabels | None:
        if self.teacher is None:
            return None
        actions, keep, confidence = self._label(unlabeled)
        return PseudoLabels(actions[:, 0], keep.bool(), confidence)

    def extra_state(self) -> dict[str, Any]:
        return {"teacher": None if self.teacher is None else self.teacher.state_dict()}

    def load_extra_state(self, state: dict[str, Any]) -> None:
        if state.get("teacher") is not None:
            self.teacher = self.frozen_copy(self.student)
            self.teacher.load_state_dict(state["teacher"])
