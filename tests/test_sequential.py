"""The sequential comparison: its error rate when two policies are equal, by simulation, and its
decisions and the fixed-N sample size on known cases."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "benchmarks"))


def test_clear_differences_are_decided_early_and_in_the_right_direction():
    from harness.evaluation.sequential import PairedSequentialTest

    test = PairedSequentialTest(alpha=0.05, n_max=200)
    better = test.run([(False, True)] * 200)
    assert better.decision == "B better" and better.pairs < 30
    test.reset()
    worse = test.run([(True, False)] * 200)
    assert worse.decision == "B worse" and worse.pairs == better.pairs
    test.reset()
    same = test.run([(True, True), (False, False)] * 100)  # every pair concordant: no evidence
    assert same.decision == "undecided" and same.pairs == 200


def test_fixed_n_matches_the_textbook_two_proportion_sample_size():
    from harness.evaluation.sequential import fixed_n

    # 0.3 vs 0.5 at two-sided 0.05 and 80% power: 93 per group (pooled-variance formula)
    assert fixed_n(0.3, 0.5, 0.05, 0.8) == 93
    assert fixed_n(0.5, 0.3, 0.05, 0.8) == 93 and fixed_n(0.4, 0.5) > fixed_n(0.3, 0.5)


def _null_rate(p: float, sims: int) -> tuple[float, float]:
    import bench_sequential

    r = bench_sequential.simulate(p, p, sims, alpha=0.05, n_max=200, seed=7)
    return r["better"] + r["worse"], bench_sequential.tolerance(0.05, sims)


@pytest.mark.parametrize("p", [0.2, 0.5, 0.8])
@pytest.mark.slow
def test_the_error_rate_holds_over_ten_thousand_null_comparisons(p):
    """About 20 s each on 2 cores: STEP's step is a table lookup, and most null comparisons run to the cap."""
    rate, tol = _null_rate(p, 10000)
    assert rate <= 0.05 + tol, (p, rate)


def test_correlated_pairs_keep_the_error_rate():
    """Paired initial states correlate the two outcomes; that shrinks their difference's spread."""
    import bench_sequential

    r = bench_sequential.simulate(0.5, 0.5, 1000, rho=0.6, seed=3)
    assert r["better"] + r["worse"] <= 0.05 + bench_sequential.tolerance(0.05, 1000)
    pairs = bench_sequential.draw_pairs(0.5, 0.5, 20000, np.random.default_rng(0), rho=0.6)
    assert np.corrcoef(pairs[:, 0], pairs[:, 1])[0, 1] > 0.3


@pytest.mark.slow
def test_a_sequential_sweep_evaluates_methods_against_their_supervised_cell(home, tmp_path):
    """`harness sweep --sequential` at the smoke profile: supervised runs first and whole; fixmatch
    is evaluated round by round against it, logs its decision and the episodes it saved, and the
    report lists the comparison."""
    from conftest import run_cli

    from harness.tracking.store import Tracker

    args = ["--preset", "many-model", "--suites", "dmc-reacher", "--backbones", "openvla", "--profile", "smoke"]
    args += ["--methods", "supervised,fixmatch", "--seeds", "1"]
    # In this process (the sweep's cells are subprocesses of their own all the same)
    assert run_cli("sweep", *args, "--sequential", "--workers", "1") == 0
    t = Tracker(home)
    runs = {r.data.tags["method"]: r for r in t.client.search_runs([t.experiment_id]) if r.info.status == "FINISHED"}
    fm, sup = runs["fixmatch"], runs["supervised"]
    assert "sequential.decision" not in sup.data.tags and sup.data.metrics["episodes_total"] == 16
    assert fm.data.tags["sequential.decision"] in ("B better", "B worse", "undecided")
    m = fm.data.metrics
    assert (
        m["sequential/episodes"] + m["sequential/episodes_saved"] == 16
        and m["episodes_total"] == m["sequential/episodes"]
    )
    assert fm.data.params["eval.sequential_against"] == sup.data.tags["config_hash"]
    assert run_cli("report", *args, "--sequential", "--out", str(tmp_path / "rep")) == 0
    text = (tmp_path / "rep" / "report.md").read_text()
    assert "Sequential comparisons against the supervised cell" in text and "of 16 episodes saved" in text
