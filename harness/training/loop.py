"""The one training loop: a cell's adaptation and a backbone's pretraining both run through it, so
both log, checkpoint and resume the same way."""

from __future__ import annotations

import time
from collections import defaultdict
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

from harness import faults
from harness.api.method import Method
from harness.config import TrainConfig
from harness.data.protocol import BatchSampler
from harness.device import autocast, model_device, resolve_precision, to_device
from harness.progress import progress
from harness.tracking.store import Tracker
from harness.training import checkpoint


def train(
    method: Method,
    lab: BatchSampler,
    unl: BatchSampler | None,
    t: TrainConfig,
    tracker: Tracker,
    ckpt_dir: Path,
    log: Callable[[str], None],
    diagnose: Callable | None = None,
    validate: Callable | None = None,
    desc: str = "train",
) -> float:
    """``t.steps`` method steps on batches from ``lab`` (and ``unl``), logging window means every
    ``t.log_every`` steps; checkpoints every ``t.checkpoint_every`` steps into ``ckpt_dir`` and
    resumes exactly from the newest readable one found there.

    Returns the seconds spent training over every attempt: the checkpoint carries the seconds
    before it, so a resumed run reports its whole training time, not only its last attempt's
    (and never the hours it lay interrupted)."""
    window: dict[str, list[float]] = defaultdict(list)
    step = 0
    before = 0.0  # training seconds of earlier attempts, up to their last checkpoint
    started = time.time()
    state = checkpoint.load(ckpt_dir, log)
    if state is not None:
        method.load_state_dict(state["method"])
        lab.load_state_dict(state["lab_sampler"])
        if unl is not None:
            unl.load_state_dict(state["unl_sampler"])
        torch.set_rng_state(state["torch_rng"])
        window = defaultdict(list, state["window"])
        step = state["step"]
        before = float(state.get("seconds", 0.0))  # checkpoints of older versions lack it
        log(f"resume: continuing from the checkpoint at step {step}")
    if not method.trains:
        return before + time.time() - started
    device = model_device(method.student)
    precision = resolve_precision(t.precision, device)
    with progress(total=t.steps, desc=desc) as bar:
        bar.update(step)
        while step < t.steps:
            labeled = to_device(lab.next(), device)
            unlabeled = to_device(unl.next(), device) if unl is not None else None
            with autocast(device, precision):
                scalars = method.train_step(labeled, unlabeled, step)
            for k, v in scalars.items():
                window[k].append(v)
            step += 1
            bar.update(1)
            if step % t.log_every == 0 or step == t.steps:
                # names with a namespace (reliability/vl, bpa/rho_sem ...) are logged as they are
                means = {(k if "/" in k else f"train/{k}"): float(np.mean(v)) for k, v in window.items()}
                tracker.log_metrics(means, step)
                bar.set_postfix(loss=f"{means.get('train/loss', float('nan')):.3f}", refresh=False)
                window.clear()
            every = t.diagnose_every or t.checkpoint_every
            if diagnose is not None and step % every == 0 and step < t.steps:
                tracker.log_metrics(diagnose(method), step)  # the final step is diagnosed after training
            if validate is not None and step % t.val_every == 0:
                scores = validate(method)
                method.student.train()
                tracker.log_metrics(scores, step)
                log(f"step {step}: validation success {100 * scores['val/success_mean']:.1f}%")
            if step % t.checkpoint_every == 0 or step == t.steps:
                checkpoint.save(
                    {
                        "step": step,
                        "method": method.state_dict(),
                        "lab_sampler": lab.state_dict(),
                        "unl_sampler": unl.state_dict() if unl is not None else None,
                        "torch_rng": torch.get_rng_state(),
                        "window": {k: [float(x) for x in v] for k, v in window.items()},
                        "seconds": before + time.time() - started,
                    },
                    ckpt_dir,
                )
                tracker.flush()  # what is logged never runs ahead of the last checkpoint
            if step < t.steps:
                faults.interrupt_at("step", step)  # tests and check-plugin only (HARNESS_INTERRUPT_AFTER_STEP)
                faults.pause_at("step", step)  # tests only (HARNESS_PAUSE_AFTER_STEP)
    return before + time.time() - started
