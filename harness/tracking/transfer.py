"""Moving finished runs between tracking stores as one portable file.

A sweep on another machine (a GPU box, a cluster node, an earlier session whose data directory is
gone) leaves its results in its own store. ``harness export`` writes that store's FINISHED runs
to a gzipped JSON-lines file; ``harness import`` recreates them, with their tags (the cell's
``config_hash`` among them), parameters, metric histories, start and end times and the small
text artifacts the leaderboard and the report read (``episodes.csv``, ``config.json``, ...), so a
sweep on the importing store skips those cells and a report counts them as if they ran there.
Policy weights, videos and plots stay behind: they are large, and no table is computed from them.

Hand-written rather than ``mlflow-export-import``: that package moves whole experiments with
every artifact, and the harness needs a selective, idempotent merge into an existing store.
"""

from __future__ import annotations

import gzip
import json
import tempfile
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from harness.api.errors import HarnessError
from harness.tracking.store import Tracker

FORMAT = "vla-harness-runs/1"
TEXT_SUFFIXES = (".csv", ".json", ".txt", ".md")  # per-episode records, configs, summaries
MAX_ARTIFACT_BYTES = 4 * 2**20
ORIGIN_TAG = "imported_from"  # the run id in the store it came from


def _artifact_files(tracker: Tracker, run_id: str, path: str = "") -> Iterable[str]:
    for info in tracker.client.list_artifacts(run_id, path or None):
        if info.is_dir:
            yield from _artifact_files(tracker, run_id, info.path)
        elif info.path.endswith(TEXT_SUFFIXES) and (info.file_size or 0) <= MAX_ARTIFACT_BYTES:
            yield info.path


def run_record(tracker: Tracker, run: Any) -> dict[str, Any]:
    """One FINISHED run as a JSON-ready dict (tags, params, full metric histories, text artifacts)."""
    run_id = run.info.run_id
    metrics = {
        key: [(m.step, m.timestamp, m.value) for m in tracker.client.get_metric_history(run_id, key)]
        for key in run.data.metrics
    }
    artifacts = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name in _artifact_files(tracker, run_id):
            artifacts[name] = tracker.artifact(run, name, tmp).read_text()
    return {
        "format": FORMAT,
        "run_id": run.data.tags.get(ORIGIN_TAG, run_id),  # a re-export keeps the first origin
        "run_name": run.info.run_name,
        "start_time": run.info.start_time,
        "end_time": run.info.end_time,
        "tags": {k: v for k, v in run.data.tags.items() if not k.startswith("mlflow.")},
        "params": dict(run.data.params),
        "metrics": metrics,
        "artifacts": artifacts,
    }


def export_runs(tracker: Tracker, path: Path, suites: tuple[str, ...] = ()) -> int:
    """Write the store's FINISHED runs (of ``suites``, or all) to ``path``; returns how many."""
    runs = [r for r in tracker.finished_runs() if not suites or r.data.tags.get("suite") in suites]
    path.parent.mkdir(parents=True, exist_ok=True)
    partial = path.with_name(path.name + ".partial")  # a crash mid-export leaves the old file intact
    with gzip.open(partial, "wt") as f:
        for run in sorted(runs, key=lambda r: r.info.start_time):
            f.write(json.dumps(run_record(tracker, run)) + "\n")
    partial.replace(path)
    return len(runs)


def read_records(path: Path) -> list[dict[str, Any]]:
    """The runs in an export file; a file that is not one is a one-line error."""
    try:
        with gzip.open(path, "rt") as f:
            records = [json.loads(line) for line in f if line.strip()]
    except (OSError, EOFError, json.JSONDecodeError) as exc:
        raise HarnessError(f"{path} is not a run export of `harness export` ({type(exc).__name__}: {exc})") from None
    for r in records:
        if r.get("format") != FORMAT:
            raise HarnessError(f"{path}: unknown export format {r.get('format')!r}; this harness reads {FORMAT!r}")
    return records


def import_runs(tracker: Tracker, path: Path) -> tuple[int, int]:
    """Recreate the runs of ``path`` in the store, FINISHED; a run already there (by its origin id)
    is skipped, so importing the same file twice adds nothing. Returns (imported, skipped)."""
    from mlflow.entities import Metric, Param

    records = read_records(path)
    present = {r.data.tags.get(ORIGIN_TAG, r.info.run_id) for r in tracker.search()}
    imported = skipped = 0
    for rec in records:
        if rec["run_id"] in present:
            skipped += 1
            continue
        run = tracker.client.create_run(
            tracker.experiment_id,
            start_time=rec["start_time"],
            tags={**rec["tags"], ORIGIN_TAG: rec["run_id"]},
            run_name=rec["run_name"],
        )
        rid = run.info.run_id
        params = [Param(k, v) for k, v in rec["params"].items()]
        for i in range(0, len(params), 100):  # MLflow's batch limits
            tracker.client.log_batch(rid, params=params[i : i + 100])
        metrics = [Metric(k, v, ts, step) for k, hist in rec["metrics"].items() for step, ts, v in hist]
        for i in range(0, len(metrics), 1000):
            tracker.client.log_batch(rid, metrics=metrics[i : i + 1000])
        with tempfile.TemporaryDirectory() as tmp:
            for name, text in rec["artifacts"].items():
                f = Path(tmp, name)
                f.parent.mkdir(parents=True, exist_ok=True)
                f.write_text(text)
            for item in sorted(Path(tmp).iterdir()):
                if item.is_dir():
                    tracker.client.log_artifacts(rid, str(item), item.name)
                else:
                    tracker.client.log_artifact(rid, str(item))
        tracker.client.set_terminated(rid, "FINISHED", end_time=rec["end_time"])
        present.add(rec["run_id"])
        imported += 1
    return imported, skipped
