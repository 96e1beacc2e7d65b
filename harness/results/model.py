"""The one results model: finished runs as :class:`Result` (tags, logged metrics and per-episode
records), collected once, and the one estimator every table uses.

The leaderboard (every run of the store, grouped by its tags) and the report (a preset's cells) both
collect through :func:`collect` and score a group of seeds with :func:`estimate`, so the same runs give
the same numbers in both: success is always computed from the per-episode records a run stores
(``episodes.csv``), never from logged averages.
"""

from __future__ import annotations

import csv
import os
import tempfile
from collections import defaultdict
from collections.abc import Callable
from dataclasses import dataclass
from functools import cached_property
from typing import Any

import numpy as np

from harness.api.errors import HarnessError
from harness.evaluation.stats import Estimate, bootstrap_success, iqm, stratified_bootstrap
from harness.results.runs import latest_per_cell


@dataclass
class Result:
    """A finished run of one cell and its episodes. ``spec`` is the preset cell it answers when a
    report collected it (None for the leaderboard, which groups by the run's own tags)."""

    spec: Any  # harness.experiments.presets.CellSpec | None
    run_id: str
    config_hash: str
    metrics: dict[str, float]
    params: dict[str, str]
    tags: dict[str, str]
    episodes: list[dict[str, Any]]
    start_time: int = 0

    @property
    def suite(self) -> str:
        return self.spec.suite if self.spec is not None else self.tags.get("suite", "?")

    @property
    def seed(self) -> int:
        return self.spec.seed if self.spec is not None else int(self.tags.get("seed", -1))

    @property
    def group_hash(self) -> str:
        """The configuration without its seed: runs sharing it are seeds of one row."""
        return self.tags.get("group_hash", "")

    @cached_property
    def _counts(self) -> dict[str, tuple[int, int]]:
        by: dict[str, list[float]] = defaultdict(list)
        for e in self.episodes:
            by[f"{self.suite}/{e['task']}"].append(e["success"])
        return {t: (int(sum(v)), len(v)) for t, v in by.items()}

    def counts(self) -> dict[str, tuple[int, int]]:
        """suite/task -> (successes, episodes) of this run (computed once)."""
        return self._counts

    def rates(self) -> dict[str, float]:
        """suite/task -> success rate of this run."""
        return {t: k / n for t, (k, n) in self._counts.items()}

    def completed(self) -> dict[str, list[int]]:
        """suite/task -> episodes that completed exactly k sub-tasks (k = 0..max): CALVIN's chains."""
        by: dict[str, list[int]] = defaultdict(list)
        for e in self.episodes:
            by[f"{self.suite}/{e['task']}"].append(int(e.get("completed", 0)))
        return {t: np.bincount(v).tolist() for t, v in by.items()}


def read_episodes(path: os.PathLike) -> list[dict[str, Any]]:
    """The per-episode records of one run's ``episodes.csv``."""
    with open(path) as f:
        return [
            {
                "task": r["task"],
                "init_index": int(r["init_index"]),
                "seed": int(r["seed"]),
                "success": float(r["success"] in ("True", "true", "1")),
                "completed": int(r.get("completed") or 0),
            }
            for r in csv.DictReader(f)
        ]


def collect(tracker: Any, suite: str | None = None, wanted: dict[str, Any] | None = None) -> list[Result]:
    """The latest FINISHED run of every cell in the store (of ``suite`` only, when given; of the config
    hashes in ``wanted`` only, when given, each with its spec), with its episodes."""
    os.environ.setdefault("MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR", "false")
    latest = latest_per_cell(tracker.finished_runs(suite))
    if wanted is not None:
        latest = {k: run for k, run in latest.items() if k in wanted}
    out = []
    with tempfile.TemporaryDirectory() as tmp:
        for key, run in latest.items():
            try:
                path = tracker.artifact(run, "episodes.csv", tmp)
            except Exception as exc:  # a finished run without its records cannot be scored: say which
                raise HarnessError(
                    f"run {run.info.run_id} ({run.data.tags.get('method', '?')} on "
                    f"{run.data.tags.get('suite', '?')}) has no readable episodes.csv: {exc}"
                ) from exc
            out.append(
                Result(
                    None if wanted is None else wanted[key],
                    run.info.run_id,
                    key,
                    dict(run.data.metrics),
                    dict(run.data.params),
                    dict(run.data.tags),
                    read_episodes(path),
                    int(run.info.start_time or 0),
                )
            )
    return out


@dataclass
class CellEstimate:
    """The statistics of one group of runs (the seeds of one row in one column)."""

    runs: list[Result]
    mean: Estimate
    iqm: Estimate
    scores: np.ndarray  # seeds x tasks
    tasks: list[str]


def score_matrix(runs: list[Result], prefix: Callable[[Result], str] = lambda r: "") -> tuple[np.ndarray, list[str]]:
    """seeds x tasks success rates over the tasks every seed has."""
    by_seed: dict[int, dict[str, float]] = defaultdict(dict)
    for r in runs:
        by_seed[r.seed].update({prefix(r) + t: v for t, v in r.rates().items()})
    tasks = sorted(set.intersection(*(set(v) for v in by_seed.values())))
    return np.array([[by_seed[s][t] for t in tasks] for s in sorted(by_seed)]), tasks


def estimate(runs: list[Result], prefix: Callable[[Result], str] = lambda r: "") -> CellEstimate:
    """Mean (and IQM) success over tasks and seeds with a 95% interval: the stratified bootstrap over
    seeds per task (rliable's) with several seeds; with one seed there is nothing to resample across
    seeds, so its episodes are resampled within each task (the hierarchical bootstrap with one seed)."""
    scores, tasks = score_matrix(runs, prefix)
    if scores.shape[0] > 1:
        return CellEstimate(
            runs, stratified_bootstrap(scores), stratified_bootstrap(scores, statistic=iqm), scores, tasks
        )
    one = {prefix(r) + t: c for r in runs for t, c in r.counts().items()}
    one = [{t: one[t] for t in tasks}]
    return CellEstimate(runs, bootstrap_success(one), bootstrap_success(one, statistic=iqm), scores, tasks)
