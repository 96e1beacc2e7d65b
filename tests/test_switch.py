"""The numerics check of a switch (issue 37): rows without and with it, their intervals, the paired
difference, and the verdict on hand-made runs; the script on an empty store."""

import subprocess
import sys
from pathlib import Path

from harness.experiments.presets import CellSpec
from harness.results.report import CellRun
from harness.results.switch import compare_rows

ROOT = Path(__file__).resolve().parents[1]


def _run(ratio, seed, success_of, tag=""):
    spec = CellSpec("supervised", "openvla", "dmc-reacher", label_ratio=ratio, seed=seed, row=f"{ratio:.0%} labels")
    eps = [
        {"task": t, "init_index": i, "seed": 0, "success": float(success_of(seed, t, i))}
        for t in ("a", "b")
        for i in range(40)
    ]
    return CellRun(spec, f"{tag}{ratio}{seed}", f"h{tag}{ratio}{seed}", {}, {}, {}, eps)


def test_same_results_are_within_and_a_shift_is_outside():
    without = [_run(0.1, s, lambda s, t, i: i < 10 + s) for s in range(3)]  # 25, 27.5, 30 %
    same = [_run(0.1, s, lambda s, t, i: i < 10 + s, "x") for s in range(3)]
    (row,) = compare_rows(without, same)
    assert row.verdict == "within" and row.seeds == (3, 3) and row.pairs == 240
    assert row.diff.mean == 0 and abs(row.with_.mean - row.without.mean) < 1e-12

    better = [_run(0.1, s, lambda s, t, i: i < 30 + s, "y") for s in range(3)]  # 75-80 %: far outside
    (row,) = compare_rows(without, better)
    assert row.verdict == "outside" and row.diff.low > 0.4

    # a row that only one side has is missing, never within
    full = [_run(1.0, s, lambda s, t, i: i < 35) for s in range(3)]
    rows = compare_rows(without + full, same)
    assert [r.verdict for r in rows] == ["within", "missing"] and rows[1].seeds == (3, 0)
    # rows named up front come first, finished or not
    rows = compare_rows(without, same, ["zero-shot / dmc-reacher"])
    assert [(r.row, r.verdict) for r in rows] == [
        ("zero-shot / dmc-reacher", "missing"),
        ("10% labels / dmc-reacher", "within"),
    ]


def test_script_on_an_empty_store_lists_missing_rows(empty_home):
    out = subprocess.run(
        [sys.executable, str(ROOT / "scripts/compare_switch.py"), "--preset", "headroom", "--suites", "dmc-reacher"]
        + ["--seeds", "1", "--switch", "train.optimizer_impl=fused"],
        capture_output=True,
        text=True,
        check=True,
    )
    assert out.stdout.count("missing") == 3, out.stdout
