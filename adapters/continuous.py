"""Continuous-chunk backbones on the shared trunk: OpenVLA-OFT (L1 regression), Octo (DDPM
diffusion) and pi0 (flow matching). Head facts follow the published code (see ANCHORS.md)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import torch
import torch.nn.functional as F

from adapters.heads import (
    ChunkBackbone,
    ChunkConfig,
    MLPResNet,
    chunk_loss,
    flow_times,
    spread_confidence,
    time_embedding,
)
from adapters.trunk import public_features
from harness.api.backbone import Prediction
from harness.api.registry import BACKBONES
from harness.api.specs import PolicySpec

_SMOKE = {
    "d_model": 32,
    "n_heads": 2,
    "fusion_layers": 1,
    "vision_channels": (16, 16, 32, 32),
    "head_width": 64,
    "head_blocks": 1,
}


@dataclass
class OFTConfig(ChunkConfig):
    """Chunk length 8 as in OFT's LIBERO setup; executed open loop."""

    chunk: int = 8
    PROFILES: ClassVar[dict] = {
        "smoke": {**_SMOKE, "chunk": 4},
        "paper": {"d_model": 256, "n_heads": 8, "fusion_layers": 4},
    }


@BACKBONES.register("openvla-oft")
class OFTBackbone(ChunkBackbone):
    """OpenVLA-OFT-style: parallel decoding of an action chunk, MLP-ResNet head, L1 loss, open-loop chunks."""

    Config = OFTConfig

    def __init__(self, spec: PolicySpec, cfg: OFTConfig) -> None:
        self.n_readouts = cfg.chunk  # one readout per chunk step: all decoded in one pass
        super().__init__(spec, cfg)
        self.head = MLPResNet(cfg.d_model, spec.action.dim, cfg.head_width, cfg.head_blocks)

    def _chunk(self, batch: dict) -> tuple[dict, torch.Tensor]:
        ctx, readouts = self.context(batch)
        return ctx, torch.tanh(self.head(readouts))

    def loss(self, batch: dict) -> torch.Tensor:
        target, mask = self.target(batch)
        return chunk_loss(F.l1_loss(self._chunk(batch)[1], target, reduction="none"), mask)

    def loss_and_features(self, batch: dict):
        ctx, pred = self._chunk(batch)
        target, mask = self.target(batch)
        return chunk_loss(F.l1_loss(pred, target, reduction="none"), mask), public_features(ctx)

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
        ctx, norm = self._chunk(batch)
        return self._prediction(norm, ctx, with_features)


@dataclass
class SampledConfig(ChunkConfig):
    """Generative chunk heads: denoising steps, confidence from the spread of K samples."""

    chunk: int = 4
    steps: int = 20
    confidence_samples: int = 4  # K; 0 turns the confidence off
    confidence_scale: float = 10.0  # confidence = exp(-scale * mean std of the K samples)
    sample_seed: int = 0  # noise seed of predictions when no generator is given (seeded, reproducible)


class _SampledBackbone(ChunkBackbone):
    """Shared: a denoiser MLP-ResNet over (noisy chunk, time, readout) and K-sample confidence."""

    def __init__(self, spec: PolicySpec, cfg: SampledConfig) -> None:
        super().__init__(spec, cfg)
        self.flat = cfg.chunk * spec.action.dim
        self.time_dim = 32
        self.net = MLPResNet(self.flat + self.time_dim + cfg.d_model, self.flat, cfg.head_width, cfg.head_blocks)

    def denoise(self, x: torch.Tensor, t: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        b = x.shape[0]
        out = self.net(torch.cat([x.reshape(b, -1), time_embedding(t, self.time_dim), cond], -1))
        return out.view_as(x)

    def _cond(self, batch: dict) -> tuple[dict, torch.Tensor]:
        ctx, readouts = self.context(batch)
        return ctx, readouts[:, 0]

    def loss_and_features(self, batch: dict):
        ctx, cond = self._cond(batch)
        return self._loss(batch, cond), public_features(ctx)

    def loss(self, batch: dict) -> torch.Tensor:
        return self._loss(batch, self._cond(batch)[1])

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


def sampled_prediction(
    model, batch: dict, generator: torch.Generator | None, with_features: bool, with_confidence: bool
) -> Prediction:
    """A generative chunk head's prediction: the first of K seeded samples, with the spread of the
    K as its confidence. ``model._cond`` gives (context, condition), the condition a tensor or a
    dict of tensors with the batch first; ``model.sample(condition, generator)`` draws chunks."""
    g = generator if generator is not None else torch.Generator().manual_seed(model.cfg.sample_seed)
    ctx, cond = model._cond(batch)
    k = max(1, model.cfg.confidence_samples) if with_confidence else 1
    parts = cond if isinstance(cond, dict) else {"cond": cond}
    b = next(iter(parts.values())).shape[0]
    repeated = {key: v.repeat(k, *([1] * (v.dim() - 1))) for key, v in parts.items()}
    samples = model.sample(repeated if isinstance(cond, dict) else repeated["cond"], g)
    samples = samples.view(k, b, model.action_horizon, -1)
    conf = spread_confidence(samples, model.cfg.confidence_scale) if k > 1 else None
    return model._prediction(samples[0], ctx, with_features, conf)


@dataclass
class OctoConfig(SampledConfig):
    """Octo's diffusion head: cosine schedule, 20 steps, action horizon 4."""

    PROFILES: ClassVar[dict] = {
        "smoke": {**_SMOKE, "steps": 5},
        "paper": {"d_model": 256, "n_heads": 8, "fusion_layers": 4},
    }


@BACKBONES.register("octo")
class OctoBackbone(_SampledBackbone):
    """Octo-style: readout tokens over observation + instruction, DDPM diffusion head (cosine, MSE on noise)."""

    Config = OctoConfig

    def __init__(self, spec: PolicySpec, cfg: OctoConfig) -> None:
        super().__init__(spec, cfg)
        s = torch.arange(cfg.steps + 1, dtype=torch.float64) / cfg.steps
        alpha_bar = torch.cos((s + 0.008) / 1.008 * math.pi / 2) ** 2  # Nichol & Dhariwal's cosine schedule
        alpha_bar = alpha_bar / alpha_bar[0]
        betas = (1 - alpha_bar[1:] / alpha_bar[:-1]).clamp(max=0.999)
        alphas = 1 - betas
        self.register_buffer("betas", betas.float(), persistent=False)
        self.register_buffer("alphas", alphas.float(), persistent=False)
        self.register_buffer("alpha_bar", torch.cumprod(alphas, 0).float(), persistent=False)

    def _loss(self, batch: dict, cond: torch.Tensor) -> torch.Tensor:
        a, mask = self.target(batch)
        b = a.shape[0]
        k = torch.randint(0, self.cfg.steps, (b,), device=a.device)
        noise = torch.randn_like(a)
        ab = self.alpha_bar[k].view(b, 1, 1)
        x = ab.sqrt() * a + (1 - ab).sqrt() * noise
        eps = self.denoise(x, k.float() / self.cfg.steps, cond)
        return chunk_loss(F.mse_loss(eps, noise, reduction="none"), mask)

    def sample(self, cond: torch.Tensor, g: torch.Generator) -> torch.Tensor:
        b, dev = cond.shape[0], cond.device
        # Noise from the seeded generator on its own device: the same samples on any device.
        x = torch.randn(b, self.action_horizon, self.spec.action.dim, generator=g, device=g.device).to(dev)
        for k in reversed(range(self.cfg.steps)):
            ab, a_k, beta = self.alpha_bar[k], self.alphas[k], self.betas[k]
            ab_prev = self.alpha_bar[k - 1] if k > 0 else torch.ones((), device=dev)
            eps = self.denoise(x, torch.full((b,), k / self.cfg.steps, device=dev), cond)
            x0 = ((x - (1 - ab).sqrt() * eps) / ab.sqrt()).clamp(-1, 1)
            mean = (ab_prev.sqrt() * beta / (1 - ab)) * x0 + (a_k.sqrt() * (1 - ab_prev) / (1 - ab)) * x
            if k > 0:
                var = beta * (1 - ab_prev) / (1 - ab)
                x = mean + var.sqrt() * torch.randn(x.shape, generator=g, device=g.device).to(dev)
            else:
                x = mean
        return x.clamp(-1, 1)


@dataclass
class Pi0Config(SampledConfig):
    """pi0's flow-matching expert: 10 Euler steps, chunk 10 replanned every 5 (its LIBERO config)."""

    chunk: int = 10
    execute: int = 5
    steps: int = 10
    PROFILES: ClassVar[dict] = {
        "smoke": {**_SMOKE, "chunk": 4, "execute": 2, "steps": 4},
        "paper": {"d_model": 256, "n_heads": 8, "fusion_layers": 4},
    }


@BACKBONES.register("pi0")
class Pi0Backbone(_SampledBackbone):
    """pi0-style: flow-matching action expert (t ~ Beta(1.5, 1), target noise - a), 10 Euler steps, replanning."""

    Config = Pi0Config

    def _loss(self, batch: dict, cond: torch.Tensor) -> torch.Tensor:
        a, mask = self.target(batch)
        b = a.shape[0]
        t = flow_times(b, a.device)
        noise = torch.randn_like(a)
        tt = t.view(b, 1, 1)
        x_t = tt * noise + (1 - tt) * a
        v = self.denoise(x_t, t, cond)
        return chunk_loss(F.mse_loss(v, noise - a, reduction="none"), mask)

    def sample(self, cond: torch.Tensor, g: torch.Generator) -> torch.Tensor:
        b = cond.shape[0]
        dev = cond.device
        x = torch.randn(b, self.action_horizon, self.spec.action.dim, generator=g, device=g.device).to(dev)
        dt = 1.0 / self.cfg.steps
        for i in range(self.cfg.steps):  # integrate from t = 1 (noise) to t = 0 (action)
            t = torch.full((b,), 1.0 - i * dt, device=dev)
            x = x - dt * self.denoise(x, t, cond)
        return x.clamp(-1, 1)
