"""Pseudo-labelling with a labeller fitted on the labelled frames alone:

- :class:`IDMPseudo`: an inverse-dynamics model on (o_t, o_t+1) (the VPT recipe), a strong
  baseline the paper omits;
- :class:`StatePseudo`: an MLP on the proprio state (s_t, or s_t and s_t+1), no images at all. It is
  the reference row every study carries: on a torque- or delta-driven robot whose proprio state
  holds joint velocities, the state predicts much of a smooth expert's action, so a method that
  pseudo-labels with anything that sees the state (a latent action decoder fed s_t, an IDM fed
  s_t, s_t+1) can win by being this regressor in disguise. This row measures what that buys.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from harness.api.errors import UsageError
from harness.api.method import Method, PseudoLabels, adamw
from harness.api.registry import METHODS
from harness.api.ssl import pseudo_batch
from methods.dynamics import IDM_INPUTS, InverseDynamics, check_standardize_stats, standardizer


class _LabellerPseudo(Method):
    """Shared: a labeller trained on labelled frames throughout (its own optimiser) labels the
    unlabelled batch once the warm-up ends; the student trains on L_sup + lambda_u L_pseudo."""

    uses_unlabeled = True
    state_key = "labeller"  # the checkpoint key of the labeller and of its optimiser (+ "_opt")

    def __init__(self, student, cfg, optim, labeller: nn.Module, lr: float) -> None:
        super().__init__(student, cfg, optim)
        self.labeller = labeller
        self.labeller_opt = adamw(labeller.parameters(), lr, 1e-4, optim.impl)
        self.warmup_steps = int(round(cfg.warmup_fraction * optim.total_steps))

    def _label(self, unlabeled: dict) -> torch.Tensor:
        self.labeller.eval()
        with torch.no_grad():
            actions = self.student.normalizer.unnormalize(self.labeller(unlabeled))
        self.labeller.train()
        return actions.unsqueeze(1)

    def train_step(self, labeled: dict, unlabeled: dict | None, step: int) -> dict[str, float]:
        target = self.student.normalizer.normalize(labeled["actions"][:, 0])
        labeller_loss = F.l1_loss(self.labeller(labeled), target)
        self.labeller_opt.zero_grad(set_to_none=True)
        labeller_loss.backward()
        self.labeller_opt.step()

        pseudo = None
        if unlabeled is not None and step >= self.warmup_steps:
            pseudo = pseudo_batch(unlabeled, self._label(unlabeled), self.student.action_horizon)
        out = {f"loss_{self.state_key}": float(labeller_loss.detach())}
        return self.supervised_plus_pseudo(labeled, pseudo, self.cfg.lambda_u, out)

    def pseudo_actions(self, unlabeled: dict) -> PseudoLabels | None:
        actions = self._label(unlabeled)[:, 0]
        return PseudoLabels(actions, torch.ones(actions.shape[0], dtype=torch.bool))

    def extra_state(self) -> dict[str, Any]:
        k = self.state_key
        return {k: self.labeller.state_dict(), f"{k}_opt": self.labeller_opt.state_dict()}

    def load_extra_state(self, state: dict[str, Any]) -> None:
        self.labeller.load_state_dict(state[self.state_key])
        self.labeller_opt.load_state_dict(state[f"{self.state_key}_opt"])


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
class IDMPseudo(_LabellerPseudo):
    """IDM-Pseudo: an inverse-dynamics model on labelled (o_t, o_t+1, a_t) labels the unlabelled trajectories.

    Unlike a policy, the IDM sees the next observation, so the action is far easier to infer
    (VPT). It keeps training on the labelled frames throughout, with its own optimiser.
    """

    Config = IDMPseudoConfig
    state_key = "idm"

    def __init__(self, student, cfg: IDMPseudoConfig, optim) -> None:
        spec = student.spec
        idm = InverseDynamics(
            len(spec.obs.cameras), spec.obs.state_dim, spec.action.dim, cfg.idm_image_size, inputs=cfg.inputs
        )
        super().__init__(student, cfg, optim, idm, cfg.idm_lr)


STATE_INPUTS = ("state", "state+next")


@dataclass
class StatePseudoConfig:
    """What the regressor sees, its width and learning rate, warm-up and the pseudo-label weight."""

    inputs: str = "state"  # "state" (s_t) or "state+next" (s_t, s_t+1: inverse dynamics on proprio)
    # Standardise the regressor's inputs. LIBERO's proprio dims have standard deviations of
    # 0.004-0.1, and raw, 225 steps fitted them to an error of 0.33 (0.11 standardised; the mean
    # action's 0.38), and training on those labels scored 0%.
    standardize: bool = True
    # by what: "running" (the labelled frames' cumulative mean and variance, for every batch alike)
    # or "batch" (BatchNorm's batch statistics while fitting: the second version, noisier; see
    # methods.dynamics.RunningStandardize)
    standardize_stats: str = "running"
    hidden: int = 128
    regressor_lr: float = 1e-3
    warmup_fraction: float = 0.3  # the regressor and the policy learn from labels only first
    lambda_u: float = 1.0

    def validate(self) -> None:
        if self.inputs not in STATE_INPUTS:
            raise UsageError(f"unknown method.inputs {self.inputs!r}; valid: {', '.join(STATE_INPUTS)}")
        check_standardize_stats(self.standardize_stats)


class StateRegressor(nn.Module):
    """Normalised a_t (tanh, like the other labellers) from s_t, or from (s_t, s_t+1); no images."""

    def __init__(
        self,
        state_dim: int,
        action_dim: int,
        hidden: int,
        with_next: bool,
        standardize: bool = True,
        standardize_stats: str = "running",
    ) -> None:
        super().__init__()
        self.with_next = with_next
        d = 2 * state_dim if with_next else state_dim
        scale = [standardizer(d, standardize_stats)] if standardize else []
        self.net = nn.Sequential(
            *scale, nn.Linear(d, hidden), nn.GELU(), nn.Linear(hidden, hidden), nn.GELU(), nn.Linear(hidden, action_dim)
        )

    def forward(self, batch: dict) -> torch.Tensor:
        x = torch.cat([batch["state"], batch["next_state"]], -1) if self.with_next else batch["state"]
        return torch.tanh(self.net(x.float()))


@METHODS.register("state-pseudo")
class StatePseudo(_LabellerPseudo):
    """State-Pseudo: an MLP on the proprio state, fitted on labelled frames, labels the unlabelled ones (the reference row)."""

    Config = StatePseudoConfig
    state_key = "regressor"

    def __init__(self, student, cfg: StatePseudoConfig, optim) -> None:
        spec = student.spec
        regressor = StateRegressor(
            spec.obs.state_dim,
            spec.action.dim,
            cfg.hidden,
            cfg.inputs == "state+next",
            cfg.standardize,
            cfg.standardize_stats,
        )
        super().__init__(student, cfg, optim, regressor, cfg.regressor_lr)
