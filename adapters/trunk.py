"""The shared vision-language trunk: image encoder, instruction encoder, proprio, fusion."""

from __future__ import annotations

import re
from dataclasses import dataclass

import torch
from torch import nn

from harness.api.specs import PolicySpec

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
    vision: str = "conv"  # "conv": a small encoder trained by the harness; "mobilenet-v2": ImageNet weights
    vision_blocks: int = 14  # mobilenet-v2: blocks used (14: 96 channels at stride 16, a 4x4 grid at 64 px)
    vision_frozen: bool = True  # mobilenet-v2: keep the ImageNet encoder frozen (its projector trains)
    language: str = "learned"  # "learned": word embeddings; "minilm": frozen all-MiniLM-L6-v2 token states
    obs_window: int = 1  # observation frames per step (the current one and obs_window - 1 before it)
    # False: the proprio token reads zeros, so the policy must locate the robot in its images (a
    # cloned policy can otherwise key its actions on the end-effector position and ignore the scene).
    proprio: bool = True

    def validate(self) -> None:
        from harness.api.errors import UsageError

        if self.d_model % self.n_heads:
            raise UsageError(f"backbone.d_model {self.d_model} must be divisible by backbone.n_heads {self.n_heads}")
        if self.vision not in VISION_ENCODERS:
            raise UsageError(f"unknown backbone.vision {self.vision!r}; valid: {', '.join(VISION_ENCODERS)}")
        if self.language not in LANGUAGE_ENCODERS:
            raise UsageError(f"unknown backbone.language {self.language!r}; valid: {', '.join(LANGUAGE_ENCODERS)}")
        if self.obs_window < 1:
            raise UsageError(f"backbone.obs_window {self.obs_window} must be >= 1")


VISION_ENCODERS = ("conv", "mobilenet-v2")
LANGUAGE_ENCODERS = ("learned", "minilm")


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


class PretrainedVision(nn.Module):
    """ImageNet MobileNetV2 feature grid -> visual tokens through a trained projector."""

    def __init__(self, blocks: int, frozen: bool, d_model: int) -> None:
        super().__init__()
        from adapters.encoders import MobileNetV2Encoder

        self.encoder = MobileNetV2Encoder(blocks, frozen)
        self.proj = nn.Linear(self.encoder.out_channels, d_model)  # the vision projector

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.proj(self.encoder(x).flatten(2).transpose(1, 2))


class LearnedInstructions(nn.Module):
    """Word embeddings over the instructions' vocabulary, trained with the policy."""

    def __init__(self, instructions: tuple[str, ...], d: int) -> None:
        super().__init__()
        self.tokenizer = WordTokenizer(instructions)
        self.register_buffer("ids", self.tokenizer.encode(instructions), persistent=False)
        self.embed = nn.Embedding(len(self.tokenizer), d, padding_idx=PAD)

    def forward(self, index: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Instruction indices (B,) -> token embeddings (B, L, d) and pad mask (B, L)."""
        ids = self.ids[index]
        return self.embed(ids), ids == PAD


class MiniLMInstructions(nn.Module):
    """Frozen all-MiniLM-L6-v2 token states (computed once per instruction, cached) -> a projector."""

    def __init__(self, instructions: tuple[str, ...], d: int) -> None:
        super().__init__()
        from adapters.encoders import MINILM_DIM, minilm_token_embeddings

        states, pad = minilm_token_embeddings(instructions)
        self.register_buffer("states", states, persistent=False)
        self.register_buffer("pad", pad, persistent=False)
        self.proj = nn.Linear(MINILM_DIM, d)

    def forward(self, index: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.proj(self.states[index]), self.pad[index]


class Trunk(nn.Module):
    """Fuses visual tokens (per camera, per frame of the observation window), instruction tokens
    and a proprio token with a transformer."""

    def __init__(self, spec: PolicySpec, cfg: TrunkConfig) -> None:
        super().__init__()
        d = cfg.d_model
        self.n_cameras = len(spec.obs.cameras)
        self.window = cfg.obs_window
        if cfg.vision == "mobilenet-v2":
            self.vision = PretrainedVision(cfg.vision_blocks, cfg.vision_frozen, d)
        else:
            self.vision = ConvEncoder(tuple(cfg.vision_channels), d)
        with torch.no_grad():  # tokens per image, whatever the encoder
            probe = torch.zeros(1, 3, spec.obs.image_size, spec.obs.image_size)
            per_image = self.vision(probe).shape[1]
        self.n_visual = per_image * self.n_cameras  # the current frame's tokens
        self.visual_pos = nn.Parameter(torch.zeros(1, self.n_visual * self.window, d))
        self.language = (MiniLMInstructions if cfg.language == "minilm" else LearnedInstructions)(spec.instructions, d)
        with torch.no_grad():
            width = self.language(torch.zeros(1, dtype=torch.long))[0].shape[1]
        self.word_pos = nn.Parameter(torch.zeros(1, width, d))
        self.proprio = nn.Linear(spec.obs.state_dim, d)
        self.use_proprio = cfg.proprio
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

    def window_images(self, batch: dict, images: torch.Tensor) -> torch.Tensor:
        """(B, W*C, H, W, 3): the window's earlier frames (oldest first), then the current ones.

        ``batch["history"]`` (B, W-1, C, H, W, 3) holds the earlier frames; a batch without it
        (a first step, a probe) repeats the current frame, as an episode's first step does.
        """
        if self.window == 1:
            return images
        hist = batch.get("history")
        if hist is None:
            hist = images.unsqueeze(1).expand(-1, self.window - 1, *images.shape[1:])
        return torch.cat([hist.flatten(1, 2), images], 1)

    def forward(self, batch: dict, images: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
        imgs = batch["images"] if images is None else images
        visual = self.encode_images(self.window_images(batch, imgs)) + self.visual_pos
        embedded, pad = self.language(batch["instruction"])
        words = embedded + self.word_pos[:, : embedded.shape[1]]
        state = batch["state"] if self.use_proprio else torch.zeros_like(batch["state"])
        prop = self.proprio(state).unsqueeze(1)
        tokens = torch.cat([visual, words, prop], 1)
        mask = torch.cat([torch.zeros_like(pad[:, :1]).expand(-1, visual.shape[1]), pad, pad[:, :1] & False], 1)
        fused = self.norm(self.fusion(tokens, src_key_padding_mask=mask))
        z_q = _mean_words(embedded, pad)
        start = self.n_visual * (self.window - 1)  # the current frame's tokens come last
        vis = fused[:, start : start + self.n_visual]
        attn = torch.softmax((self.pool_key(vis) @ z_q.unsqueeze(-1)).squeeze(-1) / vis.shape[-1] ** 0.5, -1)
        z_o = (attn.unsqueeze(-1) * vis).sum(1)
        return {"tokens": fused, "mask": mask, "z_q": z_q, "z_o": z_o, "visual_tokens": vis}

    def instruction_features(self, instruction: torch.Tensor) -> torch.Tensor:
        """z_q (K, d) of instruction ids alone (the same embedding ``forward`` returns)."""
        return _mean_words(*self.language(instruction))

    def adaptable_linears(self) -> dict[str, nn.Linear]:
        """Linear layers LoRA may adapt: each fusion layer's feed-forward, the vision projector and
        the proprio projector. Not the attention's out_proj: nn.MultiheadAttention reads its weight
        directly, so an unmerged LoRA there would be silently skipped."""
        out: dict[str, nn.Linear] = {}
        for i, layer in enumerate(self.fusion.layers):
            out[f"fusion.layers.{i}.linear1"], out[f"fusion.layers.{i}.linear2"] = layer.linear1, layer.linear2
        out["vision.proj"], out["proprio"] = self.vision.proj, self.proprio
        return out

    def policy_parameters(self) -> list[nn.Parameter]:
        """The late policy layers: the last fusion layer and the output norm (SemiVLA's BPA puts
        them in the action group)."""
        return [*self.fusion.layers[-1].parameters(), *self.norm.parameters()]

    def semantic_parameters(self) -> list[nn.Parameter]:
        """Vision, language, proprio and the earlier fusion layers: every parameter but the late ones."""
        late = {id(p) for p in self.policy_parameters()}
        return [p for p in self.parameters() if id(p) not in late]


class TrunkCapabilities:
    """The capabilities of a backbone built on ``Trunk`` as ``self.trunk`` (mixed in before
    ``Backbone``): adapters after its fusion layers, LoRA on its linear layers, its pooling key
    4-bit, and instruction features without an image."""

    trunk: Trunk

    def adaptable_linears(self) -> dict[str, nn.Linear]:
        return {f"trunk.{n}": m for n, m in self.trunk.adaptable_linears().items()}

    def fusion_layers(self) -> list[nn.Module]:
        return list(self.trunk.fusion.layers)

    def quantizable_linears(self) -> dict[str, nn.Linear]:
        return {**self.adaptable_linears(), "trunk.pool_key": self.trunk.pool_key}

    def instruction_features(self, instruction: torch.Tensor) -> torch.Tensor:
        return self.trunk.instruction_features(instruction)


def _mean_words(embedded: torch.Tensor, pad: torch.Tensor) -> torch.Tensor:
    keep = (~pad).unsqueeze(-1).float()
    return (embedded * keep).sum(1) / keep.sum(1).clamp(min=1)


FEATURE_KEYS = ("z_q", "z_o", "visual_tokens")


def public_features(ctx: dict) -> dict:
    """The part of the trunk's context a backbone exposes as ``features``."""
    return {k: ctx[k] for k in FEATURE_KEYS}


def masked_mean(x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean over the last dim of x (B, H) where mask (B, H) is true."""
    m = mask.float()
    return (x * m).sum(-1) / m.sum(-1).clamp(min=1)


__all__ = ["Trunk", "TrunkCapabilities", "TrunkConfig", "WordTokenizer", "masked_mean", "public_features"]
