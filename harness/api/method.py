"""The method contract. Methods know nothing about simulators.

A method owns the student backbone it is given, any teacher copies and its optimiser. The
harness calls ``train_step(labeled_batch, unlabeled_batch, step)`` for ``step`` in
``range(total_steps)`` and evaluates ``policy()`` afterwards.
"""

from __future__ import annotations

import copy
import math
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Any

import torch
from torch import nn

from harness.api.backbone import Backbone
from harness.api.specs import OPTIMIZER_IMPLS


@dataclass
class OptimConfig:
    """What the harness's training config tells a method about optimisation."""

    lr: float = 5e-4
    weight_decay: float = 1e-4
    grad_clip: float = 1.0
    total_steps: int = 1000
    seed: int = 0
    schedule: str = "constant"  # learning rate after warm-up: "constant" or "cosine" (to 0 at total_steps)
    warmup_steps: int = 0  # linear warm-up from lr / warmup_steps
    # AdamW's implementation (torch's own): "auto" and "foreach" take the multi-tensor path (on the
    # CPU the same numbers as "loop", bit for bit: its CPU kernels run the same per-tensor ops, in
    # fewer Python calls; on CUDA torch's own default); "loop" the per-tensor path; "fused" one
    # kernel per step (faster, different rounding).
    impl: str = "auto"

    def lr_factor(self, update: int) -> float:
        """The learning rate of update ``update`` (0-based) as a fraction of ``lr``."""
        warmup = min(self.warmup_steps, self.total_steps)
        if update < warmup:
            return (update + 1) / warmup
        if self.schedule == "cosine":
            t = (update - warmup) / max(1, self.total_steps - warmup)
            return 0.5 * (1.0 + math.cos(math.pi * min(t, 1.0)))
        return 1.0


SCHEDULES = ("constant", "cosine")


def adamw(params, lr: float, weight_decay: float, impl: str = "auto") -> torch.optim.AdamW:
    """torch's AdamW with the implementation ``impl`` (one of OPTIMIZER_IMPLS)."""
    kind = {
        "auto": {"foreach": True},
        "loop": {"foreach": False},
        "foreach": {"foreach": True},
        "fused": {"fused": True},
    }
    if impl not in kind:
        raise ValueError(f"unknown optimizer implementation {impl!r}; valid: {', '.join(OPTIMIZER_IMPLS)}")
    return torch.optim.AdamW(params, lr=lr, weight_decay=weight_decay, **kind[impl])


@dataclass
class PseudoLabels:
    """A method's pseudo-actions for an unlabelled batch and which of them it trains on."""

    actions: torch.Tensor  # (B, A) suite units, first step of the chunk
    accepted: torch.Tensor  # (B,) bool
    # (B,) the per-frame score the method filters or weights by (higher: trusted more); None for a
    # method that trusts every pseudo-action alike. The harness correlates it with the true error.
    score: torch.Tensor | None = None


@dataclass
class LatentCodes:
    """A latent action method's latents for an unlabelled batch (for the harness's diagnostics: how
    many codes are in use, and how much of the hidden action a small regressor reads off them)."""

    latent: torch.Tensor  # (B, d) the latent each frame pair is given (quantised where there is a codebook)
    index: torch.Tensor | None  # (B,) code indices; None for a continuous latent
    codes: int = 0  # codebook size (0: continuous)


def probe_batch(backbone: Backbone) -> dict:
    """A one-frame dummy batch of the backbone's observation spec (to read feature widths)."""
    spec = backbone.spec
    size = spec.obs.image_size
    return {
        "images": torch.zeros(1, len(spec.obs.cameras), size, size, 3, dtype=torch.uint8),
        "state": torch.zeros(1, spec.obs.state_dim),
        "instruction": torch.zeros(1, dtype=torch.long),
    }


class Method(ABC):
    """An adaptation method: one optimisation step at a time on labelled + unlabelled batches."""

    Config: Any = None
    uses_unlabeled: bool = False  # False: the harness does not build unlabelled batches
    trains: bool = True  # False: the harness skips the training loop (zero-shot)
    needs_pretrained: bool = False

    def __init__(self, student: Backbone, cfg: Any, optim: OptimConfig) -> None:
        self.student, self.cfg, self.optim_cfg = student, cfg, optim
        self._optimizer: torch.optim.Optimizer | None = None  # built on first use: see ``optimizer``
        # Randomness of the method itself (views, sampling), checkpointed with it.
        self.generator = torch.Generator().manual_seed(optim.seed + 7919)
        self.updates = 0  # optimiser steps taken: the learning-rate schedule's clock

    def to(self, device: torch.device) -> Method:
        """The student, its teachers and every module the method added, on ``device`` (before the
        first step: the optimiser is built on first use, over the moved parameters)."""
        for name, value in vars(self).items():
            if isinstance(value, nn.Module):
                value.to(device)
            elif isinstance(value, torch.Tensor):  # e.g. index tensors made in __init__
                setattr(self, name, value.to(device))
        return self

    @property
    def optimizer(self) -> torch.optim.Optimizer:
        """AdamW over ``trainable_parameters()``, built on first use, so a subclass may add its own
        modules anywhere in its ``__init__`` (before or after ``super().__init__()``)."""
        if self._optimizer is None:
            o = self.optim_cfg
            self._optimizer = adamw(self.trainable_parameters(), o.lr, o.weight_decay, o.impl)
        return self._optimizer

    def trainable_parameters(self) -> list[nn.Parameter]:
        """What the optimiser updates (subclasses add their own modules, e.g. a predictor)."""
        return [p for p in self.student.parameters() if p.requires_grad]

    @abstractmethod
    def train_step(self, labeled: dict, unlabeled: dict | None, step: int) -> dict[str, float]:
        """One update; returns scalars to log (losses, acceptance ratios ...)."""

    def policy(self) -> Backbone:
        """The network evaluated closed loop (the student, with no extra inference cost)."""
        return self.student

    def pseudo_actions(self, unlabeled: dict) -> PseudoLabels | None:
        """The method's current pseudo-actions for an unlabelled batch (for the harness's
        diagnostics against the hidden actions); None when it has none yet."""
        return None

    def latent_codes(self, unlabeled: dict) -> LatentCodes | None:
        """The latent actions of an unlabelled batch, for methods built on a latent action model
        (None otherwise)."""
        return None

    # -- helpers shared by methods --------------------------------------------------------------
    def supervised_plus_pseudo(
        self,
        labeled: dict,
        pseudo: dict | None,
        weight: float,
        out: dict[str, float] | None = None,
        frame_weights: torch.Tensor | None = None,
    ) -> dict[str, float]:
        """One update on L_sup + weight * L_pseudo (the pseudo-labelled batch may be None). With
        ``frame_weights`` (B,) (a mask or per-frame weights), L_pseudo is ``weighted_mean``: a frame
        of weight 0 still counts in the denominator, the one masked average every method uses."""
        from harness.api.ssl import weighted_mean

        out = dict(out or {})
        self.student.train()
        loss_sup = self.student.loss(labeled).mean()
        loss = loss_sup
        out["loss_sup"] = float(loss_sup.detach())
        if pseudo is not None:
            per_frame = self.student.loss(pseudo)
            loss_u = per_frame.mean() if frame_weights is None else weighted_mean(per_frame, frame_weights)
            loss = loss + weight * loss_u
            out["loss_unsup"] = float(loss_u.detach())
        out.update(loss=float(loss.detach()), grad_norm=self.optimize(loss))
        return out

    def optimize(self, loss: torch.Tensor) -> float:
        """Backward, clip, step; returns the gradient norm before clipping."""
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        params = [p for g in self.optimizer.param_groups for p in g["params"]]
        norm = torch.nn.utils.clip_grad_norm_(params, self.optim_cfg.grad_clip)
        factor = self.optim_cfg.lr_factor(self.updates)
        for g in self.optimizer.param_groups:  # groups a method adds later follow the same schedule
            g["lr"] = g.setdefault("base_lr", g["lr"]) * factor
        self.optimizer.step()
        self.updates += 1
        return float(norm)

    @staticmethod
    def frozen_copy(module: nn.Module) -> nn.Module:
        """A teacher: a deep copy with gradients off, in eval mode."""
        teacher = copy.deepcopy(module)
        teacher.eval()
        for p in teacher.parameters():
            p.requires_grad_(False)
        return teacher

    # -- checkpointing ---------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        """Everything needed to resume: student, optimiser and the method's own state."""
        return {
            "student": self.student.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "generator": self.generator.get_state(),
            "updates": self.updates,
            "extra": self.extra_state(),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.student.load_state_dict(state["student"])
        self.load_extra_state(state["extra"])  # may add modules whose parameters the optimiser holds
        self.optimizer.load_state_dict(state["optimizer"])
        self.generator.set_state(state["generator"])
        self.updates = int(state.get("updates", 0))

    def extra_state(self) -> dict[str, Any]:
        return {}

    def load_extra_state(self, state: dict[str, Any]) -> None:  # noqa: B027 - optional hook, a no-op by default
        pass
