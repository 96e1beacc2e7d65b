"""The headroom verdict: does a suite leave room for unlabelled data to matter?

A suite can rank adaptation methods only when labels help and are not yet enough:
zero-shot < supervised with few labels < supervised with all labels, each step clearly. Per suite
this module reads the ``headroom`` preset's runs (zero-shot, supervised at the low label ratio and
with every label, adapted from one pretrained checkpoint) and measures, on the same initial states:

- ``full_minus_low``: supervised(all) - supervised(low), paired per seed, task and initial state;
- ``low_minus_zero``: supervised(low) - zero-shot, each seed's episode paired with zero-shot's
  episode on the same task and initial state (zero-shot trains nothing: one run stands for every seed);

each with a bootstrap interval that resamples the pairs within each task (:func:`harness.evaluation.stats.paired_difference`).
A suite with several target shifts (``suite.shift``: ``cold``, the full rewiring; ``warm``, a shift a
pretrained policy partly survives) gets one row per shift, and each row a measured ``regime``: is the
pretrained policy already competent there (the paper's setting) or not?
Success and differences are in percent. A suite scored by sub-tasks completed (calvin-style) is judged
on the share of its chain an episode completes (average length / chain length): a whole chain of five
is too rare at the default scale for its success to tell a pretrained policy from an adapted one.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from harness.evaluation.stats import paired_difference

COLUMNS = (
    "suite",
    "shift",
    "zero_shot",
    "sup_low",
    "sup_full",
    "full_minus_low",
    "full_minus_low_ci_low",
    "low_minus_zero",
    "low_minus_zero_ci_low",
    "verdict",
    "regime",
)

# The thresholds of the verdict (percentage points).
MIN_SUP_FULL = 50.0  # all labels must solve the suite at least half the time
MIN_FULL_MINUS_LOW = 15.0  # labels still help: a gap for unlabelled data to close
MIN_ZERO_GAP = 20.0  # the pretrained policy alone must not already do it

# The regime (percentage points; the paper's LIBERO shape is zero-shot 69.8 / 10% labels 81.0 / all 88.1).
WARM_ZERO_SHARE = 0.4  # warm: zero-shot reaches at least this share of sup_full ...
WARM_FULL_MINUS_LOW = 10.0  # ... few labels help (CI low of low - zero > 0) and all labels help more
COLD_ZERO_MAX = 5.0  # cold: the pretrained policy (nearly) never succeeds
REGIMES = ("warm", "mid", "cold")


@dataclass
class Headroom:
    """One suite's headroom numbers (percent; None where a run is missing) and its verdict."""

    suite: str
    zero_shot: float | None
    sup_low: float | None
    sup_full: float | None
    full_minus_low: float | None
    full_minus_low_ci_low: float | None
    low_minus_zero: float | None
    low_minus_zero_ci_low: float | None
    reasons: list[str]
    shift: str = "cold"  # the suite's target shift (``suite.shift``) these runs ran under

    @property
    def verdict(self) -> str:
        return "no" if self.reasons else "yes"

    @property
    def regime(self) -> str:
        """``warm``: zero_shot >= 0.4 x sup_full, few labels help (CI low of low - zero > 0) and all
        labels help more (full - low >= 10, CI low > 0); ``cold``: zero_shot <= 5; ``mid``
        otherwise; "" while a run is missing."""
        return regime(
            self.zero_shot, self.sup_full, self.full_minus_low, self.full_minus_low_ci_low, self.low_minus_zero_ci_low
        )

    def row(self) -> list[str]:
        vals = [getattr(self, c) for c in COLUMNS[2:-2]]
        return [self.suite, self.shift, *("" if v is None else f"{v:.1f}" for v in vals), self.verdict, self.regime]


def regime(
    zero: float | None,
    full: float | None,
    full_minus_low: float | None,
    full_minus_low_ci_low: float | None,
    low_minus_zero_ci_low: float | None,
) -> str:
    """The regime rules of :attr:`Headroom.regime` on the numbers (percent; None: not measured)."""
    if zero is None:
        return ""
    if zero <= COLD_ZERO_MAX:
        return "cold"
    if None in (full, full_minus_low, full_minus_low_ci_low, low_minus_zero_ci_low):
        return ""
    warm = (
        zero >= WARM_ZERO_SHARE * full
        and low_minus_zero_ci_low > 0
        and full_minus_low >= WARM_FULL_MINUS_LOW
        and full_minus_low_ci_low > 0
    )
    return "warm" if warm else "mid"


def chain_length(suite: str) -> int:
    """Sub-tasks per episode of a suite scored by sub-tasks completed (its primary metric the average
    length); 0 for a suite scored by success (libero-long reports its average length beside success)."""
    from harness.api.registry import SUITES

    if suite not in SUITES.names() or SUITES.get(suite).cls.primary_metric != "avg_len":
        return 0
    return SUITES.get(suite).cls.chain_length


def _episodes(run) -> dict[tuple[str, int], float]:
    """(task, initial state) -> the episode's score: success, or the share of its chain completed."""
    n = chain_length(run.spec.suite)
    if n:
        return {(e["task"], e["init_index"]): min(e["completed"], n) / n for e in run.episodes}
    return {(e["task"], e["init_index"]): e["success"] for e in run.episodes}


def _mean_success(runs: list) -> float:
    """Mean over seeds of the mean over tasks (every task weighs the same, as in the tables)."""
    per_run = []
    for r in runs:
        by_task: dict[str, list[float]] = {}
        for (t, _), v in _episodes(r).items():
            by_task.setdefault(t, []).append(v)
        per_run.append(np.mean([np.mean(v) for v in by_task.values()]))
    return 100 * float(np.mean(per_run))


def judge(suite: str, zero: list, low: list, full: list, shift: str = "cold") -> Headroom:
    """The headroom of one suite from its zero-shot, low-label and all-label supervised runs."""
    z = _mean_success(zero) if zero else None
    lo = _mean_success(low) if low else None
    fu = _mean_success(full) if full else None
    fml = fml_lo = lmz = lmz_lo = None
    if low and full:
        a = {(r.spec.seed, t, i): s for r in full for (t, i), s in _episodes(r).items()}
        b = {(r.spec.seed, t, i): s for r in low for (t, i), s in _episodes(r).items()}
        est, _ = paired_difference(a, b)
        fml, fml_lo = 100 * est.mean, 100 * est.low
    if zero and low:
        zero_eps = _episodes(zero[-1])
        a = {(r.spec.seed, t, i): s for r in low for (t, i), s in _episodes(r).items()}
        b = {(r.spec.seed, t, i): zero_eps[(t, i)] for r in low for (t, i) in _episodes(r) if (t, i) in zero_eps}
        est, _ = paired_difference(a, b)
        lmz, lmz_lo = 100 * est.mean, 100 * est.low
    reasons = []
    if None in (z, lo, fu):
        missing = [n for n, v in (("zero-shot", z), ("supervised low", lo), ("supervised full", fu)) if v is None]
        reasons.append(f"no finished run of {', '.join(missing)}")
    else:
        if fu < MIN_SUP_FULL:
            reasons.append(f"sup_full {fu:.1f} < {MIN_SUP_FULL:g}")
        if fml < MIN_FULL_MINUS_LOW or fml_lo <= 0:
            reasons.append(
                f"full_minus_low {fml:.1f} (CI low {fml_lo:.1f}) not >= {MIN_FULL_MINUS_LOW:g} with CI low > 0"
            )
        if lmz_lo < 0:
            reasons.append(f"low_minus_zero CI low {lmz_lo:.1f} < 0 (few labels hurt)")
        if z > fu - MIN_ZERO_GAP:
            reasons.append(f"zero_shot {z:.1f} > sup_full - {MIN_ZERO_GAP:g}")
    return Headroom(suite, z, lo, fu, fml, fml_lo, lmz, lmz_lo, reasons, shift)


def shift_of(run) -> str:
    """The target shift a run ran under: its ``suite.shift`` parameter, else its cell's ``--set``
    (runs from before shifts existed, and suites without one, ran the cold target)."""
    params = getattr(run, "params", None) or {}
    if "suite.shift" in params:
        return str(params["suite.shift"])
    return str(dict(getattr(run.spec, "sets", ())).get("suite.shift", "cold"))


def headroom_table(runs: list) -> list[Headroom]:
    """Per suite and shift of ``runs`` (the headroom preset's), in the order they first appear."""
    keys = list(dict.fromkeys((r.spec.suite, shift_of(r)) for r in runs))
    out = []
    for suite, shift in keys:
        mine = [r for r in runs if r.spec.suite == suite and shift_of(r) == shift]
        zero = [r for r in mine if r.spec.method == "zero-shot"]
        sup = [r for r in mine if r.spec.method == "supervised"]
        low = [r for r in sup if r.spec.label_ratio is not None and r.spec.label_ratio < 1.0]
        full = [r for r in sup if r.spec.label_ratio == 1.0]
        out.append(judge(suite, zero, low, full, shift))
    return out


def summary(runs: list) -> dict[str, Any]:
    """The table a report puts first and writes as ``headroom.csv``."""
    rows = headroom_table(runs)
    note = (
        "Success % on the evaluation states (a suite scored by sub-tasks completed: % of its chain completed, "
        "the average length / chain length); differences paired on seed, task and initial state, with the "
        "lower end of their 95% bootstrap interval. Verdict yes: sup_full >= 50, full_minus_low >= 15 with "
        "its CI low > 0, low_minus_zero CI low >= 0, zero_shot <= sup_full - 20. Regime warm: zero_shot >= 0.4 x "
        "sup_full, low_minus_zero CI low > 0, full_minus_low >= 10 with its CI low > 0; cold: zero_shot <= 5; "
        "mid otherwise."
    )
    return {
        "name": "headroom",
        "title": "Headroom",
        "header": list(COLUMNS),
        "rows": [h.row() for h in rows],
        "notes": {_label(h): "; ".join(h.reasons) for h in rows if h.reasons},
        "note": note,
    }


def _label(h: Headroom) -> str:
    return h.suite if h.shift == "cold" else f"{h.suite} ({h.shift})"


__all__ = ["COLUMNS", "REGIMES", "Headroom", "headroom_table", "judge", "regime", "shift_of", "summary"]
