"""Parameter-efficient adaptation strategies (``--peft NAME``), applied to a built backbone.

Each strategy freezes what it does not train and says how many parameters it trains; the harness
logs that count and ratio with every run. LoRA comes from the ``peft`` library (injected in place,
so the backbone keeps its own interface); adapters are written here because peft has no
bottleneck adapter for plain ``nn.TransformerEncoderLayer``.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from dataclasses import dataclass

import torch
from torch import nn

from harness.api.backbone import Backbone
from harness.api.registry import PEFT


def freeze_all_but(model: nn.Module, keep: Callable[[str], bool]) -> None:
    """Train the parameters ``keep`` names; never those of a module marked frozen (a frozen
    pretrained encoder stays frozen under every strategy, ``full`` included)."""
    from adapters.encoders import FROZEN_ATTR

    frozen = {
        f"{m}.{n}" if m else n
        for m, mod in model.named_modules()
        if getattr(mod, FROZEN_ATTR, False)
        for n, _ in mod.named_parameters()
    }
    for name, p in model.named_parameters():
        p.requires_grad_(keep(name) and name not in frozen)


def action_names(backbone: Backbone) -> set[str]:
    ids = {id(p) for p in backbone.param_groups()["action"]}
    return {n for n, p in backbone.named_parameters() if id(p) in ids}


class Strategy:
    """A PEFT strategy: ``apply`` changes the backbone in place (freezing, injecting modules)."""

    Config = None
    # The backbone capabilities (``Backbone.adaptable_linears`` and the like) the strategy calls: a
    # backbone without one of them does not support it, and config validation says so in one line.
    needs: tuple[str, ...] = ()

    def __init__(self, cfg=None) -> None:
        self.cfg = cfg if cfg is not None else (self.Config() if self.Config else None)

    def apply(self, backbone: Backbone, labeled_batches: Callable[[], dict] | None = None) -> None:
        raise NotImplementedError


@dataclass
class NoConfig:
    """No hyperparameters."""


@PEFT.register("full")
class Full(Strategy):
    """Full fine-tuning: every parameter trains (but a pretrained encoder configured frozen)."""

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
    """Adapter: bottleneck adapters after every fusion layer the backbone names; adapters and action head train."""

    Config = AdapterConfig
    needs = ("fusion_layers",)

    def apply(self, backbone, labeled_batches=None) -> None:
        keep = action_names(backbone)
        d = backbone.cfg.d_model
        for layer in backbone.fusion_layers():  # Houlsby-style: one adapter after each fusion layer
            layer.add_module("adapter", BottleneckAdapter(d, self.cfg.bottleneck))
            layer.register_forward_hook(_adapter_hook)
        freeze_all_but(backbone, lambda n: n in keep or ".adapter." in n)


@dataclass
class LoRAConfig:
    """LoRA rank, scale and dropout (peft's LoraConfig)."""

    rank: int = 8
    alpha: float = 16.0
    dropout: float = 0.0


def _quiet_bitsandbytes() -> None:
    # peft imports bitsandbytes when installed; at import it probes an optional hub kernel and
    # warns that it is unreachable offline. The CPU backend works without it.
    import logging

    logging.getLogger("bitsandbytes").setLevel(logging.ERROR)


def _exactly(names) -> str:
    """A peft ``target_modules`` pattern (peft full-matches a string) for exactly these module names."""
    return "(" + "|".join(re.escape(n) for n in sorted(names)) + ")"


def _inject_lora(backbone: Backbone, cfg: LoRAConfig, target: str) -> None:
    _quiet_bitsandbytes()
    from peft import LoraConfig as PeftLoraConfig
    from peft import inject_adapter_in_model

    keep = action_names(backbone)
    inject_adapter_in_model(
        PeftLoraConfig(r=cfg.rank, lora_alpha=cfg.alpha, lora_dropout=cfg.dropout, target_modules=target), backbone
    )
    freeze_all_but(backbone, lambda n: "lora_" in n or n in keep)


@PEFT.register("lora")
class LoRA(Strategy):
    """LoRA (peft) on the backbone's adaptable linear layers; LoRA factors and action head train."""

    Config = LoRAConfig
    needs = ("adaptable_linears",)

    def apply(self, backbone, labeled_batches=None) -> None:
        _inject_lora(backbone, self.cfg, _exactly(backbone.adaptable_linears()))


@dataclass
class SelectiveLoRAConfig(LoRAConfig):
    """LoRA on the top fraction of the adaptable linear layers ranked by gradient norm on labelled batches."""

    fraction: float = 0.5
    scoring_batches: int = 4


@PEFT.register("selective-lora")
class SelectiveLoRA(Strategy):
    """Selective LoRA: LoRA only on the adaptable layers with the largest gradient norm on the labelled data.

    Score of a layer = ||grad W|| / sqrt(numel W), summed over ``scoring_batches`` labelled batches
    at the pretrained weights; the top ``fraction`` get LoRA. The chosen layers are logged.
    """

    Config = SelectiveLoRAConfig
    needs = ("adaptable_linears",)

    def scores(self, backbone: Backbone, labeled_batches: Callable[[], dict]) -> dict[str, float]:
        modules = backbone.adaptable_linears()
        backbone.zero_grad(set_to_none=True)
        for _ in range(self.cfg.scoring_batches):
            backbone.loss(labeled_batches()).mean().backward()
        out = {
            n: float(m.weight.grad.norm() / m.weight.numel() ** 0.5)
            for n, m in modules.items()
            if m.weight.grad is not None
        }
        backbone.zero_grad(set_to_none=True)
        return out

    def apply(self, backbone, labeled_batches=None) -> None:
        if labeled_batches is None:
            raise ValueError("selective-lora scores layers on labelled batches")
        scores = self.scores(backbone, labeled_batches)
        k = max(1, round(self.cfg.fraction * len(scores)))
        self.selected = sorted(sorted(scores, key=scores.get, reverse=True)[:k])
        _inject_lora(backbone, self.cfg, _exactly(self.selected))


@dataclass
class QLoRAConfig(LoRAConfig):
    """LoRA over a base whose frozen linear layers are stored as NF4 4-bit (bitsandbytes)."""

    quant_type: str = "nf4"
    double_quant: bool = True  # quantise the per-block scales too (QLoRA's "double quantisation")
    block_size: int = 64


def _quantize_linear(mod: nn.Linear, cfg: QLoRAConfig) -> nn.Module:
    import bitsandbytes as bnb

    q = bnb.nn.Linear4bit(
        mod.in_features,
        mod.out_features,
        bias=mod.bias is not None,
        compute_dtype=torch.float32,
        compress_statistics=cfg.double_quant,
        quant_type=cfg.quant_type,
    )
    q.weight = bnb.nn.Params4bit(
        mod.weight.data.clone(),
        requires_grad=False,
        quant_type=cfg.quant_type,
        compress_statistics=cfg.double_quant,
        blocksize=cfg.block_size,
    ).to("cpu")
    if mod.bias is not None:
        q.bias = nn.Parameter(mod.bias.data.clone(), requires_grad=False)
    # On CPUs with AVX512-BF16, bitsandbytes repacks the weight in place into a bf16 layout at the
    # first no-grad eval call (and fails on small layers): results would depend on the CPU and
    # on call order. The generic dequantise-and-matmul path is the same everywhere.
    q.support_avx512bf16_for_cpu = False
    q._register_load_state_dict_pre_hook(_check_frozen_quantized, with_module=True)
    return q


def _check_frozen_quantized(module, state_dict, prefix, *args) -> None:
    """Loading a checkpoint into a quantised layer: the frozen 4-bit base must be the one already
    here (it is re-quantised from the same pretrained weights); its quantisation-state entries,
    which bitsandbytes cannot load back, are checked for equality and then dropped."""
    current = module.state_dict()
    for key in [k for k in state_dict if k.startswith(prefix) and k[len(prefix) :] in current]:
        name = key[len(prefix) :]
        if name.startswith("weight") and not torch.equal(state_dict[key], current[name]):
            raise ValueError(f"checkpoint entry {key} differs from this model's frozen 4-bit base")
        if name.startswith("weight."):
            state_dict.pop(key)


def quantized_modules(backbone: nn.Module) -> list[str]:
    import bitsandbytes as bnb

    return [n for n, m in backbone.named_modules() if isinstance(m, bnb.nn.Linear4bit)]


@PEFT.register("qlora")
class QLoRA(Strategy):
    """QLoRA: the backbone's quantizable (frozen) linear layers stored in NF4 4-bit (bitsandbytes), LoRA on top.

    The base is really quantised (uint8-packed 4-bit weights with per-block scales); LoRA factors
    and the action head stay float32 and train. Layers peft cannot wrap (the attention's fused
    projections, convolutions, embeddings) stay float32 and frozen.
    """

    Config = QLoRAConfig
    needs = ("adaptable_linears", "quantizable_linears")

    def apply(self, backbone, labeled_batches=None) -> None:
        _quiet_bitsandbytes()
        target = _exactly(backbone.adaptable_linears())  # named before the layers are swapped
        for name, mod in backbone.quantizable_linears().items():
            parent, _, leaf = name.rpartition(".")
            setattr(backbone.get_submodule(parent), leaf, _quantize_linear(mod, self.cfg))
        backbone.is_loaded_in_4bit = True  # peft then wraps the 4-bit layers with its bnb LoRA layer
        _inject_lora(backbone, self.cfg, target)
