"""Evaluation in env subprocesses and parallel demo generation give what the in-process path gives."""

import numpy as np
import pytest
import torch

from harness.api.registry import BACKBONES, SUITES, load_plugins
from harness.api.specs import PolicySpec
from harness.data import demos
from harness.evaluation.closed_loop import evaluate

load_plugins()


def _policy(suite, size):
    spec = PolicySpec(suite.obs_spec(size), suite.action_spec(), suite.all_instructions())
    torch.manual_seed(0)
    entry = BACKBONES.get("openvla-oft")
    policy = entry.cls(spec, entry.config_cls())
    policy.set_action_stats(np.random.default_rng(0).uniform(-1, 1, (64, spec.action.dim)).astype(np.float32))
    return policy, spec


@pytest.mark.slow
def test_evaluation_results_do_not_depend_on_workers_or_batch(tmp_path):
    suite = SUITES.get("dmc-point-mass").cls()
    tasks = suite.tasks()[:2]
    policy, spec = _policy(suite, 16)
    runs, videos = {}, {}
    for workers, parallel in ((0, 1), (0, 3), (2, 4)):
        recs = evaluate(
            policy,
            suite,
            tasks,
            spec,
            episodes_per_task=3,
            parallel_envs=parallel,
            workers=workers,
            image_size=16,
            max_episode_steps=25,
            videos_per_task=1,
            video_dir=tmp_path / f"v{workers}{parallel}",
        )
        runs[(workers, parallel)] = [(r.task, r.init_index, r.steps, r.success) for r in recs]
        files = sorted((tmp_path / f"v{workers}{parallel}").glob("*.mp4"))
        assert len(files) == 2  # one per task
        # The videos record whole trajectories of an obs-dependent policy: equal bytes, equal episodes.
        videos[(workers, parallel)] = [f.read_bytes() for f in files]
    first = runs[(0, 1)]
    assert len(first) == 6 and [(t, i) for t, i, _, _ in first] == [(t.id, i) for t in tasks for i in range(3)]
    assert all(r == first for r in runs.values()), runs
    assert all(v == videos[(0, 1)] for v in videos.values())


def test_demo_files_do_not_depend_on_workers(tmp_path):
    suite = SUITES.get("dmc-point-mass").cls()
    tasks = suite.tasks()[:2]
    out = {}
    for workers in (0, 2):
        path = tmp_path / f"d{workers}.hdf5"
        rates = demos.generate(suite, tasks, 2, 16, path, workers=workers)
        trajs, _ = demos.load(path)
        out[workers] = (rates, [(t.task_id, t.init_index, t.actions) for t in trajs])
    (r0, t0), (r2, t2) = out[0], out[2]
    assert r0 == r2 and [x[:2] for x in t0] == [x[:2] for x in t2]
    for a, b in zip(t0, t2):
        np.testing.assert_array_equal(a[2], b[2])


_ENDLESS_DEMOS = """
import signal, sys
from pathlib import Path
from harness.cli import _sigterm
from harness.api.registry import SUITES, load_plugins
from harness.data import demos
signal.signal(signal.SIGTERM, _sigterm)  # as `harness run` does: a kill ends the run like Ctrl-C
load_plugins()  # as `harness run` does: the engine reaches suites through the registry only
suite = SUITES.get("dmc-point-mass").cls()
demos.generate(suite, suite.tasks()[:2], 10**6, 16, Path(sys.argv[1]), workers=2)
"""


def _start_endless_demos(path):
    """A process generating demos in two workers that would roll for hours; returns it and its workers."""
    import subprocess
    import sys
    import time

    import psutil
    from conftest import REPO

    proc = subprocess.Popen(
        [sys.executable, "-c", _ENDLESS_DEMOS, str(path)], cwd=REPO, stderr=subprocess.PIPE, text=True
    )
    deadline = time.time() + 120
    workers = []
    while len(workers) < 2 and time.time() < deadline and proc.poll() is None:
        time.sleep(0.5)
        workers = [p for p in psutil.Process(proc.pid).children() if "spawn_main" in " ".join(p.cmdline())]
    assert len(workers) == 2, proc.stderr.read() if proc.poll() is not None else "no workers started"
    time.sleep(5)  # both inside their task now
    return proc, workers


def test_a_sigterm_during_demo_generation_stops_its_workers_at_once(tmp_path):
    # A pool that waits for its running tasks on exit kept a killed cell alive until every task in
    # flight had all its demos (here: never); the workers must stop with it.
    import signal

    import psutil

    proc, workers = _start_endless_demos(tmp_path / "d.hdf5")
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=30)
    assert proc.returncode != 0 and "KeyboardInterrupt" in err, err[-2000:]
    _, alive = psutil.wait_procs(workers, timeout=10)
    assert not alive


def test_demo_workers_die_with_a_killed_parent(tmp_path):
    import signal

    import psutil

    proc, workers = _start_endless_demos(tmp_path / "d.hdf5")
    proc.send_signal(signal.SIGKILL)  # no handler runs: the workers must go without being told
    proc.communicate(timeout=30)
    _, alive = psutil.wait_procs(workers, timeout=10)
    assert not alive
