"""The report: paper-shaped table from per-episode records, statistics, plots, and the HTML as
headless Chromium renders it."""

import csv
import shutil
import subprocess

import numpy as np
import pytest

from harness.api.registry import load_plugins
from harness.experiments.presets import Options, expand

load_plugins()
RATES = {"frozen": 0.25, "ema": 0.5, "reliability-ema": 0.5, "bpa": 0.75}  # per task, every seed
SEL = dict(suites=("dmc-reacher",), seeds=2)


def _fake_runs(tmp_path, cells, rate_of=lambda cell: RATES[dict(cell.sets)["method.teacher_update"]]):
    """FINISHED MLflow runs with the tags, params, metrics and episodes.csv a real cell logs."""
    from harness.api.paths import data_dir
    from harness.tracking.store import Tracker

    tracker = Tracker(data_dir())
    tasks = [f"task{i}" for i in range(4)]
    for cell in cells:
        cfg = cell.resolve("smoke")
        rate = rate_of(cell)
        tracker.start(
            {
                "method": cell.method,
                "backbone": cell.backbone,
                "suite": cell.suite,
                "peft": cell.peft,
                "seed": str(cell.seed),
                "config_hash": cfg.config_hash(),
                "group_hash": cfg.group_hash(),
                "overrides": cfg.overrides() or "-",
                "profile": "smoke",
                "labels": cfg.label_regime,
                "version.torch": "2.13.0",
                "git_commit": "abc",
            },
            "fake",
        )
        tracker.log_params({"protocol.control_hz": 50, "data.image_size": 32, "eval.episodes_per_task": 8})
        tracker.log_metrics(
            {
                "pseudo/accept_ratio": rate / 2,
                "pseudo/action_error": 1 - rate,
                "trainable_params": 1000.0,
                "train_time_s": 10.0,
            },
            1,
        )
        path = tmp_path / "episodes.csv"
        with open(path, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["task", "init_index", "seed", "steps", "success"])
            for t in tasks:
                for i in range(8):
                    w.writerow([t, i, 1000 + i, 10, i < rate * 8])
        tracker.log_artifacts([(path, None)])
        tracker.end("FINISHED")
    return tracker


@pytest.mark.slow
def test_the_leaderboard_and_the_report_give_the_same_numbers_for_the_same_runs(empty_home, tmp_path):
    """One results model: both collect the same runs and score each group of seeds with the same
    estimator, so every report entry equals the leaderboard row made of the same runs."""
    from harness.results import model
    from harness.results.leaderboard import collect
    from harness.results.report import write_report

    cells = expand("ablation-teacher", Options(**SEL))
    per_cell = {c.label(): 0.125 * (1 + i % 7) for i, c in enumerate(cells)}  # seeds of a row differ
    tracker = _fake_runs(tmp_path, cells, rate_of=lambda c: per_cell[c.label()])
    write_report("ablation-teacher", cells, "smoke", {}, tmp_path / "report", empty_home)
    with open(tmp_path / "report" / "cells.csv") as f:
        report = {frozenset(r["run_ids"].split()): r for r in csv.DictReader(f)}
    board = {frozenset(r.run_ids): r for r in collect(model.collect(tracker))}
    assert len(report) == len(cells) // 2 and set(report) == set(board)  # a row per teacher, 2 seeds each
    for ids, r in report.items():
        e = board[ids].estimate
        assert [r["mean"], r["ci_low"], r["ci_high"]] == [f"{e.mean:.4f}", f"{e.low:.4f}", f"{e.high:.4f}"], r
    assert len({r["ci_low"] for r in report.values()}) > 1  # the rows differ: the check compares something


def test_report_table_statistics_plots_and_appendix(empty_home, tmp_path):
    from harness.results.report import write_report

    cells = expand("ablation-teacher", Options(**SEL))
    _fake_runs(tmp_path, cells[:-1])  # one cell (bpa, seed 1) not run yet
    out = tmp_path / "report"
    files = write_report("ablation-teacher", cells, "smoke", {}, out, empty_home)
    names = {f.name for f in files}
    assert {"report.md", "report.html", "table.tex", "cells.csv", "success.png", "tasks.png", "acceptance.png"} <= names
    md = (out / "report.md").read_text()
    assert "| Frozen teacher | 10% | 25.0 [25.0, 25.0] |" in md
    assert "**75.0**" in md and md.count("<u>50.0</u>") == 2  # ties share the second place
    assert (
        "| Frozen teacher | 2 | 4 | 25.0 [25.0, 25.0] | 25.0 [25.0, 25.0] | - |" in md
    )  # no supervised row to pair with
    assert "Cells of the preset with no finished run yet (1)" in md and "bpa" in md.split("no finished run yet")[1]
    rows = {r["row"]: r for r in csv.DictReader(open(out / "cells.csv"))}
    assert (
        float(rows["Bottleneck-projected update"]["mean"]) == 0.75
        and rows["Bottleneck-projected update"]["seeds"] == "1"
    )
    assert float(rows["Standard EMA"]["iqm"]) == 0.5
    tex = (out / "table.tex").read_text()
    assert r"\textbf{75.0}" in tex and tex.count(r"\underline{50.0}") == 2 and r"\toprule" in tex
    from harness.tracking.store import Tracker

    assert all(r.info.run_id in md for r in Tracker(empty_home).finished_runs())  # every number traces to its run
    assert "control rate (Hz) | 50" in md and "torch 2.13.0" in md


def test_components_ablation_shows_pseudo_action_quality_beside_success(empty_home, tmp_path):
    from harness.results.report import write_report

    cells = expand("ablation-components", Options(suites=("dmc-reacher",), seeds=1))
    _fake_runs(tmp_path, cells, rate_of=lambda cell: 0.25 if cell.method == "supervised" else 0.5)
    out = tmp_path / "report"
    write_report("ablation-components", cells, "smoke", {}, out, empty_home)
    md = (out / "report.md").read_text()
    # The fake runs log error 1 - rate and acceptance rate / 2; none logs a selection score, so no rho column.
    assert "| Method | Labels | dmc-reacher | Pseudo-action error | Accept. ratio |" in md
    assert "| Naive pseudo-action | 10% | **50.0** [31.2, 65.6] | 0.500 | 25.0 |" in md


def test_html_report_renders_table_and_plots_in_headless_chromium(empty_home, tmp_path):
    import imageio.v3 as iio

    from harness.results.report import write_report

    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    assert chromium, "Chromium is needed to check the HTML report (scripts/setup.sh installs Debian's chromium)"
    cells = expand("ablation-teacher", Options(**SEL))
    _fake_runs(tmp_path, cells)
    out = tmp_path / "report"
    write_report("ablation-teacher", cells, "smoke", {}, out, empty_home)
    flags = [
        chromium,
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-quic",
        "--no-first-run",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        "--hide-scrollbars",
        f"--user-data-dir={tmp_path / 'chromium'}",
        "--window-size=1280,2600",
    ]
    url = (out / "report.html").as_uri()
    dom = subprocess.run([*flags, "--dump-dom", url], capture_output=True, text=True, timeout=120, check=True).stdout
    assert dom.count('<img id="plot-') >= 3 and 'id="main-table"' in dom and "Reliability-aware EMA" in dom
    shot = tmp_path / "shot.png"
    subprocess.run([*flags, f"--screenshot={shot}", url], capture_output=True, timeout=120, check=True)
    img = iio.imread(shot)[..., :3].astype(int)
    assert img.shape[:2] == (2600, 1280)

    def near(rgb, tol=12):
        return np.abs(img - np.array(rgb)).max(-1) <= tol

    header = np.argwhere(near((0xDD, 0xE8, 0xF5), 3))  # the table's header cells
    bars = near((0x1F, 0x77, 0xB4))  # matplotlib's first colour: the bar chart's bars
    assert len(header) > 500 and header[:, 0].min() < 400, "the table is not at the top of the page"
    assert bars.sum() > 5000 and np.argwhere(bars)[:, 0].min() > header[:, 0].min(), "no bar chart below the table"
    assert (near((0x44, 0x01, 0x54), 20) | near((0xFD, 0xE7, 0x25), 20)).sum() > 200, "no heatmap (viridis) drawn"
    dark = (img.max(-1) < 80).sum()
    assert dark > 5000  # text was rendered


def test_paired_difference_and_gap_to_full_labels(empty_home, tmp_path):
    from dataclasses import replace

    from harness.results.report import write_report

    cells = [
        c
        for c in expand("main", Options(suites=("dmc-reacher",), methods=("supervised", "semivla"), seeds=2))
        if c.peft == "lora"
    ]
    full = [replace(c, label_ratio=1.0) for c in cells if c.method == "supervised"]
    rates = lambda c: 0.75 if c.label_ratio == 1.0 else 0.25 if c.method == "supervised" else 0.5  # noqa: E731
    _fake_runs(tmp_path, cells + full, rates)
    write_report("main", cells, "smoke", {}, tmp_path / "r", empty_home)
    md = (tmp_path / "r" / "report.md").read_text()
    line = next(ln for ln in md.splitlines() if ln.startswith("| SemiVLA + LoRA | 2 |"))
    # 2 seeds x 4 tasks x 8 initial states; per pair the difference is 1 on a quarter of them, else 0
    assert "| +25.0 [+1" in line and "] vs openvla + LoRA (64 pairs)" in line
    assert "0.50 (to openvla + LoRA (all labels))" in line  # (50 - 25) / (75 - 25)
    assert "| openvla + LoRA | 4/16 = 25 [" in md  # per task: 8 states x 2 seeds pooled, Wilson interval


def test_the_average_length_table_covers_chain_suites_only():
    from types import SimpleNamespace

    from harness.results.report import chain_summary

    def run(suite, row, completed):
        return SimpleNamespace(
            spec=SimpleNamespace(suite=suite, row=row),
            episodes=[{"task": "chain-0", "completed": c} for c in completed],
        )

    runs = [
        run("calvin-style", "supervised", [0, 2, 5, 5]),
        run("calvin-style", "supervised", [1, 1, 1, 1]),
        run("dmc-reacher", "supervised", [0, 0]),
    ]
    summary = chain_summary(runs)
    (row,) = summary["rows"]
    assert row[:2] == ["supervised", "calvin-style"] and row[2] == f"{(3.0 + 1.0) / 2:.2f}"
    assert row[5] == "87.5" and row[6] == "37.5"  # first 1 done: 3/4 and 4/4; first 2: 3/4 and 0/4
    assert summary["header"][:3] == ["row", "suite", "avg_len"] and row[-1] == "2"
    assert chain_summary([run("dmc-reacher", "supervised", [0])]) is None


def test_the_appendix_names_the_machines_and_flags_a_mix():
    from types import SimpleNamespace

    from harness.results.report.render import machines_line

    amd = {"machine.cpu": "AMD EPYC", "machine.cores": "2", "machine.torch_threads": "2", "machine.device": "cpu"}
    one = machines_line([SimpleNamespace(tags=amd), SimpleNamespace(tags=amd)])
    assert one == "Machines: AMD EPYC (2 cores, 2 threads, cpu): 2 run(s)"
    mixed = machines_line([SimpleNamespace(tags=amd), SimpleNamespace(tags={"version.torch": "2.13.0"})])
    assert "AMD EPYC (2 cores, 2 threads, cpu): 1 run(s); not recorded: 1 run(s)" in mixed
    assert "more than one machine" in mixed
