"""What evaluating over openpi's websocket protocol costs: closed-loop rollout steps per second of one
openvla policy on dmc-reacher at the default evaluation settings (10 envs at once, 2 env workers),
in-process against the same policy behind ``harness serve`` on loopback, with one batched request
per control step and with one request per env (what an openpi server takes). Wall time, since the
server is another process; the settings alternate, so load on the machine hits them alike.

Run: .venv/bin/python benchmarks/bench_remote.py [--episodes 20] [--steps 50] [--repeats 2]
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch

REPO = Path(__file__).resolve().parent.parent


def policy_folder(out: Path, profile: str = "default") -> tuple[object, Path]:
    """A (freshly initialised) openvla policy for dmc-reacher as a run's artifacts: config.json and
    policy.safetensors, what ``harness serve`` reads. Returns (config, folder)."""
    from safetensors.torch import save_file

    from harness.config import resolve
    from harness.experiments.build import backbone_factory, make_suite, policy_spec

    cfg = resolve(profile=profile, flags={"suite.name": "dmc-reacher", "backbone.name": "openvla"})
    spec = policy_spec(make_suite(cfg), cfg.data.image_size)
    torch.manual_seed(0)
    backbone = backbone_factory(cfg, spec)()
    out.mkdir(parents=True, exist_ok=True)
    (out / "config.json").write_text(json.dumps({"config": cfg.to_dict()}, default=str))
    save_file({k: v.contiguous() for k, v in backbone.state_dict().items()}, str(out / "policy.safetensors"))
    return cfg, out


@contextlib.contextmanager
def served(folder: Path):
    """``harness serve folder`` on a free loopback port; yields its ws:// url."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    proc = subprocess.Popen(
        [sys.executable, "-m", "harness.cli", "serve", str(folder), "--port", str(port)],
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env=dict(os.environ),
    )
    try:
        for line in proc.stdout:
            if line.startswith("serving "):
                break
        else:
            raise RuntimeError("harness serve did not start")
        yield f"ws://127.0.0.1:{port}"
    finally:
        proc.terminate()
        proc.wait(timeout=30)


def steps_per_second(policy, cfg, episodes: int, max_steps: int) -> float:
    """Closed-loop env steps per wall second of ``policy`` over ``episodes`` episodes of ``max_steps``."""
    from harness.evaluation.closed_loop import evaluate
    from harness.experiments.build import make_suite, policy_spec

    suite = make_suite(cfg)
    tasks = suite.tasks()
    per_task = max(1, episodes // len(tasks))
    t = time.perf_counter()
    records = evaluate(
        policy,
        suite,
        tasks,
        policy_spec(suite, cfg.data.image_size),
        episodes_per_task=per_task,
        parallel_envs=cfg.eval.parallel_envs,
        workers=cfg.eval.workers,
        image_size=cfg.data.image_size,
        max_episode_steps=max_steps,
    )
    return sum(r.steps for r in records) / (time.perf_counter() - t)


def measure(episodes: int, max_steps: int, repeats: int, profile: str = "default") -> dict[str, float]:
    """Steps/s in-process, remote batched and remote one request per env (best of ``repeats``)."""
    from harness.config import resolve
    from harness.experiments import build
    from harness.serving.policy import ServedPolicy

    def remote(url: str, batched: str):
        remote_cfg = resolve(
            flags={
                "method.name": "zero-shot",
                "backbone.name": "remote",
                "backbone.url": url,
                "backbone.batched": batched,
            }
        )
        return build.backbone_factory(remote_cfg, local.spec)()

    with tempfile.TemporaryDirectory() as tmp:
        cfg, folder = policy_folder(Path(tmp) / "policy", profile)
        local = ServedPolicy.load(str(folder))
        torch.set_num_threads(cfg.train.threads)
        rates: dict[str, list[float]] = {"in-process": [], "remote, batched": [], "remote, per env": []}
        with served(folder) as url:
            remote = {"remote, batched": remote(url, "on"), "remote, per env": remote(url, "off")}
            for _ in range(repeats):
                rates["in-process"].append(steps_per_second(local.backbone, cfg, episodes, max_steps))
                for name, policy in remote.items():
                    rates[name].append(steps_per_second(policy, cfg, episodes, max_steps))
        return {name: max(v) for name, v in rates.items()}


if __name__ == "__main__":
    p = argparse.ArgumentParser()
    p.add_argument("--episodes", type=int, default=20)
    p.add_argument("--steps", type=int, default=50, help="steps per episode")
    p.add_argument("--repeats", type=int, default=2)
    args = p.parse_args()
    from harness.api.registry import load_plugins

    load_plugins()
    rates = measure(args.episodes, args.steps, args.repeats)
    base = rates["in-process"]
    for name, rate in rates.items():
        print(f"{name:16s} {rate:7.1f} steps/s   time per step {base / rate:.2f}x in-process")
