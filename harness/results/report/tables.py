"""The report's table model: cells of seeds x tasks, rows and columns, paired differences against a
baseline, per-task rates, the share of the label gap closed, chain lengths."""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from harness.api.errors import UsageError
from harness.evaluation.stats import Rank, gap_closed, paired_difference, rank_intervals
from harness.experiments.presets import SEMI, SUP, ZERO
from harness.results.model import CellEstimate, estimate
from harness.results.report.collect import FULL_SUFFIX, CellRun

GROUP_TITLES = {
    ZERO: "Zero-shot",
    SUP: "Supervised adaptation with limited action labels",
    SEMI: "Semi-supervised adaptation with unlabelled trajectories",
}


Cell = CellEstimate  # one table entry: the runs (seeds) of one row and column, and their statistics


@dataclass
class Table:
    """Rows (group, label), columns, entries, and the best / second best per column."""

    rows: list[tuple[str, str]]
    columns: list[str]
    cells: dict[tuple[str, str], Cell] = field(default_factory=dict)
    rank: dict[tuple[str, str], int] = field(default_factory=dict)  # (row, column) -> 1 best, 2 second


def chain_summary(runs: list[CellRun]) -> dict | None:
    """CALVIN's score for the suites scored by sub-tasks completed: per row and suite the average
    length over seeds and tasks with its hierarchical bootstrap interval, and the success rate of
    the first k sub-tasks (None when no run is on such a suite)."""
    from harness.api.registry import SUITES, load_plugins
    from harness.evaluation.stats import bootstrap_chain_length

    load_plugins()
    chained = {
        r.spec.suite: SUITES.get(r.spec.suite).cls.chain_length
        for r in runs
        if r.spec.suite in SUITES.names() and SUITES.get(r.spec.suite).cls.chain_length
    }
    if not chained:
        return None
    n_max = max(chained.values())
    rows = []
    for row, suite in dict.fromkeys((r.spec.row, r.spec.suite) for r in runs if r.spec.suite in chained):
        mine = [r for r in runs if r.spec.row == row and r.spec.suite == suite]
        n = chained[suite]
        hists = []
        for r in mine:
            hist: dict[str, np.ndarray] = {}
            for e in r.episodes:
                hist.setdefault(e["task"], np.zeros(n + 1))[min(e["completed"], n)] += 1
            hists.append(hist)
        est = bootstrap_chain_length(hists)
        rates = [np.mean([h[k:].sum() / h.sum() for hist in hists for h in hist.values()]) for k in range(1, n + 1)]
        rows.append(
            [
                row,
                suite,
                f"{est.mean:.2f}",
                f"{est.low:.2f}",
                f"{est.high:.2f}",
                *[f"{100 * x:.1f}" for x in rates],
                *[""] * (n_max - n),
                str(len(mine)),
            ]
        )
    header = ["row", "suite", "avg_len", "ci_low", "ci_high", *[f"first_{k}_%" for k in range(1, n_max + 1)], "seeds"]
    note = (
        "Average number of sub-tasks completed in order (CALVIN's average length; chains end at the first "
        "sub-task that runs out of steps), mean over tasks and seeds, 95% hierarchical bootstrap interval; "
        "first_k_%: episodes whose first k sub-tasks succeeded."
    )
    return {
        "name": "average_length",
        "title": "Average length (sub-tasks completed)",
        "header": header,
        "rows": rows,
        "note": note,
    }


AVG = "Avg."


def build_table(runs: list[CellRun]) -> Table:
    order_rows, order_cols = [], []
    for r in runs:
        key = (r.spec.group, r.spec.row)
        if key not in order_rows:
            order_rows.append(key)
        if r.spec.column not in order_cols:
            order_cols.append(r.spec.column)
    group_rank = {ZERO: 0, SUP: 1, SEMI: 2}
    rows = sorted(order_rows, key=lambda k: (group_rank.get(k[0], 3), order_rows.index(k)))
    columns = order_cols + ([AVG] if len(order_cols) > 1 else [])
    table = Table(rows, columns)
    for group, row in rows:
        mine = [r for r in runs if r.spec.row == row and r.spec.group == group]
        for col in order_cols:
            sel = [r for r in mine if r.spec.column == col]
            if sel:
                table.cells[(row, col)] = estimate(sel)
        if len(order_cols) > 1:
            table.cells[(row, AVG)] = estimate(mine, prefix=lambda r: f"{r.spec.column}|")
    for col in columns:  # ties share a rank: every row at the best value is best
        values = {row: round(c.mean.mean, 6) for (row, cc), c in table.cells.items() if cc == col}
        levels = sorted(set(values.values()), reverse=True)[:2]
        for row, v in values.items():
            if v in levels:
                table.rank[(row, col)] = levels.index(v) + 1
    return table


def episodes_by_key(runs: list[CellRun]) -> dict[tuple, float]:
    """(column, seed, suite/task, init_index) -> success, for pairing."""
    return {
        (r.spec.column, r.spec.seed, f"{r.spec.suite}/{e['task']}", e["init_index"]): e["success"]
        for r in runs
        for e in r.episodes
    }


def choose_baseline(row: str, rows: list[tuple[str, str]], runs: list[CellRun], wanted: str | None) -> str | None:
    sup = [label for g, label in rows if g == SUP]
    if wanted:
        if wanted not in [label for _, label in rows]:
            raise UsageError(f"unknown --baseline {wanted!r}; rows: {', '.join(label for _, label in rows)}")
        return wanted
    peft = next((r.spec.peft for r in runs if r.spec.row == row), None)
    same = [label for label in sup if any(r.spec.row == label and r.spec.peft == peft for r in runs)]
    return (same or sup or [None])[0]


def statistics_rows(
    table: Table, runs: list[CellRun], baseline: str | None, references: list[CellRun] = ()
) -> list[dict[str, Any]]:
    out = []
    for group, row in table.rows:
        cell = table.cells.get((row, AVG)) or next(
            table.cells[(row, c)] for c in table.columns if (row, c) in table.cells
        )
        base = choose_baseline(row, table.rows, runs, baseline)
        diff = None
        if base and base != row:
            mine = episodes_by_key([r for r in runs if r.spec.row == row])
            theirs = episodes_by_key([r for r in runs if r.spec.row == base])
            try:
                diff = (*paired_difference(mine, theirs), base)
            except ValueError:
                diff = None
        gap = None
        full = [r for r in references if base and r.spec.row == base + FULL_SUFFIX]
        if (
            base
            and base != row
            and full
            and (base, AVG if (base, AVG) in table.cells else table.columns[0]) in table.cells
        ):
            col = AVG if (row, AVG) in table.cells else table.columns[0]
            base_mean = table.cells[(base, col)].mean.mean
            full_mean = estimate(full, prefix=lambda r, col=col: f"{r.spec.column}|" if col == AVG else "").mean.mean
            gap = (gap_closed(cell.mean.mean, base_mean, full_mean), base + FULL_SUFFIX)
        out.append(
            {
                "group": group,
                "row": row,
                "mean": cell.mean,
                "iqm": cell.iqm,
                "seeds": cell.scores.shape[0],
                "tasks": cell.scores.shape[1],
                "diff": diff,
                "gap": gap,
            }
        )
    return out


def per_task(runs: list[CellRun], rows: list[tuple[str, str]]) -> tuple[list[str], dict[tuple[str, str], tuple]]:
    """Per row and task: successes / episodes pooled over seeds and columns, with a Wilson interval."""
    from harness.evaluation.stats import wilson

    tasks = sorted({f"{r.spec.suite}/{e['task']}" for r in runs for e in r.episodes})
    out = {}
    for _, row in rows:
        for t in tasks:
            eps = [
                e["success"]
                for r in runs
                if r.spec.row == row
                for e in r.episodes
                if f"{r.spec.suite}/{e['task']}" == t
            ]
            if eps:
                k, n = int(sum(eps)), len(eps)
                out[(row, t)] = (k, n, *wilson(k, n))
    return tasks, out


def gap_table(table: Table, runs: list[CellRun]) -> dict[tuple[str, str], float] | None:
    """label-ratio tables: share of the gap between the supervised row of the same PEFT at that
    ratio and with every label ("Full") that each row closes."""
    if "Full" not in table.columns:
        return None
    out = {}
    for _, row in table.rows:
        base = choose_baseline(row, table.rows, runs, None)
        if base is None or (base, "Full") not in table.cells:
            continue
        full = table.cells[(base, "Full")].mean.mean
        for col in table.columns:
            if col in ("Full", AVG) or (row, col) not in table.cells or (base, col) not in table.cells:
                continue
            out[(row, col)] = gap_closed(table.cells[(row, col)].mean.mean, table.cells[(base, col)].mean.mean, full)
    return out


# Spearman(score, true pseudo-action error) of the method's per-frame score: negative is good.
ACCEPT_COLUMN = ("Accept. ratio", "pseudo/accept_ratio", lambda v: f"{100 * v:.1f}")
SELECTION_COLUMNS = [("Selection rho", "pseudo/selection_spearman", lambda v: f"{v:+.2f}")]

# A latent action model's codebook use and how much of the hidden action its latent carries, next to
# what the proprio state alone carries (the harness's probes; see harness.training.diagnostics).
LATENT_COLUMNS = [
    ("Codes used", "lam/codes_used", lambda v: f"{v:.1f}"),
    ("Perplexity", "lam/perplexity", lambda v: f"{v:.2f}"),
    ("Latent probe", "lam/latent_probe_error", lambda v: f"{v:.3f}"),
    ("State probe", "lam/state_probe_error", lambda v: f"{v:.3f}"),
]
# The student's own error on the same frames minus the labels' (harness.experiments.cell.against_student)
# at the first diagnosis with pseudo-actions (later the student has fitted them): > 0 where they knew
# more than the student when they began to teach, over all frames and over those it trains on.
GAIN_COLUMNS = [
    ("Gain vs student", "pseudo/start_gain_over_student", lambda v: f"{v:+.3f}"),
    ("Gain, accepted", "pseudo/start_gain_accepted", lambda v: f"{v:+.3f}"),
]
PSEUDO_COLUMNS = [
    ("Pseudo-action error", "pseudo/action_error", lambda v: f"{v:.3f}"),
    # the row's own policy on the same unlabelled frames at the end (every row: supervised too)
    ("Policy error", "pseudo/student_error", lambda v: f"{v:.3f}"),
    ACCEPT_COLUMN,
    *SELECTION_COLUMNS,
    *GAIN_COLUMNS,
]

EXTRA_METRICS = {  # per preset kind: (header, metric, formatter)
    "efficiency": [
        ("Trainable", "trainable_params", lambda v: f"{v / 1e6:.3f}M"),
        ("Ratio", "trainable_ratio", lambda v: f"{100 * v:.2f}%"),
        ("Train time", "train_time_s", lambda v: f"{v / 60:.1f} min"),
        ("Weights", "model_mb", lambda v: f"{v:.2f} MB"),
        ("Peak RSS", "peak_rss_mb", lambda v: f"{v / 1024:.2f} GB"),
    ],
    "reliability": [ACCEPT_COLUMN, *SELECTION_COLUMNS],
    "teacher": PSEUDO_COLUMNS,
    # The components ablation adds a filter and a teacher update: how good and how well selected the
    # pseudo-actions are is what each row changes.
    "avg": PSEUDO_COLUMNS,
    "suite": [*PSEUDO_COLUMNS, *LATENT_COLUMNS],
}


def collapsed(run: CellRun) -> bool:
    """Whether the run's latent codebook collapsed: its ``diagnostics.collapsed`` tag (one code at
    every diagnosis after warm-up); a run from before the tag existed counts as collapsed when its
    last logged codebook count (then of a training batch) was one code."""
    tag = run.tags.get("diagnostics.collapsed")
    if tag is not None:
        return tag == "true"
    return "lam/batch_codes_used" not in run.metrics and run.metrics.get("lam/codes_used", 2.0) <= 1.0


def collapsed_rows(runs: list[CellRun]) -> set[str]:
    """Rows with a run whose codebook collapsed (the report marks them)."""
    return {r.spec.row for r in runs if collapsed(r)}


def row_metric(runs: list[CellRun], row: str, metric: str) -> float | None:
    vals = [r.metrics[metric] for r in runs if r.spec.row == row and metric in r.metrics]
    vals = [v for v in vals if not np.isnan(v)]  # NaN: the metric was undefined in that run
    return float(np.mean(vals)) if vals else None


def rankings(table: Table) -> dict[str, list[tuple[str, float, Rank]]]:
    """Per column: every row ordered by its mean, with its rank interval and the probability it beats
    the next row (the statistics' hierarchical bootstrap over seeds and episodes)."""
    out = {}
    for col in table.columns:
        groups = {}
        for (row, c), cell in table.cells.items():
            if c != col:
                continue
            by_seed: dict[int, dict[str, tuple[int, int]]] = defaultdict(dict)
            for r in cell.runs:
                prefix = f"{r.spec.column}|" if col == AVG else ""
                by_seed[r.spec.seed].update({prefix + t: kn for t, kn in r.counts().items()})
            groups[row] = list(by_seed.values())
        if len(groups) < 2:
            continue
        ranks = rank_intervals(groups)
        means = {row: table.cells[(row, col)].mean.mean for row in groups}
        out[col] = sorted(((row, means[row], ranks[row]) for row in groups), key=lambda x: (x[2].rank, -x[1]))
    return out


def sequential_summary(runs: list[CellRun]) -> dict | None:
    """The cells evaluated sequentially against their supervised cell: decision, episodes, saved."""
    seq = [r for r in runs if "sequential.decision" in r.tags]
    if not seq:
        return None
    rows, saved, total = [], 0, 0
    for r in sorted(seq, key=lambda r: (r.spec.row, r.spec.column, r.spec.seed)):
        m = r.metrics
        used, left = int(m["sequential/episodes"]), int(m["sequential/episodes_saved"])
        saved, total = saved + left, total + used + left
        cells = [r.spec.row, r.spec.column, r.spec.seed, r.tags["sequential.decision"], used, used + left, left]
        rows.append([str(v) for v in cells])
    return {
        "name": "sequential",
        "title": "Sequential comparisons against the supervised cell (same seed)",
        "header": ["row", "column", "seed", "decision", "episodes", "of", "saved"],
        "rows": rows,
        "note": f"{saved} of {total} episodes saved; STEP at each cell's eval.sequential_alpha "
        "(any wrong ordering at most alpha); a cell that stopped early reports its success on fewer episodes.",
    }
