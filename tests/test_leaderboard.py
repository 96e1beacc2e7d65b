"""The leaderboard pools seeds of one configuration only, counts each cell once, and scores runs from\ntheir per-episode records."""

import csv
from types import SimpleNamespace

from harness.results import model
from harness.results.leaderboard import collect


class _Store:
    """A tracker's two reads (finished runs, an artifact) over runs kept in memory."""

    def __init__(self, runs):
        self.runs = runs

    def finished_runs(self, suite=None):
        return [r for r in self.runs if suite in (None, r.data.tags["suite"])]

    def artifact(self, run, name, dst):
        path = f"{dst}/{run.info.run_id}-{name}"
        with open(path, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["task", "init_index", "seed", "steps", "success", "completed"])
            w.writerows(run.episodes)
        return path


def _run(run_id, seed, group, config, rate, overrides="-", start=0, method="supervised", profile="default", done=()):
    """A finished run of 10 episodes of task t, ``rate`` of them successes (``done``: sub-tasks completed)."""
    tags = {
        "method": method,
        "backbone": "openvla",
        "suite": "s",
        "labels": "ratio=0.1",
        "peft": "full",
        "seed": str(seed),
        "config_hash": config,
        "group_hash": group,
        "overrides": overrides,
        "profile": profile,
    }
    done = list(done) or [0] * 10
    episodes = [["t", i, 1000 + i, 10, i < round(rate * 10), done[i]] for i in range(10)]
    return SimpleNamespace(
        info=SimpleNamespace(run_id=run_id, start_time=start, artifact_uri="memory://"),
        data=SimpleNamespace(tags=tags, metrics={}, params={}),
        episodes=episodes,
    )


def _results(*runs):
    return model.collect(_Store(list(runs)))


def test_other_settings_are_other_rows_not_seeds_and_reruns_count_once():
    runs = [
        _run("a", 0, "g1", "c1", 0.2),
        _run("b", 1, "g1", "c2", 0.4),
        _run("c", 0, "g2", "c3", 0.9, overrides="backbone.vision=mobilenet-v2"),
        _run("d", 1, "g1", "c2", 0.6, start=5),  # a rerun of cell c2: replaces b
        _run("e", 0, "g3", "c4", 0.5, method="zero-shot"),
        _run("f", 0, "g4", "c5", 0.1, profile="smoke"),
    ]
    rows = {r.method: r for r in collect(_results(*runs))}
    assert set(rows) == {"supervised", "supervised [backbone.vision=mobilenet-v2]", "zero-shot", "supervised (smoke)"}
    assert rows["supervised"].seeds == [0, 1] and sorted(rows["supervised"].run_ids) == ["a", "d"]
    assert abs(rows["supervised"].estimate.mean - 0.4) < 1e-9  # (0.2 + 0.6) / 2, not pooled with 0.9
    assert rows["zero-shot"].labels == "none"


def test_the_csv_is_tidy_plain_method_names_and_settings_in_their_own_columns():
    import io

    from harness.results.leaderboard import CSV_COLUMNS, render

    runs = [
        _run("a", 0, "g1", "c1", 0.2),
        _run("f", 0, "g4", "c5", 0.1, profile="smoke"),
        _run("c", 0, "g2", "c3", 0.9, overrides="backbone.vision=mobilenet-v2"),
    ]
    table = list(csv.DictReader(io.StringIO(render(collect(_results(*runs)), "csv"))))
    assert list(table[0]) == CSV_COLUMNS
    assert {r["method"] for r in table} == {"supervised"}  # a filter on the registered name finds all three
    assert sorted(r["profile"] for r in table) == ["default", "default", "smoke"]
    assert sorted(r["overrides"] for r in table) == ["-", "-", "backbone.vision=mobilenet-v2"]
    assert all(r["suite"] == "s" and r["variant"] == "none" and r["eval_split"] == "eval" for r in table)


def test_a_chain_suite_is_scored_by_average_length_in_the_matrix_and_csv():
    import io

    from harness.results.leaderboard import render

    # 10 episodes: 2 stopped at the first sub-task, 8 at the third (a chain failing at sub-task 3 counts 2)
    run = _run("a", 0, "g1", "c1", 0.2, done=[0, 0, 2, 2, 2, 2, 2, 2, 2, 2])
    run.data.tags["suite"] = "calvin-style"
    (row,) = collect(_results(run))
    assert abs(row.length.mean - 1.6) < 1e-9 and row.by_length and row.score == row.length.mean
    assert "len 1.60" in render([row], "table") and "20.0" not in render([row], "table")
    (line,) = csv.DictReader(io.StringIO(render([row], "csv")))
    assert line["avg_len"] == "1.6000" and line["success_mean"] == "0.2000"
    plain = collect(_results(_run("b", 0, "g1", "c1", 0.2)))[0]  # a suite without chains: no length
    assert plain.length is None and "len" not in render([plain], "table")


def test_latex_escapes_every_special_character_once():
    from harness.results.text import latex_escape

    assert latex_escape(r"a_b & 50% \x {y} #1 $ ~^") == (
        r"a\_b \& 50\% \textbackslash{}x \{y\} \#1 \$ \textasciitilde{}\textasciicircum{}"
    )
