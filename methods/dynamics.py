"""Models of observed dynamics that need no actions, or only labelled ones:

- :class:`InverseDynamics`: (o_t, o_{t+1}, s_t, s_{t+1}) -> a_t, trained on labelled frames (VPT's IDM);
- :class:`LatentActionModel`: a vector-quantised inverse-dynamics encoder (o_t, o_{t+1}) -> code,
  with a forward decoder (o_t, code) -> o_{t+1}, trained on the frames of *all* trajectories
  without actions (the latent-action recipe of LAPA / Genie), and a small latent -> action decoder
  trained on labelled frames.

Images are compared at a reduced resolution (``recon_size``): the forward decoder must explain
motion, not texture.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from harness.api.errors import UsageError


def _frames(images: torch.Tensor, size: int) -> torch.Tensor:
    """(B, C, H, W, 3) uint8 -> (B, C*3, size, size) float in [0, 1]."""
    b, c = images.shape[:2]
    x = images.reshape(b * c, *images.shape[2:]).permute(0, 3, 1, 2).float() / 255.0
    x = F.interpolate(x, size=(size, size), mode="area")
    return x.reshape(b, c * 3, size, size)


class PairEncoder(nn.Module):
    """Conv net over two channel-stacked frames (and optional state), to a vector."""

    def __init__(self, in_channels: int, out_dim: int, size: int, extra_dim: int = 0, width: int = 32) -> None:
        super().__init__()
        layers, c = [], 2 * in_channels
        for w in (width, 2 * width, 2 * width):
            layers += [nn.Conv2d(c, w, 3, stride=2, padding=1), nn.GELU()]
            c = w
        self.conv = nn.Sequential(*layers, nn.AdaptiveAvgPool2d(2), nn.Flatten())
        self.head = nn.Sequential(nn.Linear(c * 4 + extra_dim, 128), nn.GELU(), nn.Linear(128, out_dim))
        self.size = size

    def forward(
        self, images: torch.Tensor, next_images: torch.Tensor, extra: torch.Tensor | None = None
    ) -> torch.Tensor:
        x = torch.cat([_frames(images, self.size), _frames(next_images, self.size)], 1)
        h = self.conv(x)
        return self.head(h if extra is None else torch.cat([h, extra], -1))


STANDARDIZE_STATS = ("running", "batch")


class RunningStandardize(nn.Module):
    """Per-dimension standardisation by the cumulative mean and variance over every batch seen in
    training (updated before the batch is scaled), so all frames of a batch, and labelling later,
    share one scale. BatchNorm's batch statistics (``"batch"``, the first version) scale each batch
    of 32 by its own mean and variance, noise the network then has to fit: offline, a State-Pseudo
    regressor's held-out error after 3000 steps was 0.110 with them against 0.086 with these on
    dmc-reacher's states, and 0.074 against 0.057 on libero-spatial's."""

    def __init__(self, dim: int, eps: float = 1e-5) -> None:
        super().__init__()
        self.eps = eps
        self.register_buffer("mean", torch.zeros(dim))
        self.register_buffer("var", torch.ones(dim))
        self.register_buffer("batches", torch.zeros(()))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.training and x.shape[0] > 1:
            with torch.no_grad():
                self.batches += 1
                self.mean += (x.mean(0) - self.mean) / self.batches
                self.var += (x.var(0) - self.var) / self.batches
        return (x - self.mean) / (self.var + self.eps).sqrt()


def check_standardize_stats(stats: str) -> None:
    """A clear error for a ``method.standardize_stats`` that is not one of STANDARDIZE_STATS."""
    if stats not in STANDARDIZE_STATS:
        raise UsageError(f"unknown method.standardize_stats {stats!r}; valid: {', '.join(STANDARDIZE_STATS)}")


def standardizer(dim: int, stats: str) -> nn.Module:
    """The proprio inputs' standardisation: ``"running"`` (:class:`RunningStandardize`) or
    ``"batch"`` (BatchNorm without affine terms, cumulative running statistics for evaluation)."""
    check_standardize_stats(stats)
    return RunningStandardize(dim) if stats == "running" else nn.BatchNorm1d(dim, affine=False, momentum=None)


IDM_INPUTS = ("frames", "frames+state")


class InverseDynamics(nn.Module):
    """a_t (normalised, horizon 1) from two consecutive observations.

    ``inputs="frames"`` (VPT's IDM) sees the two frames only; ``"frames+state"`` also sees the
    proprio states s_t, s_{t+1}, which on a torque-driven robot whose state has joint velocities
    nearly determine the action, so that IDM is closer to reading the label than inferring it.
    """

    def __init__(self, cameras: int, state_dim: int, action_dim: int, size: int = 32, inputs: str = "frames") -> None:
        super().__init__()
        if inputs not in IDM_INPUTS:
            raise ValueError(f"unknown IDM inputs {inputs!r}; valid: {', '.join(IDM_INPUTS)}")
        self.with_state = inputs == "frames+state"
        self.net = PairEncoder(3 * cameras, action_dim, size, extra_dim=2 * state_dim if self.with_state else 0)

    def forward(self, batch: dict) -> torch.Tensor:
        extra = torch.cat([batch["state"], batch["next_state"]], -1) if self.with_state else None
        return torch.tanh(self.net(batch["images"], batch["next_images"], extra))


class VectorQuantizer(nn.Module):
    """Nearest-code quantisation with a straight-through gradient, codebook + commitment losses,
    and restarts of codes unused for a while (so the codebook does not collapse to a few codes)."""

    def __init__(self, codes: int, dim: int, beta: float = 0.25) -> None:
        super().__init__()
        self.codebook = nn.Embedding(codes, dim)
        nn.init.uniform_(self.codebook.weight, -1.0 / codes, 1.0 / codes)
        self.beta = beta
        self.register_buffer("usage", torch.zeros(codes))

    def forward(self, z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        dist = torch.cdist(z, self.codebook.weight)
        idx = dist.argmin(-1)
        q = self.codebook(idx)
        loss = F.mse_loss(q, z.detach()) + self.beta * F.mse_loss(z, q.detach())
        if self.training:
            with torch.no_grad():
                self.usage.mul_(0.99).index_add_(0, idx, torch.ones_like(idx, dtype=torch.float))
        return z + (q - z).detach(), idx, loss

    @torch.no_grad()
    def restart_dead(self, z: torch.Tensor, generator: torch.Generator, threshold: float = 0.05) -> int:
        """Move codes whose usage decayed below ``threshold`` onto random encoder outputs."""
        dead = (self.usage < threshold).nonzero().flatten()
        if len(dead) == 0 or len(z) == 0:
            return 0
        pick = torch.randint(0, len(z), (len(dead),), generator=generator)
        self.codebook.weight[dead] = z[pick].detach()
        self.usage[dead] = 1.0
        return len(dead)


LAM_OBJECTIVES = ("dynamics", "change", "frame")
DECODER_INPUTS = ("latent", "latent+state")


class LatentActionModel(nn.Module):
    """VQ inverse-dynamics encoder + forward decoder on low-resolution frames, plus latent -> action.

    ``objective`` is what the forward decoder is scored on:

    - ``"dynamics"``: the frame change o_t+1 - o_t (from o_t and the code) and the proprio change
      s_t+1 - s_t (from s_t and the code), each as a squared error over the batch's mean squared
      change, averaged. The encoder sees both observations, frames and proprio. Given s_t (joint
      velocities included) what is left to explain of s_t+1 is what the action did, so the code
      must carry it.
    - ``"change"``: the frame change alone, the encoder on frames alone (a LAPA-style latent from
      video): predicting "nothing moves" scores 1 whatever the frame size, so the codebook stays
      in use, but one 50 Hz step of frame change shows the motion, not the torque that changes it.
    - ``"frame"``: the plain MSE of the predicted next frame (the first version): one step of a
      16 px reacher changes a few pixels, so copying o_t already scored ~1e-4 and the codebook
      collapsed to one code in every run (issue 33).

    ``decoder_inputs`` is what the action decoder reads: ``"latent"`` (the latent action alone, so a
    pseudo-action can only be as good as the latent), or ``"latent+state"`` (also the proprio
    state: with a collapsed code it is a state regressor, the row ``state-pseudo`` measures).

    ``standardize`` puts the proprio inputs on one scale (:func:`standardizer`, by
    ``standardize_stats``): the encoder reads the
    standardised s_t and the standardised change s_t+1 - s_t instead of the raw pair, and the state
    and action decoders the standardised s_t. LIBERO's proprio dimensions have standard deviations
    of 0.004-0.1 and one step changes them by less, so raw, the encoder barely sees the change.
    """

    def __init__(
        self,
        cameras: int,
        state_dim: int,
        action_dim: int,
        codes: int = 16,
        dim: int = 16,
        size: int = 16,
        objective: str = "dynamics",
        decoder_inputs: str = "latent",
        standardize: bool = False,
        standardize_stats: str = "running",
    ) -> None:
        super().__init__()
        if objective not in LAM_OBJECTIVES:
            raise ValueError(f"unknown LAM objective {objective!r}; valid: {', '.join(LAM_OBJECTIVES)}")
        if decoder_inputs not in DECODER_INPUTS:
            raise ValueError(f"unknown decoder inputs {decoder_inputs!r}; valid: {', '.join(DECODER_INPUTS)}")
        self.size, self.cameras, self.objective = size, cameras, objective
        self.with_state = decoder_inputs == "latent+state"
        self.proprio = objective == "dynamics"
        self.standardize = standardize and (self.proprio or self.with_state)
        if self.standardize:
            self.state_norm = standardizer(state_dim, standardize_stats)
            self.change_norm = standardizer(state_dim, standardize_stats)
        self.encoder = PairEncoder(3 * cameras, dim, size, extra_dim=2 * state_dim if self.proprio else 0)
        self.vq = VectorQuantizer(codes, dim)
        c = 3 * cameras
        self.decoder = nn.Sequential(  # (o_t, code) -> o_{t+1} - o_t
            nn.Conv2d(c + dim, 64, 3, padding=1),
            nn.GELU(),
            nn.Conv2d(64, 64, 3, padding=1),
            nn.GELU(),
            nn.Conv2d(64, c, 3, padding=1),
        )
        if self.proprio:  # (s_t, code) -> s_t+1 - s_t
            self.state_decoder = nn.Sequential(
                nn.Linear(state_dim + dim, 128), nn.GELU(), nn.Linear(128, 128), nn.GELU(), nn.Linear(128, state_dim)
            )
        self.to_action = nn.Sequential(
            nn.Linear(dim + (state_dim if self.with_state else 0), 128), nn.GELU(), nn.Linear(128, action_dim)
        )

    def encode(self, batch: dict) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """Pre-quantisation latent, quantised latent, code index, VQ loss."""
        extra = None
        if self.proprio:
            s_t, s_next = batch["state"].float(), batch["next_state"].float()
            pair = (self.state_norm(s_t), self.change_norm(s_next - s_t)) if self.standardize else (s_t, s_next)
            extra = torch.cat(pair, -1)
        z = self.encoder(batch["images"], batch["next_images"], extra)
        q, idx, vq_loss = self.vq(z)
        return z, q, idx, vq_loss

    def reconstruction_loss(self, batch: dict, q: torch.Tensor) -> torch.Tensor:
        now, nxt = _frames(batch["images"], self.size), _frames(batch["next_images"], self.size)
        cond = q[:, :, None, None].expand(-1, -1, self.size, self.size)
        change = self.decoder(torch.cat([now, cond], 1))
        if self.objective == "frame":
            return F.mse_loss(now + change, nxt)
        target = nxt - now
        loss = (change - target).pow(2).mean() / target.pow(2).mean().clamp(min=1e-8)
        if not self.proprio:
            return loss
        s_t, s_next = batch["state"].float(), batch["next_state"].float()
        ds = s_next - s_t
        pred = self.state_decoder(torch.cat([self._state(s_t), q], -1))
        scale = ds.pow(2).mean(0)  # per dimension: a joint angle and a velocity weigh alike
        moving = scale > 1e-10  # a dimension that never changes in the batch has nothing to explain
        if not bool(moving.any()):
            return loss
        return 0.5 * (loss + ((pred - ds)[:, moving].pow(2) / scale[moving]).mean())

    def decode_action(self, q: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
        """Normalised action (B, A) from a latent action (and the proprio state, when configured)."""
        return torch.tanh(self.to_action(torch.cat([q, self._state(state.float())], -1) if self.with_state else q))

    def _state(self, state: torch.Tensor) -> torch.Tensor:
        return self.state_norm(state) if self.standardize else state
