"""OpenVLA-style backbone: 256-bin action tokens per dimension, decoded autoregressively."""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import torch
import torch.nn.functional as F
from torch import nn

from adapters.base import Backbone, Prediction
from adapters.trunk import Trunk, TrunkConfig
from harness.registry import BACKBONES
from harness.specs import PolicySpec


@dataclass
class OpenVLAConfig(TrunkConfig):
    """Trunk sizes plus the token head."""

    n_bins: int = 256
    decoder_layers: int = 1
    label_smoothing: float = 0.0

    PROFILES: ClassVar[dict] = {
        "smoke": {"d_model": 32, "n_heads": 2, "fusion_layers": 1, "vision_channels": (16, 16, 32, 32)},
        "paper": {"d_model": 256, "n_heads": 8, "fusion_layers": 4, "decoder_layers": 2},
    }

    def validate(self) -> None:
        from harness.errors import UsageError

        if self.d_model % self.n_heads:
            raise UsageError(f"backbone.d_model {self.d_model} must be divisible by backbone.n_heads {self.n_heads}")
        if self.n_bins < 2:
            raise UsageError(f"backbone.n_bins {self.n_bins} must be >= 2")


@BACKBONES.register("openvla")
class OpenVLABackbone(Backbone):
    """OpenVLA-style: q01/q99-normalised actions as 256-bin tokens, autoregressive, cross-entropy."""

    Config = OpenVLAConfig
    action_horizon = 1

    def __init__(self, spec: PolicySpec, cfg: OpenVLAConfig) -> None:
        super().__init__(spec, cfg)
        d, a = cfg.d_model, spec.action.dim
        self.trunk = Trunk(spec, cfg)
        self.token_embed = nn.Embedding(cfg.n_bins + 1, d)  # last id is BOS
        self.dim_pos = nn.Parameter(torch.zeros(1, a, d))
        layer = nn.TransformerDecoderLayer(d, cfg.n_heads, 4 * d, cfg.dropout, batch_first=True, norm_first=True)
        self.decoder = nn.TransformerDecoder(layer, cfg.decoder_layers)
        self.head = nn.Linear(d, cfg.n_bins)
        self.register_buffer("causal", nn.Transformer.generate_square_subsequent_mask(a), persistent=False)
        nn.init.normal_(self.dim_pos, std=0.02)

    # -- tokens -------------------------------------------------------------------------------
    def to_tokens(self, actions: torch.Tensor) -> torch.Tensor:
        """Suite-unit actions (..., A) -> bin ids (..., A)."""
        x = (self.normalizer.normalize(actions) + 1) / 2 * self.cfg.n_bins
        return x.long().clamp(0, self.cfg.n_bins - 1)

    def from_tokens(self, tokens: torch.Tensor) -> torch.Tensor:
        """Bin ids -> normalised bin centres in [-1, 1]."""
        return (tokens.float() + 0.5) / self.cfg.n_bins * 2 - 1

    def _logits(self, ctx: dict, prev_tokens: torch.Tensor) -> torch.Tensor:
        """Logits for every action dimension given the previous dimensions' tokens (teacher forcing)."""
        b = prev_tokens.shape[0]
        bos = torch.full((b, 1), self.cfg.n_bins, dtype=torch.long, device=prev_tokens.device)
        inp = torch.cat([bos, prev_tokens], 1)
        n = inp.shape[1]
        x = self.token_embed(inp) + self.dim_pos[:, :n]
        h = self.decoder(x, ctx["tokens"], tgt_mask=self.causal[:n, :n], memory_key_padding_mask=ctx["mask"])
        return self.head(h)

    def token_logits(self, batch: dict, target_tokens: torch.Tensor) -> torch.Tensor:
        """(B, A, n_bins) logits with teacher forcing on ``target_tokens`` (B, A)."""
        return self._logits(self.trunk(batch), target_tokens[:, :-1])

    def _loss(self, ctx: dict, batch: dict) -> torch.Tensor:
        tokens = self.to_tokens(batch["actions"][:, 0])
        logits = self._logits(ctx, tokens[:, :-1])
        ce = F.cross_entropy(
            logits.reshape(-1, self.cfg.n_bins), tokens.reshape(-1), reduction="none",
            label_smoothing=self.cfg.label_smoothing,
        )
        return ce.view(tokens.shape).mean(-1)

    def loss(self, batch: dict) -> torch.Tensor:
        return self._loss(self.trunk(batch), batch)

    def loss_and_features(self, batch: dict) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        ctx = self.trunk(batch)
        return self._loss(ctx, batch), {k: ctx[k] for k in ("z_q", "z_o", "visual_tokens")}

    @torch.no_grad()
    def decode(self, batch: dict, *, sample: bool = False, generator: torch.Generator | None = None):
        """Autoregressive decoding: tokens (B, A), their probabilities (B, A, n_bins), trunk context."""
        ctx = self.trunk(batch)
        b = batch["state"].shape[0]
        tokens = torch.zeros(b, 0, dtype=torch.long)
        probs = []
        for _ in range(self.spec.action.dim):
            p = torch.softmax(self._logits(ctx, tokens)[:, -1], -1)
            nxt = torch.multinomial(p, 1, generator=generator) if sample else p.argmax(-1, keepdim=True)
            tokens = torch.cat([tokens, nxt], 1)
            probs.append(p)
        return tokens, torch.stack(probs, 1), ctx

    def predict(self, batch: dict, *, sample: bool = False, generator: torch.Generator | None = None,
                with_features: bool = False) -> Prediction:
        tokens, probs, ctx = self.decode(batch, sample=sample, generator=generator)
        norm = self.from_tokens(tokens)
        chosen = probs.gather(-1, tokens.unsqueeze(-1)).squeeze(-1)
        entropy = -(probs * probs.clamp(min=1e-12).log()).sum(-1) / math.log(self.cfg.n_bins)
        return Prediction(
            actions=self.normalizer.unnormalize(norm).unsqueeze(1),
            confidence=chosen.mean(-1),
            normalized=norm.unsqueeze(1),
            entropy=entropy.mean(-1),
            features={k: ctx[k] for k in ("z_q", "z_o", "visual_tokens")} if with_features else None,
        )

    def features(self, batch: dict) -> dict[str, torch.Tensor]:
        ctx = self.trunk(batch)
        return {k: ctx[k] for k in ("z_q", "z_o", "visual_tokens")}

    def image_features(self, images: torch.Tensor) -> torch.Tensor:
        return self.trunk.encode_images(images)

    def param_groups(self) -> dict[str, list[nn.Parameter]]:
        action = [*self.token_embed.parameters(), self.dim_pos, *self.decoder.parameters(), *self.head.parameters()]
        return {"semantic": list(self.trunk.parameters()), "action": action}
