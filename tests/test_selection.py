"""The harness's selection diagnostics: does a method's per-frame score pick good pseudo-actions?"""

import math

import numpy as np
import pytest

from harness.experiments.cell import selection_metrics


def test_a_score_that_ranks_errors_perfectly_gets_spearman_minus_one_and_auroc_one():
    error = np.linspace(0.0, 1.0, 100)
    m = selection_metrics(1.0 - error, error)  # high score where the error is low
    assert m["pseudo/selection_spearman"] == pytest.approx(-1.0) and m["pseudo/selection_auroc"] == 1.0
    worst = selection_metrics(error, error)  # trusting the worst frames most
    assert worst["pseudo/selection_spearman"] == pytest.approx(1.0) and worst["pseudo/selection_auroc"] == 0.0


def test_an_unrelated_score_is_near_chance():
    rng = np.random.default_rng(0)
    m = selection_metrics(rng.random(4000), rng.random(4000))
    assert abs(m["pseudo/selection_spearman"]) < 0.05 and abs(m["pseudo/selection_auroc"] - 0.5) < 0.03


def test_ties_and_a_constant_score():
    error = np.array([0.1, 0.2, 0.3, 0.4])
    m = selection_metrics(np.array([1.0, 1.0, 0.0, 0.0]), error)  # a hard mask: accepted the two best
    assert m["pseudo/selection_auroc"] == 1.0
    const = selection_metrics(np.ones(4), error)
    assert math.isnan(const["pseudo/selection_spearman"]) and math.isnan(const["pseudo/selection_auroc"])
