"""The sweep engine for real: a smoke sweep killed half-way and restarted repeats no finished cell;
the Ray executor runs the same cells; estimates come from measured runs; the tracking server."""

import os
import signal
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.request

import pytest
from conftest import REPO, run_cli

from harness.api.registry import load_plugins

pytestmark = pytest.mark.slow  # simulators, whole cells or sweeps: `pytest -m "not slow"` skips them

load_plugins()
SWEEP = [
    "sweep",
    "--preset",
    "many-model",
    "--suites",
    "dmc-reacher",
    "--backbones",
    "openvla",
    "--profile",
    "smoke",
    "--set",
    "eval.episodes_per_task=1",
    "--set",
    "eval.videos_per_task=0",
    "--workers",
    "1",
]


def _runs(home):
    from harness.tracking.store import Tracker

    t = Tracker(home)
    return t.client.search_runs([t.experiment_id], max_results=1000)


def _finished_by_key(home):
    out = {}
    for r in _runs(home):
        if r.info.status == "FINISHED":
            out.setdefault(r.data.tags["config_hash"], []).append(r.info.run_id)
    return out


def _sweep_process(home, *extra, env_extra=None):
    env = dict(os.environ, HARNESS_HOME=str(home), **(env_extra or {}))
    return subprocess.Popen(
        [sys.executable, "-m", "harness.cli", *SWEEP, *extra],
        cwd=REPO,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )


def test_local_sweep_killed_half_way_resumes_without_repeating_finished_cells(home):
    args = ["--methods", "supervised", "--seeds", "2"]
    proc = _sweep_process(home, *args)
    deadline = time.time() + 400
    while time.time() < deadline and not _finished_by_key(home):
        time.sleep(2)
    assert _finished_by_key(home), "no cell finished in time"
    proc.send_signal(signal.SIGTERM)
    out, _ = proc.communicate(timeout=120)
    assert proc.returncode == 130, out
    before = _finished_by_key(home)
    assert len(before) == 1, out  # killed while the second cell ran
    states = {r.info.status for r in _runs(home)}
    assert "RUNNING" not in states  # the interrupted cell ended its run (KILLED), it did not hang
    proc = _sweep_process(home, *args)
    out, _ = proc.communicate(timeout=600)
    assert proc.returncode == 0, out
    assert f"{len(before)} already finished" in out and "0 failed" in out
    after = _finished_by_key(home)
    assert len(after) == 2 and all(len(ids) == 1 for ids in after.values())  # each cell counted once
    assert all(after[k] == ids for k, ids in before.items())  # finished cells were not run again
    # a third sweep has nothing to do
    n_runs = len(_runs(home))
    assert run_cli(*SWEEP, *args) == 0
    assert len(_runs(home)) == n_runs and _finished_by_key(home) == after  # no new run


@pytest.mark.slow
def test_a_ray_sweep_survives_a_worker_killed_mid_cell(home):
    """The Ray executor runs the cells (a semi-supervised method's, two seeds on two workers), and a
    SIGKILL of the Ray worker running one ends its cell process with it (its run KILLED): the sweep
    retries the cell from its last checkpoint, and every cell ends FINISHED exactly once."""
    import psutil

    from harness.results import model
    from harness.results.leaderboard import collect
    from harness.tracking.store import Tracker

    args = ["--methods", "fixmatch", "--seeds", "2", "--executor", "ray", "--workers", "2"]
    # The first cell to write its checkpoint at step 40 pauses there for 30 s and names itself in
    # `marker` (harness.faults): it is killed mid-cell, past a checkpoint, however fast or starved the
    # cells run, while the other cell and the retry run on without a pause.
    args += ["--set", "train.steps=80", "--set", "train.checkpoint_every=40"]
    marker = home / "paused-cell.pid"
    pause = {"HARNESS_PAUSE_AFTER_STEP": "40", "HARNESS_PAUSE_SECONDS": "30", "HARNESS_PAUSE_ONCE": str(marker)}
    proc = _sweep_process(home, *args, env_extra=pause)
    victim = None
    try:
        deadline = time.time() + 400
        while time.time() < deadline and victim is None:
            time.sleep(0.25)
            pid = marker.read_text().strip() if marker.exists() else ""
            if pid:  # written just after the file is made
                cell = psutil.Process(int(pid))
                parent = cell.parent()
                assert parent is not None and "harness.cli" not in " ".join(parent.cmdline()), "not under Ray"
                victim = (cell, parent)  # the paused cell, past its first checkpoint, and its Ray worker
        assert victim is not None, "no cell reached a checkpoint under a Ray worker in time"
        cell, worker = victim
        worker.send_signal(signal.SIGKILL)
        psutil.wait_procs([cell], timeout=90)
        assert not cell.is_running(), "the cell outlived its Ray worker"
        out, _ = proc.communicate(timeout=900)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, out
    runs = _runs(home)
    assert {r.info.status for r in runs} == {"FINISHED"}, [(r.info.run_id, r.info.status) for r in runs]
    finished = _finished_by_key(home)
    assert len(finished) == 2 and all(len(ids) == 1 for ids in finished.values()), finished  # once each
    assert "retry" in out.lower() and "2 run, 0 already finished, 0 failed" in out, out
    assert {r.data.tags["method"] for r in runs} == {"fixmatch"}
    logs = "".join(p.read_text() for p in home.glob("sweeps/many-model/*.log"))
    assert "resume: using" in logs, out + logs  # the retry went on from the checkpoint, not from step 0
    (row,) = collect(model.collect(Tracker(home)))  # one configuration: its label carries the --set
    assert sorted(row.seeds) == [0, 1]  # the leaderboard counts each seed once


def test_dry_run_lists_cells_and_estimates_from_measured_runs(empty_home, capsys):
    from harness.experiments.presets import Options, expand
    from harness.tracking.store import Tracker

    t = Tracker(empty_home)
    cell = expand("main", Options(suites=("dmc-reacher",), methods=("supervised",)))[0]
    cfg = cell.resolve("smoke")
    run = t.client.create_run(
        t.experiment_id,
        start_time=1_000_000,
        tags={
            "method": "supervised",
            "backbone": "openvla",
            "peft": cell.peft,
            "suite": "dmc-reacher",
            "profile": "smoke",
            "config_hash": cfg.config_hash(),
        },
    )
    # 2 minutes of work; the run lay interrupted for 10 hours, which an estimate must not count
    t.client.log_metric(run.info.run_id, "cell_time_s", 120.0)
    # its last attempt beside other jobs: 60 CPU seconds in 120 s on 2 cores, a quarter of the machine
    t.client.log_metric(run.info.run_id, "cpu_time_s", 60.0)
    t.client.log_metric(run.info.run_id, "attempt_time_s", 120.0)
    t.client.set_tag(run.info.run_id, "machine.cores", "2")
    t.client.set_terminated(run.info.run_id, "FINISHED", end_time=1_000_000 + 10 * 3600_000)
    assert (
        run_cli(
            "sweep", "--preset", "main", "--suites", "dmc-reacher", "--profile", "smoke", "--dry-run", "--workers", "1"
        )
        == 0
    )
    out = capsys.readouterr().out
    assert "11 cells (1 finished, 10 new); 10 to run on 1 worker(s)" in out
    assert "estimated 20m00s" in out  # 10 cells x the measured 2 minutes of the same profile and suite
    assert "1 from same cell" in out and "finished" in out
    assert "at least 5m00s alone" in out  # 10 cells x 120 s x 0.25 of the machine's cores
    # and the whole table's time, the finished cell included, as if none had run
    assert "the whole table (11 cells, none run): estimated 22m00s; at least 5m30s alone" in out
    assert run_cli("sweep", "--preset", "label-ratio", "--suites", "dmc-reacher", "--dry-run") == 0
    assert "all give 1 labelled demonstration(s) per task" in capsys.readouterr().out  # 1%, 5%, 10% of 10 demos


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_tracking_server_serves_this_data_directory(empty_home, monkeypatch):
    port = _free_port()
    env = dict(os.environ, HARNESS_HOME=str(empty_home))
    server = subprocess.Popen(
        [sys.executable, "-m", "harness.cli", "server", "--port", str(port)],
        cwd=REPO,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        deadline = time.time() + 90
        while time.time() < deadline:
            try:
                if urllib.request.urlopen(f"http://127.0.0.1:{port}/health", timeout=2).status == 200:
                    break
            except OSError:
                time.sleep(1)
        else:
            pytest.fail("the tracking server did not answer")
        from harness.tracking.store import Tracker

        monkeypatch.setenv("MLFLOW_TRACKING_URI", f"http://127.0.0.1:{port}")
        t = Tracker(empty_home)
        t.start({"method": "supervised"}, "via-server")
        t.log_metrics({"x": 1.0}, 0)
        t.end("FINISHED")
        monkeypatch.delenv("MLFLOW_TRACKING_URI")
        local = Tracker(empty_home)  # the same store, read directly
        assert [r.data.metrics["x"] for r in local.finished_runs()] == [1.0]
    finally:
        server.terminate()
        server.wait(timeout=30)


def _wait_for_health(url: str, server: subprocess.Popen, limit_s: float = 120) -> float:
    t0 = time.time()
    while time.time() - t0 < limit_s:
        if server.poll() is not None:
            pytest.fail(f"the tracking server exited: {server.stdout.read()[-2000:]}")
        try:
            if urllib.request.urlopen(f"{url}/health", timeout=2).status == 200:
                return time.time() - t0
        except OSError:
            time.sleep(0.5)
    pytest.fail("the tracking server did not answer")


def _post(url: str, body: bytes, headers: dict) -> int:
    req = urllib.request.Request(url, data=body, headers={"Content-Type": "application/json", **headers})
    try:
        return urllib.request.urlopen(req, timeout=10).status
    except urllib.error.HTTPError as exc:
        return exc.code


def test_a_server_off_127_0_0_1_needs_a_token_and_lets_in_only_who_sends_it(home, tmp_path):
    from conftest import SMOKE

    port = _free_port()
    env = dict(os.environ, HARNESS_HOME=str(home))
    env.pop("HARNESS_SERVER_TOKEN", None)
    refused = subprocess.run(
        [sys.executable, "-m", "harness.cli", "server", "--host", "127.0.0.2", "--port", str(port)],
        cwd=REPO,
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert refused.returncode == 2 and refused.stderr.count("\n") == 1, refused.stderr
    assert "--host 127.0.0.2 lets other machines write to this store: give a token" in refused.stderr

    token = tmp_path / "token"
    token.write_text("a-long-random-token\n")
    server = subprocess.Popen(
        [sys.executable, "-m", "harness.cli", "server", "--host", "127.0.0.2", "--port", str(port)]
        + ["--token-file", str(token)],
        cwd=REPO,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    url = f"http://127.0.0.2:{port}"
    try:
        _wait_for_health(url, server)
        create = f"{url}/api/2.0/mlflow/experiments/create"
        for headers in ({}, {"Host": f"localhost:{port}"}, {"Authorization": "Bearer wrong"}):
            assert _post(create, b'{"name": "stranger"}', headers) == 401, headers
        from harness.tracking.store import Tracker

        assert Tracker(home).client.get_experiment_by_name("stranger") is None  # nothing was written
        worker = dict(env, MLFLOW_TRACKING_URI=url, MLFLOW_TRACKING_TOKEN="a-long-random-token", MUJOCO_GL="egl")
        cell = ["run", *SMOKE, "--set", "train.steps=20", "--set", "eval.episodes_per_task=1"]
        done = subprocess.run(
            [sys.executable, "-m", "harness.cli", *cell], cwd=REPO, env=worker, capture_output=True, text=True
        )
        assert done.returncode == 0, done.stderr[-3000:]
        runs = Tracker(home).finished_runs()  # read straight from the store's file
        assert len(runs) == 1 and runs[0].data.tags["method"] == "supervised"
    finally:
        server.terminate()
        server.wait(timeout=30)


class _FlakyExecutor:
    """Fails each cell whose key is in ``flaky`` on its first attempt, ``broken`` ones always."""

    workers = 1

    def __init__(self, flaky, broken):
        self.flaky, self.broken, self.calls = set(flaky), set(broken), []

    def run(self, jobs, env, progress, final):
        for job in jobs:
            self.calls.append(job.key)
            progress.start(job)
            ok = job.key not in self.broken and not (job.key in self.flaky and job.attempts == 1)
            job.status = "finished" if ok else "failed"
            progress.end(job, ok, final)


def test_a_failed_cell_is_retried_once_and_finished_cells_are_skipped(empty_home):
    from harness.experiments.presets import Options, expand
    from harness.experiments.sweep import make_plan, run_plan
    from harness.tracking.store import Tracker

    cells = expand("ablation-teacher", Options(suites=("dmc-reacher",)))
    plan = make_plan(cells, "smoke", {}, Tracker(empty_home), empty_home / "logs")
    keys = [j.key for j in plan.jobs]
    plan.state[keys[0]] = "finished"
    ex = _FlakyExecutor(flaky=[keys[1]], broken=[keys[2]])
    lines = []
    counts = run_plan(plan, ex, retries=1, log=lines.append)
    assert counts == {"finished": 2, "failed": 1, "skipped": 1}
    assert keys[0] not in ex.calls and ex.calls.count(keys[1]) == 2 and ex.calls.count(keys[2]) == 2
    assert ex.calls.count(keys[3]) == 1
    assert any("retrying 2 failed cell(s) once" in ln for ln in lines) and any("FAILED" in ln for ln in lines)


def test_cells_of_a_parallel_sweep_sleep_idle_openmp_threads_unless_the_user_chose():
    from harness.experiments.sweep import cell_env

    assert "OMP_WAIT_POLICY" not in cell_env({"PATH": "/bin"}, workers=1)  # a lone cell spins: faster alone
    assert cell_env({"PATH": "/bin"}, workers=2)["OMP_WAIT_POLICY"] == "PASSIVE"
    assert cell_env({"OMP_WAIT_POLICY": "ACTIVE"}, workers=4)["OMP_WAIT_POLICY"] == "ACTIVE"


def test_an_unmeasured_method_is_estimated_from_supervised_here_times_its_ratio_elsewhere():
    from harness.experiments.presets import Options, expand
    from harness.experiments.sweep import estimate

    def key(method, suite):
        return ("method", method, "openvla", suite, "default")

    durations = {
        key("supervised", "dmc-reacher"): [(600.0, "dmc-reacher"), (700.0, "dmc-reacher"), (650.0, "dmc-reacher")],
        key("semivla", "dmc-reacher"): [(1300.0, "dmc-reacher")],  # 2x supervised there
        key("supervised", "libero-spatial"): [(1000.0, "libero-spatial")],
        ("suite", "libero-spatial", "default"): [(1000.0, "libero-spatial")],
    }
    (semi,) = expand("many-model", Options(suites=("libero-spatial",), rows=("SemiVLA-openvla",)))
    (sup,) = expand("many-model", Options(suites=("libero-spatial",), rows=("openvla-FT",)))
    assert estimate(semi, "default", durations) == (2000.0, "supervised on the same suite x the method's ratio")
    assert estimate(sup, "default", durations) == (1000.0, "same method")
    del durations[key("semivla", "dmc-reacher")]  # no ratio measured: anything on the suite
    assert estimate(semi, "default", durations) == (1000.0, "same suite")
