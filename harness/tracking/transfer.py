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
import math
import shutil
import tempfile
from collections.abc import Iterable
from pathlib import Path, PurePosixPath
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


class _Bad(Exception):
    """A record that does not hold what an export writes (the message names what)."""


def _check_str_map(rec: dict[str, Any], key: str) -> None:
    value = rec[key]
    if not isinstance(value, dict) or not all(isinstance(k, str) and isinstance(v, str) for k, v in value.items()):
        raise _Bad(f"{key!r} must map strings to strings")


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _check_metrics(metrics: Any) -> None:
    if not isinstance(metrics, dict):
        raise _Bad("'metrics' must map metric names to histories")
    for key, hist in metrics.items():
        if not isinstance(key, str) or not isinstance(hist, list):
            raise _Bad(f"metric {key!r}: its history must be a list of [step, timestamp, value]")
        for point in hist:
            if not (isinstance(point, list) and len(point) == 3 and _is_int(point[0]) and _is_int(point[1])):
                raise _Bad(f"metric {key!r}: point {point!r} is not [step, timestamp, value]")
            value = point[2]
            # NaN is a value the harness logs (a rank correlation over a constant); infinity it never does.
            if not isinstance(value, int | float) or isinstance(value, bool) or math.isinf(value):
                raise _Bad(f"metric {key!r}: value {value!r} is not a number (finite, or NaN)")


def safe_artifact_name(name: Any) -> PurePosixPath:
    """An artifact's name as a relative path inside the run's artifact folder; a name that is not
    one (absolute, with ``..``, empty, not a text artifact) is refused, so a crafted export cannot
    write outside the temporary folder an import stages its artifacts in."""
    if not isinstance(name, str) or not name or "\\" in name or "\x00" in name:
        raise _Bad(f"artifact name {name!r} is not a relative path")
    path = PurePosixPath(name)
    if path.is_absolute() or name.startswith("~") or any(part in ("..", "") for part in name.split("/")):
        raise _Bad(f"artifact name {name!r} is not a relative path inside the run's artifacts")
    if not name.endswith(TEXT_SUFFIXES):
        raise _Bad(f"artifact name {name!r} is not a text artifact ({', '.join(TEXT_SUFFIXES)})")
    return path


# What each record must hold: key -> the check of its value.
REQUIRED: dict[str, Any] = {
    "run_id": lambda v: isinstance(v, str) and bool(v),
    "run_name": lambda v: v is None or isinstance(v, str),
    "start_time": _is_int,
    "end_time": lambda v: v is None or _is_int(v),
}


def check_record(rec: Any) -> None:
    """Raise :class:`_Bad` unless ``rec`` is a run record of this harness's export format."""
    if not isinstance(rec, dict):
        raise _Bad("a record must be a JSON object")
    if rec.get("format") != FORMAT:
        raise _Bad(f"unknown export format {rec.get('format')!r}; this harness reads {FORMAT!r}")
    missing = [k for k in (*REQUIRED, "tags", "params", "metrics", "artifacts") if k not in rec]
    if missing:
        raise _Bad(f"missing key(s) {', '.join(map(repr, missing))}")
    for key, ok in REQUIRED.items():
        if not ok(rec[key]):
            raise _Bad(f"{key!r} has a bad value {rec[key]!r}")
    for key in ("tags", "params", "artifacts"):
        _check_str_map(rec, key)
    _check_metrics(rec["metrics"])
    for name, text in rec["artifacts"].items():
        safe_artifact_name(name)
        if len(text.encode()) > MAX_ARTIFACT_BYTES:
            raise _Bad(f"artifact {name!r} is larger than {MAX_ARTIFACT_BYTES} bytes")


def read_records(path: Path) -> list[dict[str, Any]]:
    """The runs in an export file, every record checked before any is used; a file that is not an
    export, or any record that is not a run record, is a one-line error naming its line number."""
    records = []
    try:
        with gzip.open(path, "rt") as f:
            for number, line in enumerate(f, start=1):
                if not line.strip():
                    continue
                try:
                    rec = json.loads(line)
                    check_record(rec)
                except json.JSONDecodeError as exc:
                    raise HarnessError(f"{path}:{number}: not a JSON record ({exc})") from None
                except _Bad as exc:
                    what = rec.get("run_id") if isinstance(rec, dict) and isinstance(rec.get("run_id"), str) else None
                    run = f" (run {what})" if what else ""
                    raise HarnessError(f"{path}:{number}{run}: {exc}") from None
                records.append(rec)
    except (OSError, EOFError, UnicodeDecodeError) as exc:
        raise HarnessError(f"{path} is not a run export of `harness export` ({type(exc).__name__}: {exc})") from None
    return records


def _stage_artifacts(rec: dict[str, Any], tmp: Path) -> None:
    root = tmp.resolve()
    for name, text in rec["artifacts"].items():
        f = (root / safe_artifact_name(name)).resolve()
        if root not in f.parents:  # a symlink or a name the checks above missed: never write there
            raise HarnessError(f"run {rec['run_id']}: artifact name {name!r} resolves outside the import folder")
        f.parent.mkdir(parents=True, exist_ok=True)
        f.write_text(text)


def _discard(tracker: Tracker, run_id: str) -> None:
    """Remove a half-imported run: its rows (MLflow's own garbage collection does the same, through
    the store's hard delete; a plain delete would leave a deleted run in the database) and artifacts."""
    info = tracker.client.get_run(run_id).info
    tracker.client.delete_run(run_id)
    store = getattr(tracker.client, "_tracking_client", None)
    store = getattr(store, "store", None)
    if hasattr(store, "_hard_delete_run"):
        store._hard_delete_run(run_id)
    uri = info.artifact_uri or ""
    if uri.startswith("file:"):
        from urllib.parse import urlparse

        shutil.rmtree(Path(urlparse(uri).path).parent, ignore_errors=True)


def _create(tracker: Tracker, rec: dict[str, Any], staged: Path) -> None:
    from mlflow.entities import Metric, Param

    run = tracker.client.create_run(
        tracker.experiment_id,
        start_time=rec["start_time"],
        tags={**rec["tags"], ORIGIN_TAG: rec["run_id"]},
        run_name=rec["run_name"],
    )
    rid = run.info.run_id
    try:
        params = [Param(k, v) for k, v in rec["params"].items()]
        for i in range(0, len(params), 100):  # MLflow's batch limits
            tracker.client.log_batch(rid, params=params[i : i + 100])
        metrics = [Metric(k, v, ts, step) for k, hist in rec["metrics"].items() for step, ts, v in hist]
        for i in range(0, len(metrics), 1000):
            tracker.client.log_batch(rid, metrics=metrics[i : i + 1000])
        for item in sorted(staged.iterdir()):
            if item.is_dir():
                tracker.client.log_artifacts(rid, str(item), item.name)
            else:
                tracker.client.log_artifact(rid, str(item))
        tracker.client.set_terminated(rid, "FINISHED", end_time=rec["end_time"])
    except BaseException as exc:  # all or nothing: no RUNNING stub that a later import would skip
        _discard(tracker, rid)
        if isinstance(exc, Exception):
            raise HarnessError(
                f"run {rec['run_id']}: import failed, nothing kept ({type(exc).__name__}: {exc})"
            ) from exc
        raise


def import_runs(tracker: Tracker, path: Path) -> tuple[int, int]:
    """Recreate the runs of ``path`` in the store, FINISHED; a run already there (by its origin id)
    is skipped, so importing the same file twice adds nothing. The whole file is checked before the
    first run is created, and each run is created whole or not at all. Returns (imported, skipped)."""
    records = read_records(path)
    present = {r.data.tags.get(ORIGIN_TAG, r.info.run_id) for r in tracker.search()}
    imported = skipped = 0
    for rec in records:
        if rec["run_id"] in present:
            skipped += 1
            continue
        with tempfile.TemporaryDirectory() as tmp:
            _stage_artifacts(rec, Path(tmp))
            _create(tracker, rec, Path(tmp))
        present.add(rec["run_id"])
        imported += 1
    return imported, skipped
