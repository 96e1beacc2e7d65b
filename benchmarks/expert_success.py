"""Each task's expert success rate and smoothness: N episodes per task from the demonstration split.

Uses the demo generator itself (``harness.data.demos``), so the figures are the ones a cell's demo set
is built with. Smoothness is the mean L1 step-to-step action change |a_t - a_t-1| (suite units)
of the successful episodes. Run: .venv/bin/python benchmarks/expert_success.py [N] [suite ...]
"""

from __future__ import annotations

import sys

import numpy as np

from harness.api.registry import SUITES, load_plugins
from harness.data import demos


def rates(suite, n: int, workers: int = 2) -> dict[str, tuple[int, int, float]]:
    """task id -> (successes, tries, mean |a_t - a_t-1|) over the first n demo-split initial states."""
    out = {}
    for task, kept, tries in demos._rolled(suite, suite.tasks(), n, 32, workers, stop_at_tries=n):
        changes = [
            float(np.abs(np.diff(t["actions"], axis=0)).sum(-1).mean()) for _, t in kept if len(t["actions"]) > 1
        ]
        out[task.id] = (len(kept), tries, float(np.mean(changes)) if changes else float("nan"))
    return out


if __name__ == "__main__":
    load_plugins()
    n = int(sys.argv[1]) if len(sys.argv) > 1 else 10
    names = sys.argv[2:] or [e.name for e in SUITES]
    for name in names:
        entry = SUITES.get(name)
        suite = entry.cls(entry.config_cls(cameras=entry.cls().obs_spec(32).cameras[:1]))
        per_task = rates(suite, n)
        for tid, (ok, tries, change) in per_task.items():
            print(f"{name:16s} {tid:28s} {ok:3d}/{tries:<3d} {100 * ok / tries:5.1f}%  |da| {change:.3f}", flush=True)
        ok = sum(v[0] for v in per_task.values())
        tries = sum(v[1] for v in per_task.values())
        change = np.nanmean([v[2] for v in per_task.values()])
        print(f"{name:16s} {'ALL':28s} {ok:3d}/{tries:<3d} {100 * ok / tries:5.1f}%  |da| {change:.3f}", flush=True)
