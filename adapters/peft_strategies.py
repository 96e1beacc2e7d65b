"""Parameter-efficient adaptation strategies (``--peft NAME``), applied to a built backbone.

Each strategy freezes what it does not train and says how many parameters it trains; the harness
logs that count and ratio with every run. LoRA comes from the ``peft`` library (injected in place,
so the backbone keeps its own interface); adapters are written here because peft has no
bottleneck adapter for plain ``nn.TransformerEncoderLayer``.
"""
from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Callable

import torch
from torch import nn

from adapters.base import Backbone
from harness.registry import PEFT

# Linear layers of the shared trunk that LoRA may adapt (feed-forward, projectors). Not the
# attention's out_proj: nn.MultiheadAttention reads its weight directly, so an unmerged LoRA
# there would be silently skipped (the merge test catches exactly that).
TRUNK_LINEARS = r"trunk\.(fusion\.layers\.\d+\.(linear1|linear2)|vision\.proj|proprio)"


def freeze_all_but(model: nn.Module, keep: Callable[[str], bool]) -> None:
    for name, p in model.named_parameters():
        p.requires_grad_(keep(name))


def action_names(backbone: Backbone) -> set[str]:
    ids = {id(p) for p in backbone.param_groups()["action"]}
    return {n for n, p in backbone.named_parameters() if id(p) in ids}


class Strategy:
    """A PEFT strategy: ``apply`` changes the backbone in place (freezing, injecting modules)."""

    Config = None

    def __init__(self, cfg=None) -> None:
        self.cfg = cfg if cfg is not None else (self.Config() if self.Config else None)

    def apply(self, backbone: Backbone, labeled_batches: Callable[[], dict] | None = None) -> None:
        raise NotImplementedError


@dataclass
class NoConfig:
    """No hyperparameters."""


@PEFT.register("full")
class Full(Strategy):
    """Full fine-tuning: every parameter trains."""

    Config = NoConfig

    def apply(self, backbone, labeled_batches=None) -> None:
        freeze_all_but(backbone, lambda n: True)


@PEFT.register("linear-probe")
class LinearProbe(Strategy):
    """Linear probe: only the action head (the backbone's `action` parameter group) trains."""

    Config = NoConfig

    def apply(self, backbone, labeled_batches=None) -> None:
        keep = action_names(backbone)
        freeze_all_but(backbone, lambda n: n in keep)


@dataclass
class AdapterConfig:
    """Bottleneck width of the adapters."""

    bottleneck: int = 16


class BottleneckAdapter(nn.Module):
    """x + up(gelu(down(x))), with ``up`` zero-initialised so the adapted model starts unchanged."""

    def __init__(self, d: int, r: int) -> None:
        super().__init__()
        self.down, self.up = nn.Linear(d, r), nn.Linear(r, d)
        nn.init.zeros_(self.up.weight)
        nn.init.zeros_(self.up.bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x + self.up(torch.nn.functional.gelu(self.down(x)))


def _adapter_hook(module: nn.Module, inputs, output):
    # A module-level function taking the module: a deep copy (a teacher) calls its own adapter.
    return module.adapter(output)


@PEFT.register("adapter")
class Adapter(Strategy):
    """Adapter: bottleneck adapters after every trunk fusion layer; adapters and action head train."""

    Config = AdapterConfig

    def apply(self, backbone, labeled_batches=None) -> None:
        keep = action_names(backbone)
        d = backbone.cfg.d_model
        for layer in backbone.trunk.fusion.layers:  # Houlsby-style: one adapter after each fusion layer
            layer.add_module("adapter", BottleneckAdapter(d, self.cfg.bottleneck))
            layer.register_forward_hook(_adapter_hook)
        freeze_all_but(backbone, lambda n: n in keep or ".adapter." in n)


@dataclass
class LoRAConfig:
    """LoRA rank, scale and dropout (peft's LoraConfig)."""

    rank: int = 8
    alpha: float = 16.0
    dropout: float = 0.0


def _inject_lora(backbone: Backbone, cfg: LoRAConfig, target: str) -> None:
    from peft import LoraConfig as PeftLoraConfig
    from peft import inject_adapter_in_model

    keep = action_names(backbone)
    inject_adapter_in_model(PeftLoraConfig(r=cfg.rank, lora_alpha=cfg.alpha, lora_dropout=cfg.dropout,
                                           target_modules=target), backbone)
    freeze_all_but(backbone, lambda n: "lora_" in n or n in keep)


@PEFT.register("lora")
class LoRA(Strategy):
    """LoRA (peft) on the trunk's linear layers; LoRA factors and action head train."""

    Config = LoRAConfig

    def apply(self, backbone, labeled_batches=None) -> None:
        _inject_lora(backbone, self.cfg, TRUNK_LINEARS)


@dataclass
class SelectiveLoRAConfig(LoRAConfig):
    """LoRA on the top fraction of trunk linear layers ranked by gradient norm on labelled batches."""

    fraction: float = 0.5
    scoring_batches: int = 4


@PEFT.register("selective-lora")
class SelectiveLoRA(Strategy):
    """Selective LoRA: LoRA only on the trunk layers with the largest gradient norm on the labelled data.

    Score of a layer = ||grad W|| / sqrt(numel W), summed over ``scoring_batches`` labelled batches
    at the pretrained weights; the top ``fraction`` get LoRA. The chosen layers are logged.
    """

    Config = SelectiveLoRAConfig

    def scores(self, backbone: Backbone, labeled_batches: Callable[[], dict]) -> dict[str, float]:
        pattern = re.compile(TRUNK_LINEARS)
        modules = {n: m for n, m in backbone.named_modules() if isinstance(m, nn.Linear) and pattern.fullmatch(n)}
        backbone.zero_grad(set_to_none=True)
        for _ in range(self.cfg.scoring_batches):
            backbone.loss(labeled_batches()).mean().backward()
        out = {n: float(m.weight.grad.norm() / m.weight.numel() ** 0.5) for n, m in modules.items()
               if m.weight.grad is not None}
        backbone.zero_grad(set_to_none=True)
        return out

    def apply(self, backbone, labeled_batches=None) -> None:
        if labeled_batches is None:
            raise ValueError("selective-lora scores layers on labelled batches")
        scores = self.scores(backbone, labeled_batches)
        k = max(1, round(self.cfg.fraction * len(scores)))
        self.selected = sorted(sorted(scores, key=scores.get, reverse=True)[:k])
        target = "(" + "|".join(re.escape(n) for n in self.selected) + ")"
        _inject_lora(backbone, self.cfg, target)
