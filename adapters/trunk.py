"""The shared vision-language trunk: image encoder, instruction encoder, proprio, fusion."""
from __future__ import annotations

import re
from dataclasses import dataclass

import torch
from torch import nn

from harness.specs import PolicySpec

PAD, UNK = 0, 1

# PyTorch's fused inference path for nn.TransformerEncoderLayer reads linear1/linear2 weights
# directly, which would silently skip LoRA factors and adapter hooks at evaluation time.
torch.backends.mha.set_fastpath_enabled(False)


@dataclass
class TrunkConfig:
    """Sizes of the trunk (every one a config value)."""

    d_model: int = 128
    n_heads: int = 4
    fusion_layers: int = 2
    vision_channels: tuple[int, ...] = (32, 64, 64, 128)
    dropout: float = 0.0


def tokenize(text: str) -> list[str]:
    return re.findall(r"[a-z0-9]+", text.lower())


class WordTokenizer:
    """Word-level vocabulary over the instructions a policy may see (unknown words -> UNK)."""

    def __init__(self, instructions: tuple[str, ...]) -> None:
        words = sorted({w for s in instructions for w in tokenize(s)})
        self.vocab = {w: i + 2 for i, w in enumerate(words)}

    def __len__(self) -> int:
        return len(self.vocab) + 2

    def encode(self, instructions: tuple[str, ...]) -> torch.Tensor:
        ids = [[self.vocab.get(w, UNK) for w in tokenize(s)] or [UNK] for s in instructions]
        width = max(len(x) for x in ids)
        return torch.tensor([x + [PAD] * (width - len(x)) for x in ids], dtype=torch.long)


class ConvEncoder(nn.Module):
    """Small stride-2 conv stack: an image becomes a grid of visual tokens."""

    def __init__(self, channels: tuple[int, ...], d_model: int) -> None:
        super().__init__()
        layers, c_in = [], 3
        for c in channels:
            layers += [nn.Conv2d(c_in, c, 3, stride=2, padding=1), nn.GroupNorm(min(8, c), c), nn.GELU()]
            c_in = c
        self.net = nn.Sequential(*layers)
        self.proj = nn.Linear(c_in, d_model)  # the vision projector

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # (B, 3, H, W) float -> (B, N, d)
        return self.proj(self.net(x).flatten(2).transpose(1, 2))


class Trunk(nn.Module):
    """Fuses visual tokens (per camera), instruction tokens and a proprio token with a transformer."""

    def __init__(self, spec: PolicySpec, cfg: TrunkConfig) -> None:
        super().__init__()
        d = cfg.d_model
        self.n_cameras = len(spec.obs.cameras)
        self.vision = ConvEncoder(tuple(cfg.vision_channels), d)
        side = spec.obs.image_size
        for _ in cfg.vision_channels:
            side = (side + 1) // 2
        self.n_visual = side * side * self.n_cameras
        self.visual_pos = nn.Parameter(torch.zeros(1, self.n_visual, d))
        self.tokenizer = WordTokenizer(spec.instructions)
        self.register_buffer("instruction_ids", self.tokenizer.encode(spec.instructions), persistent=False)
        self.word_embed = nn.Embedding(len(self.tokenizer), d, padding_idx=PAD)
        self.word_pos = nn.Parameter(torch.zeros(1, self.instruction_ids.shape[1], d))
        self.proprio = nn.Linear(spec.obs.state_dim, d)
        layer = nn.TransformerEncoderLayer(d, cfg.n_heads, 4 * d, cfg.dropout, batch_first=True, norm_first=True)
        self.fusion = nn.TransformerEncoder(layer, cfg.fusion_layers, enable_nested_tensor=False)
        self.norm = nn.LayerNorm(d)
        self.pool_key = nn.Linear(d, d)
        nn.init.normal_(self.visual_pos, std=0.02)
        nn.init.normal_(self.word_pos, std=0.02)

    def encode_images(self, images: torch.Tensor) -> torch.Tensor:
        """(B, C, H, W, 3) uint8 -> (B, C*N, d) visual tokens before fusion."""
        b, c = images.shape[:2]
        x = images.reshape(b * c, *images.shape[2:]).permute(0, 3, 1, 2).float() / 255.0
        tokens = self.vision(x)
        return tokens.reshape(b, c * tokens.shape[1], -1)

    def forward(self, batch: dict, images: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
        imgs = batch["images"] if images is None else images
        visual = self.encode_images(imgs) + self.visual_pos
        ids = self.instruction_ids[batch["instruction"]]
        pad = ids == PAD
        words = self.word_embed(ids) + self.word_pos[:, : ids.shape[1]]
        prop = self.proprio(batch["state"]).unsqueeze(1)
        tokens = torch.cat([visual, words, prop], 1)
        mask = torch.cat([torch.zeros_like(pad[:, :1]).expand(-1, visual.shape[1]), pad, pad[:, :1] & False], 1)
        fused = self.norm(self.fusion(tokens, src_key_padding_mask=mask))
        keep = (~pad).unsqueeze(-1).float()
        z_q = (self.word_embed(ids) * keep).sum(1) / keep.sum(1).clamp(min=1)
        vis = fused[:, : self.n_visual]
        attn = torch.softmax((self.pool_key(vis) @ z_q.unsqueeze(-1)).squeeze(-1) / vis.shape[-1] ** 0.5, -1)
        z_o = (attn.unsqueeze(-1) * vis).sum(1)
        return {"tokens": fused, "mask": mask, "z_q": z_q, "z_o": z_o, "visual_tokens": vis}

    def semantic_parameters(self) -> list[nn.Parameter]:
        return list(self.parameters())


FEATURE_KEYS = ("z_q", "z_o", "visual_tokens")


def public_features(ctx: dict) -> dict:
    """The part of the trunk's context a backbone exposes as ``features``."""
    return {k: ctx[k] for k in FEATURE_KEYS}


def masked_mean(x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean over the last dim of x (B, H) where mask (B, H) is true."""
    m = mask.float()
    return (x * m).sum(-1) / m.sum(-1).clamp(min=1)


__all__ = ["Trunk", "TrunkConfig", "WordTokenizer", "masked_mean", "public_features"]
