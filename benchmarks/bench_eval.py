"""Evaluation-side speed, as ratios measured in one run on this machine.

- render: dm-control reacher steps/s with the harness's fast render settings vs MuJoCo defaults;
- policy: openvla predictions/s batched over 10 envs vs one env at a time.

Run: .venv/bin/python benchmarks/bench_eval.py
"""

from __future__ import annotations

import time

import numpy as np
import torch

from harness.api.registry import load_plugins
from harness.config import resolve
from harness.experiments import build


def steps_per_second(fast: bool, image_size: int = 64, steps: int = 300) -> float:
    suite = build.make_suite(resolve(flags={"suite.name": "dmc-reacher", "suite.fast_render": fast}))
    env = suite.make_env(suite.tasks()[0], image_size)
    env.reset(options={"init_index": 0})
    t = time.process_time()
    for _ in range(steps):
        env.step(np.zeros(2))
    env.close()
    return steps / (time.process_time() - t)


def predictions_per_second(batch: int, calls: int = 30) -> float:
    cfg = resolve(flags={"suite.name": "dmc-reacher", "backbone.name": "openvla"})
    spec = build.policy_spec(build.make_suite(cfg), 64)
    model = build.backbone_factory(cfg, spec)().eval()
    b = {
        "images": torch.zeros(batch, 1, 64, 64, 3, dtype=torch.uint8),
        "state": torch.zeros(batch, 6),
        "instruction": torch.zeros(batch, dtype=torch.long),
    }
    t = time.process_time()
    for _ in range(calls):
        model.predict(b)
    return calls * batch / (time.process_time() - t)


if __name__ == "__main__":
    load_plugins()
    torch.set_num_threads(1)
    fast, default = steps_per_second(True), steps_per_second(False)
    print(f"render  fast {fast:7.1f} steps/CPU-s  default {default:7.1f}  ratio {fast / default:.2f}x")
    one, ten = predictions_per_second(1), predictions_per_second(10)
    print(f"policy  batched(10) {ten:7.1f} pred/CPU-s  single {one:7.1f}  ratio {ten / one:.2f}x")
