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

from harness.api.errors import UsageError
from harness.api.method import Method, OptimConfig
from harness.api.registry import BACKBONES, METHODS, PEFT, SUITES, Registry, load_plugins
from harness.api.specs import PolicySpec
from harness.config import RunConfig
from harness.data.protocol import BatchSampler, LabeledDataset
from harness.training.pretrain import ensure_pretrained, load_pretrained


def _entry(registry: Registry, name: str) -> Any:
    """``registry``'s entry ``name``, the plug-ins loaded first (idempotent), so a caller that never
    ran the CLI (a benchmark, a test) builds the same cell."""
    load_plugins()
    return registry.get(name)


def make_suite(cfg: RunConfig) -> Any:
    """The configured suite (no simulator is loaded until an env is made)."""
    return _entry(SUITES, cfg.suite).cls(cfg.suite_cfg)


def policy_spec(suite: Any, image_size: int) -> PolicySpec:
    """What a policy of ``suite`` observes and outputs: cameras and proprio at ``image_size``, the
    action space, and every instruction (targets, then sources) so ids mean the same in
    pretraining and adaptation."""
    return PolicySpec(suite.obs_spec(image_size), suite.action_spec(), suite.all_instructions())


def backbone_factory(cfg: RunConfig, spec: PolicySpec) -> Callable[[], Any]:
    """A fresh, untrained backbone of the configured kind for ``spec`` on each call."""
    cls = _entry(BACKBONES, cfg.backbone).cls
    return lambda: cls(spec, cfg.backbone_cfg)


def fresh_backbone(cfg: RunConfig, spec: PolicySpec, action_stats: np.ndarray) -> Any:
    """An untrained backbone built under the config's seed, its action normalisation fitted on
    ``action_stats`` (what a benchmark or a from-scratch probe builds without a suite)."""
    torch.manual_seed(cfg.seed)
    backbone = backbone_factory(cfg, spec)()
    backbone.set_action_stats(action_stats)
    return backbone


def pretrained(cfg: RunConfig, suite: Any, spec: PolicySpec, log: Callable[[str], None] = print) -> tuple[Any, str]:
    """(path, key) of the backbone pretrained on the suite's source tasks, trained now when not cached."""

    def trainer(model: Any, optim: OptimConfig) -> Method:  # pretraining is supervised on the sources
        return method_from("supervised", model, None, optim)

    return ensure_pretrained(cfg, suite, spec, backbone_factory(cfg, spec), trainer, log)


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


def synthetic_cell(
    backbone: str,
    method: str = "supervised",
    peft: str = "full",
    *,
    spec: PolicySpec,
    batch: Callable[[Any], dict] | None = None,
    seed: int = 0,
    backbone_overrides: dict[str, Any] | None = None,
    **train: Any,
) -> tuple[Any, dict, RunConfig]:
    """(backbone, batch, config) of a cell on a synthetic ``spec`` without a suite or demonstrations
    (what the benchmarks time): the backbone built under ``seed`` with uniform action statistics in
    [-1, 1], ``batch(backbone)`` drawn (None without ``batch``), the PEFT strategy applied on that
    batch (one that scores layers needs it). ``train`` sets
    ``train.*`` fields (``steps``, ``lr``, ``optimizer_impl``); the method comes from
    :func:`make_method` on the returned config."""
    from harness.config import resolve

    flags = {"backbone.name": backbone, "method.name": method, "peft.name": peft, "seed": seed}
    flags |= {f"backbone.{k}": v for k, v in (backbone_overrides or {}).items()}
    flags |= {f"train.{k}": v for k, v in train.items()}
    cfg = resolve(flags=flags)
    model = fresh_backbone(cfg, spec, np.random.default_rng(0).uniform(-1, 1, (500, spec.action.dim)))
    b = batch(model) if batch is not None else None

    def batches() -> dict:
        if b is None:
            raise UsageError(f"peft {peft} looks at labelled batches: give synthetic_cell a batch")
        return b

    apply_peft(cfg, model, batches)
    return model, b, cfg


def optim_config(cfg: RunConfig) -> OptimConfig:
    t = cfg.train
    return OptimConfig(
        t.lr, t.weight_decay, t.grad_clip, t.steps, cfg.seed, t.schedule, t.warmup_steps, t.optimizer_impl
    )


def apply_peft(cfg: RunConfig, backbone: Any, labeled: LabeledDataset | Callable[[], dict]) -> Any:
    """The configured PEFT strategy, applied to ``backbone`` (selective ones look at labelled
    batches: from their own sampler over ``labeled``, or from ``labeled`` itself when it is a
    callable giving batches); returned for what it chose (``selected`` layers)."""
    strategy = _entry(PEFT, cfg.peft).cls(cfg.peft_cfg)
    batches = (
        labeled if callable(labeled) else BatchSampler(labeled, cfg.train.batch_size, seed=cfg.seed * 1000 + 3).next
    )
    strategy.apply(backbone, batches)
    return strategy


def method_from(name: str, backbone: Any, method_cfg: Any, optim: OptimConfig) -> Method:
    """Method ``name`` around ``backbone``, with its default config when ``method_cfg`` is None."""
    entry = _entry(METHODS, name)  # through the registry: the engine imports no plug-in package
    return entry.cls(backbone, entry.config_cls() if method_cfg is None else method_cfg, optim)


def make_method(cfg: RunConfig, backbone: Any) -> Method:
    """The configured method around ``backbone`` (after :func:`apply_peft`)."""
    return method_from(cfg.method, backbone, cfg.method_cfg, optim_config(cfg))
