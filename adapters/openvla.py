"""Token backbones: OpenVLA-style (256-bin tokens per dimension) and pi0-FAST-style (DCT tokens of
an action chunk), both decoded autoregressively with cross-entropy on the action tokens."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import torch
import torch.nn.functional as F
from torch import nn

from adapters.trunk import Trunk, TrunkCapabilities, TrunkConfig, public_features
from harness.api.backbone import Backbone, Prediction
from harness.api.registry import BACKBONES
from harness.api.specs import PolicySpec

_SMOKE = {"d_model": 32, "n_heads": 2, "fusion_layers": 1, "vision_channels": (16, 16, 32, 32)}
_PAPER = {"d_model": 256, "n_heads": 8, "fusion_layers": 4, "decoder_layers": 2}


@dataclass
class TokenConfig(TrunkConfig):
    """Trunk sizes plus the autoregressive token decoder."""

    decoder_layers: int = 1
    label_smoothing: float = 0.0


class TokenBackbone(TrunkCapabilities, Backbone):
    """Shared: a causal decoder over action tokens that cross-attends to the fused trunk tokens."""

    vocab: int
    n_tokens: int

    def __init__(self, spec: PolicySpec, cfg: TokenConfig) -> None:
        super().__init__(spec, cfg)
        d = cfg.d_model
        self.trunk = Trunk(spec, cfg)
        self.token_embed = nn.Embedding(self.vocab + 1, d)  # the last id is BOS
        self.token_pos = nn.Parameter(torch.zeros(1, self.n_tokens, d))
        layer = nn.TransformerDecoderLayer(d, cfg.n_heads, 4 * d, cfg.dropout, batch_first=True, norm_first=True)
        self.decoder = nn.TransformerDecoder(layer, cfg.decoder_layers)
        self.head = nn.Linear(d, self.vocab)
        self.register_buffer("causal", nn.Transformer.generate_square_subsequent_mask(self.n_tokens), persistent=False)
        nn.init.normal_(self.token_pos, std=0.02)

    def encode_actions(self, actions: torch.Tensor) -> torch.Tensor:
        """Suite-unit chunk (B, H, A) -> tokens (B, n_tokens)."""
        raise NotImplementedError

    def decode_tokens(self, tokens: torch.Tensor) -> torch.Tensor:
        """Tokens (B, n_tokens) -> normalised chunk (B, H, A) in [-1, 1]."""
        raise NotImplementedError

    def _logits(self, ctx: dict, prev_tokens: torch.Tensor) -> torch.Tensor:
        """Logits of every next token given the previous ones (teacher forcing when given all)."""
        b = prev_tokens.shape[0]
        bos = torch.full((b, 1), self.vocab, dtype=torch.long, device=prev_tokens.device)
        inp = torch.cat([bos, prev_tokens], 1)
        n = inp.shape[1]
        x = self.token_embed(inp) + self.token_pos[:, :n]
        h = self.decoder(x, ctx["tokens"], tgt_mask=self.causal[:n, :n], memory_key_padding_mask=ctx["mask"])
        return self.head(h)

    def token_logits(self, batch: dict, target_tokens: torch.Tensor) -> torch.Tensor:
        """(B, n_tokens, vocab) logits with teacher forcing on ``target_tokens``."""
        return self._logits(self.trunk(batch), target_tokens[:, :-1])

    def _loss(self, ctx: dict, batch: dict) -> torch.Tensor:
        tokens = self.encode_actions(batch["actions"][:, : self.action_horizon])
        logits = self._logits(ctx, tokens[:, :-1])
        ce = F.cross_entropy(
            logits.reshape(-1, self.vocab),
            tokens.reshape(-1),
            reduction="none",
            label_smoothing=self.cfg.label_smoothing,
        )
        return ce.view(tokens.shape).mean(-1)

    def loss(self, batch: dict) -> torch.Tensor:
        return self._loss(self.trunk(batch), batch)

    def loss_and_features(self, batch: dict) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        ctx = self.trunk(batch)
        return self._loss(ctx, batch), public_features(ctx)

    @torch.no_grad()
    def decode(self, batch: dict, *, sample: bool = False, generator: torch.Generator | None = None):
        """Autoregressive decoding: tokens (B, L), their probabilities (B, L, vocab), trunk context."""
        ctx = self.trunk(batch)
        b = batch["state"].shape[0]
        tokens = torch.zeros(b, 0, dtype=torch.long, device=batch["state"].device)
        probs = []
        for _ in range(self.n_tokens):
            p = torch.softmax(self._logits(ctx, tokens)[:, -1], -1)
            nxt = torch.multinomial(p, 1, generator=generator) if sample else p.argmax(-1, keepdim=True)
            tokens = torch.cat([tokens, nxt], 1)
            probs.append(p)
        return tokens, torch.stack(probs, 1), ctx

    def predict(
        self,
        batch: dict,
        *,
        sample: bool = False,
        generator: torch.Generator | None = None,
        with_features: bool = False,
        with_confidence: bool = True,
    ) -> Prediction:
        tokens, probs, ctx = self.decode(batch, sample=sample, generator=generator)
        norm = self.decode_tokens(tokens)
        chosen = probs.gather(-1, tokens.unsqueeze(-1)).squeeze(-1)
        entropy = -(probs * probs.clamp(min=1e-12).log()).sum(-1) / math.log(self.vocab)
        return Prediction(
            actions=self.normalizer.unnormalize(norm),
            confidence=chosen.mean(-1),
            normalized=norm,
            entropy=entropy.mean(-1),
            features=public_features(ctx) if with_features else None,
        )

    def features(self, batch: dict) -> dict[str, torch.Tensor]:
        ctx = self.trunk(batch)
        return public_features(ctx)

    def image_features(self, images: torch.Tensor) -> torch.Tensor:
        return self.trunk.encode_images(images)

    def param_groups(self) -> dict[str, list[nn.Parameter]]:
        action = [*self.token_embed.parameters(), self.token_pos, *self.decoder.parameters(), *self.head.parameters()]
        return {
            "semantic": self.trunk.semantic_parameters(),
            "policy": self.trunk.policy_parameters(),
            "action": action,
        }


@dataclass
class OpenVLAConfig(TokenConfig):
    """Trunk sizes plus the 256-bin token head."""

    n_bins: int = 256
    PROFILES: ClassVar[dict] = {"smoke": dict(_SMOKE), "paper": dict(_PAPER)}

    def validate(self) -> None:
        super().validate()
        if self.n_bins < 2:
            from harness.api.errors import UsageError

            raise UsageError(f"backbone.n_bins {self.n_bins} must be >= 2")


@BACKBONES.register("openvla")
class OpenVLABackbone(TokenBackbone):
    """OpenVLA-style: q01/q99-normalised actions as 256-bin tokens, autoregressive, cross-entropy."""

    Config = OpenVLAConfig
    action_horizon = 1

    def __init__(self, spec: PolicySpec, cfg: OpenVLAConfig) -> None:
        self.vocab, self.n_tokens = cfg.n_bins, spec.action.dim
        super().__init__(spec, cfg)

    def to_tokens(self, actions: torch.Tensor) -> torch.Tensor:
        """Suite-unit actions (..., A) -> bin ids (..., A)."""
        x = (self.normalizer.normalize(actions) + 1) / 2 * self.cfg.n_bins
        return x.long().clamp(0, self.cfg.n_bins - 1)

    @property
    def action_limit(self) -> float:
        return 1.0 - 1.0 / self.cfg.n_bins  # the outermost bin centre

    def from_tokens(self, tokens: torch.Tensor) -> torch.Tensor:
        """Bin ids -> normalised bin centres in [-1, 1]."""
        return (tokens.float() + 0.5) / self.cfg.n_bins * 2 - 1

    def encode_actions(self, actions: torch.Tensor) -> torch.Tensor:
        return self.to_tokens(actions[:, 0])

    def decode_tokens(self, tokens: torch.Tensor) -> torch.Tensor:
        return self.from_tokens(tokens).unsqueeze(1)


def dct_matrix(n: int) -> torch.Tensor:
    """Orthonormal DCT-II matrix D (n x n): coefficients = D @ x, x = D.T @ coefficients."""
    k = torch.arange(n, dtype=torch.float64).unsqueeze(1)
    i = torch.arange(n, dtype=torch.float64).unsqueeze(0)
    d = torch.cos(math.pi * (2 * i + 1) * k / (2 * n)) * math.sqrt(2.0 / n)
    d[0] /= math.sqrt(2.0)
    return d.float()


@dataclass
class FASTConfig(TokenConfig):
    """DCT tokenisation of a chunk: chunk length, coefficient scale (quantisation step = 1/scale)."""

    chunk: int = 4
    execute: int = 0  # 0: execute the whole chunk
    scale: float = 10.0
    PROFILES: ClassVar[dict] = {"smoke": dict(_SMOKE), "paper": {**_PAPER, "chunk": 10, "execute": 5}}


@BACKBONES.register("pi0-fast")
class FASTBackbone(TokenBackbone):
    """pi0-FAST-style: DCT of the action chunk, scaled and rounded to tokens, autoregressive, inverse DCT.

    Simpler than FAST's BPE: every quantised coefficient is one token, ordered low frequency
    first across dimensions (coarse to fine). BPE only shortens the sequence; at these chunk
    lengths (H * A <= ~50 tokens) length is no bottleneck, and a BPE vocabulary fitted on a few
    labelled trajectories would overfit. Round trip: each coefficient errs by at most 0.5 / scale,
    so each normalised action errs by at most 0.5 * sqrt(H) / scale (orthonormal DCT; 2-norm bound).
    """

    Config = FASTConfig

    def __init__(self, spec: PolicySpec, cfg: FASTConfig) -> None:
        h, a = cfg.chunk, spec.action.dim
        self.action_horizon = h
        self.execute_steps = cfg.execute or h
        self.max_coef = int(math.ceil(cfg.scale * math.sqrt(h)))  # |DCT coefficient| <= sqrt(H) for x in [-1, 1]
        self.vocab, self.n_tokens = 2 * self.max_coef + 1, h * a
        super().__init__(spec, cfg)
        self.register_buffer("dct", dct_matrix(h), persistent=False)

    def roundtrip_bound(self) -> float:
        return 0.5 * math.sqrt(self.action_horizon) / self.cfg.scale

    def encode_actions(self, actions: torch.Tensor) -> torch.Tensor:
        x = self.normalizer.normalize(actions)  # (B, H, A)
        coef = torch.einsum("kh,bha->bka", self.dct, x)  # frequency-major
        q = torch.round(coef * self.cfg.scale).long().clamp(-self.max_coef, self.max_coef)
        return (q + self.max_coef).flatten(1)

    def decode_tokens(self, tokens: torch.Tensor) -> torch.Tensor:
        b = tokens.shape[0]
        coef = (tokens.view(b, self.action_horizon, -1).float() - self.max_coef) / self.cfg.scale
        return torch.einsum("kh,bka->bha", self.dct, coef).clamp(-1, 1)
