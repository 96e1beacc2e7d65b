"""Finished runs move between stores with `harness export` / `harness import`: the importing store
reports the same numbers, a sweep there skips the imported cells, and a second import adds nothing."""

import csv
import shutil

import pytest
from conftest import run_cli
from test_report import SEL, _fake_runs

from harness.experiments.presets import Options, expand


def _cells_without_ids(path):
    return [{k: v for k, v in row.items() if k != "run_ids"} for row in csv.DictReader(open(path))]


@pytest.mark.slow  # two stores, two reports: about 12 s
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


def _record(run_id="r1", **overrides):
    from harness.tracking.transfer import FORMAT

    rec = {
        "format": FORMAT,
        "run_id": run_id,
        "run_name": f"cell-{run_id}",
        "start_time": 1_700_000_000_000,
        "end_time": 1_700_000_060_000,
        "tags": {"suite": "dmc-reacher", "config_hash": f"hash-{run_id}"},
        "params": {"train.steps": "10"},
        "metrics": {"eval/success": [[0, 1_700_000_050_000, 0.5]]},
        "artifacts": {"episodes.csv": "task,success\na,1\n", "sub/config.json": "{}"},
    }
    rec.update(overrides)
    return rec


def _write(path, records):
    import gzip
    import json

    with gzip.open(path, "wt") as f:
        for r in records:
            f.write(r if isinstance(r, str) else json.dumps(r) + "\n")
    return path


def _runs(home):
    from harness.tracking.store import Tracker

    return Tracker(home).search()


def _files(root, store):
    """Every file under ``root`` but the store's own (its database is written by any command)."""
    return {p: p.stat().st_mtime_ns for p in root.rglob("*") if p.is_file() and store not in p.parents}


def test_a_crafted_artifact_name_writes_nothing_outside_the_store(empty_home, tmp_path, capsys):
    victim = tmp_path / "victim.txt"
    victim.write_text("keep me")
    outside = tmp_path / "outside"
    outside.mkdir()
    names = ["../../../../../../" + str(victim).lstrip("/"), str(outside / "abs.csv"), "a/../../up.csv", "x/..\\y.csv"]
    for i, name in enumerate(names):
        bundle = _write(tmp_path / f"evil{i}.jsonl.gz", [_record(artifacts={name: "owned"})])
        before = _files(tmp_path, empty_home)
        assert run_cli("import", str(bundle)) == 1
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and f"{bundle}:1 (run r1): artifact name {name!r}" in err[0], err
        assert _files(tmp_path, empty_home) == before  # nothing written or changed anywhere under tmp_path
        assert victim.read_text() == "keep me" and not list(outside.iterdir())
    assert _runs(empty_home) == []


def test_a_bad_record_anywhere_imports_nothing_and_names_its_line(empty_home, tmp_path, capsys):
    good = [_record("r1"), _record("r2")]
    bad_cases = {
        "missing key": (_record("r3", artifacts=None) | {"metrics": {}}, "missing key(s)"),
        "bad metric": (_record("r3", metrics={"eval/success": [[0, 1, "high"]]}), "'high' is not a number"),
        "inf metric": (_record("r3", metrics={"eval/success": [[0, 1, float("inf")]]}), "inf is not a number"),
        "bad tags": (_record("r3", tags={"suite": 3}), "'tags' must map strings to strings"),
        "format": (_record("r3", format="other/9"), "unknown export format 'other/9'"),
    }
    del bad_cases["missing key"][0]["artifacts"]
    for label, (bad, message) in bad_cases.items():
        bundle = _write(tmp_path / "runs.jsonl.gz", [good[0], "\n", good[1], bad])
        assert run_cli("import", str(bundle)) == 1, label
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and f"{bundle}:4 (run r3): " in err[0] and message in err[0], (label, err)
        assert _runs(empty_home) == [], label  # validated before the first run was created
    garbage = _write(tmp_path / "garbage.jsonl.gz", [good[0], good[1], "\n", "not json\n"])
    assert run_cli("import", str(garbage)) == 1
    assert f"{garbage}:4: not a JSON record" in capsys.readouterr().err
    nan = {"eval/success": [[0, 1, 0.5]], "pseudo/selection_spearman": [[0, 1, float("nan")]]}
    fixed = _write(tmp_path / "fixed.jsonl.gz", [*good, _record("r3", metrics=nan)])  # NaN is logged: kept
    assert run_cli("import", str(fixed)) == 0
    assert "imported 3 run(s), 0 already in this store" in capsys.readouterr().out
    assert sorted(r.data.tags["imported_from"] for r in _runs(empty_home)) == ["r1", "r2", "r3"]


def test_a_run_that_fails_mid_import_leaves_nothing_behind(empty_home, tmp_path, monkeypatch, capsys):
    from mlflow import MlflowClient

    bundle = _write(tmp_path / "runs.jsonl.gz", [_record("r1"), _record("r2")])
    real = MlflowClient.log_artifact

    def full_disk(self, run_id, local_path, artifact_path=None):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(MlflowClient, "log_artifact", full_disk)
    assert run_cli("import", str(bundle)) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "run r1: import failed, nothing kept" in err[0] and "No space left" in err[0]
    assert _runs(empty_home) == []
    from harness.tracking.store import Tracker

    deleted = Tracker(empty_home).client.search_runs([Tracker(empty_home).experiment_id], run_view_type=3)
    assert deleted == []  # not even a deleted run in the database
    monkeypatch.setattr(MlflowClient, "log_artifact", real)
    assert run_cli("import", str(bundle)) == 0  # the next good import counts every run
    assert "imported 2 run(s), 0 already in this store" in capsys.readouterr().out
    runs = _runs(empty_home)
    assert len(runs) == 2 and all(r.info.status == "FINISHED" for r in runs)
