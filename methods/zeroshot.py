"""Zero-shot: the pretrained backbone, evaluated on the target tasks without adaptation."""

from __future__ import annotations

from dataclasses import dataclass

from harness.api.method import Method
from harness.api.registry import METHODS


@dataclass
class ZeroShotConfig:
    """No hyperparameters: nothing is trained."""


@METHODS.register("zero-shot")
class ZeroShot(Method):
    """Zero-shot: the pretrained backbone on the target tasks, no adaptation (the paper's first row)."""

    Config = ZeroShotConfig
    trains = False
    needs_pretrained = True

    def train_step(self, labeled: dict, unlabeled: dict | None, step: int) -> dict[str, float]:
        raise RuntimeError("zero-shot does not train")
