"""GR00T-N1.x-style backbone: a diffusion-transformer action module reading the fused trunk tokens.

GR00T N1 (NVIDIA, 2025) splits the policy in two: a vision-language model ("System 2") whose
token states are read by a separate action module ("System 1"), a DiT trained with flow
matching on action chunks. Against the other generative heads of the harness:

- pi0 (:mod:`adapters.continuous`) conditions a denoiser on the trunk's readout (the harness's
  stand-in for its shared-attention action expert: action tokens in the same transformer as the
  VLM tokens). Here the action tokens are a transformer of their own that *cross-attends* to the
  trunk's tokens in every block, and the trunk never sees the action tokens.
- Octo denoises with a DDPM MLP conditioned on one readout token; GR00T's DiT attends over
  the whole chunk (self-attention between action steps) and is conditioned on the flow time by
  adaptive LayerNorm (adaLN-Zero, as DiT), not by concatenating a time embedding.
- Proprio: GR00T feeds the robot state through its own (embodiment-specific) state encoder into
  the action module's sequence, not into the VLM. So the trunk's proprio token reads zeros by
  default (``backbone.proprio=false``) and ``backbone.state_encoder`` adds the state token to the
  DiT's sequence.

Defaults follow GR00T N1's published configuration where it fits this scale: chunk 16, 4 Euler
denoising steps, t ~ Beta(1.5, 1) (as pi0's), replanning every 8 steps.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import torch
import torch.nn.functional as F
from torch import nn

from adapters.continuous import SampledConfig, sampled_prediction
from adapters.heads import ChunkBackbone, chunk_loss, flow_times, time_embedding
from adapters.trunk import public_features
from harness.api.backbone import Prediction
from harness.api.registry import BACKBONES
from harness.api.specs import PolicySpec

_SMOKE = {
    "d_model": 32,
    "n_heads": 2,
    "fusion_layers": 1,
    "vision_channels": (16, 16, 32, 32),
    "dit_layers": 1,
    "chunk": 4,
    "execute": 2,
    "steps": 2,
}


@dataclass
class GR00TConfig(SampledConfig):
    """Trunk sizes plus the DiT action module's: depth, chunk, denoising steps, state encoder."""

    chunk: int = 16
    execute: int = 8
    steps: int = 4
    dit_layers: int = 2
    proprio: bool = False  # the trunk's proprio token reads zeros: the state enters through the DiT's own encoder
    state_encoder: bool = True  # a state token in the DiT's sequence (False: the action module sees no state)
    PROFILES: ClassVar[dict] = {
        "smoke": dict(_SMOKE),
        "paper": {"d_model": 256, "n_heads": 8, "fusion_layers": 4, "dit_layers": 4},
    }

    def validate(self) -> None:
        from harness.api.errors import UsageError

        super().validate()
        if self.dit_layers < 1:
            raise UsageError(f"backbone.dit_layers {self.dit_layers} must be >= 1")
        if self.steps < 1:
            raise UsageError(f"backbone.steps {self.steps} must be >= 1")


class DiTBlock(nn.Module):
    """Self-attention over the action sequence, cross-attention to the VLM tokens, MLP; each
    sub-layer's LayerNorm shifted and scaled, and its residual gated, by the flow time (adaLN-Zero)."""

    def __init__(self, d: int, heads: int, dropout: float) -> None:
        super().__init__()
        self.norms = nn.ModuleList(nn.LayerNorm(d, elementwise_affine=False) for _ in range(3))
        self.self_attn = nn.MultiheadAttention(d, heads, dropout=dropout, batch_first=True)
        self.cross_attn = nn.MultiheadAttention(d, heads, dropout=dropout, batch_first=True)
        self.mlp = nn.Sequential(nn.Linear(d, 4 * d), nn.GELU(), nn.Linear(4 * d, d))
        self.ada = nn.Sequential(nn.SiLU(), nn.Linear(d, 9 * d))
        nn.init.zeros_(self.ada[1].weight)  # adaLN-Zero: every block starts as the identity
        nn.init.zeros_(self.ada[1].bias)

    def forward(self, x: torch.Tensor, c: torch.Tensor, memory: torch.Tensor, memory_pad: torch.Tensor) -> torch.Tensor:
        mod = self.ada(c).unsqueeze(1).chunk(9, -1)

        def pre(i: int) -> torch.Tensor:
            return self.norms[i](x) * (1 + mod[3 * i + 1]) + mod[3 * i]

        h = pre(0)
        x = x + mod[2] * self.self_attn(h, h, h, need_weights=False)[0]
        h = pre(1)
        x = x + mod[5] * self.cross_attn(h, memory, memory, key_padding_mask=memory_pad, need_weights=False)[0]
        return x + mod[8] * self.mlp(pre(2))


@BACKBONES.register("gr00t")
class GR00TBackbone(ChunkBackbone):
    """GR00T-N1.x-style: DiT action module cross-attending to the fused tokens, flow matching on chunks."""

    Config = GR00TConfig

    def __init__(self, spec: PolicySpec, cfg: GR00TConfig) -> None:
        super().__init__(spec, cfg)
        del self.readout  # the action module reads the trunk's tokens directly
        d, a = cfg.d_model, spec.action.dim
        self.time_dim = 32
        self.time_mlp = nn.Sequential(nn.Linear(self.time_dim, d), nn.SiLU(), nn.Linear(d, d))
        self.action_in = nn.Linear(a, d)
        self.action_pos = nn.Parameter(torch.randn(1, cfg.chunk, d) * 0.02)
        self.state_in = (
            nn.Sequential(nn.Linear(spec.obs.state_dim, d), nn.SiLU(), nn.Linear(d, d)) if cfg.state_encoder else None
        )
        self.blocks = nn.ModuleList(DiTBlock(d, cfg.n_heads, cfg.dropout) for _ in range(cfg.dit_layers))
        self.out_norm = nn.LayerNorm(d, elementwise_affine=False)
        self.out_ada = nn.Sequential(nn.SiLU(), nn.Linear(d, 2 * d))
        self.action_out = nn.Linear(d, a)

    def velocity(self, x: torch.Tensor, t: torch.Tensor, cond: dict) -> torch.Tensor:
        """The DiT's velocity field at noisy chunks ``x`` (B, H, A) and flow times ``t`` (B,)."""
        c = self.time_mlp(time_embedding(t, self.time_dim))
        seq = self.action_in(x) + self.action_pos[:, : x.shape[1]]
        if self.state_in is not None:
            seq = torch.cat([self.state_in(cond["state"]).unsqueeze(1), seq], 1)
        for block in self.blocks:
            seq = block(seq, c, cond["tokens"], cond["mask"])
        shift, scale = self.out_ada(c).unsqueeze(1).chunk(2, -1)
        seq = self.out_norm(seq[:, -x.shape[1] :]) * (1 + scale) + shift
        return self.action_out(seq)

    def _cond(self, batch: dict) -> tuple[dict, dict]:
        ctx = self.trunk(batch)
        return ctx, {"tokens": ctx["tokens"], "mask": ctx["mask"], "state": batch["state"].float()}

    def _loss(self, batch: dict, cond: dict) -> torch.Tensor:
        a, mask = self.target(batch)
        b = a.shape[0]
        t = flow_times(b, a.device)
        noise = torch.randn_like(a)
        tt = t.view(b, 1, 1)
        v = self.velocity(tt * noise + (1 - tt) * a, t, cond)
        return chunk_loss(F.mse_loss(v, noise - a, reduction="none"), mask)

    def loss(self, batch: dict) -> torch.Tensor:
        return self._loss(batch, self._cond(batch)[1])

    def loss_and_features(self, batch: dict):
        ctx, cond = self._cond(batch)
        return self._loss(batch, cond), public_features(ctx)

    def sample(self, cond: dict, g: torch.Generator) -> torch.Tensor:
        """Euler integration of the velocity from noise (t = 1) to a chunk (t = 0)."""
        b = cond["tokens"].shape[0]
        dev = cond["tokens"].device
        x = torch.randn(b, self.action_horizon, self.spec.action.dim, generator=g, device=g.device).to(dev)
        dt = 1.0 / self.cfg.steps
        for i in range(self.cfg.steps):
            x = x - dt * self.velocity(x, torch.full((b,), 1.0 - i * dt, device=dev), cond)
        return x.clamp(-1, 1)

    @torch.no_grad()
    def predict(
        self,
        batch: dict,
        *,
        sample: bool = False,
        generator: torch.Generator | None = None,
        with_features: bool = False,
        with_confidence: bool = True,
    ) -> Prediction:
        return sampled_prediction(self, batch, generator, with_features, with_confidence)
