"""Building blocks of the continuous action heads: readout queries, MLP-ResNet, time embeddings."""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import nn

from adapters.trunk import Trunk, TrunkCapabilities, TrunkConfig, masked_mean, public_features
from harness.api.backbone import Backbone, Prediction
from harness.api.specs import PolicySpec


class MLPResNet(nn.Module):
    """Residual MLP blocks (LayerNorm -> Linear -> GELU -> Linear), as in Octo's and OFT's heads."""

    def __init__(self, d_in: int, d_out: int, width: int = 256, blocks: int = 3) -> None:
        super().__init__()
        self.inp = nn.Linear(d_in, width)
        self.blocks = nn.ModuleList(
            nn.Sequential(nn.LayerNorm(width), nn.Linear(width, 4 * width), nn.GELU(), nn.Linear(4 * width, width))
            for _ in range(blocks)
        )
        self.out = nn.Sequential(nn.LayerNorm(width), nn.Linear(width, d_out))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h = self.inp(x)
        for block in self.blocks:
            h = h + block(h)
        return self.out(h)


def time_embedding(t: torch.Tensor, dim: int) -> torch.Tensor:
    """Sinusoidal embedding of t in [0, 1] (B,) -> (B, dim)."""
    half = dim // 2
    freqs = torch.exp(-math.log(1000.0) * torch.arange(half, dtype=torch.float32, device=t.device) / half)
    args = t.float().unsqueeze(-1) * 1000.0 * freqs
    return torch.cat([args.sin(), args.cos()], -1)


def flow_times(b: int, device: torch.device) -> torch.Tensor:
    """Flow-matching times t ~ Beta(1.5, 1) scaled into [0.001, 1] (pi0's), (B,) on ``device``."""
    one = torch.ones((), device=device)
    return torch.distributions.Beta(1.5 * one, one).sample((b,)) * 0.999 + 0.001


class Readout(nn.Module):
    """Learned readout tokens that attend to the fused observation/instruction tokens.

    They sit in a decoder stack: readouts attend to the context, the context never attends to
    readouts (Octo's rule), and the readouts attend to each other.
    """

    def __init__(self, n: int, d: int, heads: int, layers: int, dropout: float = 0.0) -> None:
        super().__init__()
        self.queries = nn.Parameter(torch.randn(1, n, d) * 0.02)
        layer = nn.TransformerDecoderLayer(d, heads, 4 * d, dropout, batch_first=True, norm_first=True)
        self.decoder = nn.TransformerDecoder(layer, layers)

    def forward(self, ctx: dict) -> torch.Tensor:
        b = ctx["tokens"].shape[0]
        return self.decoder(self.queries.expand(b, -1, -1), ctx["tokens"], memory_key_padding_mask=ctx["mask"])


@dataclass
class ChunkConfig(TrunkConfig):
    """Trunk sizes plus the chunk head's."""

    chunk: int = 4  # actions predicted per call
    execute: int = 0  # actions executed before replanning; 0: the whole chunk (open loop)
    temporal_ensemble: bool = False  # predict every step and average overlapping chunks (ACT / Octo)
    ensemble_decay: float = 0.01  # weights exp(-decay * i), i = 0 for the oldest chunk (ACT's m)
    readout_layers: int = 1
    head_width: int = 256
    head_blocks: int = 3

    def validate(self) -> None:
        from harness.api.errors import UsageError

        super().validate()
        if self.chunk < 1:
            raise UsageError(f"backbone.chunk {self.chunk} must be >= 1")
        if self.ensemble_decay < 0:
            raise UsageError(f"backbone.ensemble_decay {self.ensemble_decay} must be >= 0")
        if not 0 <= self.execute <= self.chunk:
            raise UsageError(f"backbone.execute {self.execute} must be in [0, backbone.chunk={self.chunk}]")


class ChunkBackbone(TrunkCapabilities, Backbone):
    """Shared trunk + readouts for heads that output a continuous action chunk."""

    n_readouts = 1

    def __init__(self, spec: PolicySpec, cfg: ChunkConfig) -> None:
        super().__init__(spec, cfg)
        self.action_horizon = cfg.chunk
        self.execute_steps = cfg.execute or cfg.chunk
        self.temporal_ensemble = cfg.ensemble_decay if cfg.temporal_ensemble else None
        self.trunk = Trunk(spec, cfg)
        self.readout = Readout(self.n_readouts, cfg.d_model, cfg.n_heads, cfg.readout_layers, cfg.dropout)

    def context(self, batch: dict) -> tuple[dict, torch.Tensor]:
        ctx = self.trunk(batch)
        return ctx, self.readout(ctx)

    def target(self, batch: dict) -> tuple[torch.Tensor, torch.Tensor]:
        """Normalised action chunk (B, H, A) and its mask (B, H)."""
        return self.normalizer.normalize(batch["actions"]), batch["action_mask"]

    def features(self, batch: dict) -> dict[str, torch.Tensor]:
        ctx = self.trunk(batch)
        return public_features(ctx)

    def image_features(self, images: torch.Tensor) -> torch.Tensor:
        return self.trunk.encode_images(images)

    def param_groups(self) -> dict[str, list[nn.Parameter]]:
        trunk = {id(p) for p in self.trunk.parameters()}
        return {
            "semantic": self.trunk.semantic_parameters(),
            "policy": self.trunk.policy_parameters(),
            "action": [p for p in self.parameters() if id(p) not in trunk],
        }

    def _prediction(
        self, norm: torch.Tensor, ctx: dict, with_features: bool, confidence: torch.Tensor | None = None
    ) -> Prediction:
        return Prediction(
            actions=self.normalizer.unnormalize(norm),
            confidence=confidence,
            normalized=norm,
            features=public_features(ctx) if with_features else None,
        )


def chunk_loss(per_element: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """(B, H, A) elementwise loss -> (B,) mean over valid chunk steps and dimensions."""
    return masked_mean(per_element.mean(-1), mask)


def spread_confidence(samples: torch.Tensor, scale: float) -> torch.Tensor:
    """K samples (K, B, H, A) -> confidence exp(-scale * mean std) in (0, 1]."""
    return torch.exp(-scale * samples.std(0).flatten(1).mean(-1))
