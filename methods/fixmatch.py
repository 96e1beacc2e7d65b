"""FixMatch (Sohn et al., 2020) for action prediction."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import torch

from harness.api.errors import UsageError
from harness.api.method import Method, PseudoLabels
from harness.api.registry import METHODS
from harness.api.ssl import confidence_mask, pseudo_batch
from methods.views import ViewConfig, strong_view, weak_view, with_images


@dataclass
class FixMatchConfig(ViewConfig):
    """Confidence threshold and unlabelled weight; view strengths from ViewConfig."""

    threshold: float = (
        0.95  # on the head's confidence (token heads: mean probability of the chosen bins); Sohn et al.'s 0.95
    )
    lambda_u: float = 1.0
    warmup_fraction: float = 0.2  # labelled-only steps first, so early pseudo-actions are not noise
    # After a smoke cell's few steps no head is 0.7 confident anywhere: the mask would keep nothing
    # and the cell would train exactly as supervised; the smoke profile keeps every pseudo-action
    # so the unlabelled path runs (tests/test_unlabeled_path.py).
    PROFILES: ClassVar[dict] = {"smoke": {"threshold": 0.0}}

    def validate(self) -> None:
        if not 0.0 <= self.threshold <= 1.0:
            raise UsageError(f"method.threshold {self.threshold:g} must be in [0, 1]")


@METHODS.register("fixmatch")
class FixMatch(Method):
    """FixMatch: pseudo-action from the weak view, kept above a confidence threshold, learnt on the strong view."""

    Config = FixMatchConfig
    uses_unlabeled = True

    def __init__(self, student, cfg: FixMatchConfig, optim) -> None:
        super().__init__(student, cfg, optim)
        self.warmup_steps = int(cfg.warmup_fraction * optim.total_steps)

    def label(self, weak: dict) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
        """Pseudo-actions of the current model (no gradient), the threshold mask, the confidence."""
        was_training = self.student.training
        self.student.eval()
        pred = self.student.predict(weak)
        self.student.train(was_training)
        return (
            pred.actions,
            confidence_mask(pred.confidence, self.cfg.threshold, pred.actions.shape[0], pred.actions.device),
            pred.confidence,
        )

    def train_step(self, labeled: dict, unlabeled: dict | None, step: int) -> dict[str, float]:
        if unlabeled is None or step < self.warmup_steps:
            return self.supervised_plus_pseudo(labeled, None, 0.0)
        self.student.train()  # the weak view is labelled in eval mode and the student put back as it was
        weak = with_images(unlabeled, weak_view(unlabeled["images"], self.cfg, self.generator))
        strong = with_images(
            unlabeled, strong_view(unlabeled["images"], self.cfg, self.generator, unlabeled.get("next_images"))
        )
        actions, mask, _ = self.label(weak)
        out = {"accept_ratio": float(mask.mean())}
        return self.supervised_plus_pseudo(labeled, pseudo_batch(strong, actions), self.cfg.lambda_u, out, mask)

    def pseudo_actions(self, unlabeled: dict) -> PseudoLabels | None:
        actions, mask, confidence = self.label(unlabeled)
        return PseudoLabels(actions[:, 0], mask.bool(), confidence)
