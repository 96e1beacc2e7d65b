"""What ``train.cpu_kernels=portable`` costs: a training step per backbone with the kernels this CPU
picks (native) and with the portable ones (harness/kernels.py), as samples/s and their ratio.

Each setting has to be in the environment before torch loads, so every measurement runs in its own
process; the two settings alternate per backbone, so load on the machine hits both alike.

Run: .venv/bin/python benchmarks/bench_kernels.py [--steps 20] [--only openvla,...]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent


def _child(name: str, steps: int) -> None:
    import torch

    sys.path.insert(0, str(HERE))
    import bench_backbones

    from harness.api.registry import load_plugins

    load_plugins()
    torch.set_num_threads(2)
    m, b = bench_backbones.model(name)
    bench_backbones.bare_loop(m, b, 2)  # warm up
    seconds = min(bench_backbones.bare_loop(m, b, steps) for _ in range(2))
    print(json.dumps({"capability": torch.backends.cpu.get_cpu_capability(), "step_s": seconds}))


def measure(name: str, kernels: str, steps: int) -> dict:
    """One backbone's training step time under ``kernels`` (native | portable), in a fresh process."""
    from harness.kernels import PORTABLE_ENV

    env = dict(os.environ)
    for key in PORTABLE_ENV:
        env.pop(key, None)
    if kernels == "portable":
        env.update(PORTABLE_ENV)
    out = subprocess.run(
        [sys.executable, str(Path(__file__)), "--child", name, "--steps", str(steps)],
        capture_output=True,
        text=True,
        env=env,
        check=True,
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


if __name__ == "__main__":
    p = argparse.ArgumentParser()
    p.add_argument("--steps", type=int, default=20)
    p.add_argument("--only", help="comma-separated backbones (default: all)")
    p.add_argument("--child", help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.child:
        _child(args.child, args.steps)
        sys.exit(0)
    from harness.api.registry import BACKBONES, load_plugins

    load_plugins()
    trainable = [n for n in BACKBONES.names() if not getattr(BACKBONES.get(n).cls, "evaluation_only", False)]
    names = args.only.split(",") if args.only else trainable  # not `remote`: a server elsewhere
    print(f"{'backbone':<12} {'native':>22} {'portable':>22} {'portable/native':>16}")
    for name in names:
        nat, port = measure(name, "native", args.steps), measure(name, "portable", args.steps)
        print(
            f"{name:<12} {32 / nat['step_s']:>9.1f} samples/s {nat['capability']:>7}  "
            f"{32 / port['step_s']:>9.1f} samples/s {port['capability']:>7}  {nat['step_s'] / port['step_s']:>15.2f}x",
            flush=True,
        )
