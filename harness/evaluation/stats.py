"""Statistics from per-episode outcomes: Wilson intervals and a hierarchical bootstrap.

The bootstrap is written here rather than with ``scipy.stats.bootstrap`` because it resamples
on two levels (seeds, then episodes within each task of a seed), which scipy's does not do.
Resampling episodes of one task with replacement is a binomial draw, so only per-task counts
are needed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def wilson(successes: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """Wilson score interval of a success rate."""
    if n == 0:
        return (0.0, 1.0)
    from scipy.stats import binomtest  # here: scipy.stats costs ~1 s to import, and most processes never need it

    ci = binomtest(successes, n).proportion_ci(confidence_level=confidence, method="wilson")
    return float(ci.low), float(ci.high)


@dataclass(frozen=True)
class Estimate:
    """A point estimate with its 95% interval."""

    mean: float
    low: float
    high: float


def bootstrap_success(
    runs: list[dict[str, tuple[int, int]]], n_boot: int = 2000, seed: int = 0, confidence: float = 0.95, statistic=None
) -> Estimate:
    """Mean success over tasks, averaged over runs (seeds), with a hierarchical bootstrap interval.

    ``runs`` holds one ``{task: (successes, episodes)}`` per seed. ``statistic`` (default the
    mean) maps a seeds x tasks matrix of success rates to a number, e.g. ``iqm``.
    """
    if not runs:
        raise ValueError("no runs to aggregate")
    tasks = sorted(runs[0])
    k = np.array([[r[t][0] for t in tasks] for r in runs], dtype=float)  # seeds x tasks
    n = np.array([[r[t][1] for t in tasks] for r in runs], dtype=float)
    p = k / np.maximum(n, 1)
    point = float(p.mean() if statistic is None else statistic(p))
    rng = np.random.default_rng(seed)
    seeds = rng.integers(0, len(runs), size=(n_boot, len(runs)))
    draws = rng.binomial(n[seeds].astype(int), p[seeds]) / np.maximum(n[seeds], 1)
    stats = draws.mean(axis=(1, 2)) if statistic is None else np.array([statistic(d) for d in draws])
    alpha = (1 - confidence) / 2
    return Estimate(point, float(np.quantile(stats, alpha)), float(np.quantile(stats, 1 - alpha)))


def bootstrap_chain_length(
    runs: list[dict[str, np.ndarray]], n_boot: int = 2000, seed: int = 0, confidence: float = 0.95
) -> Estimate:
    """Average number of sub-tasks completed (CALVIN's "average length"), mean over tasks and
    seeds, with the same hierarchical bootstrap as :func:`bootstrap_success`.

    ``runs`` holds one ``{task: counts}`` per seed, ``counts[k]`` the episodes that completed
    exactly k sub-tasks; episodes of a task are resampled as a multinomial draw over k.
    """
    if not runs:
        raise ValueError("no runs to aggregate")
    tasks = sorted(runs[0])
    width = max(len(r[t]) for r in runs for t in tasks)
    counts = np.array([[np.pad(np.asarray(r[t], float), (0, width - len(r[t]))) for t in tasks] for r in runs])
    n = counts.sum(-1)  # seeds x tasks
    p = counts / np.maximum(n, 1)[..., None]
    lengths = np.arange(width, dtype=float)
    point = float((p @ lengths).mean())
    rng = np.random.default_rng(seed)
    stats = np.empty(n_boot)
    for b in range(n_boot):
        pick = rng.integers(0, len(runs), size=len(runs))
        draws = np.array([[rng.multinomial(int(n[s, t]), p[s, t]) for t in range(len(tasks))] for s in pick])
        stats[b] = (draws @ lengths / np.maximum(n[pick], 1)).mean()
    alpha = (1 - confidence) / 2
    return Estimate(point, float(np.quantile(stats, alpha)), float(np.quantile(stats, 1 - alpha)))


def iqm(values: np.ndarray) -> float:
    """Interquartile mean: the mean of the middle 50% of the values (scipy's 25% trimmed mean)."""
    from scipy.stats import trim_mean

    return float(trim_mean(np.asarray(values, dtype=float).ravel(), 0.25))


def stratified_bootstrap(
    scores: np.ndarray, statistic=np.mean, n_boot: int = 2000, seed: int = 0, confidence: float = 0.95
) -> Estimate:
    """rliable's interval: ``scores`` (runs x tasks); each task's runs are resampled with replacement
    independently (the tasks are the strata), ``statistic`` is taken over the whole resampled matrix."""
    scores = np.asarray(scores, dtype=float)
    if scores.ndim != 2 or scores.size == 0:
        raise ValueError("scores must be a non-empty runs x tasks matrix")
    n_runs, n_tasks = scores.shape
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, n_runs, size=(n_boot, n_runs, n_tasks))
    draws = np.take_along_axis(np.broadcast_to(scores, (n_boot, n_runs, n_tasks)), idx, axis=1)
    stats = np.array([statistic(d) for d in draws])
    alpha = (1 - confidence) / 2
    return Estimate(float(statistic(scores)), float(np.quantile(stats, alpha)), float(np.quantile(stats, 1 - alpha)))


def paired_difference(
    method: dict[tuple, float],
    baseline: dict[tuple, float],
    n_boot: int = 2000,
    seed: int = 0,
    confidence: float = 0.95,
) -> tuple[Estimate, int]:
    """Mean of (method - baseline) over episodes that share seed, task and initial state, with a
    bootstrap interval that resamples those pairs within each task; returns it and the pair count.

    Keys are (seed, task, init_index); values are successes (0/1). The statistic is the mean over
    tasks of each task's mean difference, so every task weighs the same, as in the tables.
    """
    common = sorted(set(method) & set(baseline))
    if not common:
        raise ValueError("no episodes in common (same seed, task and initial state) to pair")
    by_task: dict[str, list[float]] = {}
    for key in common:
        by_task.setdefault(key[1], []).append(method[key] - baseline[key])
    diffs = [np.array(v) for _, v in sorted(by_task.items())]
    point = float(np.mean([d.mean() for d in diffs]))
    rng = np.random.default_rng(seed)
    stats = np.mean([d[rng.integers(0, len(d), size=(n_boot, len(d)))].mean(1) for d in diffs], axis=0)
    alpha = (1 - confidence) / 2
    return Estimate(point, float(np.quantile(stats, alpha)), float(np.quantile(stats, 1 - alpha))), len(common)


def gap_closed(method: float, supervised: float, supervised_full: float) -> float:
    """Share of the gap between ``supervised`` at this label regime and ``supervised`` with every
    label that a method closes (1: as good as full labels; 0: no better than supervised; nan when
    there is no gap)."""
    gap = supervised_full - supervised
    return float("nan") if abs(gap) < 1e-12 else (method - supervised) / gap


@dataclass
class Rank:
    """A row's rank among the rows compared (1 best), its 95% interval, and the probability that it
    beats the row ranked just below it (None for the last)."""

    rank: int
    low: int
    high: int
    p_beats_next: float | None = None


def rank_intervals(
    groups: dict[str, list[dict[str, tuple[int, int]]]], n_boot: int = 2000, seed: int = 0, confidence: float = 0.95
) -> dict[str, Rank]:
    """Ranks of rows by mean success, with the hierarchical bootstrap of :func:`bootstrap_success`.

    ``groups`` maps a row to its runs (one ``{task: (successes, episodes)}`` per seed). In every
    draw each row's seeds are resampled and its episodes redrawn (rows are independent runs), and
    the rows are ranked by their drawn means (ties share the better rank). A row's interval is the
    central ``confidence`` range of its ranks over the draws; ``p_beats_next`` is the share of draws
    in which it scores strictly above the row ranked just below it at the point estimates.
    """
    names = list(groups)
    if not names:
        return {}
    rng = np.random.default_rng(seed)
    points, draws = [], []
    for name in names:
        runs = groups[name]
        tasks = sorted(set.intersection(*(set(r) for r in runs)))
        k = np.array([[r[t][0] for t in tasks] for r in runs], dtype=float)
        n = np.array([[r[t][1] for t in tasks] for r in runs], dtype=float)
        p = k / np.maximum(n, 1)
        points.append(p.mean())
        pick = rng.integers(0, len(runs), size=(n_boot, len(runs)))
        draws.append((rng.binomial(n[pick].astype(int), p[pick]) / np.maximum(n[pick], 1)).mean(axis=(1, 2)))
    draws = np.stack(draws, axis=1)  # n_boot x rows
    # rank r of a row in a draw: 1 + the rows strictly above it
    ranks = 1 + (draws[:, None, :] > draws[:, :, None]).sum(-1)
    order = np.argsort(-np.asarray(points), kind="stable")
    point_rank = {names[i]: 1 + int((np.asarray(points) > points[i]).sum()) for i in range(len(names))}
    alpha = (1 - confidence) / 2
    out = {}
    for pos, i in enumerate(order):
        below = order[pos + 1] if pos + 1 < len(order) else None
        out[names[i]] = Rank(
            point_rank[names[i]],
            int(np.floor(np.quantile(ranks[:, i], alpha))),
            int(np.ceil(np.quantile(ranks[:, i], 1 - alpha))),
            None if below is None else float((draws[:, i] > draws[:, below]).mean()),
        )
    return out
