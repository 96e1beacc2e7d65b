"""Sequential comparison of two policies' success rates: stop evaluating once the answer is known.

The test is STEP (Snyder et al., RSS 2025, arXiv 2503.10966) from its authors' package
``sequentialized-barnard-tests``: a near-optimal sequential test for two Bernoulli rates, fed one pair
of episodes at a time (policy A and policy B on the same initial state). Run mirrored in its
``ranking`` mode, it can decide either way, and the chance that it ever declares a wrong ordering
(including any ordering when the two rates are equal) is at most ``alpha``, at every look, whenever
it stops; it never takes more than ``n_max`` pairs. Each one-sided half runs at alpha / 2, so its
policy tables for alpha / 2 are synthesised by the package on first use (about a minute for
``n_max`` = 200) and cached beside it.

:func:`fixed_n` is what the same error rates cost without looking: the pairs a fixed-N two-sided
two-proportion z-test needs for a given power at a given difference.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

from harness.api.errors import UsageError

DECISIONS = ("B better", "B worse", "undecided")


@dataclass
class Verdict:
    """Where a sequential comparison stopped: its decision, the pairs it used and their successes."""

    decision: str  # one of DECISIONS
    pairs: int
    successes_a: int
    successes_b: int

    @property
    def decided(self) -> bool:
        return self.decision != "undecided"


class PairedSequentialTest:
    """STEP on pairs (A's success, B's success) with overall error ``alpha`` and at most ``n_max`` pairs."""

    def __init__(self, alpha: float = 0.05, n_max: int = 200, seed: int = 0) -> None:
        if not 0.0 < alpha < 0.5:
            raise UsageError(f"alpha {alpha:g} must be in (0, 0.5)")
        if n_max < 1:
            raise UsageError(f"the episode cap {n_max} must be >= 1")
        from sequentialized_barnard_tests import Hypothesis, MirroredStepTest

        # "P0LessThanP1": A (source 0) below B (source 1) is the direction reported as B better
        self._test = MirroredStepTest(Hypothesis.P0LessThanP1, n_max, alpha, random_seed=seed, inference_mode="ranking")
        if self._test.policy is None:
            self._test.load_existing_policy()  # STEP loads (or synthesises) its table lazily; here, once
        if self._test.policy is None:
            raise RuntimeError(f"STEP has no policy table for n_max={n_max}, alpha={alpha:g}")
        self.alpha, self.n_max = alpha, n_max
        self.reset()

    def reset(self) -> None:
        self._test.reset()
        self.pairs = self.successes_a = self.successes_b = 0
        self.decision = "undecided"

    def update(self, a: bool, b: bool) -> str:
        """Add one pair; returns the decision so far (it stays once made)."""
        from sequentialized_barnard_tests import Decision

        if self.decision != "undecided" or self.pairs >= self.n_max:
            return self.decision
        self.pairs += 1
        self.successes_a += int(a)
        self.successes_b += int(b)
        result = self._test.step(int(a), int(b))
        if result.decision == Decision.AcceptAlternative:
            self.decision = "B better"
        elif result.decision == Decision.AcceptNull:
            self.decision = "B worse"
        return self.decision

    @property
    def done(self) -> bool:
        return self.decision != "undecided" or self.pairs >= self.n_max

    def run(self, pairs: Iterable[tuple[bool, bool]]) -> Verdict:
        """Feed pairs until the test decides or they (or the cap) run out."""
        for a, b in pairs:
            self.update(a, b)
            if self.done:
                break
        return self.verdict()

    def verdict(self) -> Verdict:
        return Verdict(self.decision, self.pairs, self.successes_a, self.successes_b)


def fixed_n(p_a: float, p_b: float, alpha: float = 0.05, power: float = 0.8) -> int:
    """Episodes per policy a fixed-N two-sided two-proportion z-test at ``alpha`` needs to detect
    ``p_b - p_a`` with ``power`` (the textbook pooled-variance formula); a huge number when equal."""
    from scipy.stats import norm

    if p_a == p_b:
        return 10**9
    z_a, z_b = norm.ppf(1 - alpha / 2), norm.ppf(power)
    pbar = (p_a + p_b) / 2
    num = z_a * math.sqrt(2 * pbar * (1 - pbar)) + z_b * math.sqrt(p_a * (1 - p_a) + p_b * (1 - p_b))
    return math.ceil((num / (p_b - p_a)) ** 2)
