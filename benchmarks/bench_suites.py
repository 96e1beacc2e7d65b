"""Suite speed, as ratios measured in one run on this machine, for every registered suite.

(a) render: rendered env steps per CPU-second with the harness's settings against the simulator's
    default configuration at the same image size (MuJoCo suites: reflections, offscreen buffer and
    shadow map; robosuite also resets with ``hard_reset``: reported separately, for real LIBERO on a
    fresh placement);
(b) eval overhead: the harness's closed-loop evaluation (vector env slots, bookkeeping, videos off)
    driving a constant policy through one episode, against bare ``make_env`` + ``reset`` +
    ``env.step`` with the same constant action for as many steps, both in this process.

CPU-seconds include the render threads of the process (lavapipe, llvmpipe), so the figures are
fair on a loaded machine. Run: .venv/bin/python benchmarks/bench_suites.py [suite ...]
"""

from __future__ import annotations

import sys
import time
from dataclasses import replace
from types import SimpleNamespace

import numpy as np
import torch

from harness.api.registry import SUITES, load_plugins
from harness.evaluation.closed_loop import evaluate
from harness.experiments.build import policy_spec

IMAGE = 64
REPEATS = 3
STEPS = {"dmc": 150, "libero": 60, "simpler": 40}  # render comparison: steps after construction


class ConstantPolicy:
    """A policy that always returns the same action: the harness's own cost, without a model."""

    execute_steps = 1
    obs_window = 1  # what the evaluation reads of a backbone: one frame, no history, chunks of one
    temporal_ensemble = None

    def __init__(self, dim: int) -> None:
        self.dim = dim

    def eval(self) -> ConstantPolicy:
        return self

    def predict(self, batch, with_confidence: bool = False):
        return SimpleNamespace(actions=torch.zeros(len(batch["state"]), 1, self.dim))


def _family(name: str) -> str:
    return name.split("-")[0]


def bare_steps_per_cpu_s(suite, steps: int, construction: bool = False) -> float:
    """Env steps per CPU-second with a constant action; ``construction`` counts making and
    resetting the env too (as the evaluation it is compared with must)."""
    t = time.process_time()
    env = suite.make_env(suite.tasks()[0], IMAGE)
    try:
        env.reset(options={"init_index": 0, "split": "eval"})
        action = np.zeros(suite.action_spec().dim)
        if not construction:
            t = time.process_time()
        for _ in range(steps):
            env.step(action)
        return steps / (time.process_time() - t)
    finally:
        env.close()


def default_config(suite):
    """The suite with the simulator's default render settings (None when the harness changes none)."""
    if hasattr(suite.cfg, "fast_render"):
        full_meshes = {"visual_max_faces": 0} if hasattr(suite.cfg, "visual_max_faces") else {}
        return type(suite)(replace(suite.cfg, fast_render=False, **full_meshes))
    return None


def eval_steps_per_cpu_s(suite, steps: int) -> float:
    spec = policy_spec(suite, IMAGE)
    t = time.process_time()
    records = evaluate(
        ConstantPolicy(spec.action.dim),
        suite,
        suite.tasks()[:1],
        spec,
        episodes_per_task=1,
        parallel_envs=1,
        workers=0,
        image_size=IMAGE,
        max_episode_steps=steps,
    )
    cpu = time.process_time() - t
    return sum(r.steps for r in records) / cpu


def reset_seconds(suite, hard: bool, n: int = 3) -> float:
    env = suite.make_env(suite.tasks()[0], IMAGE)
    try:
        u = env.unwrapped
        real = hasattr(u, "sim_env")  # real LIBERO: a fresh placement, as a demonstration draws it
        sim_env, split = (u.sim_env, "demo") if real else (u.rs, "eval")
        sim_env.hard_reset = hard
        env.reset(options={"init_index": 0, "split": split})
        t = time.time()
        for i in range(n):
            # hard: the simulator's own reset (real LIBERO's rebuilt model then renders its full meshes)
            env.reset(options={"init_index": i + 1, "split": split})
        return (time.time() - t) / n
    finally:
        env.close()


def main(names: list[str]) -> None:
    torch.set_num_threads(1)
    print(f"{'suite':16s} {'harness':>9s} {'default':>9s} {'render':>7s} | {'bare':>7s} {'eval':>7s} {'overhead':>8s}")
    for name in names:
        suite = SUITES.get(name).cls()
        steps = STEPS[_family(name)]
        # Build (and, for SAPIEN, compile shaders) once before timing anything.
        bare_steps_per_cpu_s(suite, 2)
        fast = bare_steps_per_cpu_s(suite, steps)
        slow_suite = default_config(suite)
        slow = bare_steps_per_cpu_s(slow_suite, steps) if slow_suite is not None else float("nan")
        n = suite.tasks()[0].max_episode_steps  # one whole episode (a constant action never succeeds)
        # Interleaved repeats, best of each: single short timings on a shared machine are noisy.
        ev, bare = 0.0, 0.0
        for _ in range(REPEATS):
            ev = max(ev, eval_steps_per_cpu_s(suite, n))
            bare = max(bare, bare_steps_per_cpu_s(suite, n, construction=True))
        render = f"{fast / slow:6.2f}x" if slow == slow else "   n/a"
        print(
            f"{name:16s} {fast:9.1f} {slow:9.1f} {render:>7s} | {bare:7.1f} {ev:7.1f} {100 * (bare / ev - 1):+7.1f}%",
            flush=True,
        )
        if _family(name) == "libero":
            hard, soft = reset_seconds(suite, True), reset_seconds(suite, False)
            what = "fresh placement: " if name.startswith("libero-real") else ""
            print(f"{'':16s} reset: {what}hard_reset {hard:.2f} s, harness (hard_reset=False) {soft:.2f} s wall")
    print(
        "render: steps per CPU-second, harness settings / simulator defaults, same image size "
        f"({IMAGE} px); overhead: bare env.step / harness evaluation - 1, constant policy"
    )


if __name__ == "__main__":
    load_plugins()
    main(sys.argv[1:] or [e.name for e in SUITES])
