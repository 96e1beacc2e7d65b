"""`harness compare`: two trained smoke policies, pair by pair on the same initial states, logged
pair by pair, resumed after an interruption from the pairs already logged."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest
from conftest import REPO, SMOKE, trained_home

# Every test here compares two trained cells (a module fixture trains them).
pytestmark = pytest.mark.slow

CELL = ["--backbone", "openvla", "--suite", "dmc-reacher", *SMOKE]


def _cli(home, *args, **kw):
    env = dict(os.environ, HARNESS_HOME=str(home))
    return subprocess.run(
        [sys.executable, "-m", "harness.cli", *args], capture_output=True, text=True, env=env, cwd=REPO, **kw
    )


@pytest.fixture(scope="module")
def two_runs(tmp_path_factory, smoke_demo_cache, empty_store):
    from harness.tracking.store import Tracker

    home = trained_home(
        tmp_path_factory.mktemp("compare") / "home", smoke_demo_cache, empty_store, ("zero-shot", "supervised"), *CELL
    )
    t = Tracker(home)
    runs = {r.data.tags["method"]: r.info.run_id for r in t.client.search_runs([t.experiment_id])}
    return home, runs["zero-shot"], runs["supervised"]


def _compare_runs(home):
    from harness.tracking.store import Tracker

    t = Tracker(home, experiment="harness-compare")
    return t, t.client.search_runs([t.experiment_id])


def test_compare_decides_or_caps_and_logs_every_pair(two_runs):
    home, a, b = two_runs
    out = _cli(home, "compare", a, b, "--suite", "dmc-reacher", "--cap", "16")
    assert out.returncode == 0, out.stderr[-3000:]
    assert "decision: " in out.stdout and "of at most 16 pairs" in out.stdout and "fixed-N test" in out.stdout
    t, runs = _compare_runs(home)
    (run,) = runs
    assert run.info.status == "FINISHED" and run.data.tags["decision"] in ("B better", "B worse", "undecided")
    pairs = int(run.data.metrics["pairs_used"])
    assert len(t.client.get_metric_history(run.info.run_id, "pair/a")) == pairs
    # the same episodes as the cells' own evaluations: A's pairs are zero-shot's successes on those states
    assert 1 <= pairs <= 16


def test_an_interrupted_compare_resumes_from_the_logged_pairs(two_runs):
    home, a, b = two_runs
    args = ["compare", b, a, "--suite", "dmc-reacher", "--cap", "16"]  # the other order: its own comparison
    # the comparison signals itself after its first round (harness.faults): no race with a fast one
    env = dict(os.environ, HARNESS_HOME=str(home), HARNESS_INTERRUPT_AFTER_ROUND="1")
    proc = subprocess.run(
        [sys.executable, "-m", "harness.cli", *args], cwd=REPO, env=env, capture_output=True, text=True, timeout=900
    )
    assert proc.returncode == 130 and "round 1:" in proc.stdout, proc.stdout[-2000:] + proc.stderr[-2000:]
    _, runs = _compare_runs(home)
    killed = [r for r in runs if r.info.status == "KILLED"]
    assert killed, "the comparison ended within its first round; nothing was left to resume"
    out = _cli(home, *args)
    assert out.returncode == 0, out.stderr[-3000:]
    assert "resume: 8 pairs already logged" in out.stdout and "(+8 pairs resumed)" in out.stdout, out.stdout
    _, runs = _compare_runs(home)
    resumed = next(r for r in runs if r.info.run_id == killed[0].info.run_id)
    assert resumed.info.status == "FINISHED"


def test_compare_refuses_a_suite_the_runs_did_not_train_on(two_runs):
    home, a, b = two_runs
    out = _cli(home, "compare", a, b, "--suite", "dmc-point-mass")
    assert out.returncode == 2 and "was trained on suite dmc-reacher, not dmc-point-mass" in out.stderr
