"""Finished runs move between stores with `harness export` / `harness import`: the importing store
reports the same numbers, a sweep there skips the imported cells, and a second import adds nothing."""

import csv
import shutil

from conftest import run_cli
from test_report import SEL, _fake_runs

from harness.experiments.presets import Options, expand


def _cells_without_ids(path):
    return [{k: v for k, v in row.items() if k != "run_ids"} for row in csv.DictReader(open(path))]


def test_exported_runs_report_and_sweep_the_same_in_another_store(
    empty_home, empty_store, tmp_path, monkeypatch, capsys
):
    from harness.results.report import write_report
    from harness.tracking.store import Tracker

    cells = expand("ablation-teacher", Options(**SEL))
    _fake_runs(tmp_path, cells[:-1])  # the last cell is left to run
    write_report("ablation-teacher", cells, "smoke", {}, tmp_path / "before", empty_home)
    bundle = tmp_path / "runs.jsonl.gz"
    assert run_cli("export", str(bundle)) == 0
    assert f"exported {len(cells) - 1} finished run(s)" in capsys.readouterr().out

    other = tmp_path / "other-home"  # a fresh data directory, as on another machine
    other.mkdir()
    shutil.copyfile(empty_store, other / "mlflow.db")
    monkeypatch.setenv("HARNESS_HOME", str(other))
    assert run_cli("import", str(bundle)) == 0
    assert f"imported {len(cells) - 1} run(s), 0 already in this store" in capsys.readouterr().out
    assert run_cli("import", str(bundle)) == 0  # idempotent
    assert f"imported 0 run(s), {len(cells) - 1} already in this store" in capsys.readouterr().out
    runs = Tracker(other).finished_runs()
    assert len(runs) == len(cells) - 1 and all(r.data.tags["imported_from"] for r in runs)

    write_report("ablation-teacher", cells, "smoke", {}, tmp_path / "after", other)
    assert _cells_without_ids(tmp_path / "after" / "cells.csv") == _cells_without_ids(tmp_path / "before" / "cells.csv")
    assert (
        run_cli(
            "sweep",
            "--preset",
            "ablation-teacher",
            "--suites",
            "dmc-reacher",
            "--seeds",
            "2",
            "--profile",
            "smoke",
            "--dry-run",
        )
        == 0
    )
    assert f"({len(cells) - 1} finished, 1 new); 1 to run" in capsys.readouterr().out


def test_import_of_a_file_that_is_not_an_export_is_one_line(empty_home, tmp_path, capsys):
    bad = tmp_path / "runs.jsonl.gz"
    bad.write_text("not gzip")
    assert run_cli("import", str(bad)) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "is not a run export of `harness export`" in err[0]
    assert run_cli("import", str(tmp_path / "missing.jsonl.gz")) == 2
    assert "no such export file" in capsys.readouterr().err
