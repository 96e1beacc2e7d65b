"""Training cost of each method against `supervised`, same backbone and batches, one run.

- step: the method's last-stage step (every stage fraction set to 0), per step;
- cell: a whole training schedule of ``--steps`` steps with the method's own stage fractions
  (SemiVLA's supervised warm-up, its stage 2 and 3), which is what a cell's training time follows.

SemiVLA runs at its defaults, accepting the share a cell accepts (``method.accept_target``, the
paper's 36.8% of each batch); its cost grows with its acceptance (the distillation pass skips
rejected frames), and ``--accept-all`` (every frame accepted) gives its upper bound. A real cell's
``train_time_s`` against supervised's is the measured ratio.

Batches carry dataset rows, drawn uniformly from a dataset of ``--frames-per-step`` frames per
training step (a default dmc-reacher cell: 4901 frames, 1500 steps, about 3.3), 10% of them
labelled: SemiVLA caches its frozen encoder's features by row, and how often a row comes back is
what decides how much that saves. The per-step ratio is a median step (the cache fills within the
first few); the per-cell ratio fills it as a cell does. Methods take turns step by step (and
schedule by schedule) and each figure is a median: timings on a shared VM drift too much for
methods timed one after another to be compared.

Run: .venv/bin/python benchmarks/bench_methods.py [--steps 30] [--image-size 64] [--device cpu|cuda|cuda:N]
     [--only semivla,fixmatch] [--frames-per-step 3.27] [--accept-all]
(on a CUDA device the peak GPU memory of each method's last-stage steps is reported too)
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import torch

from harness.api.method import OptimConfig
from harness.api.registry import METHODS, load_plugins
from harness.api.specs import ActionSpec, ObsSpec, PolicySpec
from harness.device import resolve_device, to_device
from harness.experiments import build


def batch(n: int, size: int, g: torch.Generator, labeled: bool) -> dict:
    images = torch.randint(0, 255, (n, 1, size, size, 3), dtype=torch.uint8, generator=g)
    state = torch.randn(n, 6, generator=g)
    out = {
        "images": images,
        "next_images": torch.roll(images, 1, 0),
        "state": state,
        "next_state": torch.roll(state, 1, 0),
        "prev_images": torch.roll(images, -1, 0),
        "prev_state": torch.roll(state, -1, 0),
        "has_prev": torch.ones(n, dtype=torch.bool),
        "instruction": torch.randint(0, 8, (n,), generator=g),
    }
    if labeled:
        out["actions"] = torch.rand(n, 1, 2, generator=g) * 2 - 1
        out["action_mask"] = torch.ones(n, 1, dtype=torch.bool)
    return out


DEVICE = torch.device("cpu")  # set from --device


ACCEPT_ALL = False  # set from --accept-all


def _sync() -> None:
    if DEVICE.type == "cuda":
        torch.cuda.synchronize(DEVICE)


def make(method_name: str, backbone: str, steps: int, size: int, last_stage: bool, accept_all: bool | None = None):
    """Method ``method_name`` around a fresh ``backbone``, built as a cell builds them
    (``harness.experiments.build``) on a synthetic spec at ``size`` px; ``accept_all``: a selecting
    method accepts every frame (its most expensive step); default ``--accept-all``."""
    spec = PolicySpec(
        ObsSpec(("fixed",), size, 6),
        ActionSpec(2, (-1.0, -1.0), (1.0, 1.0)),
        tuple(f"instruction {i}" for i in range(8)),
    )
    model, _, run_cfg = build.synthetic_cell(backbone, method_name, spec=spec)
    cfg = run_cfg.method_cfg
    for field in ("warmup_fraction", "bpa_start_fraction"):  # the full (last-stage) step
        if last_stage and hasattr(cfg, field):
            setattr(cfg, field, 0.0)
    if (ACCEPT_ALL if accept_all is None else accept_all) and hasattr(cfg, "tau_r"):
        # SemiVLA's distillation pass sees only accepted frames: with a fixed tau_r = 0 it accepts
        # every frame, the most a step can cost.
        cfg.accept_target, cfg.tau_r = None, 0.0
    return build.method_from(method_name, model, cfg, OptimConfig(total_steps=steps)).to(DEVICE)


FRAMES_PER_STEP = 4901 / 1500  # set from --frames-per-step


def _rows(batches: list[dict], steps: int, seed: int = 0):
    """Batch ``s`` of a run, with dataset rows: of ``FRAMES_PER_STEP * steps`` frames, 10% form
    the labelled dataset and the rest the unlabelled one, each numbered from 0 (as the harness's
    two datasets are; SemiVLA keeps a cache per dataset)."""
    rng = np.random.default_rng(seed)
    n = max(20, round(FRAMES_PER_STEP * steps))
    n_l = max(2, n // 10)

    def at(s: int, labeled: bool) -> dict:
        b = batches[s % len(batches)]
        size = n_l if labeled else n - n_l
        rows = rng.integers(0, size, len(b["images"]))
        return {**b, "frame": rows, "next_frame": np.minimum(rows + 1, size - 1)}

    return at


def _batches(size: int) -> tuple[list[dict], list[dict]]:
    g = torch.Generator().manual_seed(0)
    return (
        [to_device(batch(32, size, g, True), DEVICE) for _ in range(4)],
        [to_device(batch(32, size, g, False), DEVICE) for _ in range(4)],
    )


def _feed(method, lab_at, unl_at, s: int) -> None:
    method.train_step(lab_at(s, True), unl_at(s, False) if method.uses_unlabeled else None, s)


def step_times(names: list[str], backbone: str, steps: int, size: int) -> dict[str, float]:
    """Median seconds per last-stage step of each method. The methods take turns step by step:
    this machine's speed drifts by up to 2x within a minute (a shared VM), and taking turns puts
    every method under the same drift, so their ratios hold where sequential timings did not."""
    lab, unl = _batches(size)
    methods = {n: make(n, backbone, steps, size, last_stage=True) for n in names}
    rows = {n: (_rows(lab, steps), _rows(unl, steps)) for n in names}
    for m in methods.values():
        m.train_step(lab[0], unl[0], 0)  # warm caches
    times: dict[str, list[float]] = {n: [] for n in names}
    for s in range(1, steps + 1):
        for n, m in methods.items():
            _sync()
            t = time.perf_counter()
            _feed(m, *rows[n], s)
            _sync()
            times[n].append(time.perf_counter() - t)
    return {n: statistics.median(v) for n, v in times.items()}


def cell_times(names: list[str], backbone: str, steps: int, size: int, repeats: int = 3) -> dict[str, float]:
    """Median seconds for a whole ``steps``-step schedule with each method's own stages (a fresh
    method each repeat: the stages run from step 0), the methods taking turns schedule by schedule."""
    lab, unl = _batches(size)
    for n in names:
        make(n, backbone, steps, size, last_stage=False).train_step(lab[0], None, 0)  # warm caches
    times: dict[str, list[float]] = {n: [] for n in names}
    for _ in range(repeats):
        for n in names:
            method = make(n, backbone, steps, size, last_stage=False)
            rows = _rows(lab, steps), _rows(unl, steps)  # the same rows every repeat: a fresh cell
            _sync()
            t = time.perf_counter()
            for s in range(steps):
                _feed(method, *rows, s)
            _sync()
            times[n].append(time.perf_counter() - t)
    return {n: statistics.median(v) for n, v in times.items()}


def peak_memory(name: str, backbone: str, steps: int, size: int) -> float:
    """Peak GPU memory (MB) of a few last-stage steps (CUDA only; not a timing, so alone)."""
    lab, unl = _batches(size)
    method = make(name, backbone, steps, size, last_stage=True)
    torch.cuda.reset_peak_memory_stats(DEVICE)
    for s in range(3):
        _feed(method, _rows(lab, steps), _rows(unl, steps), s)
    return torch.cuda.max_memory_allocated(DEVICE) / 2**20


if __name__ == "__main__":
    p = argparse.ArgumentParser()
    p.add_argument("--steps", type=int, default=30)
    p.add_argument("--image-size", type=int, default=64)
    p.add_argument("--backbone", default="openvla")
    p.add_argument("--device", default="cpu", help="auto | cpu | cuda | cuda:N")
    p.add_argument(
        "--frames-per-step", type=float, default=FRAMES_PER_STEP, help="dataset frames per training step (rows)"
    )
    p.add_argument("--only", help="comma-separated methods to time (default: every method that trains)")
    p.add_argument("--accept-all", action="store_true", help="selecting methods accept every frame (upper bound)")
    args = p.parse_args()
    FRAMES_PER_STEP, ACCEPT_ALL = args.frames_per_step, args.accept_all
    load_plugins()
    only = set(args.only.split(",")) if args.only else set()
    unknown = only - set(METHODS.names())
    if unknown:
        raise SystemExit(f"unknown method(s) {', '.join(sorted(unknown))}; valid: {', '.join(METHODS.names())}")
    torch.set_num_threads(2)
    DEVICE = resolve_device(args.device)
    cuda = DEVICE.type == "cuda"
    print(f"device: {DEVICE}" + (f" ({torch.cuda.get_device_name(DEVICE)})" if cuda else ""))
    names = ["supervised"] + [
        n for n in METHODS.names() if n != "supervised" and METHODS.get(n).cls.trains and (not only or n in only)
    ]
    step = step_times(names, args.backbone, args.steps, args.image_size)
    cell = cell_times(names, args.backbone, args.steps, args.image_size)
    print(f"{'method':<14} {'last-stage step':>16} {'step ratio':>10} {'cell ratio':>10}")
    for n in names:
        peak = f"  peak GPU {peak_memory(n, args.backbone, args.steps, args.image_size):.0f} MB" if cuda else ""
        ratio, cell_ratio = step[n] / step["supervised"], cell[n] / cell["supervised"]
        print(f"{n:<14} {1000 * step[n]:13.1f} ms {ratio:9.2f}x {cell_ratio:9.2f}x{peak}", flush=True)
