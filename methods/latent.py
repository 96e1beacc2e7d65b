"""Methods built on a latent action model learnt from all trajectories without actions."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from harness.api.errors import UsageError
from harness.api.method import LatentCodes, Method, PseudoLabels, adamw, probe_batch
from harness.api.registry import METHODS
from harness.api.ssl import pseudo_batch, sigmoid_rampup
from methods.dynamics import DECODER_INPUTS, LAM_OBJECTIVES, LatentActionModel, check_standardize_stats


@dataclass
class LatentConfig:
    """The latent action model: codebook, latent width, frame size, objective, what the action
    decoder reads, learning rate, code restarts."""

    codes: int = 64  # 16 gave a latent probe error of 0.31, 64 0.27 (reacher, dynamics objective, 1500 steps)
    code_dim: int = 16
    recon_size: int = 16
    # the forward decoder's target: "dynamics" (frame and proprio change), "change" (frame change only),
    # "frame" (the next frame: the first version, which collapsed)
    objective: str = "dynamics"
    decoder_inputs: str = "latent"  # the action decoder reads the latent alone, or "latent+state"
    # The proprio inputs standardised (LatentActionModel's docstring). Not the default: offline
    # (750 steps, 10% labels), standardised inputs took the latent probe error from 0.281 to 0.101
    # on libero-spatial (codes in use 8 -> 60) but from 0.169 to 0.323 on dmc-reacher, whose unit-scale
    # raw states suit it; the preset's "(standardised)" rows run it.
    standardize: bool = False
    standardize_stats: str = "running"  # or "batch" (BatchNorm's; see methods.dynamics.RunningStandardize)
    lam_lr: float = 1e-3
    restart_every: int = 50  # steps between restarts of unused codes

    def validate(self) -> None:
        if self.objective not in LAM_OBJECTIVES:
            raise UsageError(f"unknown method.objective {self.objective!r}; valid: {', '.join(LAM_OBJECTIVES)}")
        check_standardize_stats(self.standardize_stats)
        if self.decoder_inputs not in DECODER_INPUTS:
            raise UsageError(
                f"unknown method.decoder_inputs {self.decoder_inputs!r}; valid: {', '.join(DECODER_INPUTS)}"
            )


def _pairs(*batches: dict | None) -> dict:
    """The (o_t, o_{t+1}) pairs of several batches, stacked; actions are not part of it."""
    present = [b for b in batches if b is not None]
    return {k: torch.cat([b[k] for b in present]) for k in ("images", "next_images", "state", "next_state")}


class _LatentActions(Method):
    """Shared: trains the latent action model on the frame pairs of every batch it is shown."""

    uses_unlabeled = True

    def __init__(self, student, cfg: LatentConfig, optim) -> None:
        spec = student.spec
        self.lam = LatentActionModel(
            len(spec.obs.cameras),
            spec.obs.state_dim,
            spec.action.dim,
            cfg.codes,
            cfg.code_dim,
            cfg.recon_size,
            cfg.objective,
            cfg.decoder_inputs,
            cfg.standardize,
            cfg.standardize_stats,
        )
        super().__init__(student, cfg, optim)
        self.lam_opt = adamw(self.lam.parameters(), cfg.lam_lr, 1e-4, optim.impl)
        self.warmup_steps = int(round(getattr(cfg, "warmup_fraction", 0.0) * optim.total_steps))

    def lam_step(self, labeled: dict, unlabeled: dict | None, step: int) -> dict[str, float]:
        self.lam.train()
        pairs = _pairs(labeled, unlabeled)
        z, q, idx, vq_loss = self.lam.encode(pairs)
        recon = self.lam.reconstruction_loss(pairs, q)
        # latent -> action on labelled frames only; the latent itself is learnt without actions
        n_lab = labeled["state"].shape[0]
        target = self.student.normalizer.normalize(labeled["actions"][:, 0])
        act_loss = F.l1_loss(self.lam.decode_action(q[:n_lab].detach(), labeled["state"]), target)
        loss = recon + vq_loss + act_loss
        self.lam_opt.zero_grad(set_to_none=True)
        loss.backward()
        self.lam_opt.step()
        restarted = 0
        if self.cfg.restart_every and (step + 1) % self.cfg.restart_every == 0:
            restarted = self.lam.vq.restart_dead(z.detach(), self.generator)
        counts = torch.bincount(idx, minlength=self.cfg.codes).float()
        p = counts / counts.sum()
        perplexity = float(torch.exp(-(p[p > 0] * p[p > 0].log()).sum()))
        # On the training batch; the harness's diagnostics log lam/codes_used and lam/perplexity on a
        # fixed set of unlabelled frames at every checkpoint.
        return {
            "lam/recon": float(recon.detach()),
            "lam/vq": float(vq_loss.detach()),
            "lam/action_l1": float(act_loss.detach()),
            "lam/batch_perplexity": perplexity,
            "lam/batch_codes_used": float((counts > 0).sum()),
            "lam/restarted": float(restarted),
        }

    def latent(self, batch: dict) -> torch.Tensor:
        return self.latent_codes(batch).latent

    def latent_codes(self, unlabeled: dict) -> LatentCodes:
        self.lam.eval()
        with torch.no_grad():
            _, q, idx, _ = self.lam.encode(unlabeled)
        return LatentCodes(q, idx, self.cfg.codes)

    def decoded_actions(self, batch: dict) -> torch.Tensor:
        with torch.no_grad():
            norm = self.lam.decode_action(self.latent(batch), batch["state"])
        return self.student.normalizer.unnormalize(norm).unsqueeze(1)

    def extra_state(self) -> dict[str, Any]:
        return {"lam": self.lam.state_dict(), "lam_opt": self.lam_opt.state_dict()}

    def load_extra_state(self, state: dict[str, Any]) -> None:
        self.lam.load_state_dict(state["lam"])
        self.lam_opt.load_state_dict(state["lam_opt"])


@dataclass
class LAMPseudoConfig(LatentConfig):
    """Latent action model settings, warm-up and pseudo-label weight."""

    warmup_fraction: float = 0.3
    lambda_u: float = 1.0


@METHODS.register("lam-pseudo")
class LAMPseudo(_LatentActions):
    """LAM-Pseudo: a VQ latent action model on all (o_t, o_t+1) pairs, decoded to actions, labels unlabelled data."""

    Config = LAMPseudoConfig

    def train_step(self, labeled: dict, unlabeled: dict | None, step: int) -> dict[str, float]:
        out = self.lam_step(labeled, unlabeled, step)
        pseudo = None
        if unlabeled is not None and step >= self.warmup_steps:
            pseudo = pseudo_batch(unlabeled, self.decoded_actions(unlabeled), self.student.action_horizon)
        return self.supervised_plus_pseudo(labeled, pseudo, self.cfg.lambda_u, out)

    def pseudo_actions(self, unlabeled: dict) -> PseudoLabels | None:
        actions = self.decoded_actions(unlabeled)[:, 0]
        return PseudoLabels(actions, torch.ones(actions.shape[0], dtype=torch.bool))


@dataclass
class LARAAlignConfig(LatentConfig):
    """Latent action model settings and the feature-alignment weight and its ramp-up."""

    warmup_fraction: float = 0.2  # the latent actions settle before the policy aligns to them
    lambda_align: float = 0.5
    rampup_fraction: float = 0.2


@METHODS.register("lara-align")
class LARAAlign(_LatentActions):
    """LARA-Align: the policy's instruction-relevant features learn to predict the latent action of each unlabelled step.

    No pseudo-actions: the unlabelled dynamics shape the policy's representation through a
    projection head (trained with the policy) that regresses the detached, normalised latent.
    """

    Config = LARAAlignConfig

    def __init__(self, student, cfg: LARAAlignConfig, optim) -> None:
        with torch.no_grad():
            d = student.features(probe_batch(student))["z_o"].shape[-1]
        self.head = nn.Sequential(nn.Linear(d, 128), nn.GELU(), nn.Linear(128, cfg.code_dim))
        super().__init__(student, cfg, optim)
        self.rampup_steps = int(round(cfg.rampup_fraction * optim.total_steps))

    def trainable_parameters(self) -> list[nn.Parameter]:
        return [*super().trainable_parameters(), *self.head.parameters()]

    def train_step(self, labeled: dict, unlabeled: dict | None, step: int) -> dict[str, float]:
        out = self.lam_step(labeled, unlabeled, step)
        self.student.train()
        loss_sup = self.student.loss(labeled).mean()
        loss = loss_sup
        out["loss_sup"] = float(loss_sup.detach())
        if unlabeled is not None and step >= self.warmup_steps:
            target = F.normalize(self.latent(unlabeled), dim=-1)
            pred = F.normalize(self.head(self.student.features(unlabeled)["z_o"]), dim=-1)
            loss_align = (1 - (pred * target).sum(-1)).mean()
            weight = self.cfg.lambda_align * sigmoid_rampup(step - self.warmup_steps, self.rampup_steps)
            loss = loss + weight * loss_align
            out.update(loss_align=float(loss_align.detach()), align_weight=weight)
        out.update(loss=float(loss.detach()), grad_norm=self.optimize(loss))
        return out

    def extra_state(self) -> dict[str, Any]:
        return {**super().extra_state(), "head": self.head.state_dict()}

    def load_extra_state(self, state: dict[str, Any]) -> None:
        super().load_extra_state(state)
        self.head.load_state_dict(state["head"])
