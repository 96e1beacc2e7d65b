"""The comparison matrix of every finished run in the store: methods x backbones x label regimes x suites.

It reads the same results as the report (:mod:`harness.results.model`: the latest run of each cell,
scored from its per-episode records with the same estimator) and writes them with the same renderers
(:mod:`harness.results.grid`). Seeds of one configuration (same ``group_hash``: the config without its
seed) are one row; runs with other settings are other rows, labelled with their ``--set`` overrides.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from harness.api.errors import UsageError
from harness.evaluation.stats import Estimate, Rank, bootstrap_chain_length, rank_intervals
from harness.results import grid
from harness.results.model import Result, estimate

FORMATS = ("table", "md", "csv", "html", "latex")
CSV_COLUMNS = [
    "method",
    "peft",
    "backbone",
    "suite",
    "variant",
    "eval_split",
    "labels",
    "profile",
    "overrides",
    "config",
    "seeds",
    "success_mean",
    "ci_low",
    "ci_high",
    "avg_len",
    "avg_len_ci_low",
    "avg_len_ci_high",
    "episodes",
    "rank",
    "rank_low",
    "rank_high",
    "p_beats_next",
    "run_ids",
]


@dataclass
class Row:
    """One (method, backbone, suite, labels) group aggregated over seeds."""

    method: str  # the display label: the method with what else sets this configuration apart
    backbone: str
    suite: str  # the display column: the suite with its variant and split
    labels: str
    seeds: list[int]
    estimate: Estimate
    episodes: int
    run_ids: list[str]
    # The same, as plain fields (the CSV's columns: a script filters on method == "pseudoaction").
    name: str = ""
    peft: str = "full"
    overrides: str = "-"
    profile: str = "default"
    suite_name: str = ""
    variant: str = "none"
    eval_split: str = "eval"
    config: str = ""  # the group hash's first digits where one label covers several configurations
    # Sub-tasks completed (CALVIN's average length) where the suite is scored so; None elsewhere.
    length: Estimate | None = None
    by_length: bool = False  # the suite's own score is the average length (calvin-style), not success
    per_run: list | None = None  # {task: (successes, episodes)} per seed, what the statistics resample
    rank: Rank | None = None  # among the rows of its suite (column), with its interval

    @property
    def key(self) -> tuple[str, str, str]:
        return (self.method, self.backbone, self.labels)

    @property
    def score(self) -> float:
        return self.length.mean if self.by_length and self.length is not None else self.estimate.mean


def _scored_by_length(suite: str) -> bool:
    from harness.api.registry import SUITES, load_plugins

    load_plugins()
    return suite in SUITES.names() and SUITES.get(suite).cls.primary_metric == "avg_len"


def collect(results: list[Result]) -> list[Row]:
    """The matrix's rows from the store's results (:func:`harness.results.model.collect`)."""
    groups: dict[tuple, list[Result]] = {}
    plain: dict[tuple, dict[str, str]] = {}
    for run in results:
        t = run.tags
        method = t.get("method", "?")
        if t.get("peft", "full") != "full":
            method = f"{method}+{t['peft']}"
        if t.get("overrides", "-") != "-":  # a changed setting is another configuration, not another seed
            method = f"{method} [{t['overrides']}]"
        if t.get("profile", "default") != "default":
            method = f"{method} ({t['profile']})"
        suite = t.get("suite", "?")
        if t.get("variant", "none") != "none":  # a robustness variant is its own column
            suite = f"{suite}/{t['variant']}"
        if t.get("eval_split", "eval") != "eval":  # validation states: never pooled with evaluation ones
            suite = f"{suite}@{t['eval_split']}"
        labels = "none" if t.get("method") == "zero-shot" else t.get("labels", "?")  # nothing trains on labels
        key = (method, t.get("backbone", "?"), suite, labels, run.group_hash)
        groups.setdefault(key, []).append(run)
        plain[key] = {
            "name": t.get("method", "?"),
            "peft": t.get("peft", "full"),
            "overrides": t.get("overrides", "-"),
            "profile": t.get("profile", "default"),
            "suite_name": t.get("suite", "?"),
            "variant": t.get("variant", "none"),
            "eval_split": t.get("eval_split", "eval"),
        }
    shown: dict[tuple, int] = {}
    for key in groups:
        shown[key[:4]] = shown.get(key[:4], 0) + 1
    rows = []
    for (method, backbone, suite, labels, ghash), group in sorted(groups.items()):
        fields = plain[(method, backbone, suite, labels, ghash)]
        config = ""
        if shown[(method, backbone, suite, labels)] > 1:  # same label, other settings: tell them apart
            method, config = f"{method} #{ghash[:6]}", ghash[:6]
        cell = estimate(group)  # the report's estimator: the same runs give the same numbers
        per_run = [{t: r.counts()[t] for t in cell.tasks} for r in group]
        by_length = _scored_by_length(fields["suite_name"])
        length = None
        if by_length:
            length = bootstrap_chain_length([{t: r.completed()[t] for t in cell.tasks} for r in group])
        rows.append(
            Row(
                method,
                backbone,
                suite,
                labels,
                sorted(r.seed for r in group),
                cell.mean,
                sum(n for r in per_run for _, n in r.values()),
                [r.run_id for r in group],
                config=config,
                **fields,
                length=length,
                by_length=by_length,
                per_run=per_run,
            )
        )
    for suite in {r.suite for r in rows}:  # ranks within each column, by success rate
        mine = [r for r in rows if r.suite == suite and not r.by_length]
        if len(mine) > 1:
            ranks = rank_intervals({r.key: r.per_run for r in mine})
            for r in mine:
                r.rank = ranks[r.key]
    return rows


def _cell(e: Estimate) -> str:
    return f"{100 * e.mean:.1f} [{100 * e.low:.1f}, {100 * e.high:.1f}]"


def matrix(rows: list[Row]) -> tuple[list[str], list[tuple[str, str, str]], dict[tuple, Row], dict[str, tuple]]:
    """Columns (suites), row keys (method, backbone, labels), cells, and the best row key per column."""
    suites = sorted({r.suite for r in rows})
    keys = sorted({(r.method, r.backbone, r.labels) for r in rows})
    cells = {(r.method, r.backbone, r.labels, r.suite): r for r in rows}
    best = {}
    for s in suites:
        present = [(cells[k + (s,)].score, k) for k in keys if k + (s,) in cells]
        if present:
            best[s] = max(present)[1]
    return suites, keys, cells, best


def _tidy(rows: list[Row]) -> grid.Grid:
    """One line per row, one column per setting, the registered names as they are (a script filters
    on method == "pseudoaction")."""

    def f4(x: float) -> str:
        return f"{x:.4f}"

    body = []
    for r in rows:
        length = [f4(r.length.mean), f4(r.length.low), f4(r.length.high)] if r.length else ["", "", ""]
        rank = ["", "", "", ""]
        if r.rank:
            p = "" if r.rank.p_beats_next is None else f"{r.rank.p_beats_next:.3f}"
            rank = [str(r.rank.rank), str(r.rank.low), str(r.rank.high), p]
        body.append(
            [
                r.name,
                r.peft,
                r.backbone,
                r.suite_name,
                r.variant,
                r.eval_split,
                r.labels,
                r.profile,
                r.overrides,
                r.config,
                str(len(r.seeds)),
                f4(r.estimate.mean),
                f4(r.estimate.low),
                f4(r.estimate.high),
                *length,
                str(r.episodes),
                *rank,
                " ".join(r.run_ids),
            ]
        )
    return grid.Grid(CSV_COLUMNS, body)


def board(rows: list[Row]) -> grid.Grid:
    """The matrix: a line per (method, backbone, labels), a column per suite, the best per column marked."""
    suites, keys, cells, best = matrix(rows)
    body = []
    for k in keys:
        line: list[Any] = list(k)
        for s in suites:
            r = cells.get(k + (s,))
            if r is None:
                line.append(None)
                continue
            text = f"{_cell(r.estimate)} (n={len(r.seeds)})"
            if r.length is not None:  # CALVIN's average length: alone where it is the suite's score
                length = f"len {r.length.mean:.2f} [{r.length.low:.2f}, {r.length.high:.2f}]"
                text = f"{length} (n={len(r.seeds)})" if r.by_length else f"{text}; {length}"
            if r.rank is not None:
                span = f"{r.rank.low}" if r.rank.low == r.rank.high else f"{r.rank.low}-{r.rank.high}"
                beats = "" if r.rank.p_beats_next is None else f", beats next {r.rank.p_beats_next:.2f}"
                text = f"{text} #{r.rank.rank} [{span}]{beats}"
            line.append(grid.Mark(text, rank=1 if best.get(s) == k else 0))
        body.append(line)
    return grid.Grid(["method", "backbone", "labels", *suites], body, id="leaderboard")


NOTE = (
    "Success rate % (mean over tasks and seeds) with its 95% interval (stratified bootstrap over seeds; a "
    "single seed resamples its episodes), as the report computes it; n = seeds; #rank within the suite "
    "with its 95% interval and the probability of beating the next row (hierarchical bootstrap over seeds "
    "and episodes); best per suite in bold."
)


def render(rows: list[Row], fmt: str) -> str:
    if fmt not in FORMATS:
        raise UsageError(f"unknown format {fmt!r}; valid formats: {', '.join(FORMATS)}")
    if fmt == "csv":
        return grid.csv_text(_tidy(rows))
    g = board(rows)
    if fmt == "table":
        return grid.terminal(
            g,
            "success rate % [95% CI] (n = seeds), #rank [95% interval], P(beats the next row); best per suite in bold",
        )
    if fmt == "md":
        return "\n".join(grid.markdown(g)) + f"\n\n{NOTE}\n"
    if fmt == "latex":
        return grid.latex(g, left=3)
    import html

    return (
        "<!doctype html><html><head><meta charset='utf-8'><title>leaderboard</title>"
        f"<style>{grid.HTML_STYLE}</style></head><body>{grid.html_table(g)}<p>{html.escape(NOTE)}</p></body></html>\n"
    )
