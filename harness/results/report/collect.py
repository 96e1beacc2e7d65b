"""Collecting a preset's finished cells from the store with their per-episode records."""

from __future__ import annotations

import csv
import tempfile
from collections import defaultdict
from dataclasses import dataclass, replace
from functools import cached_property
from typing import Any

from harness.experiments.presets import CellSpec
from harness.results.runs import latest_per_cell


@dataclass
class CellRun:
    """A finished run of one cell and its episodes."""

    spec: CellSpec
    run_id: str
    config_hash: str
    metrics: dict[str, float]
    params: dict[str, str]
    tags: dict[str, str]
    episodes: list[dict[str, Any]]

    @cached_property
    def _counts(self) -> dict[str, tuple[int, int]]:
        by: dict[str, list[float]] = defaultdict(list)
        for e in self.episodes:
            by[f"{self.spec.suite}/{e['task']}"].append(e["success"])
        return {t: (int(sum(v)), len(v)) for t, v in by.items()}

    def counts(self) -> dict[str, tuple[int, int]]:
        """suite/task -> (successes, episodes) of this run (computed once)."""
        return self._counts

    def rates(self) -> dict[str, float]:
        """suite/task -> success rate of this run."""
        return {t: k / n for t, (k, n) in self._counts.items()}


def gather(cells: list[CellSpec], profile: str, extra: dict[str, str], tracker) -> tuple[list[CellRun], list[CellSpec]]:
    """The latest FINISHED run of every cell of the preset; and the cells that have none yet."""
    import os

    os.environ.setdefault("MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR", "false")
    wanted: dict[str, CellSpec] = {}
    for spec in cells:
        wanted.setdefault(spec.resolve(profile, extra).config_hash(), spec)
    latest = {k: run for k, run in latest_per_cell(tracker.finished_runs()).items() if k in wanted}
    out = []
    with tempfile.TemporaryDirectory() as tmp:
        for key, run in latest.items():
            path = tracker.artifact(run, "episodes.csv", tmp)
            with open(path) as f:
                episodes = [
                    {
                        "task": r["task"],
                        "init_index": int(r["init_index"]),
                        "seed": int(r["seed"]),
                        "success": float(r["success"] in ("True", "true", "1")),
                        "completed": int(r.get("completed") or 0),
                    }
                    for r in csv.DictReader(f)
                ]
            out.append(
                CellRun(
                    wanted[key],
                    run.info.run_id,
                    key,
                    dict(run.data.metrics),
                    dict(run.data.params),
                    dict(run.data.tags),
                    episodes,
                )
            )
    missing = [s for k, s in wanted.items() if k not in latest]
    return out, missing


FULL_SUFFIX = " (all labels)"


def reference_specs(cells: list[CellSpec]) -> list[CellSpec]:
    """For every supervised cell with a label budget, its twin with every label: the upper end of
    the gap a semi-supervised method can close (used when such runs exist in the store)."""
    out = {}
    for c in cells:
        if c.method == "supervised" and (c.shots is not None or c.label_ratio not in (None, 1.0)):
            ref = replace(c, label_ratio=1.0, shots=None, row=c.row + FULL_SUFFIX, group="reference")
            out[(ref.row, ref.column, ref.suite, ref.seed, ref.variant)] = ref
    return list(out.values())
