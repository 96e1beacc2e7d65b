"""Statistics from per-episode outcomes: Wilson intervals and a hierarchical bootstrap.

The bootstrap is written here rather than with ``scipy.stats.bootstrap`` because it resamples
on two levels (seeds, then episodes within each task of a seed), which scipy's does not do.
Resampling episodes of one task with replacement is a binomial draw, so only per-task counts
are needed.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.stats import binomtest


def wilson(successes: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """Wilson score interval of a success rate."""
    if n == 0:
        return (0.0, 1.0)
    ci = binomtest(successes, n).proportion_ci(confidence_level=confidence, method="wilson")
    return float(ci.low), float(ci.high)


@dataclass(frozen=True)
class Estimate:
    """A point estimate with its 95% interval."""

    mean: float
    low: float
    high: float


def bootstrap_success(
    runs: list[dict[str, tuple[int, int]]], n_boot: int = 2000, seed: int = 0, confidence: float = 0.95
) -> Estimate:
    """Mean success over tasks, averaged over runs (seeds), with a hierarchical bootstrap interval.

    ``runs`` holds one ``{task: (successes, episodes)}`` per seed.
    """
    if not runs:
        raise ValueError("no runs to aggregate")
    tasks = sorted(runs[0])
    k = np.array([[r[t][0] for t in tasks] for r in runs], dtype=float)  # seeds x tasks
    n = np.array([[r[t][1] for t in tasks] for r in runs], dtype=float)
    p = k / np.maximum(n, 1)
    point = float(p.mean())
    rng = np.random.default_rng(seed)
    seeds = rng.integers(0, len(runs), size=(n_boot, len(runs)))
    draws = rng.binomial(n[seeds].astype(int), p[seeds]) / np.maximum(n[seeds], 1)
    stats = draws.mean(axis=(1, 2))
    alpha = (1 - confidence) / 2
    return Estimate(point, float(np.quantile(stats, alpha)), float(np.quantile(stats, 1 - alpha)))
