"""Rendering the report's tables: markdown, self-contained HTML, LaTeX, and the appendix of runs."""

from __future__ import annotations

import base64
import html

from harness.evaluation.stats import Estimate
from harness.results import grid
from harness.results.report.collect import CellRun
from harness.results.report.tables import EXTRA_METRICS, GROUP_TITLES, Table, collapsed_rows, row_metric


# -- rendering ----------------------------------------------------------------------------------
def _fmt(e: Estimate) -> tuple[str, str]:
    return f"{100 * e.mean:.1f}", f"[{100 * e.low:.1f}, {100 * e.high:.1f}]"


def table_lines(table: Table, runs: list[CellRun], kind: str) -> grid.Grid:
    """The main table as a grid every format writes: a line per row (its group's title above it), a
    column per preset column, then the diagnostic columns this kind of table carries."""
    # a column no row has a value for (no method of this table filters its pseudo-actions) is left out
    extra = [
        e for e in EXTRA_METRICS.get(kind, []) if any(row_metric(runs, row, e[1]) is not None for _, row in table.rows)
    ]
    g = grid.Grid(["Method", "Labels", *table.columns, *(h for h, _, _ in extra)], groups=[], id="main-table")
    marked = collapsed_rows(runs)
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
        label = f"{row} (collapsed codebook)" if row in marked else row
        line: list = [label, ", ".join(regimes) if kind not in ("label_ratio", "shots") else "-"]
        for col in table.columns:
            c = table.cells.get((row, col))
            line.append(None if c is None else grid.Mark(*_fmt(c.mean), table.rank.get((row, col), 0)))
        for _, metric, f in extra:
            v = row_metric(runs, row, metric)
            line.append(None if v is None else f(v))
        g.rows.append(line)
        g.groups.append(GROUP_TITLES.get(group, group))
    return g


def _diff_text(s: dict) -> str:
    if s["diff"] is None:
        return "-"
    e, n, base = s["diff"]
    return f"{100 * e.mean:+.1f} [{100 * e.low:+.1f}, {100 * e.high:+.1f}] vs {base} ({n} pairs)"


def _gap_text(s: dict) -> str:
    return "-" if s["gap"] is None else f"{s['gap'][0]:.2f} (to {s['gap'][1]})"


def rank_text(r) -> str:
    return f"{r.rank} [{r.low}-{r.high}]" if r.low != r.high else f"{r.rank} [{r.low}]"


def statistics_grid(stats: list[dict]) -> grid.Grid:
    return grid.Grid(
        [
            "Row",
            "seeds",
            "tasks",
            "mean [95% CI]",
            "IQM [95% CI]",
            "paired difference vs baseline",
            "gap to full labels closed",
        ],
        [
            [
                s["row"],
                s["seeds"],
                s["tasks"],
                " ".join(_fmt(s["mean"])),
                " ".join(_fmt(s["iqm"])),
                _diff_text(s),
                _gap_text(s),
            ]
            for s in stats
        ],
        id="stats",
    )


def ranking_grids(ranks: dict) -> list[tuple[str, grid.Grid]]:
    """Per column: its rows by rank with the interval and P(beats the next row)."""
    return [
        (
            col,
            grid.Grid(
                ["Row", "mean %", "rank [95% interval]", "P(beats the next row)"],
                [
                    [row, f"{100 * mean:.1f}", rank_text(r), "-" if r.p_beats_next is None else f"{r.p_beats_next:.2f}"]
                    for row, mean, r in rows
                ],
            ),
        )
        for col, rows in ranks.items()
    ]


RANKINGS_NOTE = (
    "Rank by mean success (1 best) with its 95% interval, and the probability that a row beats the row "
    "below it, from the hierarchical bootstrap over seeds and episodes (2000 draws; ties share a rank)."
)


def _task_text(v) -> str:
    return "-" if v is None else f"{v[0]}/{v[1]} = {100 * v[0] / v[1]:.0f} [{100 * v[2]:.0f}, {100 * v[3]:.0f}]"


def per_task_grid(per_task_data) -> grid.Grid:
    tasks, cells = per_task_data
    return grid.Grid(
        ["Row", *tasks],
        [[row, *(_task_text(cells.get((row, t))) for t in tasks)] for row in dict.fromkeys(r for r, _ in cells)],
        id="per-task",
    )


def gap_grid(gaps: dict) -> grid.Grid:
    cols = sorted({c for _, c in gaps}, key=lambda c: float(c.rstrip("%")))
    return grid.Grid(
        ["Row", *cols],
        [
            [row, *(f"{gaps[(row, c)]:.2f}" if (row, c) in gaps else None for c in cols)]
            for row in dict.fromkeys(r for r, _ in gaps)
        ],
        id="gaps",
    )


def summary_list(summary) -> list[dict]:
    return [] if not summary else [summary] if isinstance(summary, dict) else [x for x in summary if x]


def summary_grid(summary: dict) -> grid.Grid:
    return grid.Grid(
        summary["header"], [[v or "-" for v in row] for row in summary["rows"]], id=f"summary-{summary['name']}"
    )


def _summary_markdown(summary) -> list[str]:
    out = []
    for one in summary_list(summary):
        out += [f"## {one['title']}", "", *grid.markdown(summary_grid(one)), "", one["note"], ""]
        out += [f"- {k}: {v}" for k, v in one.get("notes", {}).items()]
        out += [""]
    return out


def _summary_html(summary) -> str:
    esc = html.escape
    out = ""
    for one in summary_list(summary):
        notes = "".join(f"<li>{esc(k)}: {esc(v)}</li>" for k, v in one.get("notes", {}).items())
        out += f"<h2>{esc(one['title'])}</h2>{grid.html_table(summary_grid(one))}<p>{esc(one['note'])}</p>"
        out += f"<ul>{notes}</ul>" if notes else ""
    return out


MAIN_NOTE = (
    "Success rate % (mean over tasks and seeds) with its 95% stratified bootstrap interval (seeds resampled per "
    "task; a single-seed row resamples its episodes per task); "
)


def render_markdown(
    title,
    caption,
    main: grid.Grid,
    stats,
    gaps,
    plots,
    appendix,
    missing,
    per_task_data,
    summary: dict | list | None = None,
    ranks: dict | None = None,
) -> str:
    out = [f"# {title}", "", caption, "", *_summary_markdown(summary), *grid.markdown(main)]
    out += ["", MAIN_NOTE + "**best** and <u>second best</u> per column.", ""]
    out += ["## Statistics", "", *grid.markdown(statistics_grid(stats))]
    if ranks:
        out += ["", "## Rankings", "", RANKINGS_NOTE]
        for col, g in ranking_grids(ranks):
            out += ["", f"**{col}**", "", *grid.markdown(g)]
    out += ["", "## Per task", "", "Successes / episodes over seeds and columns, rate % and Wilson 95% interval.", ""]
    out += grid.markdown(per_task_grid(per_task_data))
    if gaps:
        out += ["", "Share of the gap between supervised at that ratio and supervised with every label, closed:", ""]
        out += grid.markdown(gap_grid(gaps))
    out += ["", "## Plots", ""] + [f"![{name}]({path.name})" for name, path in plots]
    out += ["", "## Appendix: runs and protocol", "", *appendix]
    if missing:
        out += ["", f"Cells of the preset with no finished run yet ({len(missing)}):", ""]
        out += [f"- {s.label()}" for s in missing]
    return "\n".join(out) + "\n"


def render_html(
    title,
    caption,
    main: grid.Grid,
    stats,
    gaps,
    plots,
    appendix_html,
    missing,
    per_task_data,
    summary: dict | list | None = None,
) -> str:
    esc = html.escape
    task_html = (
        "<h2>Per task</h2><p>Successes / episodes over seeds and columns, rate % and Wilson 95% interval.</p>"
        + grid.html_table(per_task_grid(per_task_data))
    )
    gap_html = f"<h2>Gap to full labels closed</h2>{grid.html_table(gap_grid(gaps))}" if gaps else ""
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
    return (
        f'<!doctype html><html><head><meta charset="utf-8"><title>{esc(title)}</title><style>{grid.HTML_STYLE}'
        f"</style></head><body><h1>{esc(title)}</h1><p>{esc(caption)}</p>{_summary_html(summary)}\n"
        f"{grid.html_table(main)}\n<p>{esc(MAIN_NOTE)}best in bold, second underlined.</p>\n"
        f"<h2>Statistics</h2>{grid.html_table(statistics_grid(stats))}{gap_html}\n{task_html}\n"
        f"<h2>Plots</h2>{imgs}<h2>Appendix: runs and protocol</h2>{appendix_html}{miss}</body></html>\n"
    )


def render_latex(caption: str, main: grid.Grid) -> str:
    """The main table as the paper prints it: means, best in bold, second underlined."""
    return grid.latex(main, caption, notes=False)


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
    machines = machines_line(runs)
    md += ["", "| Suite | constant | value |", "|---|---|---|"]
    md += [f"| {s} | {k} | {v} |" for s, c in sorted(consts.items()) for k, v in c.items()]
    md += [
        "",
        "Versions: " + ", ".join(f"{k} {v}" for k, v in sorted(versions.items())),
        "Harness commit(s): " + ", ".join(commits),
        machines,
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
        f"<p>{esc(machines)}</p>"
    )
    return md, html_out


def machines_line(runs: list) -> str:
    """Which machines computed the runs, with how many each: the same seed gives other numbers on
    another CPU, so a comparison across machines carries that spread too."""
    counts: dict[str, int] = {}
    for r in runs:
        t = r.tags
        name = (
            f"{t['machine.cpu']} ({t.get('machine.cores', '?')} cores, {t.get('machine.torch_threads', '?')} threads, "
            f"{t.get('machine.device', '?')})"
            if "machine.cpu" in t
            else "not recorded"
        )
        counts[name] = counts.get(name, 0) + 1
    line = "Machines: " + "; ".join(f"{k}: {n} run(s)" for k, n in sorted(counts.items()))
    if len(counts) > 1:
        line += " (runs from more than one machine: seeds reproduce a run on one CPU, not across CPUs)"
    return line
