"""Torch training jobs side by side: steps/s of one job alone and of each of N jobs at once, per
OpenMP wait setting: threads that spin when idle (libgomp's default; ACTIVE) or sleep (PASSIVE, what
a sweep of several workers gives its cells; short spin counts). Each job is its own process training
the openvla backbone (supervised steps, `--threads` threads), as a sweep's cells do. Ratios are
measured in one run on this machine.

Run: .venv/bin/python benchmarks/bench_concurrency.py [--seconds 20] [--jobs 2] [--threads 2]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

# name -> OpenMP environment of the jobs (GOMP_SPINCOUNT: how long libgomp spins before it sleeps;
# its default is 300000, and 30 billion under ACTIVE)
POLICIES = {
    "libgomp-default": {},
    "ACTIVE": {"OMP_WAIT_POLICY": "ACTIVE"},
    "PASSIVE": {"OMP_WAIT_POLICY": "PASSIVE"},
    "SPINCOUNT=10000": {"GOMP_SPINCOUNT": "10000"},
    "SPINCOUNT=1000": {"GOMP_SPINCOUNT": "1000"},
}
OMP_VARS = ("OMP_WAIT_POLICY", "GOMP_SPINCOUNT")


def worker(seconds: float, threads: int) -> float:
    """Supervised steps per second of one process for ``seconds`` (after a warm-up step)."""
    import torch  # before the harness, so libgomp starts with the policy this process was given

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import bench_backbones

    from harness.api import load_plugins

    load_plugins()
    torch.set_num_threads(threads)
    m, batch = bench_backbones.model("openvla")
    method = bench_backbones.supervised(m, 10**6)
    method.train_step(batch, None, 0)
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        method.train_step(batch, None, n)
        n += 1
    return n / (time.perf_counter() - t0)


def run_jobs(policy: str, jobs: int, seconds: float, threads: int) -> list[float]:
    env = {k: v for k, v in os.environ.items() if k not in OMP_VARS} | POLICIES[policy]
    cmd = [sys.executable, __file__, "--worker", "--seconds", str(seconds), "--threads", str(threads)]
    procs = [subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, text=True) for _ in range(jobs)]
    out = []
    for p in procs:
        stdout, _ = p.communicate()
        if p.returncode != 0:
            raise RuntimeError(f"worker failed with exit code {p.returncode}")
        out.append(float(stdout.strip().splitlines()[-1]))
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=20.0)
    p.add_argument("--jobs", type=int, default=2)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--only", help=f"comma-separated settings (default all: {', '.join(POLICIES)})")
    p.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.worker:
        print(f"{worker(args.seconds, args.threads):.3f}")
        return
    print(f"{args.jobs} jobs x {args.threads} threads on {os.cpu_count()} cores, {args.seconds:g} s each")
    print(f"{'OpenMP setting':<16} {'alone steps/s':>14} {'each of N':>10} {'slowdown':>9}")
    for policy in args.only.split(",") if args.only else POLICIES:
        alone = run_jobs(policy, 1, args.seconds, args.threads)[0]
        together = run_jobs(policy, args.jobs, args.seconds, args.threads)
        each = sum(together) / len(together)
        print(f"{policy:<16} {alone:>14.2f} {each:>10.2f} {alone / each:>8.1f}x")


if __name__ == "__main__":
    main()
