import numpy as np

from harness.stats import bootstrap_success, wilson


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
