"""The table renderers every results view shares (the leaderboard, the report and its summaries):
one :class:`Grid`, written as Markdown, an HTML table, LaTeX, CSV or a terminal table."""

from __future__ import annotations

import csv
import html
import io
from dataclasses import dataclass, field
from typing import Any

from harness.results.text import latex_escape

# The page style of every HTML view (the report inlines it; the leaderboard's page too).
HTML_STYLE = (
    "body{font-family:sans-serif;margin:24px;color:#111} table{border-collapse:collapse;margin:12px 0}"
    "td,th{border:1px solid #bbb;padding:4px 8px;font-size:13px} th{background:#dde8f5}"
    "tr.group td{background:#f1f1f1;font-style:italic} .best{font-weight:bold} .second{text-decoration:underline}"
    ".ci{color:#666;font-size:11px} img{max-width:100%;border:1px solid #ddd} figure{margin:8px 0}"
)


@dataclass(frozen=True)
class Mark:
    """A cell with emphasis: ``rank`` 1 is the column's best (bold), 2 its second (underlined), 0
    neither; ``note`` (an interval, say) follows the text, in small type where the format has it."""

    text: str
    note: str = ""
    rank: int = 0


@dataclass
class Grid:
    """A table: a header, rows of cells (``str``, numbers, :class:`Mark`, None for "-"), and, when
    ``groups`` is given, each row's group title (a title line opens each group)."""

    header: list[str]
    rows: list[list[Any]] = field(default_factory=list)
    groups: list[str] | None = None
    id: str = ""  # the HTML table's id

    def titled_rows(self):
        """(group title or None where it does not change, row) in order."""
        last = object()
        for i, row in enumerate(self.rows):
            g = self.groups[i] if self.groups else None
            yield (g if self.groups and g != last else None), row
            last = g


def plain(v: Any) -> str:
    """A cell's text without emphasis."""
    if v is None:
        return "-"
    if isinstance(v, Mark):
        return f"{v.text} {v.note}".strip()
    return str(v)


def markdown(g: Grid) -> list[str]:
    """The table's Markdown lines (best in bold, second underlined)."""

    def cell(v: Any) -> str:
        if isinstance(v, Mark) and v.rank in (1, 2):
            text = f"**{v.text}**" if v.rank == 1 else f"<u>{v.text}</u>"
            return f"{text} {v.note}".strip()
        return plain(v)

    out = ["| " + " | ".join(g.header) + " |", "|" + "---|" * len(g.header)]
    for title, row in g.titled_rows():
        if title is not None:
            out.append(f"| *{title}* |" + " |" * (len(g.header) - 1))
        out.append("| " + " | ".join(cell(v) for v in row) + " |")
    return out


def html_table(g: Grid) -> str:
    """The table as an HTML element (classes ``best``, ``second``, ``ci``, ``group`` of HTML_STYLE)."""
    esc = html.escape

    def cell(v: Any) -> str:
        if isinstance(v, Mark):
            style = " class='best'" if v.rank == 1 else " class='second'" if v.rank == 2 else ""
            note = f" <span class='ci'>{esc(v.note)}</span>" if v.note else ""
            return f"<td{style}>{esc(v.text)}{note}</td>"
        return f"<td>{esc(plain(v))}</td>"

    rows = []
    for title, row in g.titled_rows():
        if title is not None:
            rows.append(f"<tr class='group'><td colspan='{len(g.header)}'>{esc(title)}</td></tr>")
        rows.append("<tr>" + "".join(cell(v) for v in row) + "</tr>")
    ident = f" id='{esc(g.id)}'" if g.id else ""
    head = "".join(f"<th>{esc(h)}</th>" for h in g.header)
    return f"<table{ident}><thead><tr>{head}</tr></thead><tbody>{''.join(rows)}</tbody></table>"


def latex(g: Grid, caption: str | None = None, notes: bool = True, left: int = 1) -> str:
    """A booktabs tabular (in a table float with ``caption``); ``notes=False`` drops the notes (a
    paper's table shows means), ``left`` columns are left-aligned, the rest centred."""
    esc = latex_escape

    def cell(v: Any) -> str:
        if isinstance(v, Mark):
            text = esc(v.text)
            text = r"\textbf{" + text + "}" if v.rank == 1 else r"\underline{" + text + "}" if v.rank == 2 else text
            return f"{text} {esc(v.note)}" if notes and v.note else text
        return esc(plain(v))

    lines = [r"\begin{table}[t]", r"\centering", r"\caption{" + esc(caption) + "}"] if caption is not None else []
    lines += [
        r"\begin{tabular}{" + "l" * left + "c" * (len(g.header) - left) + "}",
        r"\toprule",
        " & ".join(r"\textbf{" + esc(h) + "}" for h in g.header) + r" \\",
        r"\midrule",
    ]
    first = True
    for title, row in g.titled_rows():
        if title is not None:
            if not first:
                lines.append(r"\midrule")
            lines.append(r"\multicolumn{" + str(len(g.header)) + r"}{l}{\textit{" + esc(title) + r"}} \\")
        first = False
        lines.append(" & ".join(cell(v) for v in row) + r" \\")
    lines += [r"\bottomrule", r"\end{tabular}"]
    if caption is not None:
        lines.append(r"\end{table}")
    return "\n".join(lines) + "\n"


def csv_text(g: Grid) -> str:
    """The table as CSV: the header, then each row's plain cells (no group lines)."""
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(g.header)
    w.writerows([[plain(v) if not isinstance(v, (int, float)) else v for v in row] for row in g.rows])
    return buf.getvalue()


def terminal(g: Grid, title: str = "", width: int = 200) -> str:
    """The table as the terminal shows it (rich), best in bold green."""
    from rich.console import Console
    from rich.markup import escape
    from rich.table import Table

    table = Table(title=title or None, show_lines=False)
    for h in g.header:
        table.add_column(escape(h))
    for group, row in g.titled_rows():
        if group is not None:
            table.add_row(f"[italic]{escape(group)}[/italic]", *[""] * (len(g.header) - 1))
        table.add_row(  # escaped: a label such as "supervised [backbone.vision=...]" is not markup
            *(
                f"[bold green]{escape(plain(v))}[/bold green]"
                if isinstance(v, Mark) and v.rank == 1
                else escape(plain(v))
                for v in row
            )
        )
    console = Console(record=True, width=width, force_terminal=False)
    with console.capture() as cap:
        console.print(table)
    return cap.get()
