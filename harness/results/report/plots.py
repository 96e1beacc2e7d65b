"""The report's plots (matplotlib, Agg): success per row, per task, acceptance and selection."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from harness.results.report.collect import CellRun
from harness.results.report.tables import AVG, Table, row_metric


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
