"""Weak and strong views of observation batches (image augmentations on uint8 tensors).

Weak: a mild random shift (pad and crop, as in DrQ). Strong: random resized crop, colour
jitter, camera noise, a small viewpoint disturbance (rotation + translation) and temporal
jitter (the next frame of the same trajectory). Every strength is a config value; each view
draws from a ``torch.Generator`` owned by the method, so runs are reproducible and resumable.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F


@dataclass
class ViewConfig:
    """Strengths of the weak and strong views (0 turns a perturbation off)."""

    weak_shift: int = 2  # pixels (at 64 px; scaled with the image size)
    strong_crop: float = 0.8  # minimum area fraction kept by the random resized crop
    strong_brightness: float = 0.3
    strong_contrast: float = 0.3
    strong_saturation: float = 0.3
    strong_noise: float = 0.03  # std of Gaussian camera noise, images in [0, 1]
    strong_rotate_deg: float = 5.0  # viewpoint disturbance
    strong_translate: float = 0.05  # fraction of the image
    temporal_jitter: float = 0.2  # probability of showing o_{t+1} instead of o_t


def _to_float(images: torch.Tensor) -> tuple[torch.Tensor, tuple]:
    """(B, C, H, W, 3) uint8 -> (B*C, 3, H, W) float in [0, 1]."""
    shape = images.shape
    x = images.reshape(-1, *shape[2:]).permute(0, 3, 1, 2).float() / 255.0
    return x, shape


def _to_uint8(x: torch.Tensor, shape: tuple) -> torch.Tensor:
    x = (x.clamp(0, 1) * 255.0).round().to(torch.uint8)
    return x.permute(0, 2, 3, 1).reshape(shape)


def _draw(fn, *shape: int, g: torch.Generator, to: torch.Tensor) -> torch.Tensor:
    """``fn(*shape)`` from ``g`` on the generator's own device, moved to ``to``'s: the draws (and
    so the views) are the same whichever device the model is on."""
    return fn(*shape, generator=g, device=g.device).to(to.device)


def _affine(x: torch.Tensor, theta: torch.Tensor) -> torch.Tensor:
    grid = F.affine_grid(theta, list(x.shape), align_corners=False)
    return F.grid_sample(x, grid, mode="bilinear", padding_mode="border", align_corners=False)


def weak_view(images: torch.Tensor, cfg: ViewConfig, g: torch.Generator) -> torch.Tensor:
    """Random shift by up to ``weak_shift`` pixels (replicate padding), per image."""
    if cfg.weak_shift <= 0:
        return images
    x, shape = _to_float(images)
    n, _, h, w = x.shape
    shift = cfg.weak_shift * h / 64.0
    t = (_draw(torch.rand, n, 2, g=g, to=x) * 2 - 1) * (2 * shift / h)
    theta = torch.zeros(n, 2, 3, device=x.device)
    theta[:, 0, 0] = theta[:, 1, 1] = 1.0
    theta[:, :, 2] = t
    return _to_uint8(_affine(x, theta), shape)


def strong_view(
    images: torch.Tensor, cfg: ViewConfig, g: torch.Generator, next_images: torch.Tensor | None = None
) -> torch.Tensor:
    """Temporal jitter, then crop + viewpoint affine, colour jitter and camera noise."""
    if next_images is not None and cfg.temporal_jitter > 0:
        pick = _draw(torch.rand, images.shape[0], g=g, to=images) < cfg.temporal_jitter
        images = torch.where(pick.view(-1, *[1] * (images.dim() - 1)), next_images, images)
    x, shape = _to_float(images)
    n = x.shape[0]
    scale = torch.sqrt(cfg.strong_crop + (1 - cfg.strong_crop) * _draw(torch.rand, n, g=g, to=x))
    angle = (_draw(torch.rand, n, g=g, to=x) * 2 - 1) * math.radians(cfg.strong_rotate_deg)
    move = (_draw(torch.rand, n, 2, g=g, to=x) * 2 - 1) * (1 - scale).unsqueeze(1) + (
        _draw(torch.rand, n, 2, g=g, to=x) * 2 - 1
    ) * cfg.strong_translate * 2
    theta = torch.zeros(n, 2, 3, device=x.device)
    theta[:, 0, 0] = scale * torch.cos(angle)
    theta[:, 0, 1] = -scale * torch.sin(angle)
    theta[:, 1, 0] = scale * torch.sin(angle)
    theta[:, 1, 1] = scale * torch.cos(angle)
    theta[:, :, 2] = move
    x = _affine(x, theta)

    def factor(strength: float) -> torch.Tensor:
        return 1 + (_draw(torch.rand, n, 1, 1, 1, g=g, to=x) * 2 - 1) * strength

    if cfg.strong_brightness:
        x = x * factor(cfg.strong_brightness)
    if cfg.strong_contrast:
        mean = x.mean(dim=(1, 2, 3), keepdim=True)
        x = (x - mean) * factor(cfg.strong_contrast) + mean
    if cfg.strong_saturation:
        grey = x.mean(dim=1, keepdim=True)
        x = (x - grey) * factor(cfg.strong_saturation) + grey
    if cfg.strong_noise:
        x = x + _draw(torch.randn, *x.shape, g=g, to=x) * cfg.strong_noise
    return _to_uint8(x, shape)


def with_images(batch: dict, images: torch.Tensor) -> dict:
    """A shallow copy of ``batch`` showing other images."""
    out = dict(batch)
    out["images"] = images
    return out


OBS_KEYS = ("images", "state", "instruction", "history")  # what a backbone reads of a batch


def prev_frame(batch: dict, images: torch.Tensor | None = None) -> dict:
    """The observation one step earlier: ``prev_images`` (or the given view of them), ``prev_state``,
    and the observation window shifted back by one frame (its oldest frame repeated: the frame
    before it is not in the batch). At a trajectory's first frame it is that frame itself
    (``has_prev`` False)."""
    out = dict(batch)
    out["images"] = batch["prev_images"] if images is None else images
    out["state"] = batch["prev_state"]
    if "history" in batch:
        out["history"] = torch.cat([batch["history"][:, :1], batch["history"][:, :-1]], 1)
    return out


def cat_observations(a: dict, b: dict) -> dict:
    """Two observation batches as one (for a single forward pass)."""
    return {k: torch.cat([a[k], b[k]]) for k in OBS_KEYS if k in a}


def take(batch: dict, keep: torch.Tensor) -> dict:
    """The rows of a batch where ``keep`` (B,) is True, every tensor with the batch first."""
    return {
        k: v[keep] if torch.is_tensor(v) and v.dim() >= 1 and v.shape[0] == keep.shape[0] else v
        for k, v in batch.items()
    }


def cat_batches(a: dict, b: dict) -> dict:
    """Two labelled (or pseudo-labelled) batches as one: observations, actions and their mask."""
    out = cat_observations(a, b)
    out["actions"] = torch.cat([a["actions"], b["actions"]])
    out["action_mask"] = torch.cat([a["action_mask"], b["action_mask"]])
    return out
