"""The one way to construct a cell's pieces from a resolved config: suite -> policy spec ->
backbone (pretrained weights or action statistics) -> PEFT -> method.

``run_cell``, ``harness pretrain``, the tests and the benchmarks all build through here, so a
construction step (its order, its seeding) is written once.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import torch

from harness.api.method import Method, OptimConfig
from harness.api.registry import BACKBONES, METHODS, PEFT, SUITES
from harness.api.specs import PolicySpec
from harness.config import RunConfig
from harness.data.protocol import BatchSampler, LabeledDataset
from harness.training.pretrain import ensure_pretrained, load_pretrained


def make_suite(cfg: RunConfig) -> Any:
    """The configured suite (no simulator is loaded until an env is made)."""
    return SUITES.get(cfg.suite).cls(cfg.suite_cfg)


def policy_spec(suite: Any, image_size: int) -> PolicySpec:
    """What a policy of ``suite`` observes and outputs: cameras and proprio at ``image_size``, the
    action space, and every instruction (targets, then sources) so ids mean the same in
    pretraining and adaptation."""
    return PolicySpec(suite.obs_spec(image_size), suite.action_spec(), suite.all_instructions())


def backbone_factory(cfg: RunConfig, spec: PolicySpec) -> Callable[[], Any]:
    """A fresh, untrained backbone of the configured kind for ``spec`` on each call."""
    cls = BACKBONES.get(cfg.backbone).cls
    return lambda: cls(spec, cfg.backbone_cfg)


def pretrained(cfg: RunConfig, suite: Any, spec: PolicySpec, log: Callable[[str], None] = print) -> tuple[Any, str]:
    """(path, key) of the backbone pretrained on the suite's source tasks, trained now when not cached."""
    return ensure_pretrained(cfg, suite, spec, backbone_factory(cfg, spec), log)


def make_policy(
    cfg: RunConfig, suite: Any, spec: PolicySpec, labeled_trajs: list, log: Callable[[str], None] = print
) -> tuple[Any, str]:
    """The backbone a cell adapts and its pretraining key ("none" from scratch), built under the
    cell's seed. Pretrained, it keeps the action statistics of its (fully labelled) source data: the
    same robot and action space, and its head's bins keep their meaning. From scratch, q01/q99 come
    from the labelled target actions."""
    torch.manual_seed(cfg.seed)
    backbone = backbone_factory(cfg, spec)()
    if not getattr(backbone, "pretrainable", True):
        return backbone, "remote"  # a served policy: trained wherever it was trained
    if not cfg.pretrain.use:
        backbone.set_action_stats(np.concatenate([tr.actions for tr in labeled_trajs]))
        return backbone, "none"
    path, key = pretrained(cfg, suite, spec, log)
    load_pretrained(backbone, path)
    return backbone, key


def optim_config(cfg: RunConfig) -> OptimConfig:
    t = cfg.train
    return OptimConfig(
        t.lr, t.weight_decay, t.grad_clip, t.steps, cfg.seed, t.schedule, t.warmup_steps, t.optimizer_impl
    )


def apply_peft(cfg: RunConfig, backbone: Any, labeled: LabeledDataset) -> Any:
    """The configured PEFT strategy, applied to ``backbone`` (selective ones look at labelled
    batches from their own sampler); returned for what it chose (``selected`` layers)."""
    strategy = PEFT.get(cfg.peft).cls(cfg.peft_cfg)
    strategy.apply(backbone, BatchSampler(labeled, cfg.train.batch_size, seed=cfg.seed * 1000 + 3).next)
    return strategy


def make_method(cfg: RunConfig, backbone: Any) -> Method:
    """The configured method around ``backbone`` (after :func:`apply_peft`)."""
    return METHODS.get(cfg.method).cls(backbone, cfg.method_cfg, optim_config(cfg))
