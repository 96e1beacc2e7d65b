"""The sweep engine: a preset's cells, run once each, resumably, on a local pool or on Ray.

Every cell is keyed by its resolved config's content hash (the MLflow tag ``config_hash``, the
same key the leaderboard counts once). A sweep skips keys already FINISHED, resumes interrupted
ones from their last checkpoint (``harness run --resume``), retries a failed one once and reports
done / running / failed and the time left as it goes.

Each cell runs as its own ``harness run`` process: a crash, a kill or a memory blow-up of one cell
cannot take the sweep or another cell with it, and a killed sweep leaves each run KILLED (the
process ends its MLflow run on SIGTERM), to be resumed by the next sweep.
"""

from __future__ import annotations

import os
import signal
import statistics
import subprocess
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from harness.api.errors import UsageError
from harness.experiments.presets import CellSpec

EXECUTORS = ("local", "ray")


@dataclass
class Job:
    """One cell to run: its key, the ``harness`` arguments and where its output goes."""

    key: str
    spec: CellSpec
    argv: list[str]
    log_path: Path
    estimate_s: float | None = None
    floor_s: float | None = None  # what the measured cells would need at least alone (``cpu_share``)
    attempts: int = 0
    status: str = "pending"  # pending | running | finished | failed
    seconds: float = 0.0


@dataclass
class Plan:
    """A preset expanded against the tracking store."""

    jobs: list[Job]  # every distinct cell, in preset order
    state: dict[str, str]  # key -> finished | interrupted | failed | new
    estimate_source: Counter = field(default_factory=Counter)

    def todo(self) -> list[Job]:
        return [j for j in self.jobs if self.state[j.key] != "finished"]


def make_plan(cells: list[CellSpec], profile: str, extra: dict[str, str], tracker, log_dir: Path) -> Plan:
    """Resolve every cell (bad values fail here, before anything runs), dedupe by key, look up state."""
    jobs, seen = [], set()
    for spec in cells:
        cfg = spec.resolve(profile, extra)
        key = cfg.config_hash()
        if key in seen:
            continue
        seen.add(key)
        argv = [*spec.cli_args(profile, extra), "--resume"]
        jobs.append(Job(key, spec, argv, log_dir / f"{key}.log"))
    runs = tracker.search()  # one read of the store for states and estimates
    state = cell_states(runs, [j.key for j in jobs])
    durations, floors = measured_durations(runs), measured_durations(runs, alone_floor=True)
    source: Counter = Counter()
    for j in jobs:
        j.estimate_s, how = estimate(j.spec, profile, durations)
        j.floor_s, _ = estimate(j.spec, profile, floors)
        source[how] += 1
    return Plan(jobs, state, source)


def cell_states(runs: list[Any], keys: list[str]) -> dict[str, str]:
    """finished (some run FINISHED), interrupted (RUNNING / KILLED), failed, or new, per key."""
    status: dict[str, set[str]] = {k: set() for k in keys}
    for run in runs:
        key = run.data.tags.get("config_hash")
        if key in status:
            status[key].add(run.info.status)
    out = {}
    for k, seen in status.items():
        out[k] = (
            "finished"
            if "FINISHED" in seen
            else "interrupted"
            if seen & {"RUNNING", "KILLED", "SCHEDULED"}
            else "failed"
            if "FAILED" in seen
            else "new"
        )
    return out


def measured_durations(runs: list[Any], alone_floor: bool = False) -> dict[tuple, list[tuple[float, str]]]:
    """(seconds, suite) of FINISHED runs, by (method, backbone, peft, suite, profile) and coarser keys.

    The seconds are the run's own ``cell_time_s`` (its working time over all attempts); a run of
    an older version without it counts its wall clock from start to end (which, for a resumed run,
    holds the pause between attempts: tens of hours were seen). With ``alone_floor``, only runs
    that logged their last attempt's CPU and wall seconds count, each as ``cell_time_s`` times
    that attempt's share of the machine's cores (``cpu_time_s / (attempt_time_s x machine.cores)``):
    its CPU seconds spread over all the cores, the least it could have taken alone. A cell run
    beside other jobs has a wall time well above that floor; one run alone, nearer it."""
    out: dict[tuple, list[tuple[float, str]]] = {}
    for run in runs:
        if run.info.status != "FINISHED" or not run.info.end_time:
            continue
        t, m = run.data.tags, run.data.metrics
        secs = m.get("cell_time_s")
        if alone_floor:
            cores = t.get("machine.cores")
            if secs is None or not m.get("attempt_time_s") or "cpu_time_s" not in m or not cores:
                continue
            secs *= min(1.0, m["cpu_time_s"] / (m["attempt_time_s"] * float(cores)))
        elif secs is None:
            secs = (run.info.end_time - run.info.start_time) / 1000
        for key in _estimate_keys(
            t.get("method"), t.get("backbone"), t.get("peft", "full"), t.get("suite"), t.get("profile")
        ):
            out.setdefault(key, []).append((secs, t.get("suite")))
    return out


def _family(suite: str | None) -> str:
    return (suite or "").split("-")[0]  # libero-*, simpler-*, dmc-*: one simulator each


def _estimate_keys(method, backbone, peft, suite, profile) -> list[tuple]:
    # From the exact cell kind to the coarsest: the same method on the same suite, anything on the
    # same suite, the same method on a suite of the same simulator (scaled), that simulator at all.
    fam = _family(suite)
    return [
        ("cell", method, backbone, peft, suite, profile),
        ("method", method, backbone, suite, profile),
        ("suite", suite, profile),
        ("method on a sibling suite", method, backbone, fam, profile),
        ("sibling suite", fam, profile),
    ]


def episode_budget(suite: str) -> float:
    """tasks x mean episode limit: how a suite's evaluation cost scales against a sibling's."""
    from harness.api.registry import SUITES

    if suite not in SUITES:
        return 1.0
    tasks = SUITES.get(suite).cls().tasks()
    return len(tasks) * statistics.mean(t.max_episode_steps for t in tasks)


def method_ratio(
    method: str, backbone: str, profile: str, durations: dict[tuple, list[tuple[float, str]]]
) -> float | None:
    """How much longer a cell of ``method`` takes than a supervised one of the same backbone: the
    median, over the suites where both were measured, of the ratio of their median wall times."""

    def median(key: tuple) -> float:
        return statistics.median(s for s, _ in durations[key])

    ratios = [
        median(key) / median(sup)
        for key in durations
        if key[:3] == ("method", method, backbone)
        and key[4] == profile
        and (sup := ("method", "supervised", backbone, key[3], profile)) in durations
    ]
    return statistics.median(ratios) if ratios else None


def estimate(spec: CellSpec, profile: str, durations: dict[tuple, list[tuple[float, str]]]) -> tuple[float | None, str]:
    """Median measured wall time of the closest kind of cell, and which kind it came from. A method
    never measured on this suite takes supervised's time here times the method's ratio to
    supervised where both ran (a SemiVLA or LAM cell trains 1.5-3x longer than a supervised one); a
    run on a sibling suite is scaled by the ratio of the two suites' episode budgets."""
    keys = _estimate_keys(spec.method, spec.backbone, spec.peft, spec.suite, profile)
    for key in keys[:2]:
        if key in durations:
            return statistics.median(s for s, _ in durations[key]), f"same {key[0]}"
    sup = durations.get(("method", "supervised", spec.backbone, spec.suite, profile))
    ratio = method_ratio(spec.method, spec.backbone, profile, durations) if spec.method != "supervised" else None
    if sup and ratio is not None:
        return statistics.median(s for s, _ in sup) * ratio, "supervised on the same suite x the method's ratio"
    for key in keys[2:]:
        if key in durations:
            scaled = [
                secs * (episode_budget(spec.suite) / episode_budget(suite) if suite != spec.suite else 1.0)
                for secs, suite in durations[key]
            ]
            return statistics.median(scaled), f"same {key[0]}"
    return None, "no measured run"


def label_collapse_warnings(plan: Plan, profile: str, extra: dict[str, str]) -> list[str]:
    """Label regimes of one row and suite that give the same number of labelled demonstrations."""
    seen: dict[tuple, dict[int, list[str]]] = {}
    for j in plan.jobs:
        s = j.spec
        if s.label_ratio is None or s.method == "zero-shot":
            continue
        demos = s.resolve(profile, extra).data.demos_per_task
        n = min(demos, max(1, int(round(s.label_ratio * demos))))
        seen.setdefault((s.row, s.suite, s.seed), {}).setdefault(n, []).append(f"{s.label_ratio:g}")
    out = set()
    for (row, suite, _), counts in seen.items():
        for n, ratios in counts.items():
            if len(set(ratios)) > 1:
                out.add(
                    f"label ratios {', '.join(sorted(set(ratios)))} all give {n} labelled demonstration(s) per task "
                    f"on {suite} ({row}); raise data.demos_per_task to tell them apart"
                )
    return sorted(out)


def auto_workers(threads_per_cell: int) -> int:
    """Cells at once on this machine: cores / threads per cell, and about 4 GiB of memory each."""
    cores = os.cpu_count() or 1
    try:
        mem_gib = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 2**30
    except (ValueError, OSError):
        mem_gib = 8.0
    return max(1, min(cores // max(1, threads_per_cell), int(mem_gib // 4)))


def fmt_duration(seconds: float | None) -> str:
    if seconds is None:
        return "?"
    m, s = divmod(int(round(seconds)), 60)
    h, m = divmod(m, 60)
    return f"{h}h{m:02d}m" if h else f"{m}m{s:02d}s"


class Progress:
    """Counts and time left, printed as cells start and end."""

    def __init__(self, total: int, workers: int, log: Callable[[str], None]) -> None:
        self.total, self.workers, self.log = total, workers, log
        self.done = self.failed = self.running = 0
        self.times: list[float] = []
        self.running_label = "running"  # Ray: submitted tasks wait for resources, so "running or queued"
        self.lock = threading.Lock()
        self.t0 = time.time()

    def start(self, job: Job) -> None:
        with self.lock:
            self.running += 1
            self.log(f"[sweep] start  {job.key} {job.spec.label()}  (log {job.log_path})")

    def end(self, job: Job, ok: bool, final: bool = True) -> None:
        with self.lock:
            self.running -= 1
            if ok:
                self.done += 1
                self.times.append(job.seconds)
            elif final:
                self.failed += 1
            left = self.total - self.done - self.failed
            mean = statistics.mean(self.times) if self.times else job.estimate_s
            eta = None if mean is None else mean * left / self.workers
            verdict = "done  " if ok else ("FAILED" if final else "failed, will retry")
            self.log(
                f"[sweep] {verdict} {job.key} in {fmt_duration(job.seconds)} | {self.done}/{self.total} done, "
                f"{self.running} {self.running_label}, {self.failed} failed, about {fmt_duration(eta)} left"
            )


def run_job(job: Job, env: dict[str, str], procs: set | None = None) -> int:
    """Run one cell as ``harness run ... --resume``; a signal to this call stops the cell cleanly.
    ``procs`` (when given) holds the live process, for a pool that must stop it from outside."""
    job.log_path.parent.mkdir(parents=True, exist_ok=True)
    with open(job.log_path, "a") as out:
        out.write(f"\n$ harness {' '.join(job.argv)}\n")
        out.flush()
        proc = subprocess.Popen(
            [sys.executable, "-m", "harness.cli", *job.argv],
            stdout=out,
            stderr=subprocess.STDOUT,
            env=env,
            preexec_fn=_end_with_parent if sys.platform.startswith("linux") else None,
        )
        if procs is not None:
            procs.add(proc)
        try:
            return proc.wait()
        except BaseException:
            _stop(proc)
            raise
        finally:
            if procs is not None:
                procs.discard(proc)


def _end_with_parent() -> None:
    """In the cell process, before it starts: SIGTERM it when the process that started it dies. A
    Ray worker killed mid-cell (SIGKILL, a lost node) would otherwise leave its cell running, and the
    sweep's retry would run that cell twice at once; with this the orphan ends its run KILLED and
    the retry resumes it from its last checkpoint."""
    import ctypes

    ctypes.CDLL(None).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG


def _stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)  # the cell ends its MLflow run KILLED and exits
        try:
            proc.wait(timeout=60)
        except subprocess.TimeoutExpired:
            proc.kill()


class LocalExecutor:
    """A pool of ``workers`` cell processes on this machine."""

    def __init__(self, workers: int) -> None:
        self.workers = workers
        self._procs: set[subprocess.Popen] = set()
        self._stopping = threading.Event()

    def run(self, jobs: list[Job], env: dict[str, str], progress: Progress, final: bool) -> None:
        def one(job: Job) -> None:
            if self._stopping.is_set():
                return
            progress.start(job)
            t = time.time()
            rc = run_job(job, env, self._procs)
            job.seconds = time.time() - t
            if self._stopping.is_set():
                return  # stopped from outside: neither done nor failed, resumed next time
            job.status = "finished" if rc == 0 else "failed"
            progress.end(job, rc == 0, final)

        with ThreadPoolExecutor(self.workers) as pool:
            futures = [pool.submit(one, j) for j in jobs]
            try:
                for fut in as_completed(futures):
                    fut.result()
            except BaseException:
                self._stopping.set()
                for f in futures:
                    f.cancel()
                for p in list(self._procs):
                    _stop(p)
                raise


def _ray_cell(argv: list[str], log_path: str, env: dict[str, str]) -> int:
    """The Ray task: one cell process (module-level so Ray can pickle it by reference)."""
    job = Job("", None, argv, Path(log_path))  # type: ignore[arg-type]
    return run_job(job, env)


class RayExecutor:
    """One Ray task per cell with its CPU (and GPU) resources; a local Ray instance unless
    ``address`` (or RAY_ADDRESS) names a cluster. MLflow must then be a tracking server every
    node reaches (``harness server``, MLFLOW_TRACKING_URI)."""

    def __init__(
        self, workers: int, cpus_per_cell: int, gpus_per_cell: float = 0.0, address: str | None = None
    ) -> None:
        self.workers, self.cpus, self.gpus, self.address = workers, cpus_per_cell, gpus_per_cell, address

    def run(self, jobs: list[Job], env: dict[str, str], progress: Progress, final: bool) -> None:
        try:
            import ray
        except ImportError as exc:
            raise UsageError("--executor ray needs the package ray (pip install 'ray==2.60.0')") from exc
        if not ray.is_initialized():
            address = self.address or os.environ.get("RAY_ADDRESS")
            if address:
                ray.init(address=address, log_to_driver=False)
            else:  # a local instance sized to run `workers` cells at once
                ray.init(num_cpus=self.workers * self.cpus, num_gpus=0, include_dashboard=False, log_to_driver=False)
        task = ray.remote(num_cpus=self.cpus, num_gpus=self.gpus, max_retries=0)(_ray_cell)
        progress.running_label = "running or queued"
        pending: dict[Any, tuple[Job, float]] = {}
        try:
            for job in jobs:
                progress.start(job)
                pending[task.remote(job.argv, str(job.log_path), env)] = (job, time.time())
            while pending:
                ready, _ = ray.wait(list(pending), num_returns=1)
                for ref in ready:
                    job, t = pending.pop(ref)
                    try:
                        rc = ray.get(ref)
                    except Exception:  # noqa: BLE001 - the task itself died: a failed cell
                        rc = 1
                    job.seconds = time.time() - t
                    job.status = "finished" if rc == 0 else "failed"
                    progress.end(job, rc == 0, final)
        except BaseException:
            for ref in pending:
                ray.cancel(ref)  # KeyboardInterrupt in the task: run_job stops its cell process
            raise


def cell_env(env: dict[str, str], workers: int) -> dict[str, str]:
    """The environment of the sweep's cell processes. With several cells at once, OpenMP threads
    sleep when idle (``OMP_WAIT_POLICY=PASSIVE``) unless the user chose a policy: libgomp's default
    spin-wait made two 2-thread cells on 2 cores each run 16-21x slower than alone, PASSIVE 1.3-1.4x
    (``benchmarks/bench_concurrency.py``). A lone cell keeps the default, which measured 20-25%
    faster alone than PASSIVE."""
    if workers > 1 and "OMP_WAIT_POLICY" not in env:
        env = {**env, "OMP_WAIT_POLICY": "PASSIVE"}
    return env


def run_plan(plan: Plan, executor, *, retries: int = 1, log: Callable[[str], None] = print) -> dict[str, int]:
    """Run the plan's unfinished cells; a failed cell is retried ``retries`` times (resuming)."""
    todo = plan.todo()
    env = cell_env(dict(os.environ), executor.workers)
    progress = Progress(len(todo), executor.workers, log)
    for attempt in range(retries + 1):
        round_jobs = [j for j in todo if j.status != "finished"]
        if not round_jobs:
            break
        for j in round_jobs:
            j.attempts += 1
        if attempt:
            log(f"[sweep] retrying {len(round_jobs)} failed cell(s) once, resuming from their checkpoints")
            progress.failed = 0
        executor.run(round_jobs, env, progress, final=attempt == retries)
    counts = Counter(j.status for j in todo)
    return {
        "finished": counts.get("finished", 0),
        "failed": counts.get("failed", 0),
        "skipped": len(plan.jobs) - len(todo),
    }


def make_executor(
    name: str, workers: int, threads_per_cell: int, gpus_per_cell: float = 0.0, address: str | None = None
):
    if name not in EXECUTORS:
        raise UsageError(f"unknown executor {name!r}; valid executors: {', '.join(EXECUTORS)}")
    if name == "ray":
        return RayExecutor(workers, threads_per_cell, gpus_per_cell, address)
    return LocalExecutor(workers)


__all__ = [
    "EXECUTORS",
    "Job",
    "LocalExecutor",
    "Plan",
    "RayExecutor",
    "auto_workers",
    "cell_env",
    "label_collapse_warnings",
    "make_executor",
    "make_plan",
    "run_plan",
]
