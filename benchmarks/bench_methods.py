"""Training cost of each method against `supervised`, same backbone and batches, one run.

- step: the method's last-stage step (every stage fraction set to 0), per step;
- cell: a whole training schedule of ``--steps`` steps with the method's own stage fractions
  (SemiVLA's supervised warm-up, its stage 2 and 3), which is what a cell's training time follows.

SemiVLA runs with ``tau_r = 0`` (every frame accepted): its cost grows with its acceptance (the
distillation pass skips rejected frames), so this is its upper bound; a real cell's
``train_time_s`` against supervised's is the measured ratio.

Run: .venv/bin/python benchmarks/bench_methods.py [--steps 30] [--image-size 64] [--device cpu|cuda|cuda:N]
(on a CUDA device the peak GPU memory of each method's last-stage steps is reported too)
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from harness.api.registry import BACKBONES, METHODS, load_plugins
from harness.api.specs import ActionSpec, ObsSpec, PolicySpec
from harness.device import resolve_device, to_device
from methods.base import OptimConfig


def batch(n: int, size: int, g: torch.Generator, labeled: bool) -> dict:
    images = torch.randint(0, 255, (n, 1, size, size, 3), dtype=torch.uint8, generator=g)
    state = torch.randn(n, 6, generator=g)
    out = {
        "images": images,
        "next_images": torch.roll(images, 1, 0),
        "state": state,
        "next_state": torch.roll(state, 1, 0),
        "instruction": torch.randint(0, 8, (n,), generator=g),
    }
    if labeled:
        out["actions"] = torch.rand(n, 1, 2, generator=g) * 2 - 1
        out["action_mask"] = torch.ones(n, 1, dtype=torch.bool)
    return out


DEVICE = torch.device("cpu")  # set from --device


def _sync() -> None:
    if DEVICE.type == "cuda":
        torch.cuda.synchronize(DEVICE)


def make(method_name: str, backbone: str, steps: int, size: int, last_stage: bool):
    torch.manual_seed(0)
    spec = PolicySpec(
        ObsSpec(("fixed",), size, 6),
        ActionSpec(2, (-1.0, -1.0), (1.0, 1.0)),
        tuple(f"instruction {i}" for i in range(8)),
    )
    entry = BACKBONES.get(backbone)
    model = entry.cls(spec, entry.config_cls())
    model.set_action_stats(np.random.default_rng(0).uniform(-1, 1, (500, 2)))
    m_entry = METHODS.get(method_name)
    cfg = m_entry.config_cls()
    for field in ("warmup_fraction", "bpa_start_fraction"):  # the full (last-stage) step
        if last_stage and hasattr(cfg, field):
            setattr(cfg, field, 0.0)
    if hasattr(cfg, "tau_r"):
        # SemiVLA's distillation pass sees only accepted frames, and on these random frames it
        # would accept few: with tau_r = 0 it accepts every frame, the most a step can cost.
        cfg.tau_r = 0.0
    return m_entry.cls(model, cfg, OptimConfig(total_steps=steps)).to(DEVICE)


def _batches(size: int) -> tuple[list[dict], list[dict]]:
    g = torch.Generator().manual_seed(0)
    return (
        [to_device(batch(32, size, g, True), DEVICE) for _ in range(4)],
        [to_device(batch(32, size, g, False), DEVICE) for _ in range(4)],
    )


def step_time(method_name: str, backbone: str, steps: int, size: int, repeats: int = 3) -> float:
    """Seconds per last-stage step, best of ``repeats``."""
    method = make(method_name, backbone, steps, size, last_stage=True)
    lab, unl = _batches(size)
    method.train_step(lab[0], unl[0], 0)  # warm caches
    best = float("inf")
    for _ in range(repeats):  # best of a few: this machine's timings scatter by 10-20% run to run
        _sync()
        t = time.perf_counter()
        for s in range(1, steps + 1):
            method.train_step(lab[s % 4], unl[s % 4] if method.uses_unlabeled else None, s)
        _sync()
        best = min(best, (time.perf_counter() - t) / steps)
    return best


def cell_time(method_name: str, backbone: str, steps: int, size: int, repeats: int = 3) -> float:
    """Seconds for a whole ``steps``-step schedule with the method's own stages, best of ``repeats``
    (a fresh method each time: the stages run from step 0)."""
    lab, unl = _batches(size)
    make(method_name, backbone, steps, size, last_stage=False).train_step(lab[0], None, 0)  # warm caches
    best = float("inf")
    for _ in range(repeats):
        method = make(method_name, backbone, steps, size, last_stage=False)
        _sync()
        t = time.perf_counter()
        for s in range(steps):
            method.train_step(lab[s % 4], unl[s % 4] if method.uses_unlabeled else None, s)
        _sync()
        best = min(best, time.perf_counter() - t)
    return best


if __name__ == "__main__":
    p = argparse.ArgumentParser()
    p.add_argument("--steps", type=int, default=30)
    p.add_argument("--image-size", type=int, default=64)
    p.add_argument("--backbone", default="openvla")
    p.add_argument("--device", default="cpu", help="auto | cpu | cuda | cuda:N")
    args = p.parse_args()
    load_plugins()
    torch.set_num_threads(2)
    DEVICE = resolve_device(args.device)
    cuda = DEVICE.type == "cuda"
    print(f"device: {DEVICE}" + (f" ({torch.cuda.get_device_name(DEVICE)})" if cuda else ""))
    base = step_time("supervised", args.backbone, args.steps, args.image_size)
    base_cell = cell_time("supervised", args.backbone, args.steps, args.image_size)
    print(f"{'method':<14} {'last-stage step':>16} {'step ratio':>10} {'cell ratio':>10}")
    print(f"{'supervised':<14} {1000 * base:13.1f} ms {1.0:9.2f}x {1.0:9.2f}x")
    for name in METHODS.names():
        if name == "supervised" or not METHODS.get(name).cls.trains:
            continue
        if cuda:
            torch.cuda.reset_peak_memory_stats(DEVICE)
        t = step_time(name, args.backbone, args.steps, args.image_size)
        peak = f"  peak GPU {torch.cuda.max_memory_allocated(DEVICE) / 2**20:.0f} MB" if cuda else ""
        c = cell_time(name, args.backbone, args.steps, args.image_size)
        print(f"{name:<14} {1000 * t:13.1f} ms {t / base:9.2f}x {c / base_cell:9.2f}x{peak}", flush=True)
