"""Pretraining a backbone on a suite's source tasks, with every label, cached by content key.

This stands in for the public VLA checkpoints that cannot be downloaded here: the harness trains
the "foundation" policy itself on tasks disjoint from the adaptation targets. The checkpoint is
shared by every cell of that (backbone, suite, config) whatever the cell's seed (pretraining uses
seed 0), as a released checkpoint would be. It is logged to its own MLflow experiment.
"""

from __future__ import annotations

import hashlib
import json
import shutil
import time
from collections.abc import Callable
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np
import torch

from harness.api.backbone import Backbone
from harness.api.errors import UsageError
from harness.api.method import Method, OptimConfig
from harness.api.paths import data_dir, sub
from harness.api.specs import PolicySpec
from harness.config import RunConfig
from harness.data import demos
from harness.data.protocol import BatchSampler, LabeledDataset
from harness.device import resolve_device, resolve_precision
from harness.tracking.store import Tracker
from harness.training.loop import train

EXPERIMENT = "vla-harness-pretrain"
PRETRAIN_SEED = 0


def _device_key(cfg: RunConfig) -> dict[str, str]:
    """Device and precision where they change the numbers (not the CPU in fp32: keys stay as they were)."""
    device = resolve_device(cfg.train.device)
    precision = resolve_precision(cfg.train.precision, device)
    key = {} if device.type == "cpu" and precision == "fp32" else {"device": device.type, "precision": precision}
    if cfg.train.cpu_kernels != "native":  # other kernels, other weights; native keeps the keys it had
        key["cpu_kernels"] = cfg.train.cpu_kernels
    return key


def pretrain_key(cfg: RunConfig, suite, spec: PolicySpec) -> str:
    blob = json.dumps(
        {
            "backbone": cfg.backbone,
            "backbone_cfg": asdict(cfg.backbone_cfg),
            "suite": suite.name,
            "suite_cfg": suite.config_key(suite.source_tasks()),
            "source": [[t.id, t.instruction, t.params] for t in suite.source_tasks()],
            "instructions": spec.instructions,
            "image_size": cfg.data.image_size,
            "pretrain": asdict(cfg.pretrain),
            "expert": suite.expert_version,
            "observation": suite.observation_version,
            "seed": PRETRAIN_SEED,
            **_device_key(cfg),
        },
        sort_keys=True,
        default=str,
    )
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def ensure_pretrained(
    cfg: RunConfig,
    suite,
    spec: PolicySpec,
    build: Callable[[], Backbone],
    trainer: Callable[[Backbone, OptimConfig], Method],
    log: Callable[[str], None] = print,
) -> tuple[Path, str]:
    """Path of the cached pretrained weights (trained now when missing) and their key. ``build``
    makes the fresh backbone and ``trainer`` the method that pretrains it (``supervised``: both
    come from ``harness.experiments.build``, the one place that constructs a cell's pieces)."""
    sources = suite.source_tasks()
    if not sources:
        raise UsageError(f"suite {suite.name} defines no source tasks to pretrain on; set pretrain.use=false")
    key = pretrain_key(cfg, suite, spec)
    path = sub("pretrained") / cfg.backbone / suite.name / f"{key}.safetensors"
    path.parent.mkdir(parents=True, exist_ok=True)
    from filelock import FileLock

    # Cells started together wait for one of them to pretrain instead of all pretraining at once.
    with FileLock(str(path) + ".lock"):
        if path.exists():
            log(f"pretrained: cached {cfg.backbone} on {suite.name} source tasks ({path})")
            return path, key
        _pretrain(cfg, suite, spec, build, trainer, log, key, path)
    return path, key


def _pretrain(
    cfg: RunConfig,
    suite,
    spec: PolicySpec,
    build: Callable[[], Backbone],
    trainer: Callable[[Backbone, OptimConfig], Method],
    log: Callable[[str], None],
    key: str,
    path: Path,
) -> None:
    sources = suite.source_tasks()
    log(
        f"pretrained: no checkpoint for {cfg.backbone} on {suite.name} yet; pretraining it on "
        f"{len(sources)} source tasks ({cfg.pretrain.steps} steps); later cells reuse it"
    )
    trajs, rates, demo_path = demos.build_or_load(
        suite,
        sources,
        cfg.pretrain.demos_per_task,
        cfg.data.image_size,
        sub("demos"),
        log=log,
        workers=cfg.data.workers,
    )
    torch.manual_seed(PRETRAIN_SEED)
    model = build()
    model.set_action_stats(np.concatenate([tr.actions for tr in trajs]))
    device = resolve_device(cfg.train.device)
    data = LabeledDataset(trajs, spec.instructions, spec.obs.cameras, model.action_horizon, model.obs_window)
    sampler = BatchSampler(data, cfg.pretrain.batch_size, seed=PRETRAIN_SEED)
    # Pretraining is `supervised` with every label, at the pretraining sizes, through the cells'
    # training loop: it logs and checkpoints the same way, and an interrupted pretraining resumes.
    tc = replace(
        cfg.train,
        steps=cfg.pretrain.steps,
        batch_size=cfg.pretrain.batch_size,
        lr=cfg.pretrain.lr,
        schedule="constant",
        warmup_steps=0,
        augment_shift=0,
        val_every=None,
    )
    optim = OptimConfig(tc.lr, tc.weight_decay, tc.grad_clip, tc.steps, PRETRAIN_SEED)
    method = trainer(model, optim).to(device)
    ckpt_dir = sub("checkpoints") / "pretrain" / cfg.backbone / suite.name / key
    tracker = Tracker(data_dir(), experiment=EXPERIMENT)
    tracker.start(
        {"backbone": cfg.backbone, "suite": suite.name, "pretrain_key": key}, f"pretrain-{cfg.backbone}-{suite.name}"
    )
    with tracker.ending():
        tracker.log_params(
            {f"pretrain.{k}": v for k, v in asdict(cfg.pretrain).items()}
            | {"source_tasks": ",".join(t.id for t in sources), "demo_file": str(demo_path)}
        )
        t0 = time.time()
        train(method, sampler, None, tc, tracker, ckpt_dir, log, desc=f"pretrain {cfg.backbone}")
        tracker.log_metrics(
            {"pretrain_time_s": time.time() - t0} | {f"expert_success/{k}": v for k, v in rates.items()},
            cfg.pretrain.steps,
        )
        from safetensors.torch import save_file

        from harness.api.files import write_atomically

        weights = {k: v.detach().cpu().contiguous().clone() for k, v in model.state_dict().items()}
        write_atomically(path, lambda tmp: save_file(weights, str(tmp)))
        tracker.log_artifacts([(path, None)])
    shutil.rmtree(ckpt_dir, ignore_errors=True)  # the weights are cached: nothing left to resume


def load_pretrained(model: Backbone, path: Path) -> None:
    from safetensors.torch import load_file

    model.load_state_dict(load_file(str(path)))
