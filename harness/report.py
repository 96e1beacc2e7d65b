"""``harness report``: a preset's finished cells as the paper's table, statistics and plots.

Everything comes from the per-episode records each run stores (``episodes.csv``), never from
logged averages: per task a success rate per seed; across tasks and seeds the mean and the
interquartile mean with stratified-bootstrap 95% intervals (rliable's method); the paired
difference against a baseline row on the same seeds and initial states; for label-ratio tables the
share of the supervised-to-full-label gap a row closes. Outputs: ``report.md`` (+ PNG plots),
a self-contained ``report.html`` (plots inlined), ``table.tex``, and ``cells.csv``. The appendix
lists every MLflow run id behind a number and the protocol constants.
"""

from __future__ import annotations

import base64
import csv
import html
import tempfile
from collections import defaultdict
from dataclasses import dataclass, field, replace
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np

from harness.errors import UsageError
from harness.presets import SEMI, SUP, ZERO, CellSpec, get_preset
from harness.results import latest_per_cell
from harness.stats import Estimate, bootstrap_success, gap_closed, iqm, paired_difference, stratified_bootstrap
from harness.tables import latex_escape

GROUP_TITLES = {
    ZERO: "Zero-shot",
    SUP: "Supervised adaptation with limited action labels",
    SEMI: "Semi-supervised adaptation with unlabelled trajectories",
}


@dataclass
class CellRun:
    """A finished run of one cell and its episodes."""

    spec: CellSpec
    run_id: str
    config_hash: str
    metrics: dict[str, float]
    params: dict[str, str]
    tags: dict[str, str]
    episodes: list[dict[str, Any]]

    @cached_property
    def _counts(self) -> dict[str, tuple[int, int]]:
        by: dict[str, list[float]] = defaultdict(list)
        for e in self.episodes:
            by[f"{self.spec.suite}/{e['task']}"].append(e["success"])
        return {t: (int(sum(v)), len(v)) for t, v in by.items()}

    def counts(self) -> dict[str, tuple[int, int]]:
        """suite/task -> (successes, episodes) of this run (computed once)."""
        return self._counts

    def rates(self) -> dict[str, float]:
        """suite/task -> success rate of this run."""
        return {t: k / n for t, (k, n) in self._counts.items()}


@dataclass
class Cell:
    """One table entry: the runs (seeds) of one row and column, and their statistics."""

    runs: list[CellRun]
    mean: Estimate
    iqm: Estimate
    scores: np.ndarray  # seeds x tasks
    tasks: list[str]


@dataclass
class Table:
    """Rows (group, label), columns, entries, and the best / second best per column."""

    rows: list[tuple[str, str]]
    columns: list[str]
    cells: dict[tuple[str, str], Cell] = field(default_factory=dict)
    rank: dict[tuple[str, str], int] = field(default_factory=dict)  # (row, column) -> 1 best, 2 second


def gather(cells: list[CellSpec], profile: str, extra: dict[str, str], tracker) -> tuple[list[CellRun], list[CellSpec]]:
    """The latest FINISHED run of every cell of the preset; and the cells that have none yet."""
    import os

    os.environ.setdefault("MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR", "false")
    wanted: dict[str, CellSpec] = {}
    for spec in cells:
        wanted.setdefault(spec.resolve(profile, extra).config_hash(), spec)
    latest = {k: run for k, run in latest_per_cell(tracker.finished_runs()).items() if k in wanted}
    out = []
    with tempfile.TemporaryDirectory() as tmp:
        for key, run in latest.items():
            path = tracker.artifact(run, "episodes.csv", tmp)
            with open(path) as f:
                episodes = [
                    {
                        "task": r["task"],
                        "init_index": int(r["init_index"]),
                        "seed": int(r["seed"]),
                        "success": float(r["success"] in ("True", "true", "1")),
                        "completed": int(r.get("completed") or 0),
                    }
                    for r in csv.DictReader(f)
                ]
            out.append(
                CellRun(
                    wanted[key],
                    run.info.run_id,
                    key,
                    dict(run.data.metrics),
                    dict(run.data.params),
                    dict(run.data.tags),
                    episodes,
                )
            )
    missing = [s for k, s in wanted.items() if k not in latest]
    return out, missing


def chain_summary(runs: list[CellRun]) -> dict | None:
    """CALVIN's score for the suites scored by sub-tasks completed: per row and suite the average
    length over seeds and tasks with its hierarchical bootstrap interval, and the success rate of
    the first k sub-tasks (None when no run is on such a suite)."""
    from harness.registry import SUITES, load_plugins
    from harness.stats import bootstrap_chain_length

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


def _matrix(runs: list[CellRun], prefix=lambda r: "") -> tuple[np.ndarray, list[str]]:
    """seeds x tasks success rates over the tasks every seed has."""
    by_seed: dict[int, dict[str, float]] = defaultdict(dict)
    for r in runs:
        by_seed[r.spec.seed].update({prefix(r) + t: v for t, v in r.rates().items()})
    tasks = sorted(set.intersection(*(set(v) for v in by_seed.values())))
    return np.array([[by_seed[s][t] for t in tasks] for s in sorted(by_seed)]), tasks


def _cell(runs: list[CellRun], prefix=lambda r: "") -> Cell:
    scores, tasks = _matrix(runs, prefix)
    if scores.shape[0] > 1:
        return Cell(runs, stratified_bootstrap(scores), stratified_bootstrap(scores, statistic=iqm), scores, tasks)
    # One seed: resampling seeds has nothing to vary (a zero-width interval); resample its episodes
    # within each task instead (the hierarchical bootstrap with one seed).
    one = [{prefix(r) + t: c for r in runs for t, c in r.counts().items()}]
    one = [{t: one[0][t] for t in tasks}]
    return Cell(runs, bootstrap_success(one), bootstrap_success(one, statistic=iqm), scores, tasks)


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
                table.cells[(row, col)] = _cell(sel)
        if len(order_cols) > 1:
            table.cells[(row, AVG)] = _cell(mine, prefix=lambda r: f"{r.spec.column}|")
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
            full_mean = _cell(full, prefix=lambda r, col=col: f"{r.spec.column}|" if col == AVG else "").mean.mean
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
    from harness.stats import wilson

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
SELECTION_COLUMNS = [("Selection rho", "pseudo/selection_spearman", lambda v: f"{v:+.2f}")]

EXTRA_METRICS = {  # per preset kind: (header, metric, formatter)
    "efficiency": [
        ("Trainable", "trainable_params", lambda v: f"{v / 1e6:.3f}M"),
        ("Ratio", "trainable_ratio", lambda v: f"{100 * v:.2f}%"),
        ("Train time", "train_time_s", lambda v: f"{v / 60:.1f} min"),
        ("Weights", "model_mb", lambda v: f"{v:.2f} MB"),
        ("Peak RSS", "peak_rss_mb", lambda v: f"{v / 1024:.2f} GB"),
    ],
    "reliability": [("Accept. ratio", "pseudo/accept_ratio", lambda v: f"{100 * v:.1f}"), *SELECTION_COLUMNS],
    "teacher": [
        ("Pseudo-action error", "pseudo/action_error", lambda v: f"{v:.3f}"),
        ("Accept. ratio", "pseudo/accept_ratio", lambda v: f"{100 * v:.1f}"),
        *SELECTION_COLUMNS,
    ],
    "suite": [("Accept. ratio", "pseudo/accept_ratio", lambda v: f"{100 * v:.1f}"), *SELECTION_COLUMNS],
}


def row_metric(runs: list[CellRun], row: str, metric: str) -> float | None:
    vals = [r.metrics[metric] for r in runs if r.spec.row == row and metric in r.metrics]
    vals = [v for v in vals if not np.isnan(v)]  # NaN: the metric was undefined in that run
    return float(np.mean(vals)) if vals else None


# -- plots --------------------------------------------------------------------------------------
def make_plots(kind: str, table: Table, runs: list[CellRun], out: Path) -> list[tuple[str, Path]]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plots = []
    cols = [c for c in table.columns if c != AVG]
    fig, ax = plt.subplots(figsize=(7, 4))
    if kind in ("label_ratio", "shots") and len(cols) > 1:
        for _, row in table.rows:
            xs = [i for i, c in enumerate(cols) if (row, c) in table.cells]
            es = [table.cells[(row, cols[i])].mean for i in xs]
            ax.errorbar(
                xs,
                [100 * e.mean for e in es],
                yerr=[[100 * (e.mean - e.low) for e in es], [100 * (e.high - e.mean) for e in es]],
                marker="o",
                capsize=3,
                label=row,
            )
        ax.set_xticks(range(len(cols)), cols)
        ax.set_xlabel("labelled trajectories" if kind == "label_ratio" else "labelled trajectories per task")
        title = "Success against the amount of labels"
    else:
        col = AVG if AVG in table.columns else cols[0]
        labels = [row for _, row in table.rows if (row, col) in table.cells]
        es = [table.cells[(row, col)].mean for row in labels]
        ax.barh(
            range(len(labels)),
            [100 * e.mean for e in es],
            xerr=[[100 * (e.mean - e.low) for e in es], [100 * (e.high - e.mean) for e in es]],
            color="#1f77b4",
            capsize=3,
        )
        ax.set_yticks(range(len(labels)), labels)
        ax.invert_yaxis()
        ax.set_xlabel(f"success % ({col}, 95% stratified bootstrap CI)")
        title = "Success per row"
    ax.set_ylabel("success %") if kind in ("label_ratio", "shots") else None
    ax.set_title(title)
    if kind in ("label_ratio", "shots"):
        ax.legend(fontsize=7)
    fig.tight_layout()
    plots.append(("success", _save(fig, out / "success.png")))

    tasks = sorted({t for r in runs for t in r.rates()})
    one_suite = len({t.split("/")[0] for t in tasks}) == 1
    labels = [row for _, row in table.rows]
    grid = np.full((len(labels), len(tasks)), np.nan)
    for i, row in enumerate(labels):
        for j, t in enumerate(tasks):
            vals = [r.rates()[t] for r in runs if r.spec.row == row and t in r.rates()]
            if vals:
                grid[i, j] = 100 * np.mean(vals)
    fig, ax = plt.subplots(figsize=(max(5, 0.55 * len(tasks) + 3), max(2.5, 0.4 * len(labels) + 1.5)))
    im = ax.imshow(grid, cmap="viridis", vmin=0, vmax=100, aspect="auto")
    ax.set_xticks(
        range(len(tasks)), [t.split("/", 1)[1] if one_suite else t for t in tasks], rotation=60, ha="right", fontsize=7
    )
    ax.set_yticks(range(len(labels)), labels, fontsize=8)
    for i in range(len(labels)):
        for j in range(len(tasks)):
            if not np.isnan(grid[i, j]):
                ax.text(
                    j,
                    i,
                    f"{grid[i, j]:.0f}",
                    ha="center",
                    va="center",
                    fontsize=6,
                    color="white" if grid[i, j] < 60 else "black",
                )
    fig.colorbar(im, ax=ax, label="success %")
    ax.set_title("Success per task" + (f" ({tasks[0].split('/')[0]})" if one_suite and tasks else ""))
    fig.tight_layout()
    plots.append(("tasks", _save(fig, out / "tasks.png")))

    col = AVG if AVG in table.columns else cols[0]
    pts = [
        (
            row_metric(runs, row, "trainable_params"),
            row_metric(runs, row, "train_time_s"),
            table.cells[(row, col)].mean.mean,
            row,
        )
        for _, row in table.rows
        if (row, col) in table.cells
    ]
    pts = [p for p in pts if p[0] is not None]
    if pts:
        fig, axes = plt.subplots(1, 2, figsize=(9, 3.6))
        for ax, idx, xlabel in ((axes[0], 0, "trainable parameters"), (axes[1], 1, "training time (s)")):
            for p in pts:
                ax.scatter(p[idx], 100 * p[2])
                ax.annotate(p[3], (p[idx], 100 * p[2]), fontsize=6)
            ax.set_xlabel(xlabel)
            ax.set_ylabel("success %")
        axes[0].set_xscale("log")
        fig.suptitle("Cost against success")
        fig.tight_layout()
        plots.append(("cost", _save(fig, out / "cost.png")))

    acc = [
        (row_metric(runs, row, "pseudo/accept_ratio"), table.cells[(row, col)].mean.mean, row)
        for _, row in table.rows
        if (row, col) in table.cells
    ]
    acc = [a for a in acc if a[0] is not None]
    if acc:
        fig, ax = plt.subplots(figsize=(5.5, 3.8))
        for a in acc:
            ax.scatter(100 * a[0], 100 * a[1])
            ax.annotate(a[2], (100 * a[0], 100 * a[1]), fontsize=6)
        ax.set_xlabel("pseudo-action acceptance ratio %")
        ax.set_ylabel("success %")
        ax.set_title("Acceptance against success")
        fig.tight_layout()
        plots.append(("acceptance", _save(fig, out / "acceptance.png")))
    return plots


def _save(fig, path: Path) -> Path:
    import matplotlib.pyplot as plt

    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


# -- rendering ----------------------------------------------------------------------------------
def _fmt(e: Estimate) -> tuple[str, str]:
    return f"{100 * e.mean:.1f}", f"[{100 * e.low:.1f}, {100 * e.high:.1f}]"


def _table_lines(table: Table, runs: list[CellRun], kind: str) -> tuple[list[str], list[tuple[str, list]]]:
    """Header and (group, [row label, *(text, ci, rank) | str]) lines shared by every format."""
    # a column no row has a value for (no method of this table filters its pseudo-actions) is left out
    extra = [
        e for e in EXTRA_METRICS.get(kind, []) if any(row_metric(runs, row, e[1]) is not None for _, row in table.rows)
    ]
    header = ["Method", "Labels", *table.columns, *(h for h, _, _ in extra)]
    body = []
    for group, row in table.rows:
        specs = [r.spec for r in runs if r.spec.row == row]
        regimes = sorted(
            {
                "0"
                if s.method == "zero-shot"
                else f"{s.shots}-shot"
                if s.shots is not None
                else f"{100 * s.label_ratio:g}%"
                for s in specs
            }
        )
        line: list = [row, ", ".join(regimes) if kind not in ("label_ratio", "shots") else "-"]
        for col in table.columns:
            c = table.cells.get((row, col))
            line.append(("-", "", 0) if c is None else (*_fmt(c.mean), table.rank.get((row, col), 0)))
        for _, metric, f in extra:
            v = row_metric(runs, row, metric)
            line.append("-" if v is None else f(v))
        body.append((group, line))
    return header, body


def _diff_text(s: dict) -> str:
    if s["diff"] is None:
        return "-"
    e, n, base = s["diff"]
    return f"{100 * e.mean:+.1f} [{100 * e.low:+.1f}, {100 * e.high:+.1f}] vs {base} ({n} pairs)"


def _gap_text(s: dict) -> str:
    return "-" if s["gap"] is None else f"{s['gap'][0]:.2f} (to {s['gap'][1]})"


def _task_text(v) -> str:
    return "-" if v is None else f"{v[0]}/{v[1]} = {100 * v[0] / v[1]:.0f} [{100 * v[2]:.0f}, {100 * v[3]:.0f}]"


def _summaries(summary) -> list[dict]:
    return [] if not summary else [summary] if isinstance(summary, dict) else [x for x in summary if x]


def _summary_markdown(summary) -> list[str]:
    out = []
    for one in _summaries(summary):
        out += _one_summary_markdown(one)
    return out


def _summary_html(summary) -> str:
    return "".join(_one_summary_html(one) for one in _summaries(summary))


def _one_summary_markdown(summary: dict) -> list[str]:
    out = [
        f"## {summary['title']}",
        "",
        "| " + " | ".join(summary["header"]) + " |",
        "|" + "---|" * len(summary["header"]),
    ]
    out += ["| " + " | ".join(v or "-" for v in row) + " |" for row in summary["rows"]]
    out += ["", summary["note"], ""]
    out += [f"- {k}: {v}" for k, v in summary.get("notes", {}).items()]
    return out + [""]


def _one_summary_html(summary: dict) -> str:
    esc = html.escape
    rows = "".join("<tr>" + "".join(f"<td>{esc(v or '-')}</td>" for v in row) + "</tr>" for row in summary["rows"])
    notes = "".join(f"<li>{esc(k)}: {esc(v)}</li>" for k, v in summary.get("notes", {}).items())
    return (
        f"<h2>{esc(summary['title'])}</h2><table id='summary-{esc(summary['name'])}'><tr>"
        + "".join(f"<th>{esc(h)}</th>" for h in summary["header"])
        + f"</tr>{rows}</table><p>{esc(summary['note'])}</p>"
        + (f"<ul>{notes}</ul>" if notes else "")
    )


def render_markdown(
    title,
    caption,
    header,
    body,
    stats,
    gaps,
    plots,
    appendix,
    missing,
    per_task_data,
    summary: dict | list | None = None,
) -> str:
    def cell(v):
        if isinstance(v, tuple):
            text, ci, rank = v
            text = f"**{text}**" if rank == 1 else f"<u>{text}</u>" if rank == 2 else text
            return f"{text} {ci}".strip()
        return str(v)

    out = [
        f"# {title}",
        "",
        caption,
        "",
        *_summary_markdown(summary),
        "| " + " | ".join(header) + " |",
        "|" + "---|" * len(header),
    ]
    group = None
    for g, line in body:
        if g != group:
            out.append(f"| *{GROUP_TITLES.get(g, g)}* |" + " |" * (len(header) - 1))
            group = g
        out.append("| " + " | ".join(cell(v) for v in line) + " |")
    out += [
        "",
        "Success rate % (mean over tasks and seeds) with its 95% stratified bootstrap interval (seeds resampled per task; "
        "a single-seed row resamples its episodes per task); "
        "**best** and <u>second best</u> per column.",
        "",
    ]
    out += [
        "## Statistics",
        "",
        "| Row | seeds | tasks | mean [95% CI] | IQM [95% CI] | paired difference vs baseline "
        "| gap to full labels closed |",
        "|---|---|---|---|---|---|---|",
    ]
    for s in stats:
        out.append(
            f"| {s['row']} | {s['seeds']} | {s['tasks']} | {' '.join(_fmt(s['mean']))} | {' '.join(_fmt(s['iqm']))} "
            f"| {_diff_text(s)} | {_gap_text(s)} |"
        )
    tasks, cells = per_task_data
    out += [
        "",
        "## Per task",
        "",
        "Successes / episodes over seeds and columns, rate % and Wilson 95% interval.",
        "",
        "| Row | " + " | ".join(tasks) + " |",
        "|---|" + "---|" * len(tasks),
    ]
    for row in dict.fromkeys(r for r, _ in cells):
        out.append(f"| {row} | " + " | ".join(_task_text(cells.get((row, t))) for t in tasks) + " |")
    if gaps:
        out += ["", "Share of the gap between supervised at that ratio and supervised with every label, closed:", ""]
        cols = sorted({c for _, c in gaps}, key=lambda c: float(c.rstrip("%")))
        out += ["| Row | " + " | ".join(cols) + " |", "|---|" + "---|" * len(cols)]
        for row in dict.fromkeys(r for r, _ in gaps):
            out.append(
                f"| {row} | " + " | ".join(f"{gaps[(row, c)]:.2f}" if (row, c) in gaps else "-" for c in cols) + " |"
            )
    out += ["", "## Plots", ""] + [f"![{name}]({path.name})" for name, path in plots]
    out += ["", "## Appendix: runs and protocol", "", *appendix]
    if missing:
        out += ["", f"Cells of the preset with no finished run yet ({len(missing)}):", ""]
        out += [f"- {s.label()}" for s in missing]
    return "\n".join(out) + "\n"


def render_html(
    title,
    caption,
    header,
    body,
    stats,
    gaps,
    plots,
    appendix_html,
    missing,
    per_task_data,
    summary: dict | list | None = None,
) -> str:
    esc = html.escape

    def cell(v):
        if isinstance(v, tuple):
            text, ci, rank = v
            style = " class='best'" if rank == 1 else " class='second'" if rank == 2 else ""
            return f"<td{style}>{esc(text)} <span class='ci'>{esc(ci)}</span></td>"
        return f"<td>{esc(str(v))}</td>"

    rows, group = [], None
    for g, line in body:
        if g != group:
            rows.append(f"<tr class='group'><td colspan='{len(header)}'>{esc(GROUP_TITLES.get(g, g))}</td></tr>")
            group = g
        rows.append("<tr>" + "".join(cell(v) for v in line) + "</tr>")
    stat_rows = "".join(
        f"<tr><td>{esc(s['row'])}</td><td>{s['seeds']}</td><td>{s['tasks']}</td><td>{' '.join(map(esc, _fmt(s['mean'])))}</td>"
        f"<td>{' '.join(map(esc, _fmt(s['iqm'])))}</td><td>{esc(_diff_text(s))}</td><td>{esc(_gap_text(s))}</td></tr>"
        for s in stats
    )
    tasks, tcells = per_task_data
    task_html = (
        "<h2>Per task</h2><p>Successes / episodes over seeds and columns, rate % and Wilson 95% interval.</p>"
        "<table id='per-task'><tr><th>Row</th>"
        + "".join(f"<th>{esc(t)}</th>" for t in tasks)
        + "</tr>"
        + "".join(
            "<tr><td>"
            + esc(row)
            + "</td>"
            + "".join(f"<td>{esc(_task_text(tcells.get((row, t))))}</td>" for t in tasks)
            + "</tr>"
            for row in dict.fromkeys(r for r, _ in tcells)
        )
        + "</table>"
    )
    gap_html = ""
    if gaps:
        cols = sorted({c for _, c in gaps}, key=lambda c: float(c.rstrip("%")))
        gap_html = (
            "<h2>Gap to full labels closed</h2><table><tr><th>Row</th>"
            + "".join(f"<th>{esc(c)}</th>" for c in cols)
            + "</tr>"
            + "".join(
                "<tr><td>"
                + esc(row)
                + "</td>"
                + "".join(f"<td>{gaps[(row, c)]:.2f}</td>" if (row, c) in gaps else "<td>-</td>" for c in cols)
                + "</tr>"
                for row in dict.fromkeys(r for r, _ in gaps)
            )
            + "</table>"
        )
    imgs = "".join(
        f"<figure><img id='plot-{name}' alt='{name}' src='data:image/png;base64,"
        f"{base64.b64encode(path.read_bytes()).decode()}'></figure>"
        for name, path in plots
    )
    miss = (
        ""
        if not missing
        else f"<p>{len(missing)} cell(s) of the preset have no finished run yet:</p><ul>"
        + "".join(f"<li>{esc(s.label())}</li>" for s in missing)
        + "</ul>"
    )
    return f"""<!doctype html><html><head><meta charset="utf-8"><title>{esc(title)}</title><style>
body{{font-family:sans-serif;margin:24px;color:#111}} table{{border-collapse:collapse;margin:12px 0}}
td,th{{border:1px solid #bbb;padding:4px 8px;font-size:13px}} th{{background:#dde8f5}}
tr.group td{{background:#f1f1f1;font-style:italic}} .best{{font-weight:bold}} .second{{text-decoration:underline}}
.ci{{color:#666;font-size:11px}} img{{max-width:100%;border:1px solid #ddd}} figure{{margin:8px 0}}
</style></head><body><h1>{esc(title)}</h1><p>{esc(caption)}</p>{_summary_html(summary)}
<table id="main-table"><thead><tr>{"".join(f"<th>{esc(h)}</th>" for h in header)}</tr></thead><tbody>{"".join(rows)}</tbody></table>
<p>Success rate % (mean over tasks and seeds) with its 95% stratified bootstrap interval (seeds resampled per task; a single-seed row resamples its episodes per task); best in bold, second underlined.</p>
<h2>Statistics</h2><table id="stats"><tr><th>Row</th><th>seeds</th><th>tasks</th><th>mean [95% CI]</th><th>IQM [95% CI]</th>
<th>paired difference vs baseline</th><th>gap to full labels closed</th></tr>{stat_rows}</table>{gap_html}
{task_html}
<h2>Plots</h2>{imgs}<h2>Appendix: runs and protocol</h2>{appendix_html}{miss}</body></html>
"""


def render_latex(caption, header, body) -> str:
    esc = latex_escape
    lines = [
        r"\begin{table}[t]",
        r"\centering",
        r"\caption{" + esc(caption) + "}",
        r"\begin{tabular}{l" + "c" * (len(header) - 1) + "}",
        r"\toprule",
        " & ".join(r"\textbf{" + esc(h) + "}" for h in header) + r" \\",
        r"\midrule",
    ]
    group = None
    for g, line in body:
        if g != group:
            if group is not None:
                lines.append(r"\midrule")
            lines.append(
                r"\multicolumn{" + str(len(header)) + r"}{l}{\textit{" + esc(GROUP_TITLES.get(g, g)) + r"}} \\"
            )
            group = g
        cells = []
        for v in line:
            if isinstance(v, tuple):
                text, _, rank = v
                cells.append(
                    r"\textbf{" + text + "}" if rank == 1 else r"\underline{" + text + "}" if rank == 2 else esc(text)
                )
            else:
                cells.append(esc(v))
        lines.append(" & ".join(cells) + r" \\")
    lines += [r"\bottomrule", r"\end{tabular}", r"\end{table}"]
    return "\n".join(lines) + "\n"


def appendix(runs: list[CellRun]) -> tuple[list[str], str]:
    """Run ids per entry and the protocol constants, as Markdown lines and as HTML."""
    esc = html.escape
    md = ["| Row | Column | Suite | Seed | MLflow run id | config hash |", "|---|---|---|---|---|---|"]
    rows_html = []
    for r in sorted(runs, key=lambda r: (r.spec.row, r.spec.column, r.spec.suite, r.spec.seed)):
        md.append(
            f"| {r.spec.row} | {r.spec.column} | {r.spec.suite} | {r.spec.seed} | `{r.run_id}` | `{r.config_hash}` |"
        )
        rows_html.append(
            f"<tr><td>{esc(r.spec.row)}</td><td>{esc(r.spec.column)}</td><td>{esc(r.spec.suite)}</td>"
            f"<td>{r.spec.seed}</td><td><code>{r.run_id}</code></td><td><code>{r.config_hash}</code></td></tr>"
        )
    consts: dict[str, dict[str, str]] = {}
    for r in runs:
        p = r.params
        consts.setdefault(r.spec.suite, {}).update(
            {
                "control rate (Hz)": p.get("protocol.control_hz", "?"),
                "evaluation initial states": p.get("protocol.num_eval_states", "?"),
                "episodes per task": p.get("eval.episodes_per_task", "?"),
                "image size": p.get("data.image_size", "?"),
                "episode limits": p.get("protocol.max_episode_steps", "?"),
                "demonstrations per task": p.get("data.demos_per_task", "?"),
                "expert version": p.get("protocol.expert_version", "?"),
            }
        )
    versions = {k[len("version.") :]: v for r in runs for k, v in r.tags.items() if k.startswith("version.")}
    commits = sorted(
        {r.tags.get("git_commit", "?") + (" (dirty)" if r.tags.get("git_dirty") == "True" else "") for r in runs}
    )
    md += ["", "| Suite | constant | value |", "|---|---|---|"]
    md += [f"| {s} | {k} | {v} |" for s, c in sorted(consts.items()) for k, v in c.items()]
    md += [
        "",
        "Versions: " + ", ".join(f"{k} {v}" for k, v in sorted(versions.items())),
        "Harness commit(s): " + ", ".join(commits),
    ]
    html_out = (
        "<table id='runs'><tr><th>Row</th><th>Column</th><th>Suite</th><th>Seed</th><th>MLflow run id</th>"
        "<th>config hash</th></tr>" + "".join(rows_html) + "</table><table><tr><th>Suite</th><th>constant</th>"
        "<th>value</th></tr>"
        + "".join(
            f"<tr><td>{esc(s)}</td><td>{esc(k)}</td><td>{esc(str(v))}</td></tr>"
            for s, c in sorted(consts.items())
            for k, v in c.items()
        )
        + "</table>"
        f"<p>Versions: {esc(', '.join(f'{k} {v}' for k, v in sorted(versions.items())))}</p>"
        f"<p>Harness commit(s): {esc(', '.join(commits))}</p>"
    )
    return md, html_out


def write_report(
    preset_name: str,
    cells: list[CellSpec],
    profile: str,
    extra: dict[str, str],
    out: Path,
    home: Path,
    baseline: str | None = None,
) -> list[Path]:
    from harness.tracking import Tracker

    preset = get_preset(preset_name)
    runs, missing = gather(cells, profile, extra, Tracker(home))
    if not runs:
        raise UsageError(
            f"no finished runs of preset {preset_name} at the {profile} profile in {home}; "
            f"run `harness sweep --preset {preset_name}` first"
        )
    references, _ = gather(reference_specs(cells), profile, extra, Tracker(home))
    out.mkdir(parents=True, exist_ok=True)
    table = build_table(runs)
    header, body = _table_lines(table, runs, preset.columns)
    stats = statistics_rows(table, runs, baseline, references)
    tasks = per_task(runs, table.rows)
    gaps = gap_table(table, runs)
    plots = make_plots(preset.columns, table, runs, out)
    app_md, app_html = appendix(runs)
    title = f"{preset.name}: {preset.caption}"
    caption = (
        f"{len(runs)} finished runs at the {profile} profile; success rates from per-episode records. "
        f"Columns: {preset.columns}."
    )
    files = [out / "report.md", out / "report.html", out / "table.tex", out / "cells.csv"]
    summaries = _summaries([preset.summary(runs) if preset.summary else None, chain_summary(runs)])
    files[0].write_text(
        render_markdown(title, caption, header, body, stats, gaps, plots, app_md, missing, tasks, summaries)
    )
    files[1].write_text(
        render_html(title, caption, header, body, stats, gaps, plots, app_html, missing, tasks, summaries)
    )
    for summary in summaries:
        files.append(out / f"{summary['name']}.csv")
        with open(files[-1], "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(summary["header"])
            w.writerows(summary["rows"])
    files[2].write_text(render_latex(preset.caption, header, body))
    with open(files[3], "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(
            [
                "row",
                "group",
                "column",
                "mean",
                "ci_low",
                "ci_high",
                "iqm",
                "iqm_low",
                "iqm_high",
                "seeds",
                "tasks",
                "run_ids",
            ]
        )
        for (row, col), c in table.cells.items():
            group = next(g for g, r in table.rows if r == row)
            w.writerow(
                [
                    row,
                    group,
                    col,
                    f"{c.mean.mean:.4f}",
                    f"{c.mean.low:.4f}",
                    f"{c.mean.high:.4f}",
                    f"{c.iqm.mean:.4f}",
                    f"{c.iqm.low:.4f}",
                    f"{c.iqm.high:.4f}",
                    c.scores.shape[0],
                    c.scores.shape[1],
                    " ".join(r.run_id for r in c.runs),
                ]
            )
    return files + [p for _, p in plots]


__all__ = ["build_table", "gather", "write_report"]
