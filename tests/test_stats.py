import numpy as np
import pytest

from harness.evaluation.stats import bootstrap_success, wilson


def test_wilson_known_values():
    lo, hi = wilson(5, 10)
    assert abs(lo - 0.2366) < 1e-3 and abs(hi - 0.7634) < 1e-3
    lo, hi = wilson(0, 10)
    assert lo == 0.0 and abs(hi - 0.2775) < 1e-3


def test_bootstrap_interval_covers_mean_and_narrows_with_more_data():
    few = bootstrap_success([{"a": (3, 5), "b": (2, 5)}])
    many = bootstrap_success([{"a": (60, 100), "b": (40, 100)}] * 3)
    assert abs(few.mean - 0.5) < 1e-9 and few.low < 0.5 < few.high
    assert (many.high - many.low) < (few.high - few.low)


def test_bootstrap_between_seed_variance_widens_interval():
    same = bootstrap_success([{"a": (50, 100)}, {"a": (50, 100)}])
    differ = bootstrap_success([{"a": (10, 100)}, {"a": (90, 100)}])
    assert abs(differ.mean - 0.5) < 1e-9
    assert (differ.high - differ.low) > 2 * (same.high - same.low)


def test_bootstrap_is_deterministic():
    runs = [{"a": (3, 10), "b": (7, 10)}]
    assert bootstrap_success(runs) == bootstrap_success(runs)
    assert np.isfinite(bootstrap_success(runs).low)


def test_iqm_trims_the_outer_quartiles():
    from harness.evaluation.stats import iqm

    assert iqm([0, 1, 1, 1, 1, 1, 1, 100]) == 1.0
    assert iqm(np.arange(8.0)) == pytest.approx(3.5)


def test_stratified_bootstrap_resamples_runs_within_tasks():
    from harness.evaluation.stats import iqm, stratified_bootstrap

    same = np.tile([[0.2, 0.8]], (5, 1))  # every run identical: no spread
    e = stratified_bootstrap(same)
    assert (e.mean, e.low, e.high) == pytest.approx((0.5, 0.5, 0.5))
    rng = np.random.default_rng(0)
    scores = rng.uniform(0, 1, (10, 4))
    e = stratified_bootstrap(scores, n_boot=500)
    assert e.low < scores.mean() < e.high and e.high - e.low < 0.5
    # columns are strata: a resample never moves a score from one task to another
    col = np.tile([[0.0, 1.0]], (6, 1))
    col[:, 0] = rng.uniform(0, 0.1, 6)
    e = stratified_bootstrap(col, statistic=lambda d: d[:, 1].mean(), n_boot=200)
    assert e.low == e.high == 1.0
    assert stratified_bootstrap(scores, statistic=iqm).mean == pytest.approx(iqm(scores))


def test_paired_difference_pairs_the_same_initial_states():
    from harness.evaluation.stats import gap_closed, paired_difference

    base = {(s, t, i): float(i % 2) for s in range(2) for t in ("a", "b") for i in range(10)}
    better = {k: 1.0 for k in base}
    e, n = paired_difference(better, base, n_boot=300)
    assert n == 40 and e.mean == pytest.approx(0.5) and e.low < 0.5 < e.high
    same, _ = paired_difference(base, base)
    assert (same.mean, same.low, same.high) == (0.0, 0.0, 0.0)
    only = {("x", "a", 0): 1.0}
    with pytest.raises(ValueError, match="no episodes in common"):
        paired_difference(only, base)
    assert gap_closed(0.6, 0.4, 0.8) == pytest.approx(0.5) and np.isnan(gap_closed(0.5, 0.4, 0.4))


def test_single_seed_interval_resamples_episodes_and_takes_any_statistic():
    from harness.evaluation.stats import iqm, stratified_bootstrap

    one = [{"a": (6, 10), "b": (9, 10), "c": (3, 10), "d": (7, 10)}]
    seeds_only = stratified_bootstrap(np.array([[0.6, 0.9, 0.3, 0.7]]))
    assert seeds_only.low == seeds_only.high  # nothing to resample across one seed
    mean, middle = bootstrap_success(one), bootstrap_success(one, statistic=iqm)
    assert mean.low < mean.mean < mean.high and abs(mean.mean - 0.625) < 1e-9
    assert abs(middle.mean - iqm(np.array([0.6, 0.9, 0.3, 0.7]))) < 1e-9 and middle.low < middle.mean < middle.high


def test_chain_length_is_the_mean_number_completed_and_a_two_bin_chain_is_the_success_rate():
    from harness.evaluation.stats import bootstrap_chain_length

    # one task, 10 episodes: 2 completed none, 3 completed one, 5 completed all three
    est = bootstrap_chain_length([{"a": np.array([2, 3, 0, 5])}])
    assert abs(est.mean - (3 * 1 + 5 * 3) / 10) < 1e-9 and est.low < est.mean < est.high
    assert bootstrap_chain_length([{"a": np.array([2, 3, 0, 5])}]) == est  # seeded
    # chains of one sub-task: the average length is the success rate, with the same kind of interval
    one = bootstrap_chain_length([{"a": np.array([4, 6])}, {"a": np.array([5, 5])}])
    succ = bootstrap_success([{"a": (6, 10)}, {"a": (5, 10)}])
    assert abs(one.mean - succ.mean) < 1e-9 and abs(one.low - succ.low) < 0.06 and abs(one.high - succ.high) < 0.06


def test_rank_intervals_separate_clear_rows_and_overlap_close_ones():
    from harness.evaluation.stats import rank_intervals

    seeds = lambda k: [{"t1": (k, 50), "t2": (k, 50)} for _ in range(3)]  # noqa: E731
    ranks = rank_intervals({"best": seeds(45), "a": seeds(25), "b": seeds(24), "worst": seeds(2)})
    assert (ranks["best"].rank, ranks["best"].low, ranks["best"].high) == (1, 1, 1)
    assert ranks["best"].p_beats_next > 0.99 and ranks["worst"].p_beats_next is None
    assert (ranks["a"].low, ranks["a"].high) == (2, 3) and (ranks["b"].low, ranks["b"].high) == (2, 3)
    assert 0.4 < ranks["a"].p_beats_next < 0.8  # one point apart on 300 episodes: barely better than a coin
    assert (ranks["worst"].low, ranks["worst"].high) == (4, 4)


def test_rank_intervals_share_the_better_rank_on_ties():
    from harness.evaluation.stats import rank_intervals

    same = [{"t": (10, 10)}]
    ranks = rank_intervals({"x": same, "y": same})
    assert ranks["x"].rank == ranks["y"].rank == 1 and (ranks["x"].low, ranks["x"].high) == (1, 1)
    # every draw is 10/10 for both: the upper one never scores strictly above the lower one
    assert sorted((r.p_beats_next for r in ranks.values()), key=lambda v: v is None) == [0.0, None]
