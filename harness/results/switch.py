"""Does a switch change results? Rows of one preset run without and with a switch, compared.

A switch is a ``--set`` key=value in the cell's key (``train.optimizer_impl=fused``, ``train.threads=1``):
it may change floating-point results, so it becomes a default only once the rows it touches land
inside the intervals of the rows without it (issue 37; ``scripts/compare_switch.py``, docs/speed.md).
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass

from harness.evaluation.stats import Estimate, paired_difference
from harness.results.model import estimate


@dataclass
class SwitchRow:
    """One row (label and suite) on both sides; estimates are None where a side has no finished run."""

    row: str
    seeds: tuple[int, int]  # finished seeds without, with the switch
    without: Estimate | None = None
    with_: Estimate | None = None
    diff: Estimate | None = None  # paired: with - without, over shared (seed, task, initial state)
    pairs: int = 0

    @property
    def verdict(self) -> str:
        """``within``: the switch's mean inside the interval without it, and the paired interval holds
        0; ``outside`` otherwise; ``missing`` while a side has no finished run."""
        if self.without is None or self.with_ is None or self.diff is None:
            return "missing"
        inside = self.without.low <= self.with_.mean <= self.without.high and self.diff.low <= 0 <= self.diff.high
        return "within" if inside else "outside"


def row_name(spec) -> str:
    """A preset cell's row, as this comparison names it: its table row and suite."""
    return f"{spec.row} / {spec.suite}"


def _rows(runs: list) -> dict[str, list]:
    out: dict[str, list] = defaultdict(list)
    for r in runs:
        out[row_name(r.spec)].append(r)
    return out


def _episodes(runs: list) -> dict[tuple, float]:
    return {(r.seed, e["task"], e["init_index"]): float(e["success"]) for r in runs for e in r.episodes}


def compare_rows(without: list, with_: list, rows: list[str] | None = None) -> list[SwitchRow]:
    """Per row (report runs: each knows its preset cell): ``rows`` in their order (:func:`row_name`
    of the preset's cells, so a row no side has finished is listed too), then any other row either
    side has. Each side's interval is the report's (:func:`harness.results.model.estimate`)."""
    a, b = _rows(without), _rows(with_)
    out = []
    for key in dict.fromkeys([*(rows or ()), *a, *b]):
        row = SwitchRow(key, (len(a.get(key, [])), len(b.get(key, []))))
        if key in a and key in b:
            row.without, row.with_ = estimate(a[key]).mean, estimate(b[key]).mean
            row.diff, row.pairs = paired_difference(_episodes(b[key]), _episodes(a[key]))
        out.append(row)
    return out
