"""Reading finished runs back from the store, the same way for the leaderboard and the report."""

from __future__ import annotations

from typing import Any


def latest_per_cell(runs: list[Any]) -> dict[str, Any]:
    """The latest (by start time) of the given runs for every cell (config hash): a rerun of a
    cell replaces its earlier runs, so each configuration and seed counts once. A run without a
    config hash (older harness versions) is a cell of its own."""
    latest: dict[str, Any] = {}
    for run in sorted(runs, key=lambda r: r.info.start_time):
        latest[run.data.tags.get("config_hash", run.info.run_id)] = run
    return latest
