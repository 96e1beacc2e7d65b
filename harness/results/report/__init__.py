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

import csv
from pathlib import Path

from harness.api.errors import UsageError
from harness.experiments.presets import CellSpec, get_preset
from harness.results.report.collect import CellRun, gather, reference_specs
from harness.results.report.plots import make_plots
from harness.results.report.render import (
    appendix,
    render_html,
    render_latex,
    render_markdown,
    summary_list,
    table_lines,
)
from harness.results.report.tables import (
    build_table,
    chain_summary,
    gap_table,
    per_task,
    rankings,
    sequential_summary,
    statistics_rows,
)


def write_report(
    preset_name: str,
    cells: list[CellSpec],
    profile: str,
    extra: dict[str, str],
    out: Path,
    home: Path,
    baseline: str | None = None,
) -> list[Path]:
    from harness.tracking.store import Tracker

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
    main = table_lines(table, runs, preset.columns)
    stats = statistics_rows(table, runs, baseline, references)
    ranks = rankings(table)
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
    summaries = summary_list(
        [preset.summary(runs) if preset.summary else None, chain_summary(runs), sequential_summary(runs)]
    )
    files[0].write_text(
        render_markdown(title, caption, main, stats, gaps, plots, app_md, missing, tasks, summaries, ranks)
    )
    files[1].write_text(render_html(title, caption, main, stats, gaps, plots, app_html, missing, tasks, summaries))
    for summary in summaries:
        files.append(out / f"{summary['name']}.csv")
        with open(files[-1], "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(summary["header"])
            w.writerows(summary["rows"])
    files[2].write_text(render_latex(preset.caption, main))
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


__all__ = ["CellRun", "build_table", "chain_summary", "gather", "write_report"]
