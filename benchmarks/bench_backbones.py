"""Per backbone and per PEFT strategy: training samples/s and inference latency; and the harness's
training loop against a bare forward/backward/step loop on the same model and batches.
Ratios are measured in one run on this machine.

Run: .venv/bin/python benchmarks/bench_backbones.py [--steps 20] [--device cpu|cuda|cuda:N] [--only NAME,...]
     .venv/bin/python benchmarks/bench_backbones.py --levers [--only NAME,...]: each speed lever's ratio
On a CUDA device it also reports the peak GPU memory of each training loop.
"""

from __future__ import annotations

import argparse
import time

import torch

from harness.api.method import Method, OptimConfig
from harness.api.registry import BACKBONES, PEFT, load_plugins
from harness.api.specs import ActionSpec, ObsSpec, PolicySpec
from harness.device import autocast, model_device, resolve_device, to_device
from harness.experiments import build

SPEC = PolicySpec(
    ObsSpec(("fixed",), 64, 6), ActionSpec(2, (-1.0, -1.0), (1.0, 1.0)), tuple(f"instruction {i}" for i in range(8))
)


def model(name: str, peft: str = "full", device: str = "cpu", **trunk):
    """Backbone ``name`` (its config fields overridden by ``trunk``) with ``peft`` applied, and a
    batch, built as a cell builds them (``harness.experiments.build``) on the synthetic spec."""
    m, b, _ = build.synthetic_cell(name, peft=peft, spec=SPEC, batch=batch, backbone_overrides=trunk)
    dev = torch.device(device)
    return m.to(dev), to_device(b, dev)


def supervised(m, steps: int, impl: str = "auto") -> Method:
    """The harness's ``supervised`` method around ``m`` (through the registry, as a cell builds it)."""
    return build.method_from("supervised", m, None, OptimConfig(lr=1e-4, total_steps=steps, impl=impl))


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


def harness_loop(method, b, steps: int, precision: str = "fp32") -> float:
    """Seconds per step of ``method``'s training step, under the training loop's autocast context."""
    ctx = autocast(model_device(method.student), precision)
    _sync()
    t = time.perf_counter()
    for s in range(steps):
        with ctx:
            method.train_step(b, None, s)
    _sync()
    return (time.perf_counter() - t) / steps


def overhead(m, b, steps: int, repeats: int = 3) -> tuple[float, float]:
    """Best of ``repeats`` interleaved timings of the bare loop and of the harness's ``supervised``
    step (the method's optimiser, gradient clipping, logging scalars), both warmed up first."""
    opt = torch.optim.AdamW([p for p in m.parameters() if p.requires_grad], lr=1e-4)
    method = supervised(m, steps)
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


LEVERS = ("loop", "auto", "fused", "channels_last", "compile", "bf16")


def lever_method(name: str, lever: str) -> tuple[Method, dict]:
    """The harness's supervised step on ``name`` with one speed lever: an AdamW implementation
    (``loop``, ``auto``: the default, ``fused``), the model in ``channels_last``, its trunk (or, on
    a backbone without one, each top-level module) under ``torch.compile``, or ``bf16`` (the step
    under bf16 autocast, ``train.precision=bf16``: pays only on a CPU with bf16 units)."""
    m, b = model(name)
    if lever == "channels_last":
        m.to(memory_format=torch.channels_last)
    if lever == "compile":
        for part in [m.trunk] if hasattr(m, "trunk") else list(m.children()):
            part.compile()
    impl = lever if lever in ("loop", "auto", "fused") else "auto"
    return supervised(m, 10**6, impl), b


def lever_times(name: str, steps: int, repeats: int = 3, levers: tuple[str, ...] = LEVERS) -> dict[str, float]:
    """Best of ``repeats`` seconds per training step with each lever, the levers taking turns (a
    shared VM drifts; turns put every lever under the same drift). Compilation is warmed up first."""
    built = {lever: lever_method(name, lever) for lever in levers}
    precision = {lever: "bf16" if lever == "bf16" else "fp32" for lever in levers}
    for lever, (method, b) in built.items():
        harness_loop(method, b, 3, precision[lever])  # compiles, and warms the allocator
    times: dict[str, list[float]] = {lever: [] for lever in levers}
    for _ in range(repeats):
        for lever, (method, b) in built.items():
            times[lever].append(harness_loop(method, b, steps, precision[lever]))
    return {lever: min(v) for lever, v in times.items()}


def predict_times(name: str, calls: int, repeats: int = 3, batch_size: int = 10) -> dict[str, float]:
    """Seconds per batched ``predict`` (an evaluation step's policy call) under ``torch.no_grad``
    (as evaluation runs today) and under ``torch.inference_mode``, taking turns."""
    m, b = model(name)
    m.eval()
    obs = {k: b[k][:batch_size] for k in ("images", "state", "instruction")}
    modes = {"no_grad": torch.no_grad, "inference_mode": torch.inference_mode}
    times: dict[str, list[float]] = {k: [] for k in modes}
    for _ in range(repeats + 1):
        for k, ctx in modes.items():
            t = time.perf_counter()
            for _ in range(calls):
                with ctx():
                    m.predict(obs, with_confidence=False)
            times[k].append((time.perf_counter() - t) / calls)
    return {k: min(v[1:]) for k, v in times.items()}  # the first round warms up


def print_levers(names: list[str], steps: int) -> None:
    print(f"{'backbone':<12} " + " ".join(f"{lever:>14}" for lever in LEVERS) + f" {'inference_mode':>15}")
    for name in names:
        t = lever_times(name, steps)
        p = predict_times(name, steps)
        ratios = " ".join(f"{t['loop'] / t[lever]:>13.2f}x" for lever in LEVERS)
        print(f"{name:<12} {ratios} {p['no_grad'] / p['inference_mode']:>14.2f}x", flush=True)
    print("training steps/s relative to `loop` (torch's per-tensor AdamW, what cells ran before); the last column:")
    print("evaluation predict (batch 10) under no_grad / under inference_mode. Higher is faster.")


if __name__ == "__main__":
    p = argparse.ArgumentParser()
    p.add_argument("--steps", type=int, default=20)
    p.add_argument("--device", default="cpu", help="auto | cpu | cuda | cuda:N")
    p.add_argument("--only", help="comma-separated backbones (default: all)")
    p.add_argument("--levers", action="store_true", help="the speed levers' ratios per backbone (CPU)")
    args = p.parse_args()
    load_plugins()
    torch.set_num_threads(2)
    if args.levers:
        trainable = [n for n in BACKBONES.names() if not getattr(BACKBONES.get(n).cls, "evaluation_only", False)]
        print_levers(args.only.split(",") if args.only else trainable, args.steps)
        raise SystemExit(0)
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
