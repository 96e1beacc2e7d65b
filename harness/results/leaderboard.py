"""The comparison matrix from FINISHED MLflow runs: methods x backbones x label regimes x suites.

Runs of the same cell (same config hash) are counted once (the latest); seeds of one configuration
(same ``group_hash``: the config without its seed) aggregate with a hierarchical bootstrap over
seeds and episodes (:mod:`harness.evaluation.stats`); runs with other settings are other rows, labelled with
their ``--set`` overrides.
"""

from __future__ import annotations

import csv
import html
import io
from dataclasses import dataclass
from typing import Any

from harness.api.errors import UsageError
from harness.evaluation.stats import Estimate, Rank, bootstrap_chain_length, bootstrap_success, rank_intervals
from harness.results.runs import latest_per_cell
from harness.results.text import latex_escape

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


def _lengths(metrics: dict[str, float], tasks: list[str]) -> dict[str, list[float]] | None:
    """task -> episodes that completed exactly k sub-tasks (k = 0..n), from ``completed/<task>/<k>``."""
    out = {}
    for t in tasks:
        prefix = f"completed/{t}/"
        ks = sorted(int(k[len(prefix) :]) for k in metrics if k.startswith(prefix))
        if not ks:
            return None
        out[t] = [metrics[f"{prefix}{k}"] for k in range(ks[-1] + 1)]
    return out


def _scored_by_length(suite: str) -> bool:
    from harness.api.registry import SUITES, load_plugins

    load_plugins()
    return suite in SUITES.names() and SUITES.get(suite).cls.primary_metric == "avg_len"


def collect(runs: list[Any]) -> list[Row]:
    latest = latest_per_cell(runs)
    groups: dict[tuple, list[Any]] = {}
    plain: dict[tuple, dict[str, str]] = {}
    for run in latest.values():
        t = run.data.tags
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
        key = (method, t.get("backbone", "?"), suite, labels, t.get("group_hash", ""))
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
        per_run = []
        for run in group:
            m = run.data.metrics
            tasks = [k[len("success/") :] for k in m if k.startswith("success/")]
            per_run.append({t: (round(m[f"success/{t}"] * m[f"episodes/{t}"]), int(m[f"episodes/{t}"])) for t in tasks})
        common = set.intersection(*(set(r) for r in per_run))
        per_run = [{t: r[t] for t in common} for r in per_run]
        lengths = [_lengths(r.data.metrics, sorted(common)) for r in group]
        rows.append(
            Row(
                method,
                backbone,
                suite,
                labels,
                sorted(int(r.data.tags.get("seed", -1)) for r in group),
                bootstrap_success(per_run),
                sum(n for r in per_run for _, n in r.values()),
                [r.info.run_id for r in group],
                config=config,
                **fields,
                length=bootstrap_chain_length(lengths) if all(x is not None for x in lengths) else None,
                by_length=_scored_by_length(fields["suite_name"]),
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


def render(rows: list[Row], fmt: str) -> str:
    if fmt not in FORMATS:
        raise UsageError(f"unknown format {fmt!r}; valid formats: {', '.join(FORMATS)}")
    if fmt == "csv":
        buf = io.StringIO()
        w = csv.writer(buf)
        # tidy: one column per setting, the registered names as they are
        w.writerow(CSV_COLUMNS)
        for r in rows:
            w.writerow(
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
                    len(r.seeds),
                    f"{r.estimate.mean:.4f}",
                    f"{r.estimate.low:.4f}",
                    f"{r.estimate.high:.4f}",
                    *(
                        [f"{r.length.mean:.4f}", f"{r.length.low:.4f}", f"{r.length.high:.4f}"]
                        if r.length
                        else ["", "", ""]
                    ),
                    r.episodes,
                    *(
                        [
                            r.rank.rank,
                            r.rank.low,
                            r.rank.high,
                            "" if r.rank.p_beats_next is None else f"{r.rank.p_beats_next:.3f}",
                        ]
                        if r.rank
                        else ["", "", "", ""]
                    ),
                    " ".join(r.run_ids),
                ]
            )
        return buf.getvalue()
    suites, keys, cells, best = matrix(rows)
    header = ["method", "backbone", "labels", *suites]
    body = []
    for k in keys:
        line = list(k)
        for s in suites:
            r = cells.get(k + (s,))
            if r is None:
                line.append("-")
            else:
                text = f"{_cell(r.estimate)} (n={len(r.seeds)})"
                if r.length is not None:  # CALVIN's average length: alone where it is the suite's score
                    length = f"len {r.length.mean:.2f} [{r.length.low:.2f}, {r.length.high:.2f}]"
                    text = f"{length} (n={len(r.seeds)})" if r.by_length else f"{text}; {length}"
                if r.rank is not None:
                    span = f"{r.rank.low}" if r.rank.low == r.rank.high else f"{r.rank.low}-{r.rank.high}"
                    beats = "" if r.rank.p_beats_next is None else f", beats next {r.rank.p_beats_next:.2f}"
                    text = f"{text} #{r.rank.rank} [{span}]{beats}"
                line.append((text, best.get(s) == k))
        body.append(line)
    return _FORMATTERS[fmt](header, body)


def _plain(value: Any, mark: tuple[str, str]) -> str:
    if isinstance(value, tuple):
        text, is_best = value
        return f"{mark[0]}{text}{mark[1]}" if is_best else text
    return str(value)


def _table(header, body) -> str:
    from rich.console import Console
    from rich.table import Table

    table = Table(
        title="success rate % [95% CI] (n = seeds), #rank [95% interval], P(beats the next row); best per suite in bold",
        show_lines=False,
    )
    for h in header:
        table.add_column(h)
    for line in body:
        table.add_row(*(_plain(v, ("[bold green]", "[/bold green]")) for v in line))
    console = Console(record=True, width=200, force_terminal=False)
    with console.capture() as cap:
        console.print(table)
    return cap.get()


def _md(header, body) -> str:
    out = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    out += ["| " + " | ".join(_plain(v, ("**", "**")) for v in line) + " |" for line in body]
    return "\n".join(out) + (
        "\n\nSuccess rate % with a 95% bootstrap interval; n = seeds; #rank within the suite with its 95% "
        "interval and the probability of beating the next row (hierarchical bootstrap over seeds and "
        "episodes); best per suite in bold.\n"
    )


def _html(header, body) -> str:
    def cell(v):
        if isinstance(v, tuple):
            return f"<td><b>{html.escape(v[0])}</b></td>" if v[1] else f"<td>{html.escape(v[0])}</td>"
        return f"<td>{html.escape(str(v))}</td>"

    rows = "".join("<tr>" + "".join(cell(v) for v in line) + "</tr>" for line in body)
    head = "".join(f"<th>{html.escape(h)}</th>" for h in header)
    return (
        "<!doctype html><html><head><meta charset='utf-8'><title>leaderboard</title>"
        "<style>table{border-collapse:collapse}td,th{border:1px solid #ccc;padding:4px 8px}</style></head>"
        f"<body><table><thead><tr>{head}</tr></thead><tbody>{rows}</tbody></table>"
        "<p>Success rate % with a 95% bootstrap interval; n = seeds; best per suite in bold.</p></body></html>\n"
    )


def _latex(header, body) -> str:
    esc = latex_escape
    lines = [
        r"\begin{tabular}{" + "l" * 3 + "c" * (len(header) - 3) + "}",
        r"\toprule",
        " & ".join(esc(h) for h in header) + r" \\",
        r"\midrule",
    ]
    for line in body:
        cells = []
        for v in line:
            if isinstance(v, tuple):
                cells.append(r"\textbf{" + esc(v[0]) + "}" if v[1] else esc(v[0]))
            else:
                cells.append(esc(v))
        lines.append(" & ".join(cells) + r" \\")
    lines += [r"\bottomrule", r"\end{tabular}"]
    return "\n".join(lines) + "\n"


_FORMATTERS = {"table": _table, "md": _md, "html": _html, "latex": _latex}
