"""Supervised fine-tuning on the labelled trajectories only."""

from __future__ import annotations

from dataclasses import dataclass

from harness.api.method import Method
from harness.api.registry import METHODS


@dataclass
class SupervisedConfig:
    """No hyperparameters beyond the harness's optimiser settings."""


@METHODS.register("supervised")
class Supervised(Method):
    """Supervised: behaviour cloning on labelled trajectories only (the lower bound)."""

    Config = SupervisedConfig

    def train_step(self, labeled: dict, unlabeled: dict | None, step: int) -> dict[str, float]:
        self.student.train()
        loss = self.student.loss(labeled).mean()
        grad = self.optimize(loss)
        return {"loss": float(loss.detach()), "loss_sup": float(loss.detach()), "grad_norm": grad}
