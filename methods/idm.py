"""Inverse-dynamics pseudo-labelling (the VPT recipe), a strong baseline the paper omits."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch
import torch.nn.functional as F

from harness.api.errors import UsageError
from harness.api.registry import METHODS
from methods.base import Method, PseudoLabels
from methods.dynamics import IDM_INPUTS, InverseDynamics
from methods.ssl import pseudo_batch


@dataclass
class IDMPseudoConfig:
    """IDM size and learning rate, warm-up length and the pseudo-label weight."""

    warmup_fraction: float = 0.3  # the IDM and the policy learn from labels only first
    lambda_u: float = 1.0
    idm_lr: float = 1e-3
    idm_image_size: int = 32
    inputs: str = "frames"  # "frames" (VPT) or "frames+state" (also s_t, s_t+1: near the label on dm-control)

    def validate(self) -> None:
        if self.inputs not in IDM_INPUTS:
            raise UsageError(f"unknown method.inputs {self.inputs!r}; valid: {', '.join(IDM_INPUTS)}")


@METHODS.register("idm-pseudo")
class IDMPseudo(Method):
    """IDM-Pseudo: an inverse-dynamics model on labelled (o_t, o_t+1, a_t) labels the unlabelled trajectories.

    Unlike a policy, the IDM sees the next observation, so the action is far easier to infer
    (VPT). It keeps training on the labelled frames throughout, with its own optimiser.
    """

    Config = IDMPseudoConfig
    uses_unlabeled = True

    def __init__(self, student, cfg: IDMPseudoConfig, optim) -> None:
        super().__init__(student, cfg, optim)
        spec = student.spec
        self.idm = InverseDynamics(
            len(spec.obs.cameras), spec.obs.state_dim, spec.action.dim, cfg.idm_image_size, inputs=cfg.inputs
        )
        self.idm_opt = torch.optim.AdamW(self.idm.parameters(), lr=cfg.idm_lr, weight_decay=1e-4)
        self.warmup_steps = int(round(cfg.warmup_fraction * optim.total_steps))

    def _label(self, unlabeled: dict) -> torch.Tensor:
        self.idm.eval()
        with torch.no_grad():
            actions = self.student.normalizer.unnormalize(self.idm(unlabeled))
        self.idm.train()
        return actions.unsqueeze(1)

    def train_step(self, labeled: dict, unlabeled: dict | None, step: int) -> dict[str, float]:
        target = self.student.normalizer.normalize(labeled["actions"][:, 0])
        idm_loss = F.l1_loss(self.idm(labeled), target)
        self.idm_opt.zero_grad(set_to_none=True)
        idm_loss.backward()
        self.idm_opt.step()

        pseudo = None
        if unlabeled is not None and step >= self.warmup_steps:
            pseudo = pseudo_batch(unlabeled, self._label(unlabeled), self.student.action_horizon)
        return self.supervised_plus_pseudo(labeled, pseudo, self.cfg.lambda_u, {"loss_idm": float(idm_loss.detach())})

    def pseudo_actions(self, unlabeled: dict) -> PseudoLabels | None:
        actions = self._label(unlabeled)[:, 0]
        return PseudoLabels(actions, torch.ones(actions.shape[0], dtype=torch.bool))

    def extra_state(self) -> dict[str, Any]:
        return {"idm": self.idm.state_dict(), "idm_opt": self.idm_opt.state_dict()}

    def load_extra_state(self, state: dict[str, Any]) -> None:
        self.idm.load_state_dict(state["idm"])
        self.idm_opt.load_state_dict(state["idm_opt"])
