"""A preset's finished cells from the store, through the one results model (:mod:`harness.results.model`)."""

from __future__ import annotations

from dataclasses import replace

from harness.experiments.presets import CellSpec
from harness.results.model import Result, collect

CellRun = Result  # a report's run: a Result that knows its preset cell (``spec``)


def gather(cells: list[CellSpec], profile: str, extra: dict[str, str], tracker) -> tuple[list[Result], list[CellSpec]]:
    """The latest FINISHED run of every cell of the preset; and the cells that have none yet."""
    wanted: dict[str, CellSpec] = {}
    for spec in cells:
        wanted.setdefault(spec.resolve(profile, extra).config_hash(), spec)
    out = collect(tracker, wanted=wanted)
    have = {r.config_hash for r in out}
    return out, [s for k, s in wanted.items() if k not in have]


FULL_SUFFIX = " (all labels)"


def reference_specs(cells: list[CellSpec]) -> list[CellSpec]:
    """For every supervised cell with a label budget, its twin with every label: the upper end of
    the gap a semi-supervised method can close (used when such runs exist in the store)."""
    out = {}
    for c in cells:
        if c.method == "supervised" and (c.shots is not None or c.label_ratio not in (None, 1.0)):
            ref = replace(c, label_ratio=1.0, shots=None, row=c.row + FULL_SUFFIX, group="reference")
            out[(ref.row, ref.column, ref.suite, ref.seed, ref.variant)] = ref
    return list(out.values())
