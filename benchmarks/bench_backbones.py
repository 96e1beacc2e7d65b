"""Per backbone and per PEFT strategy: training samples/s and inference latency; and the harness's
training loop against a bare forward/backward/step loop on the same model and batches.
Ratios are measured in one run on this machine.

Run: .venv/bin/python benchmarks/bench_backbones.py [--steps 20] [--device cpu|cuda|cuda:N] [--only NAME,...]
On a CUDA device it also reports the peak GPU memory of each training loop.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from harness.api.registry import BACKBONES, PEFT, load_plugins
from harness.api.specs import ActionSpec, ObsSpec, PolicySpec
from harness.device import resolve_device, to_device
from methods.base import OptimConfig
from methods.supervised import Supervised

SPEC = PolicySpec(
    ObsSpec(("fixed",), 64, 6), ActionSpec(2, (-1.0, -1.0), (1.0, 1.0)), tuple(f"instruction {i}" for i in range(8))
)


def model(name: str, peft: str = "full", device: str = "cpu", **trunk):
    torch.manual_seed(0)
    entry = BACKBONES.get(name)
    m = entry.cls(SPEC, entry.config_cls(**trunk))
    m.set_action_stats(np.random.default_rng(0).uniform(-1, 1, (500, 2)))
    b = batch(m)
    strategy = PEFT.get(peft)
    strategy.cls(strategy.config_cls()).apply(m, lambda: b)
    dev = torch.device(device)
    return m.to(dev), to_device(b, dev)


def batch(m, n: int = 32) -> dict:
    g = torch.Generator().manual_seed(0)
    images = torch.randint(0, 255, (n, 1, 64, 64, 3), dtype=torch.uint8, generator=g)
    return {
        "images": images,
        "next_images": images,
        "state": torch.randn(n, 6, generator=g),
        "instruction": torch.randint(0, 8, (n,), generator=g),
        "actions": torch.rand(n, m.action_horizon, 2, generator=g) * 2 - 1,
        "action_mask": torch.ones(n, m.action_horizon, dtype=torch.bool),
    }


def _sync() -> None:
    """Wait for queued GPU work, so a timing covers it (nothing on the CPU)."""
    if torch.cuda.is_available():
        torch.cuda.synchronize()


def bare_loop(m, b, steps: int, opt=None) -> float:
    opt = opt or torch.optim.AdamW([p for p in m.parameters() if p.requires_grad], lr=1e-4)
    _sync()
    t = time.perf_counter()
    for _ in range(steps):
        loss = m.loss(b).mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
    _sync()
    return (time.perf_counter() - t) / steps


def harness_loop(method, b, steps: int) -> float:
    _sync()
    t = time.perf_counter()
    for s in range(steps):
        method.train_step(b, None, s)
    _sync()
    return (time.perf_counter() - t) / steps


def overhead(m, b, steps: int, repeats: int = 3) -> tuple[float, float]:
    """Best of ``repeats`` interleaved timings of the bare loop and of the harness's ``supervised``
    step (the method's optimiser, gradient clipping, logging scalars), both warmed up first."""
    opt = torch.optim.AdamW([p for p in m.parameters() if p.requires_grad], lr=1e-4)
    method = Supervised(m, Supervised.Config(), OptimConfig(lr=1e-4, total_steps=steps))
    bare_loop(m, b, 2, opt)
    harness_loop(method, b, 2)
    bare, ours = [], []
    for _ in range(repeats):
        bare.append(bare_loop(m, b, steps, opt))
        ours.append(harness_loop(method, b, steps))
    return min(bare), min(ours)


def latency(m, b, calls: int = 10) -> float:
    obs = {k: b[k][:1] for k in ("images", "state", "instruction")}
    m.eval()
    _sync()
    t = time.perf_counter()
    for _ in range(calls):
        m.predict(obs)
    _sync()
    m.train()
    return (time.perf_counter() - t) / calls


if __name__ == "__main__":
    p = argparse.ArgumentParser()
    p.add_argument("--steps", type=int, default=20)
    p.add_argument("--device", default="cpu", help="auto | cpu | cuda | cuda:N")
    p.add_argument("--only", help="comma-separated backbones (default: all)")
    args = p.parse_args()
    load_plugins()
    torch.set_num_threads(2)
    device = resolve_device(args.device)
    cuda = device.type == "cuda"
    print(f"device: {device}" + (f" ({torch.cuda.get_device_name(device)})" if cuda else ""))
    print(
        f"{'backbone':<12} {'peft / trunk':<22} {'trainable':>10} {'model MB':>9} {'samples/s':>10} "
        f"{'latency ms':>11} {'harness/bare':>13}" + (f" {'peak GPU MB':>12}" if cuda else "")
    )
    trainable = [n for n in BACKBONES.names() if not getattr(BACKBONES.get(n).cls, "evaluation_only", False)]
    names = args.only.split(",") if args.only else trainable  # not `remote`: a server elsewhere
    rows = [
        (name, peft, {}) for name in names for peft in PEFT.names() if peft in BACKBONES.get(name).cls.supported_peft()
    ]
    if not args.only:
        rows += [
            ("openvla", "full", {"vision": "mobilenet-v2"}),
            ("openvla", "full", {"language": "minilm"}),
            ("octo", "full", {"obs_window": 2}),
        ]
    for name, peft, trunk in rows:
        m, b = model(name, peft, str(device), **trunk)
        if cuda:
            torch.cuda.synchronize(device)
            torch.cuda.reset_peak_memory_stats(device)
        lat = latency(m, b)
        if peft == "full" and not trunk:
            bare, ours = overhead(m, b, args.steps)
            ratio = f"{ours / bare:.2f}x"
        else:
            bare_loop(m, b, 2)  # warm up
            bare, ratio = bare_loop(m, b, args.steps), "-"
        label = peft + "".join(f" {k}={v}" for k, v in trunk.items())
        peak = f" {torch.cuda.max_memory_allocated(device) / 2**20:>12.1f}" if cuda else ""
        print(
            f"{name:<12} {label:<22} {m.num_trainable():>10} {m.model_bytes() / 2**20:>9.2f} {32 / bare:>10.1f} "
            f"{1000 * lat:>11.1f} {ratio:>13}{peak}",
            flush=True,
        )
