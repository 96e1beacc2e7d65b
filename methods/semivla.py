"""SemiVLA (section 3 of the reference paper): reliable self-distilled pseudo-action learning with
a vision-language-action reliability controller and the Bottleneck-Projected Alignment update.

Choices the paper leaves open, and why:

- r_act compares the pseudo-action at t with the one at t-1, as the paper writes it (the batch
  carries o_t-1; at a trajectory's first frame there is no neighbour and the smoothness term is 1).
  Actions are compared in the head's normalised [-1, 1] units so ``tau_a`` and ``delta_a`` mean the
  same on every suite. A chunk predicted at t-1 is compared with the one predicted at t shifted by
  one step (both predict steps t .. t+H-2), and the L1 distance is averaged over those steps, so
  ``tau_a`` is per step whatever the chunk length H.
- The action bound is the paper's strict ``||a||_inf < delta_a``, with ``delta_a`` relative to the
  largest action the head can output (``Backbone.action_limit``: 1 - 1/256 for the 256-bin token
  head, 1 for tanh and clamped heads). Normalised actions are q01/q99-scaled, so the head's limit
  is an action beyond the 1st-99th percentile of the actions the head was fitted on: at the
  default ``delta_a = 1`` r_act rejects a pseudo-action that sits on that limit in any dimension.
  A bound on the raw [-1, 1] range (the first version) could never reject on the token head,
  whose bin centres stop at 0.996. A dimension whose labelled actions sit on the limit often (more
  than ``bound_exempt_share`` of them: a gripper's open / close, a saturating torque) is exempt: the
  limit is a normal value there, and bounding it would reject every manipulation frame. The share
  is counted on the labelled batches the method trains on.
- Token heads (``Prediction.entropy`` present) multiply r_act by (1 - normalised entropy): the
  paper's "entropy of the action-token distribution plus neighbour consistency".
- h(.) is a frozen snapshot of the student's pre-fusion visual encoder taken when warm-up ends
  (trained on target images, never updated again), mean-pooled over tokens, always of the raw
  frames (o_t and o_{t+1} in the same view). F_psi predicts h(o_t+1) from h(o_t), the action and
  z_q, as the paper writes it (``transition_inputs="frames"``, the default). With
  ``"frames+state"`` it also predicts the next proprio state from the current one: one step's
  action barely moves the image features of a 64 px frame, while the proprio state's change is what
  the action causes (``reliability/action_sensitivity`` logs F_psi's labelled error with shuffled
  actions over that with the true ones; 1: F_psi ignores the action). Its error is the squared
  error per dimension over the batch's mean squared change of that dimension, averaged within h
  (and within the state) and then over the groups, so r_temp = exp(-err / tau_temp) is scale free.
  F_psi also trains on labelled frames with their true actions.
- r_vl contrasts a frame with every instruction of the suite: the paper's sigma(sim / tau_vl), with
  sim the margin cos(g(h(o)), z_q) - mean_{k != q} cos(g(h(o)), z_q^k), g a linear map of the
  language-free h(o) into the instruction space. Computed on fused features the instruction leaks
  into z_o, so L_align raised cos(z_q, z_o) for any frame (mean r_vl 0.35 -> 0.9 within a few
  hundred steps); a margin can only rise by telling the frame's task from the others (the margins
  of all instructions sum to 0). A softmax over instructions (an earlier version) sat at 1/K for an
  uninformative frame, so the product r fell below tau_r for every frame of an 8-task suite (no
  frame accepted at the smoke profile); the margin's sigmoid is 1/2 there whatever K. With one
  instruction r_vl is 1.
- L_align: (1 - r_vl) trains g and the student's instruction embeddings (h is frozen); r_temp's
  term trains F_psi; r_act is a function of the teacher's output, so its term is a logged constant
  with no gradient (there is nothing differentiable to move).
- tau_r: ``accept_target`` (default the paper's 36.8%, its full controller's acceptance) sets the
  mask's threshold per batch at the (1 - target) quantile of r, so that share of the frames is
  accepted, those the controller trusts most; ``accept_target=none`` uses the fixed ``tau_r``.
  Either way ``pseudo/train_accept_ratio`` and the diagnostics' ``pseudo/accept_ratio`` report
  what was accepted.
- The BPA groups follow the paper: G_sem is the vision and vision-language part of the trunk,
  G_act the action head with the late policy layers (the trunk's last fusion layer and its output
  norm: ``Backbone.param_groups()["policy"]``).
- BPA gates: per view, over the accepted frames (weak: the teacher's tokens, which the
  pseudo-labelling pass already made; strong: the student's, from the distillation pass), the channel energy profile A = diag(Cov(tokens)) / max diag; the channel
  gate is 1 - |A_w - A_s| (channels whose energy survives the perturbation), r_ib =
  exp(-||A_w - A_s|| / tau_ib). Only parameters that live in token channels (linear, attention,
  layer-norm and embedding weights, and trunk parameters such as position embeddings, whose
  first or last dimension is the token width) are gated per channel; every other semantic
  parameter (the vision encoder's convolutions, whose channels are not token channels even when
  their count matches) by the gate's mean.
- e_g is the mean self-distillation distance d = d(student(o^s), teacher(o^w)) over the accepted frames (the token CE for
  token heads, the head's own loss otherwise), mapped to d / (1 + d) so it lies in [0, 1) like
  omega: raw, a token CE of ~6 nats drove sigmoid(w1 omega - w2 e - w3 v) to ~0 and froze the
  teacher (rho ~ 2e-4 in a default libero-spatial cell), while an L1 of ~0.2 barely moved it.
  Shared by both groups: it is a property of the predictions, not of a parameter group.
- Cost: the student's distillation pass sees the accepted frames only (a rejected frame weighs
  M r = 0 in L_sd: the same loss and gradient), and BPA skips a step that accepted nothing (there
  is no feedback to align the teacher with). h(.) is frozen after warm-up, so each dataset frame
  is encoded once and its features reused (``methods.frame_cache``; checkpointed with the run).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from harness.api.errors import UsageError
from harness.api.method import Method, PseudoLabels, probe_batch
from harness.api.registry import METHODS
from harness.api.ssl import ema_update, pseudo_batch, sigmoid_rampup, weighted_mean
from methods.frame_cache import FrameCache
from methods.views import ViewConfig, cat_batches, prev_frame, strong_view, take, weak_view, with_images

RELIABILITY_TERMS = ("confidence", "vl", "act", "temp")
TRANSITION_INPUTS = ("frames", "frames+state")
TEACHER_UPDATES = ("frozen", "ema", "reliability-ema", "bpa")


@dataclass
class SemiVLAConfig(ViewConfig):
    """Every weight, temperature, stage boundary and ablation switch of SemiVLA."""

    warmup_fraction: float = 0.3  # stage 1: supervised only
    bpa_start_fraction: float = 0.6  # stage 3 (teacher updates) starts here; stage 2 in between
    self_distill: bool = True
    reliability: str = "vl,act,temp"  # any subset of confidence,vl,act,temp ("" = trust everything)
    teacher_update: str = "bpa"  # frozen | ema | reliability-ema | bpa
    lambda_sd: float = 1.0
    lambda_align: float = 0.1
    lambda_trans: float = 1.0
    lambda_a: float = 1.0
    lambda_t: float = 1.0
    rampup_fraction: float = 0.2  # R_u ramps over this share of the steps after warm-up
    tau_r: float = 0.1  # the fixed threshold, used when accept_target is None
    accept_target: float | None = 0.368  # accept this share of each batch (the paper's 36.8%); None: tau_r
    tau_vl: float = 0.2
    tau_a: float = 0.5
    delta_a: float = 1.0
    bound_exempt_share: float = 0.05  # dimensions whose labelled actions sit on the limit more often are not bounded
    tau_temp: float = 1.0
    transition_inputs: str = "frames"  # what F_psi predicts: next image features (the paper), or also proprio
    ema_decay: float = 0.99  # for ema and reliability-ema
    rho_max: float = 0.05
    rho_rampup_fraction: float = 0.1
    w1: float = 6.0
    w2: float = 1.0
    w3: float = 1.0
    tau_ib: float = 1.0
    volatility_momentum: float = 0.9
    predictor_hidden: int = 256

    def terms(self) -> tuple[str, ...]:
        return tuple(t.strip() for t in self.reliability.split(",") if t.strip())

    def validate(self) -> None:
        bad = [t for t in self.terms() if t not in RELIABILITY_TERMS]
        if bad:
            raise UsageError(
                f"method.reliability term {bad[0]!r} is unknown; valid terms: {', '.join(RELIABILITY_TERMS)}"
            )
        if self.transition_inputs not in TRANSITION_INPUTS:
            raise UsageError(
                f"method.transition_inputs {self.transition_inputs!r} is unknown; valid: {', '.join(TRANSITION_INPUTS)}"
            )
        if self.delta_a <= 0:
            raise UsageError(f"method.delta_a {self.delta_a:g} must be > 0 (1: the head's largest action)")
        if self.accept_target is not None and not 0.0 < self.accept_target <= 1.0:
            raise UsageError(f"method.accept_target {self.accept_target:g} must be in (0, 1], or none for tau_r")
        if self.teacher_update not in TEACHER_UPDATES:
            raise UsageError(
                f"method.teacher_update {self.teacher_update!r} is unknown; valid: {', '.join(TEACHER_UPDATES)}"
            )
        if not 0.0 <= self.warmup_fraction <= self.bpa_start_fraction <= 1.0:
            raise UsageError("method.warmup_fraction <= method.bpa_start_fraction must both lie in [0, 1]")


class TransitionPredictor(nn.Module):
    """F_psi(x_t, a_t, z_q) -> x_{t+1}, as a residual on x_t, where x = (h(o), proprio state) or h(o)."""

    def __init__(self, d_x: int, d_a: int, d_q: int, hidden: int) -> None:
        super().__init__()
        self.net = nn.Sequential(
            nn.Linear(d_x + d_a + d_q, hidden), nn.GELU(), nn.Linear(hidden, hidden), nn.GELU(), nn.Linear(hidden, d_x)
        )

    def forward(self, x: torch.Tensor, a: torch.Tensor, z_q: torch.Tensor) -> torch.Tensor:
        return x + self.net(torch.cat([x, a.flatten(1), z_q], -1))


# -- reliability terms (pure functions of tensors, unit-tested) ----------------------------------
def r_vl(g: torch.Tensor, z_all: torch.Tensor, own: torch.Tensor, tau: float) -> torch.Tensor:
    """sigma(m / tau) with m = cos(g, z_q^own) - mean_{k != own} cos(g, z_q^k): (B, d) frame
    embeddings, (K, d) every instruction's embedding, (B,) own instruction ids -> (B,) in (0, 1);
    1/2 when the frame supports its instruction no more than the others, whatever K. The margins of
    all K instructions sum to 0, so r_vl cannot exceed 1/2 for every instruction at once. With one
    instruction there is nothing to contrast: 1."""
    if z_all.shape[0] == 1:
        return torch.ones(g.shape[0], device=g.device)
    cos = F.cosine_similarity(g.unsqueeze(1), z_all.unsqueeze(0), dim=-1)
    mine = cos.gather(1, own.long().view(-1, 1)).squeeze(1)
    others = (cos.sum(1) - mine) / (z_all.shape[0] - 1)
    return torch.sigmoid((mine - others) / tau)


def r_act(
    a_t: torch.Tensor,
    a_prev: torch.Tensor,
    tau: float,
    bound: float,
    entropy: torch.Tensor | None = None,
    has_prev: torch.Tensor | None = None,
    bounded_dims: torch.Tensor | None = None,
) -> torch.Tensor:
    """exp(-d / tau) * 1[||a_t||_inf < bound] (* (1 - entropy) for token heads), on normalised
    (B, H, A) chunks predicted at t and t-1: d is the per-step L1 distance between the chunk at t
    and the chunk at t-1 shifted by one step, averaged over the H-1 steps both predict (the first
    step when H = 1). ``bound`` is ``delta_a`` times the head's largest action, on the dimensions
    ``bounded_dims`` (A,) bool (all when None). A frame without a t-1 (``has_prev`` False: a
    trajectory's first) has no neighbour to be jerky against: d = 0."""
    if a_t.dim() == 2:
        a_t, a_prev = a_t.unsqueeze(1), a_prev.unsqueeze(1)
    if a_t.shape[1] > 1:
        d = (a_prev[:, 1:] - a_t[:, :-1]).abs().sum(-1).mean(-1)
    else:
        d = (a_t[:, 0] - a_prev[:, 0]).abs().sum(-1)
    if has_prev is not None:
        d = d * has_prev.to(d.dtype)
    smooth = torch.exp(-d / tau)
    mag = a_t.abs() if bounded_dims is None else a_t.abs() * bounded_dims.to(a_t.dtype)
    bounded = (mag.flatten(1).amax(-1) < bound).float()
    out = smooth * bounded
    if entropy is not None:
        out = out * (1 - entropy.clamp(0, 1))
    return out


def accept_mask(r: torch.Tensor, tau_r: float, accept_target: float | None) -> torch.Tensor:
    """M = 1[r >= threshold]: the fixed ``tau_r``, or with ``accept_target`` the batch's (1 - target)
    quantile of r, so about that share of the frames (those with the highest r) is accepted."""
    if accept_target is None:
        return (r >= tau_r).float()
    k = max(1, int(round(accept_target * r.shape[0])))
    threshold = torch.topk(r.detach(), k).values[-1]
    return (r >= threshold).float()


def transition_error(
    x_next: torch.Tensor, pred: torch.Tensor, x_t: torch.Tensor, groups: tuple[int, ...] | None = None
) -> torch.Tensor:
    """Per-sample squared error per dimension over the batch's mean squared change of that
    dimension, averaged within each group of dimensions (h, state) and then over the groups."""
    change = (x_next - x_t).pow(2).mean(0)
    sizes = groups or (x_t.shape[-1],)
    parts = []
    for sq, ch in zip((x_next - pred).pow(2).split(sizes, -1), change.split(sizes, -1)):
        # a dimension that barely moves in this batch must not blow up: floor at 1% of its group's mean
        scale = ch.clamp(min=1e-2 * float(ch.mean()) + 1e-8)
        parts.append((sq / scale).mean(-1))
    return torch.stack(parts, -1).mean(-1)


def r_temp(err: torch.Tensor, tau: float) -> torch.Tensor:
    return torch.exp(-err / tau)


def channel_profile(tokens: torch.Tensor) -> torch.Tensor:
    """(B, N, d) tokens -> (B, d) channel energies of the token covariance, scaled to max 1."""
    centred = tokens - tokens.mean(1, keepdim=True)
    energy = centred.pow(2).mean(1)
    return energy / energy.amax(-1, keepdim=True).clamp(min=1e-8)


def bottleneck_gate(tokens_w: torch.Tensor, tokens_s: torch.Tensor, tau_ib: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-sample r_ib (B,) and the batch-averaged channel gate (d,) in [0, 1]."""
    a_w, a_s = channel_profile(tokens_w), channel_profile(tokens_s)
    diff = a_w - a_s
    r_ib = torch.exp(-diff.norm(dim=-1) / tau_ib)
    gate = (1 - diff.abs()).clamp(0, 1).mean(0)
    return r_ib, gate


def project(delta: torch.Tensor, gate: torch.Tensor | float, per_channel: bool = True) -> torch.Tensor:
    """P(Delta): per-channel gating of a token-channel parameter where a dimension matches the
    gate's width; the gate's mean for any other parameter (``per_channel=False``)."""
    if not torch.is_tensor(gate):
        return delta * gate
    if not per_channel:
        return delta * gate.mean()
    d = gate.shape[0]
    if delta.dim() >= 1 and delta.shape[0] == d:
        return delta * gate.view(d, *[1] * (delta.dim() - 1))
    if delta.dim() >= 2 and delta.shape[-1] == d:
        return delta * gate
    return delta * gate.mean()


def token_channel_params(model: nn.Module, width: int) -> set[str]:
    """Names of the parameters that live in token channels of ``width``: weights of linear,
    attention, layer-norm and embedding layers, and a module's own parameters (position
    embeddings), with the width as first or last dimension. Convolutions and their norms are not."""
    skip = (nn.Conv1d, nn.Conv2d, nn.Conv3d, nn.BatchNorm1d, nn.BatchNorm2d, nn.GroupNorm)
    out = set()
    for mname, mod in model.named_modules():
        if isinstance(mod, skip):
            continue
        for pname, p in mod.named_parameters(recurse=False):
            if p.dim() >= 1 and width in (p.shape[0], p.shape[-1]):
                out.add(f"{mname}.{pname}" if mname else pname)
    return out


@torch.no_grad()
def bpa_update(
    teacher: dict[str, nn.Parameter],
    student: dict[str, nn.Parameter],
    groups: dict[str, list[str]],
    rho: dict[str, float],
    gates: dict[str, torch.Tensor | float],
    per_channel: set[str] | None = None,
) -> None:
    """xi_g <- xi_g + rho_g * P_g(theta_g - xi_g) for every group g (``per_channel``: the names
    gated per token channel; None: every parameter with a matching dimension)."""
    for g, names in groups.items():
        for name in names:
            xi = teacher[name]
            channel = per_channel is None or name in per_channel
            xi.add_(rho[g] * project(student[name].detach() - xi, gates[g], channel))


def distill_pass(student, labeled: dict, pseudo: dict, w: torch.Tensor) -> tuple:
    """One student pass over the labelled frames and the pseudo-labelled frames of weight w > 0:
    (keep, L_sup, d of the kept frames, L_sd = sum(w d) / |B_u|, labelled features, kept features).
    A frame of weight 0 adds nothing to L_sd, so leaving it out gives the same loss and gradient."""
    n_l, n_u = labeled["images"].shape[0], pseudo["images"].shape[0]
    keep = w > 0
    batch = cat_batches(labeled, take(pseudo, keep)) if bool(keep.any()) else labeled
    per_sample, feats = student.loss_and_features(batch)
    dist = per_sample[n_l:]
    loss_sd = (dist * w[keep]).sum() / max(n_u, 1)
    return (
        keep,
        per_sample[:n_l].mean(),
        dist,
        loss_sd,
        {k: v[:n_l] for k, v in feats.items()},
        {k: v[n_l:] for k, v in feats.items()},
    )


@METHODS.register("semivla")
class SemiVLA(Method):
    """SemiVLA: reliability-weighted self-distillation with a teacher updated by Bottleneck-Projected Alignment."""

    Config = SemiVLAConfig
    uses_unlabeled = True

    def __init__(self, student, cfg: SemiVLAConfig, optim) -> None:
        super().__init__(student, cfg, optim)  # the optimiser is built on first use, after the modules below
        spec = student.spec
        with torch.no_grad():
            probe = probe_batch(student)
            d_h = student.image_features(probe["images"]).shape[-1]
            d_q = student.features(probe)["z_q"].shape[-1]
        d_s = spec.obs.state_dim if cfg.transition_inputs == "frames+state" else 0
        self.x_groups = (d_h, d_s) if d_s else (d_h,)
        self.predictor = TransitionPredictor(
            d_h + d_s, student.action_horizon * spec.action.dim, d_q, cfg.predictor_hidden
        )
        self.vl_proj = nn.Linear(d_h, d_q)  # g: language-free frame features -> instruction space
        self.instruction_ids = torch.arange(len(spec.instructions))
        self.token_params = token_channel_params(student, d_q)
        n = optim.total_steps
        self.warmup_steps = int(round(cfg.warmup_fraction * n))
        self.bpa_start = int(round(cfg.bpa_start_fraction * n))
        self.rampup_steps = int(round(cfg.rampup_fraction * n))
        self.rho_rampup_steps = int(round(cfg.rho_rampup_fraction * n))
        self.terms = cfg.terms()
        self.teacher = None
        self.h_model = None
        self.h_cache = FrameCache()  # h is frozen once warm-up ends: each dataset frame is encoded once
        # per action dimension: labelled actions seen, and how many sat on the head's limit
        self.limit_counts = torch.zeros(2, spec.action.dim)
        self.delta_mean: dict[str, torch.Tensor] = {}
        groups = student.param_groups()
        by_id = {id(p): name for name, p in student.named_parameters()}
        # G_sem: vision and vision-language; G_act: the action head and the late policy layers.
        self.groups = {
            "sem": [by_id[id(p)] for p in groups["semantic"] if p.requires_grad],
            "act": [by_id[id(p)] for p in [*groups.get("policy", []), *groups["action"]] if p.requires_grad],
        }

    def trainable_parameters(self) -> list[nn.Parameter]:
        return [*super().trainable_parameters(), *self.predictor.parameters(), *self.vl_proj.parameters()]

    # -- pieces -----------------------------------------------------------------------------------
    def _h(self, images: torch.Tensor) -> torch.Tensor:
        with torch.no_grad():
            return self.h_model.image_features(images).mean(1)

    def _h_step(self, labeled: dict, unlabeled: dict) -> list[torch.Tensor]:
        """h(.) of every frame a step needs (raw frames: one view per term): o_t, o_t+1 of the
        unlabelled and of the labelled batch. Frames seen before come from the cache (h is frozen),
        the rest in one frozen-encoder pass; a batch without dataset rows is encoded whole."""
        parts = [
            (name, batch.get(rows), batch[key])
            for name, batch in (("u", unlabeled), ("l", labeled))
            for rows, key in (("frame", "images"), ("next_frame", "next_images"))
        ]
        if any(rows is None for _, rows, _ in parts):
            h = self._h(torch.cat([imgs for _, _, imgs in parts]))
            return list(h.split([imgs.shape[0] for _, _, imgs in parts]))
        return self.h_cache.lookup(parts, self._h)

    def _x(self, h: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
        """F_psi's view of a frame: h(o), with the proprio state when configured."""
        return torch.cat([h, state.float()], -1) if len(self.x_groups) == 2 else h

    def _r_vl(self, model, h: torch.Tensor, instruction: torch.Tensor) -> torch.Tensor:
        """r_vl of frames (their h) against every instruction, with ``model``'s instruction embeddings."""
        return r_vl(self.vl_proj(h), model.instruction_features(self.instruction_ids), instruction, self.cfg.tau_vl)

    def _normalized(self, pred) -> torch.Tensor:
        return pred.normalized if pred.normalized is not None else self.teacher.normalizer.normalize(pred.actions)

    def _start_teacher(self) -> None:
        self.teacher = self.frozen_copy(self.student)  # xi <- theta
        self.h_model = self.frozen_copy(self.student)

    def reliability(
        self,
        weak: dict,
        prev_weak: dict | None,
        raw: dict,
        with_grad_predictor: bool = False,
        h: tuple[torch.Tensor, torch.Tensor] | None = None,
    ) -> dict[str, Any]:
        """The teacher's pseudo-actions on the weak view and every reliability term; h(o_t) and
        h(o_t+1) (``h`` when the caller has them already) are of the ``raw`` frames."""
        b = weak["state"].shape[0]
        # o_t and o_t-1 in two calls of the same shape: a sampling head draws the same seeded noise
        # for both, so r_act's neighbour comparison sees the policy's change, not two noise draws.
        confidence = "confidence" in self.terms
        pred = self.teacher.predict(weak, with_features=True, with_confidence=confidence)
        a_t = self._normalized(pred)
        a_prev = (
            a_t if prev_weak is None else self._normalized(self.teacher.predict(prev_weak, with_confidence=confidence))
        )
        feats = pred.features
        h_t, h_next = h if h is not None else (self._h(raw["images"]), self._h(raw["next_images"]))
        terms: dict[str, torch.Tensor] = {}
        with torch.no_grad():
            terms["vl"] = self._r_vl(self.teacher, h_t, raw["instruction"])
        entropy = pred.entropy
        bound = self.cfg.delta_a * self.teacher.action_limit
        terms["act"] = r_act(a_t, a_prev, self.cfg.tau_a, bound, entropy, raw.get("has_prev"), self.bounded_dims())
        if confidence:  # only where it is a term: otherwise the K-sample spread was not computed
            terms["confidence"] = pred.confidence if pred.confidence is not None else torch.ones(b, device=a_t.device)
        x_t, x_next = self._x(h_t, raw["state"]), self._x(h_next, raw["next_state"])
        with torch.set_grad_enabled(with_grad_predictor):
            f = self.predictor(x_t, a_t, feats["z_q"])
            err = transition_error(x_next, f, x_t, self.x_groups)
        terms["temp"] = r_temp(err.detach(), self.cfg.tau_temp)
        r = torch.ones(b, device=a_t.device)
        for t in self.terms:
            r = r * terms[t]
        mask = accept_mask(r, self.cfg.tau_r, self.cfg.accept_target)
        return {
            "actions": pred.actions,
            "terms": terms,
            "r": r,
            "mask": mask,
            "trans_err": err,
            "tokens": feats["visual_tokens"],
        }

    # -- the step --------------------------------------------------------------------------------
    def bounded_dims(self) -> torch.Tensor:
        """(A,) True for the dimensions r_act's bound applies to: those whose labelled actions sit on
        the normalised limit at most ``bound_exempt_share`` of the time."""
        seen, at_limit = self.limit_counts
        return at_limit <= self.cfg.bound_exempt_share * seen.clamp(min=1)

    def _count_limits(self, labeled: dict) -> None:
        a = self.student.normalizer.normalize(labeled["actions"]).detach()
        mask = labeled["action_mask"].unsqueeze(-1).to(a.dtype)
        counts = torch.stack([mask.sum((0, 1)).expand(a.shape[-1]), ((a.abs() >= 1 - 1e-6) * mask).sum((0, 1))])
        self.limit_counts = self.limit_counts.to(a.device) + counts

    def train_step(self, labeled: dict, unlabeled: dict | None, step: int) -> dict[str, float]:
        self.student.train()
        self._count_limits(labeled)
        if step >= self.warmup_steps and self.teacher is None:
            self._start_teacher()
        if self.teacher is None or unlabeled is None:  # stage 1: supervised warm-up
            loss_sup = self.student.loss(labeled).mean()
            out = {"loss_sup": float(loss_sup.detach()), "stage": 1.0}
            out.update(loss=float(loss_sup.detach()), grad_norm=self.optimize(loss_sup))
            return out
        stage3 = step >= self.bpa_start
        out: dict[str, float] = {"stage": 3.0 if stage3 else 2.0}
        g = self.generator
        weak = with_images(unlabeled, weak_view(unlabeled["images"], self.cfg, g))
        prev_weak = prev_frame(unlabeled, weak_view(unlabeled["prev_images"], self.cfg, g))
        strong = with_images(unlabeled, strong_view(unlabeled["images"], self.cfg, g, unlabeled["next_images"]))
        n_l = labeled["images"].shape[0]
        h_t, h_next, h_l, h_l_next = self._h_step(labeled, unlabeled)
        rel = self.reliability(weak, prev_weak, unlabeled, with_grad_predictor=True, h=(h_t, h_next))
        w = (rel["mask"] * rel["r"]).detach()

        # One student pass over the labelled frames and the accepted frames of the strong view with
        # their pseudo-actions (a rejected frame weighs M r = 0: the same L_sd at a fraction of the cost).
        keep, loss_sup, dist, loss_sd, feats_l, feats_s = distill_pass(
            self.student, labeled, pseudo_batch(strong, rel["actions"]), w
        )
        out["loss_sup"] = float(loss_sup.detach())
        loss = loss_sup
        ramp = sigmoid_rampup(step - self.warmup_steps, self.rampup_steps)
        if self.cfg.self_distill:
            loss = loss + self.cfg.lambda_sd * ramp * loss_sd

        # L_trans: pseudo-labelled transitions weighted by reliability, plus labelled ones.
        trans_u = weighted_mean(rel["trans_err"], w)
        z_q_l = feats_l["z_q"].detach()
        a_l = self.student.normalizer.normalize(labeled["actions"][:, : self.student.action_horizon])
        x_l, x_l_next = self._x(h_l, labeled["state"]), self._x(h_l_next, labeled["next_state"])
        trans_l = transition_error(x_l_next, self.predictor(x_l, a_l, z_q_l), x_l, self.x_groups).mean()
        with torch.no_grad():  # does F_psi use the action? its labelled error with the actions shuffled
            shuffled = a_l[torch.randperm(n_l, generator=self.generator)]
            trans_shuffled = transition_error(x_l_next, self.predictor(x_l, shuffled, z_q_l), x_l, self.x_groups).mean()
        out["reliability/action_sensitivity"] = float(trans_shuffled / trans_l.detach().clamp(min=1e-8))
        loss_trans = trans_u + trans_l
        loss = loss + self.cfg.lambda_trans * loss_trans

        # L_align = M[(1 - r_vl) + lambda_a (1 - r_act) + lambda_t (1 - r_temp)]
        m = rel["mask"]
        vl_student = self._r_vl(self.student, h_t, unlabeled["instruction"])
        temp_grad = r_temp(rel["trans_err"], self.cfg.tau_temp)
        align = m * (
            (1 - vl_student) + self.cfg.lambda_a * (1 - rel["terms"]["act"]) + self.cfg.lambda_t * (1 - temp_grad)
        )
        loss_align = align.mean()
        loss = loss + self.cfg.lambda_align * loss_align

        out.update(
            loss_sd=float(loss_sd.detach()),
            loss_trans=float(loss_trans.detach()),
            loss_align=float(loss_align.detach()),
            unsup_weight=ramp,
            **{"pseudo/train_accept_ratio": float(m.mean()), "reliability/r": float(rel["r"].mean())},
            **{f"reliability/{k}": float(v.mean()) for k, v in rel["terms"].items()},
        )
        out.update(loss=float(loss.detach()), grad_norm=self.optimize(loss))
        if stage3:
            out.update(self._teacher_update(step, rel, keep, feats_s["visual_tokens"].detach(), dist.detach()))
        return out

    def _teacher_update(
        self, step: int, rel: dict, keep: torch.Tensor, tokens_s: torch.Tensor, dist: torch.Tensor
    ) -> dict[str, float]:
        kind = self.cfg.teacher_update
        if kind == "frozen":
            return {}
        if kind == "ema":
            ema_update(self.teacher, self.student, self.cfg.ema_decay)
            return {}
        accepted_r = float((rel["r"] * rel["mask"]).mean())
        if kind == "reliability-ema":
            ema_update(self.teacher, self.student, 1 - (1 - self.cfg.ema_decay) * accepted_r)
            return {"bpa/effective_decay": 1 - (1 - self.cfg.ema_decay) * accepted_r}
        # Bottleneck-Projected Alignment: channel gates from the weak view's tokens (the teacher's,
        # from the pass that made the pseudo-actions) against the strong view's (the student's, from
        # the distillation pass) of the accepted frames, the feedback the student learnt from: no
        # extra forward pass. With no frame accepted there is no feedback to align: no update.
        if not bool(keep.any()):
            return {"bpa/skipped": 1.0, "bpa/rho_sem": 0.0, "bpa/rho_act": 0.0}  # the teacher does not move
        r_ib, gate = bottleneck_gate(rel["tokens"][keep].detach(), tokens_s, self.cfg.tau_ib)
        terms = rel["terms"]
        omega = {"sem": float((r_ib * terms["vl"][keep]).mean()), "act": float((terms["act"] * terms["temp"]).mean())}
        raw = float(dist.mean())
        deviation = raw / (1.0 + raw)  # bounded in [0, 1) like omega: a token head's CE and an L1 weigh alike
        s_params = dict(self.student.named_parameters())
        t_params = dict(self.teacher.named_parameters())
        rho_max = self.cfg.rho_max * sigmoid_rampup(step - self.bpa_start, self.rho_rampup_steps)
        rho, vol = {}, {}
        for g, names in self.groups.items():
            delta = torch.cat([(s_params[n].detach() - t_params[n]).flatten() for n in names])
            mean = self.delta_mean.get(g)
            vol[g] = 0.0 if mean is None else float((delta - mean).norm() / (mean.norm() + 1e-8))
            m = self.cfg.volatility_momentum
            self.delta_mean[g] = delta.clone() if mean is None else m * mean + (1 - m) * delta
            rho[g] = rho_max * float(
                torch.sigmoid(
                    torch.tensor(self.cfg.w1 * omega[g] - self.cfg.w2 * deviation - self.cfg.w3 * vol[g], device="cpu")
                )
            )
        bpa_update(t_params, s_params, self.groups, rho, {"sem": gate, "act": omega["act"]}, self.token_params)
        for tb, sb in zip(self.teacher.buffers(), self.student.buffers()):
            tb.copy_(sb)
        return {
            "bpa/skipped": 0.0,
            "bpa/rho_sem": rho["sem"],
            "bpa/rho_act": rho["act"],
            "bpa/deviation": deviation,
            "bpa/distance": raw,
            "bpa/omega_sem": omega["sem"],
            "bpa/omega_act": omega["act"],
            "bpa/r_ib": float(r_ib.mean()),
            "bpa/volatility_sem": vol["sem"],
            "bpa/volatility_act": vol["act"],
            "bpa/gate_mean": float(gate.mean()),
        }

    def pseudo_actions(self, unlabeled: dict) -> PseudoLabels | None:
        if self.teacher is None:
            return None
        rel = self.reliability(unlabeled, prev_frame(unlabeled), unlabeled)
        return PseudoLabels(rel["actions"][:, 0], rel["mask"].bool(), rel["r"])

    # -- checkpointing ------------------------------------------------------------------------------
    def extra_state(self) -> dict[str, Any]:
        return {
            "predictor": self.predictor.state_dict(),
            "vl_proj": self.vl_proj.state_dict(),
            "teacher": None if self.teacher is None else self.teacher.state_dict(),
            "h_model": None if self.h_model is None else self.h_model.state_dict(),
            "h_cache": self.h_cache.state_dict(),
            "delta_mean": dict(self.delta_mean),
            "limit_counts": self.limit_counts,
        }

    def load_extra_state(self, state: dict[str, Any]) -> None:
        self.predictor.load_state_dict(state["predictor"])
        self.vl_proj.load_state_dict(state["vl_proj"])
        if state["teacher"] is not None:
            self._start_teacher()
            self.teacher.load_state_dict(state["teacher"])
            self.h_model.load_state_dict(state["h_model"])
        device = next(self.student.parameters()).device  # a checkpoint is read onto the CPU
        self.h_cache.load_state_dict(state.get("h_cache", {}), device)  # a checkpoint from before the cache has none
        self.delta_mean = {k: v.to(device) for k, v in state["delta_mean"].items()}
        self.limit_counts = state["limit_counts"].to(device)
