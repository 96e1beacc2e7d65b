"""Pretraining a backbone on a suite's source tasks, with every label, cached by content key.

This stands in for the public VLA checkpoints that cannot be downloaded here: the harness trains
the "foundation" policy itself on tasks disjoint from the adaptation targets. The checkpoint is
shared by every cell of that (backbone, suite, config) whatever the cell's seed (pretraining uses
seed 0), as a released checkpoint would be. It is logged to its own MLflow experiment.
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch

from adapters.base import Backbone
from harness import demos
from harness.config import RunConfig
from harness.data import BatchSampler, LabeledDataset
from harness.device import autocast, resolve_device, resolve_precision, to_device
from harness.errors import UsageError
from harness.paths import data_dir, sub
from harness.progress import progress
from harness.specs import PolicySpec
from harness.tracking import Tracker

EXPERIMENT = "vla-harness-pretrain"
PRETRAIN_SEED = 0


def _device_key(cfg: RunConfig) -> dict[str, str]:
    """Device and precision where they change the numbers (not the CPU in fp32: keys stay as they were)."""
    device = resolve_device(cfg.train.device)
    precision = resolve_precision(cfg.train.precision, device)
    return {} if device.type == "cpu" and precision == "fp32" else {"device": device.type, "precision": precision}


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
    cfg: RunConfig, suite, spec: PolicySpec, build: Callable[[], Backbone], log: Callable[[str], None] = print
) -> tuple[Path, str]:
    """Path of the cached pretrained weights (trained now when missing) and their key."""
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
        _pretrain(cfg, suite, spec, build, log, key, path)
    return path, key


def _pretrain(
    cfg: RunConfig,
    suite,
    spec: PolicySpec,
    build: Callable[[], Backbone],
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
    precision = resolve_precision(cfg.train.precision, device)
    model.to(device)
    data = LabeledDataset(trajs, spec.instructions, spec.obs.cameras, model.action_horizon, model.obs_window)
    sampler = BatchSampler(data, cfg.pretrain.batch_size, seed=PRETRAIN_SEED)
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.pretrain.lr, weight_decay=cfg.train.weight_decay)
    tracker = Tracker(data_dir(), experiment=EXPERIMENT)
    tracker.start(
        {"backbone": cfg.backbone, "suite": suite.name, "pretrain_key": key}, f"pretrain-{cfg.backbone}-{suite.name}"
    )
    with tracker.ending():
        tracker.log_params(
            {f"pretrain.{k}": v for k, v in asdict(cfg.pretrain).items()}
            | {"source_tasks": ",".join(t.id for t in sources), "demo_file": str(demo_path)}
        )
        t0, losses = time.time(), []
        model.train()
        with progress(total=cfg.pretrain.steps, desc=f"pretrain {cfg.backbone}") as bar:
            for step in range(1, cfg.pretrain.steps + 1):
                with autocast(device, precision):
                    loss = model.loss(to_device(sampler.next(), device)).mean()
                opt.zero_grad(set_to_none=True)
                loss.backward()
                torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.train.grad_clip)
                opt.step()
                losses.append(float(loss.detach()))
                bar.update(1)
                if step % cfg.train.log_every == 0 or step == cfg.pretrain.steps:
                    tracker.log_metrics({"pretrain/loss": float(np.mean(losses))}, step)
                    losses = []
        tracker.log_metrics(
            {"pretrain_time_s": time.time() - t0} | {f"expert_success/{k}": v for k, v in rates.items()},
            cfg.pretrain.steps,
        )
        from safetensors.torch import save_file

        tmp = path.with_suffix(f".tmp{os.getpid()}")
        save_file({k: v.detach().cpu().contiguous().clone() for k, v in model.state_dict().items()}, str(tmp))
        tmp.replace(path)
        tracker.log_artifacts([(path, None)])


def load_pretrained(model: Backbone, path: Path) -> None:
    from safetensors.torch import load_file

    model.load_state_dict(load_file(str(path)))
