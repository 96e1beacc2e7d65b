"""Each task's expert success rate: N episodes per task from the demonstration split's initial states.

Uses the demo generator itself (``harness.demos``), so the figure is the one a cell's demo set
is built with. Run: .venv/bin/python benchmarks/expert_success.py [N] [suite ...]
"""
from __future__ import annotations

import sys

from harness import demos
from harness.registry import SUITES, load_plugins


def rates(suite, n: int, workers: int = 2) -> dict[str, tuple[int, int]]:
    """task id -> (successes, tries) over the first n demo-split initial states."""
    out = {}
    for task, kept, tries in demos._rolled(suite, suite.tasks(), n, 32, workers, stop_at_tries=n):
        out[task.id] = (len(kept), tries)
    return out


if __name__ == "__main__":
    load_plugins()
    n = int(sys.argv[1]) if len(sys.argv) > 1 else 10
    names = sys.argv[2:] or [e.name for e in SUITES]
    for name in names:
        entry = SUITES.get(name)
        suite = entry.cls(entry.config_cls(cameras=entry.cls().obs_spec(32).cameras[:1]))
        for tid, (ok, tries) in rates(suite, n).items():
            print(f"{name:16s} {tid:28s} {ok:3d}/{tries:<3d} {100 * ok / tries:5.1f}%", flush=True)
