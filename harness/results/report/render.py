"""Rendering the report's tables: markdown, self-contained HTML, LaTeX, and the appendix of runs."""

from __future__ import annotations

import base64
import html

from harness.evaluation.stats import Estimate
from harness.results.report.collect import CellRun
from harness.results.report.tables import EXTRA_METRICS, GROUP_TITLES, Table, collapsed_rows, row_metric
from harness.results.text import latex_escape


# -- rendering ----------------------------------------------------------------------------------
def _fmt(e: Estimate) -> tuple[str, str]:
    return f"{100 * e.mean:.1f}", f"[{100 * e.low:.1f}, {100 * e.high:.1f}]"


def table_lines(table: Table, runs: list[CellRun], kind: str) -> tuple[list[str], list[tuple[str, list]]]:
    """Header and (group, [row label, *(text, ci, rank) | str]) lines shared by every format."""
    # a column no row has a value for (no method of this table filters its pseudo-actions) is left out
    extra = [
        e for e in EXTRA_METRICS.get(kind, []) if any(row_metric(runs, row, e[1]) is not None for _, row in table.rows)
    ]
    header = ["Method", "Labels", *table.columns, *(h for h, _, _ in extra)]
    body = []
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


def rank_text(r) -> str:
    return f"{r.rank} [{r.low}-{r.high}]" if r.low != r.high else f"{r.rank} [{r.low}]"


def _rankings_markdown(ranks: dict) -> list[str]:
    if not ranks:
        return []
    out = [
        "",
        "## Rankings",
        "",
        "Rank by mean success (1 best) with its 95% interval, and the probability that a row beats the row "
        "below it, from the hierarchical bootstrap over seeds and episodes (2000 draws; ties share a rank).",
    ]
    for col, rows in ranks.items():
        out += [
            "",
            f"**{col}**",
            "",
            "| Row | mean % | rank [95% interval] | P(beats the next row) |",
            "|---|---|---|---|",
        ]
        for row, mean, r in rows:
            p = "-" if r.p_beats_next is None else f"{r.p_beats_next:.2f}"
            out.append(f"| {row} | {100 * mean:.1f} | {rank_text(r)} | {p} |")
    return out


def _task_text(v) -> str:
    return "-" if v is None else f"{v[0]}/{v[1]} = {100 * v[0] / v[1]:.0f} [{100 * v[2]:.0f}, {100 * v[3]:.0f}]"


def summary_list(summary) -> list[dict]:
    return [] if not summary else [summary] if isinstance(summary, dict) else [x for x in summary if x]


def _summary_markdown(summary) -> list[str]:
    out = []
    for one in summary_list(summary):
        out += _one_summary_markdown(one)
    return out


def _summary_html(summary) -> str:
    return "".join(_one_summary_html(one) for one in summary_list(summary))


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
    ranks: dict | None = None,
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
    out += _rankings_markdown(ranks or {})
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
