"""The backbone contract. Backbones know nothing about methods or simulators.

A backbone is a ``torch.nn.Module`` built from a :class:`~harness.api.specs.PolicySpec`. Batches are
dicts of tensors: ``images`` (B, cameras, H, W, 3) uint8, ``state`` (B, d), ``instruction`` (B,)
indices into ``spec.instructions``, ``history`` (B, W-1, cameras, H, W, 3) the earlier frames
of the observation window when ``obs_window`` > 1, and for labelled batches ``actions`` (B, horizon, A) in the
suite's units with ``action_mask`` (B, horizon).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from harness.api.specs import PolicySpec


@dataclass
class Prediction:
    """Actions in the suite's units (B, horizon, A) and, where the head has one, a confidence (B,)."""

    actions: torch.Tensor
    confidence: torch.Tensor | None = None
    normalized: torch.Tensor | None = None  # the same actions in the head's [-1, 1] space
    entropy: torch.Tensor | None = None  # token heads: mean per-token entropy / log(n_bins), in [0, 1]
    features: dict[str, torch.Tensor] | None = None  # what ``features`` returns, when asked for


class ActionNormalizer(nn.Module):
    """Per-dimension q01/q99 normalisation to [-1, 1], fitted on labelled actions only."""

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.register_buffer("q01", -torch.ones(dim))
        self.register_buffer("q99", torch.ones(dim))
        self.register_buffer("fitted", torch.zeros((), dtype=torch.bool))

    def fit(self, actions: np.ndarray) -> None:
        q01 = np.quantile(actions, 0.01, axis=0)
        q99 = np.quantile(actions, 0.99, axis=0)
        flat = (q99 - q01) < 1e-6  # a constant dimension: keep a unit range around its value
        q01 = np.where(flat, q01 - 1.0, q01)
        q99 = np.where(flat, q99 + 1.0, q99)
        self.q01.copy_(torch.as_tensor(q01, dtype=torch.float32))
        self.q99.copy_(torch.as_tensor(q99, dtype=torch.float32))
        self.fitted.fill_(True)

    def normalize(self, a: torch.Tensor) -> torch.Tensor:
        return (2 * (a - self.q01) / (self.q99 - self.q01) - 1).clamp(-1, 1)

    def unnormalize(self, a: torch.Tensor) -> torch.Tensor:
        return (a.clamp(-1, 1) + 1) / 2 * (self.q99 - self.q01) + self.q01


class Backbone(nn.Module, ABC):
    """A VLA policy: loss on a labelled batch, ``predict`` for closed loop, parameter groups."""

    action_horizon: int = 1  # actions predicted per call (1, or a chunk)
    execute_steps: int = 1  # actions of each predicted chunk executed before the next call
    obs_window: int = 1  # frames per observation: batches carry the W-1 earlier ones as ``history``
    temporal_ensemble: float | None = None  # None: execute chunks; m >= 0: ACT's ensemble, weights exp(-m i)

    def __init__(self, spec: PolicySpec, cfg) -> None:
        super().__init__()
        self.spec, self.cfg = spec, cfg
        self.obs_window = getattr(cfg, "obs_window", 1)
        self.normalizer = ActionNormalizer(spec.action.dim)

    def set_action_stats(self, labeled_actions: np.ndarray) -> None:
        """Fit the action normalisation on the labelled actions (never on hidden ones)."""
        self.normalizer.fit(labeled_actions)

    @abstractmethod
    def loss(self, batch: dict) -> torch.Tensor:
        """Per-sample training loss (B,) against ``batch["actions"]`` (suite units)."""

    def loss_and_features(self, batch: dict) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """``loss(batch)`` and ``features(batch)`` together; heads override it to share one trunk pass."""
        return self.loss(batch), self.features(batch)

    @abstractmethod
    def predict(
        self,
        batch: dict,
        *,
        sample: bool = False,
        generator: torch.Generator | None = None,
        with_features: bool = False,
        with_confidence: bool = True,
    ) -> Prediction:
        """Actions for the observations in ``batch`` (no ``actions`` key needed); with
        ``with_features`` the prediction also carries the trunk's ``features``. Heads whose
        confidence costs extra work (K samples) skip it when ``with_confidence`` is False."""

    @abstractmethod
    def features(self, batch: dict) -> dict[str, torch.Tensor]:
        """``z_q`` (B, d) instruction embedding, ``z_o`` (B, d) instruction-relevant visual
        features, ``visual_tokens`` (B, N, d)."""

    @abstractmethod
    def image_features(self, images: torch.Tensor) -> torch.Tensor:
        """Per-token visual features (B, N, d) of (B, cameras, H, W, 3) uint8 images, before
        any fusion with language (what a frozen visual encoder h(o) is built from)."""

    def instruction_features(self, instruction: torch.Tensor) -> torch.Tensor:
        """``z_q`` (K, d) of instruction ids without any image (a method contrasts a frame with
        every instruction of the suite). Backbones on the shared trunk have it; others may add it."""
        raise NotImplementedError(f"{type(self).__name__} does not expose instruction features")

    # PEFT capabilities: what a backbone lets the strategies adapt. The strategies call these and
    # never match module paths, so a backbone of any design supports a strategy by overriding the
    # capabilities it ``needs``; one that does not is refused the strategy in one line.
    def adaptable_linears(self) -> dict[str, nn.Linear]:
        """The linear layers LoRA may adapt, by qualified name in this module. Not a fused attention
        projection that reads its weight directly (an unmerged LoRA there would be skipped)."""
        raise NotImplementedError(f"{type(self).__name__} names no adaptable linear layers")

    def fusion_layers(self) -> list[nn.Module]:
        """The layers whose output an adapter (a residual bottleneck) may transform, in order."""
        raise NotImplementedError(f"{type(self).__name__} names no fusion layers")

    def quantizable_linears(self) -> dict[str, nn.Linear]:
        """The frozen linear layers QLoRA may store in 4 bits: the adaptable ones and any other
        linear layer that stays frozen under LoRA (an attention-pooling key, say)."""
        raise NotImplementedError(f"{type(self).__name__} names no quantizable linear layers")

    @classmethod
    def has_capability(cls, name: str) -> bool:
        """Whether this backbone overrides the PEFT capability ``name``."""
        return getattr(cls, name, None) is not getattr(Backbone, name)

    @classmethod
    def supported_peft(cls) -> tuple[str, ...]:
        """The registered PEFT strategies this backbone supports (it has every capability one needs)."""
        from harness.api.registry import PEFT

        return tuple(e.name for e in PEFT if all(cls.has_capability(c) for c in getattr(e.cls, "needs", ())))

    @classmethod
    def missing_capabilities(cls, peft: str) -> tuple[str, ...]:
        """The capabilities PEFT strategy ``peft`` needs that this backbone lacks."""
        from harness.api.registry import PEFT

        return tuple(c for c in getattr(PEFT.get(peft).cls, "needs", ()) if not cls.has_capability(c))

    @abstractmethod
    def param_groups(self) -> dict[str, list[nn.Parameter]]:
        """Named parameter groups that partition the parameters: ``semantic`` (vision /
        vision-language), ``action`` (the head: what a linear probe trains) and, where the backbone
        has them, ``policy`` (the late policy layers between the two)."""

    @property
    def action_limit(self) -> float:
        """The largest |normalised action| the head can output (1 for tanh and clamped heads)."""
        return 1.0

    def num_trainable(self) -> int:
        return sum(p.numel() for p in self.parameters() if p.requires_grad)

    def num_parameters(self) -> int:
        """Parameters counted at their logical shape (a 4-bit packed weight counts as its matrix)."""
        return sum(logical_numel(p) for p in self.parameters())

    def model_bytes(self) -> int:
        """Bytes the weights occupy as stored: parameters, buffers and quantisation state."""
        return sum(v.numel() * v.element_size() for v in self.state_dict().values())


def logical_numel(p: torch.Tensor) -> int:
    """numel of a parameter, or of the matrix a quantised (packed) parameter stands for."""
    state = getattr(p, "quant_state", None)
    return int(np.prod(state.shape)) if state is not None else p.numel()
