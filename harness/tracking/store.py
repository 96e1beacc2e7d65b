"""MLflow tracking: a local SQLite store in the data directory unless MLFLOW_TRACKING_URI is set.

Uses ``MlflowClient`` (not the fluent API) so a run can be reopened by id for ``--resume`` and
ended with an explicit status. Metrics are buffered and written with ``log_batch``.
"""

from __future__ import annotations

import os
import time
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from harness.api.errors import HarnessError

# Telemetry stays off unless the user turned it on explicitly.
os.environ.setdefault("MLFLOW_DISABLE_TELEMETRY", "true")
# Artifacts are read back file by file (reports, exports): one progress bar per file is noise.
os.environ.setdefault("MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR", "false")

EXPERIMENT = "vla-harness"
# MLflow and alembic announce every schema creation and migration at INFO ("Creating initial MLflow
# database tables..."), on --dry-run and import too; the harness logs nothing at INFO, so neither do
# they, unless the user asks for MLflow's own level (MLFLOW_LOGGING_LEVEL).
QUIET_LOGGERS = ("mlflow.store.db.utils", "alembic")


def _quiet_migrations() -> None:
    import logging

    if os.environ.get("MLFLOW_LOGGING_LEVEL"):
        return
    for name in QUIET_LOGGERS:
        logging.getLogger(name).setLevel(logging.WARNING)


RUN_TAGS = ("method", "backbone", "suite", "labels", "seed", "config_hash", "variant")


def tracking_uri(data_dir: Path) -> str:
    uri = os.environ.get("MLFLOW_TRACKING_URI")
    return uri or f"sqlite:///{(data_dir / 'mlflow.db').resolve()}"


def prepare_local_store(data_dir: Path) -> None:
    """Create (migrate) the data directory's sqlite store under its lock, creating no experiment:
    ``harness server`` calls it before serving, so cells that open the file directly at the same
    moment never race the server's own migrations."""
    from filelock import FileLock
    from mlflow.tracking import MlflowClient

    _quiet_migrations()
    db = (data_dir / "mlflow.db").resolve()
    with FileLock(str(db) + ".lock"):
        try:
            MlflowClient(f"sqlite:///{db}").search_experiments(max_results=1)
        except Exception as exc:
            raise _unopenable(db, None, exc) from exc


def _unopenable(db: Path | None, uri: str | None, exc: Exception) -> HarnessError:
    """One line for a store that cannot be opened: a damaged file, a server that is not there."""
    where = f"tracking store {db}" if db is not None else f"tracking server {uri}"
    hint = (
        "move it aside or set HARNESS_HOME to another folder"
        if db is not None
        else "start it with `harness server` or unset MLFLOW_TRACKING_URI"
    )
    first = (str(exc).strip().splitlines() or [type(exc).__name__])[0][:200]
    return HarnessError(f"{where} cannot be opened ({type(exc).__name__}: {first}); {hint}")


class Tracker:
    """One experiment in one tracking store; creates, reopens, logs to and ends runs."""

    def __init__(self, data_dir: Path, experiment: str = EXPERIMENT) -> None:
        self.uri = tracking_uri(data_dir)
        self.data_dir = data_dir
        if self.uri.startswith("sqlite:///"):
            # The first use of a store runs its schema migrations; two processes migrating one
            # file at once break it. A lock beside the store serialises opening it.
            from filelock import FileLock

            db = Path(self.uri[len("sqlite:///") :])
            with FileLock(str(db) + ".lock"):
                self._open(experiment, db)
        else:
            self._open(experiment, None)
        self.run_id: str | None = None
        self._buffer: list[Any] = []

    def _open(self, experiment: str, db: Path | None) -> None:
        from mlflow.exceptions import MlflowException
        from mlflow.tracking import MlflowClient

        _quiet_migrations()
        # No mlflow.set_tracking_uri: it writes MLFLOW_TRACKING_URI into os.environ, which would
        # leak this store into every later Tracker of the process (and its subprocesses).
        try:
            self.client = MlflowClient(self.uri)
            exp = self.client.get_experiment_by_name(experiment)
        except Exception as exc:  # a damaged file, a server that is not there
            raise _unopenable(db, self.uri, exc) from exc
        if exp is not None:
            self.experiment_id = exp.experiment_id
            return
        location = None
        if db is not None:  # a tracking server (``harness server``) stores artifacts itself
            artifacts = (self.data_dir / "artifacts").resolve()
            artifacts.mkdir(parents=True, exist_ok=True)
            location = artifacts.as_uri()
        try:
            self.experiment_id = self.client.create_experiment(experiment, artifact_location=location)
        except MlflowException as exc:  # another process created it first: use theirs
            if exc.error_code != "RESOURCE_ALREADY_EXISTS":
                raise
            self.experiment_id = self.client.get_experiment_by_name(experiment).experiment_id

    # -- runs -----------------------------------------------------------------------------------
    def find_unfinished(self, config_hash: str) -> str | None:
        """The latest run of this cell that did not finish (for --resume)."""
        runs = self.client.search_runs(
            [self.experiment_id],
            filter_string=f"tags.config_hash = '{config_hash}' and attributes.status != 'FINISHED'",
            order_by=["attributes.start_time DESC"],
            max_results=1,
        )
        return runs[0].info.run_id if runs else None

    def start(self, tags: dict[str, str], run_name: str, resume_id: str | None = None) -> str:
        if resume_id is not None:
            self.client.update_run(resume_id, status="RUNNING")
            self.run_id = resume_id
        else:
            run = self.client.create_run(self.experiment_id, tags=tags, run_name=run_name)
            self.run_id = run.info.run_id
        return self.run_id

    @contextmanager
    def ending(self) -> Iterator[None]:
        """Ends the run FINISHED when the block completes, KILLED on an interrupt, FAILED otherwise."""
        try:
            yield
        except KeyboardInterrupt:
            self.end("KILLED")
            raise
        except BaseException:
            self.end("FAILED")
            raise
        self.end("FINISHED")

    def end(self, status: str) -> None:
        if self.run_id is None:
            return
        if status == "FINISHED":
            self.flush()
        else:  # metrics past the last checkpoint: a resume logs those steps again
            self.drop_buffer()
        self.client.set_terminated(self.run_id, status=status)

    # -- logging --------------------------------------------------------------------------------
    def log_params(self, params: dict[str, Any]) -> None:
        from mlflow.entities import Param

        existing = self.client.get_run(self.run_id).data.params
        items = [Param(k, str(v)) for k, v in params.items() if k not in existing]
        for i in range(0, len(items), 100):  # MLflow takes at most 100 params per batch
            self.client.log_batch(self.run_id, params=items[i : i + 100])

    def set_tags(self, tags: dict[str, Any]) -> None:
        from mlflow.entities import RunTag

        self.client.log_batch(self.run_id, tags=[RunTag(k, str(v)) for k, v in tags.items()])

    def log_metrics(self, metrics: dict[str, float], step: int) -> None:
        """Buffered; written by :meth:`flush` (at checkpoints and at the end)."""
        from mlflow.entities import Metric

        now = int(time.time() * 1000)
        self._buffer += [Metric(k, float(v), now, step) for k, v in metrics.items()]

    def flush(self) -> None:
        for i in range(0, len(self._buffer), 1000):
            self.client.log_batch(self.run_id, metrics=self._buffer[i : i + 1000])
        self._buffer = []

    def drop_buffer(self) -> None:
        """Forget buffered metrics past the last checkpoint (a resumed run logs them again)."""
        self._buffer = []

    def log_artifacts(self, paths: Iterable[tuple[Path, str | None]]) -> None:
        for path, artifact_path in paths:
            if path.is_dir():
                self.client.log_artifacts(self.run_id, str(path), artifact_path)
            else:
                self.client.log_artifact(self.run_id, str(path), artifact_path)

    # -- reading --------------------------------------------------------------------------------
    def artifact(self, run: Any, name: str, dst: str) -> Path:
        """Local path of one artifact file of ``run``.

        The store records each run's artifact location as an absolute path; when the data
        directory was moved or copied that path is gone, and the file is found under this data
        directory's ``artifacts/`` at the same relative place (so a data directory is relocatable).
        """
        from urllib.parse import unquote, urlparse

        uri = run.info.artifact_uri
        if uri.startswith("file://"):
            recorded = Path(unquote(urlparse(uri).path))
            if not recorded.exists() and "artifacts" in recorded.parts:
                first = recorded.parts.index("artifacts")  # <home>/artifacts/<experiment>/<run>/artifacts
                moved = self.data_dir.joinpath("artifacts", *recorded.parts[first + 1 :])
                if (moved / name).exists():
                    return moved / name
        return Path(self.client.download_artifacts(run.info.run_id, name, dst))

    def finished_runs(self, suite: str | None = None) -> list[Any]:
        flt = "attributes.status = 'FINISHED'"
        if suite:
            flt += f" and tags.suite = '{suite}'"
        return self.search(flt)

    def search(self, filter_string: str = "") -> list[Any]:
        """Every run of the experiment matching the filter, across result pages."""
        out, token = [], None
        while True:
            page = self.client.search_runs(
                [self.experiment_id], filter_string=filter_string, max_results=1000, page_token=token
            )
            out += list(page)
            token = page.token
            if not token:
                return out
