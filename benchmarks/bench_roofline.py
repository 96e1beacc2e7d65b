"""How far a training step is from what this CPU can do: the roofline of the default profile.

- achievable: dense fp32 throughput of this machine on the threads a cell uses (``train.threads``),
  a square GEMM, a GEMM of the trunk's shape, and a convolution of the conv encoder's shape,
  forward and backward (GFLOP/s, best of 3);
- per backbone: the FLOPs of one training step (forward and backward, counted by torch's
  ``FlopCounterMode``; the optimiser's element-wise work is not counted), the time of the harness's
  step (``supervised``: loss, backward, clipping, AdamW) and the achieved GFLOP/s, as a fraction of
  the GEMM peak and of the step's own bound (each counted FLOP at the rate of its kind: convolutions
  at the convolution's, the rest at the GEMM's);
- the same for one evaluation step (``predict`` on a batch of ``eval.parallel_envs`` observations);
- SemiVLA's extra passes at its last stage: the teacher's predictions (o_t and o_t-1), the frozen
  encoder h(.) on the four frame batches a step needs (uncached), F_psi, and its whole step.

Run: .venv/bin/python benchmarks/bench_roofline.py [--steps 10] [--only openvla,octo] [--threads 2] [--optimizer-impl fused]
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

import bench_backbones
import bench_methods
import torch
from torch.utils.flop_counter import FlopCounterMode

from harness.api.registry import load_plugins
from harness.config import EvalConfig, TrainConfig


def best_time(f: Callable[[], object], calls: int, repeats: int = 3) -> float:
    """Best of ``repeats`` mean seconds per call of ``f`` over ``calls`` calls, after one warm-up call."""
    f()
    best = float("inf")
    for _ in range(repeats):
        t = time.perf_counter()
        for _ in range(calls):
            f()
        best = min(best, (time.perf_counter() - t) / calls)
    return best


def counted(f: Callable[[], object]) -> tuple[int, int]:
    """(all FLOPs, convolution FLOPs) of one call of ``f``."""
    with FlopCounterMode(display=False) as fc:
        f()
    per_op = fc.get_flop_counts().get("Global", {})
    conv = sum(v for op, v in per_op.items() if "convolution" in str(op))
    return fc.get_total_flops(), conv


def achievable(calls: int = 10) -> dict[str, float]:
    """GFLOP/s of a square GEMM (n = 512, 1024: the better), a GEMM of the trunk's feed-forward shape
    (32 frames x 20 tokens, 128 -> 512) and a conv-encoder convolution (32 -> 64 channels, stride 2,
    32 x 32, batch 32) forward and backward."""
    out = {}
    square = 0.0
    for n in (512, 1024):
        a, b = torch.randn(n, n), torch.randn(n, n)
        square = max(square, 2 * n**3 / best_time(lambda a=a, b=b: a @ b, calls) / 1e9)
    out["gemm"] = square
    x, w = torch.randn(640, 128), torch.randn(128, 512)
    out["gemm_trunk_shape"] = 2 * 640 * 128 * 512 / best_time(lambda: x @ w, 5 * calls) / 1e9
    conv = torch.nn.Conv2d(32, 64, 3, 2, 1)
    img = torch.randn(32, 32, 32, 32, requires_grad=True)

    def fwd_bwd() -> None:
        conv(img).sum().backward()

    flops, _ = counted(fwd_bwd)
    out["conv"] = flops / best_time(fwd_bwd, calls) / 1e9
    return out


def bound(flops: int, conv_flops: int, peak: dict[str, float]) -> float:
    """The step's own bound in GFLOP/s: every counted FLOP at the rate of its kind."""
    seconds = conv_flops / (peak["conv"] * 1e9) + (flops - conv_flops) / (peak["gemm"] * 1e9)
    return flops / seconds / 1e9


def row(label: str, flops: int, conv: int, seconds: float, peak: dict[str, float]) -> dict:
    achieved = flops / seconds / 1e9
    return {
        "pass": label,
        "gflop": flops / 1e9,
        "ms": 1000 * seconds,
        "gflops": achieved,
        "of_gemm_peak": achieved / peak["gemm"],
        "of_bound": achieved / bound(flops, conv, peak),
    }


def train_step(name: str, steps: int, peak: dict[str, float], impl: str = "auto") -> dict:
    """The harness's supervised step on ``name`` at the default profile's sizes (AdamW ``impl``)."""
    m, b = bench_backbones.model(name)
    method = bench_backbones.supervised(m, 10**6, impl)

    def once() -> None:
        m.loss(b).mean().backward()
        m.zero_grad(set_to_none=True)

    flops, conv = counted(once)
    seconds = best_time(lambda: method.train_step(b, None, 0), steps)
    return row(f"{name} train step", flops, conv, seconds, peak)


def eval_step(name: str, steps: int, peak: dict[str, float]) -> dict:
    """One batched ``predict`` over ``eval.parallel_envs`` observations, as closed-loop evaluation calls it."""
    m, b = bench_backbones.model(name)
    n = EvalConfig().parallel_envs
    obs = {k: b[k][:n] for k in ("images", "state", "instruction")}
    m.eval().requires_grad_(False)  # FlopCounterMode's module hooks fail on parameters that want grads under no_grad

    def once() -> None:
        with torch.inference_mode():  # as closed-loop evaluation calls it
            m.predict(obs, with_confidence=False)

    flops, conv = counted(once)
    return row(f"{name} eval step (batch {n})", flops, conv, best_time(once, steps), peak)


def semivla_passes(steps: int, peak: dict[str, float]) -> list[dict]:
    """SemiVLA's last-stage step and its extra passes, against supervised's step on the same batches."""
    bench_methods.DEVICE = torch.device("cpu")
    size = 64
    lab, unl = bench_methods._batches(size)
    semi = bench_methods.make("semivla", "openvla", 10**6, size, last_stage=True)
    sup = bench_methods.make("supervised", "openvla", 10**6, size, last_stage=True)
    semi.train_step(lab[0], unl[0], 0)  # the teacher and h exist from here on
    weak, u = unl[1], unl[1]

    def teacher() -> None:
        semi.teacher.predict(weak, with_features=True, with_confidence=False)
        semi.teacher.predict(weak, with_confidence=False)  # o_t-1

    def h() -> None:
        semi._h(torch.cat([u["images"], u["next_images"], lab[1]["images"], lab[1]["next_images"]]))

    with torch.no_grad():
        hx = semi._h(u["images"])
        feats = semi.teacher.predict(weak, with_features=True).features
        a = semi.teacher.normalizer.normalize(semi.teacher.predict(weak).actions)
    x = semi._x(hx, u["state"])

    def f_psi() -> None:
        semi.predictor(x, a, feats["z_q"]).sum().backward()

    out = []
    for label, f in (("SemiVLA teacher (o_t, o_t-1)", teacher), ("SemiVLA h(.) x4 batches", h)):
        with torch.no_grad():
            flops, conv = counted(f)
            out.append(row(label, flops, conv, best_time(f, steps), peak))
    flops, conv = counted(f_psi)
    out.append(row("SemiVLA F_psi (fwd+bwd)", flops, conv, best_time(f_psi, steps), peak))
    accepted = f"{semi.cfg.accept_target:.1%} accepted" if semi.cfg.accept_target is not None else "all accepted"
    for label, method in (("supervised step (same batches)", sup), (f"SemiVLA step ({accepted})", semi)):
        flops, conv = counted(lambda m=method: m.train_step(lab[1], unl[1], 1))
        seconds = best_time(lambda m=method: m.train_step(lab[2], unl[2], 2), steps)
        out.append(row(label, flops, conv, seconds, peak))
    return out


def table(rows: list[dict]) -> str:
    head = f"{'pass':<34} {'GFLOP':>7} {'ms':>8} {'GFLOP/s':>8} {'of GEMM peak':>13} {'of bound':>9}"
    lines = [head] + [
        f"{r['pass']:<34} {r['gflop']:>7.2f} {r['ms']:>8.1f} {r['gflops']:>8.1f} {r['of_gemm_peak']:>12.0%} "
        f"{r['of_bound']:>9.0%}"
        for r in rows
    ]
    return "\n".join(lines)


def main(
    steps: int, only: list[str], threads: int, semivla: bool = True, impl: str = "auto"
) -> tuple[dict, list[dict]]:
    torch.set_num_threads(threads)
    peak = achievable()
    rows = [train_step(n, steps, peak, impl) for n in only] + [eval_step(n, steps, peak) for n in only]
    if semivla:
        rows += semivla_passes(steps, peak)
    return peak, rows


if __name__ == "__main__":
    p = argparse.ArgumentParser()
    p.add_argument("--steps", type=int, default=10)
    p.add_argument("--only", default="openvla,octo,pi0,gr00t", help="comma-separated backbones")
    p.add_argument("--threads", type=int, default=TrainConfig().threads, help="torch threads (a cell's train.threads)")
    p.add_argument("--optimizer-impl", default="auto", help="AdamW of the training steps (train.optimizer_impl)")
    args = p.parse_args()
    load_plugins()
    peak, rows = main(args.steps, args.only.split(","), args.threads, impl=args.optimizer_impl)
    print(
        f"achievable on {args.threads} thread(s), {torch.backends.cpu.get_cpu_capability()}: GEMM {peak['gemm']:.1f} "
        f"GFLOP/s (trunk shape {peak['gemm_trunk_shape']:.1f}), conv fwd+bwd {peak['conv']:.1f} GFLOP/s"
    )
    print(table(rows))
