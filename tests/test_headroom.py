"""The headroom verdict: paired differences on the same seeds and initial states, the four rules,
and headroom.csv with its exact columns at the top of the report."""

import csv

import pytest
from test_report import _fake_runs

from harness.api.registry import load_plugins
from harness.experiments.headroom import COLUMNS, headroom_table, judge
from harness.experiments.presets import Options, expand
from harness.results.report import CellRun

load_plugins()


def _run(method, ratio, seed, success_of):
    from harness.experiments.presets import CellSpec

    spec = CellSpec(method, "openvla", "dmc-reacher", label_ratio=ratio, seed=seed)
    eps = [
        {"task": t, "init_index": i, "seed": 0, "success": float(success_of(seed, t, i))}
        for t in ("a", "b")
        for i in range(20)
    ]
    return CellRun(spec, f"{method}{ratio}{seed}", "h", {}, {}, {}, eps)


def test_paired_differences_and_verdict():
    zero = [_run("zero-shot", 0.1, 0, lambda s, t, i: i < 2)]  # 10%
    low = [_run("supervised", 0.1, s, lambda s, t, i: i < 8 + s) for s in range(3)]  # 40, 45, 50
    full = [_run("supervised", 1.0, s, lambda s, t, i: i < 16) for s in range(3)]  # 80
    h = judge("dmc-reacher", zero, low, full)
    assert h.zero_shot == pytest.approx(10.0) and h.sup_low == pytest.approx(45.0) and h.sup_full == pytest.approx(80.0)
    assert h.full_minus_low == pytest.approx(35.0) and 0 < h.full_minus_low_ci_low < 35.0
    assert h.low_minus_zero == pytest.approx(35.0) and h.low_minus_zero_ci_low >= 0  # no pair is negative
    assert h.verdict == "yes" and h.row()[0] == "dmc-reacher" and h.row()[-2] == "yes"
    assert h.row()[1] == "cold" and h.row()[-1] == h.regime == "mid"  # 10% zero-shot: neither cold nor 0.4x full

    # a pretrained policy that already solves the suite: no headroom, and the note says why
    zero_high = [_run("zero-shot", 0.1, 0, lambda s, t, i: i < 14)]  # 70%
    h = judge("dmc-reacher", zero_high, low, full)
    assert (
        h.verdict == "no"
        and any("zero_shot" in r for r in h.reasons)
        and any("few labels hurt" in r for r in h.reasons)
    )
    # labels that stop helping: full - low below 15 points
    h = judge("dmc-reacher", zero, low, [_run("supervised", 1.0, s, lambda s, t, i: i < 10) for s in range(3)])
    assert h.verdict == "no" and any("full_minus_low" in r for r in h.reasons)
    # a missing role is never a yes
    h = judge("dmc-reacher", zero, low, [])
    assert h.verdict == "no" and h.sup_full is None and h.row()[4] == "" and h.regime == ""


@pytest.mark.slow
def test_headroom_preset_and_report_write_headroom_csv(empty_home, tmp_path):
    from harness.results.report import write_report

    sel = Options(suites=("dmc-reacher", "dmc-point-mass"), seeds=3)
    cells = expand("headroom", sel)
    roles = {(c.method, c.label_ratio) for c in cells}
    assert roles == {("zero-shot", 0.1), ("supervised", 0.1), ("supervised", 1.0)}
    n_shifts = len({(c.suite, dict(c.sets).get("suite.shift", "cold")) for c in cells})
    assert sum(c.method == "zero-shot" for c in cells) == n_shifts and len(cells) == n_shifts * (1 + 3 + 3)
    assert len({c.resolve("default").config_hash() for c in cells}) == len(cells)

    def rate(cell):
        if cell.method == "zero-shot":
            return 0.125
        return (0.375 if cell.label_ratio < 1 else 0.75) if cell.suite == "dmc-reacher" else 0.5

    _fake_runs(tmp_path, cells, rate_of=rate)
    out = tmp_path / "report"
    files = write_report("headroom", cells, "smoke", {}, out, empty_home)
    assert out / "headroom.csv" in files
    rows = list(csv.reader(open(out / "headroom.csv")))
    assert tuple(rows[0]) == COLUMNS
    by = {r[0]: dict(zip(COLUMNS, r)) for r in rows[1:]}
    assert by["dmc-reacher"]["zero_shot"] == "12.5" and by["dmc-reacher"]["sup_full"] == "75.0"
    assert by["dmc-reacher"]["full_minus_low"] == "37.5" and by["dmc-reacher"]["verdict"] == "yes"
    assert by["dmc-point-mass"]["full_minus_low"] == "0.0" and by["dmc-point-mass"]["verdict"] == "no"
    md = (out / "report.md").read_text()
    assert md.index("## Headroom") < md.index("| Method |")  # the verdict comes first
    assert "| dmc-reacher | cold | 12.5 | 37.5 | 75.0 | 37.5 |" in md
    assert "id='summary-headroom'" in (out / "report.html").read_text()


def test_headroom_table_orders_suites_as_run():
    runs = [_run("zero-shot", 0.1, 0, lambda s, t, i: False)]
    assert [h.suite for h in headroom_table(runs)] == ["dmc-reacher"]


def test_a_chain_suite_is_judged_on_the_share_of_its_chain_completed():
    """calvin-style is scored by sub-tasks completed: a whole chain of five is rare, so its headroom is
    judged on completed / 5 (the average length over the chain), not on whole-chain success."""
    from harness.experiments.headroom import chain_length
    from harness.experiments.presets import CellSpec

    assert chain_length("calvin-style") == 5 and chain_length("libero-long") == 0 and chain_length("dmc-reacher") == 0

    def run(method, ratio, seed, completed_of):
        spec = CellSpec(method, "openvla", "calvin-style", label_ratio=ratio, seed=seed)
        eps = [
            {
                "task": t,
                "init_index": i,
                "seed": 0,
                "success": float(completed_of(i) == 5),
                "completed": completed_of(i),
            }
            for t in ("chain-0", "chain-1")
            for i in range(10)
        ]
        return CellRun(spec, f"{method}{ratio}{seed}", "h", {}, {}, {}, eps)

    zero = [run("zero-shot", 0.1, 0, lambda i: 0)]
    low = [run("supervised", 0.1, 0, lambda i: 1 if i < 5 else 0)]  # average length 0.5 -> 10% of the chain
    full = [run("supervised", 1.0, 0, lambda i: 3 if i < 5 else 4)]  # average length 3.5 -> 70%, no chain of 5
    h = judge("calvin-style", zero, low, full)
    assert h.zero_shot == pytest.approx(0.0) and h.sup_low == pytest.approx(10.0) and h.sup_full == pytest.approx(70.0)
    assert h.full_minus_low == pytest.approx(60.0) and h.low_minus_zero == pytest.approx(10.0)
    assert h.verdict == "yes", h.reasons  # on whole-chain success every row would be 0: no headroom to see


def _with_shift(runs, shift):
    for r in runs:
        r.params["suite.shift"] = shift
    return runs


def test_regime_rules_on_hand_made_records():
    """warm: zero-shot >= 0.4 x full, few labels help (CI low > 0), all labels help more (>= 10, CI low > 0);
    cold: zero-shot <= 5; mid otherwise."""
    from harness.experiments.headroom import regime

    def cells(z, lo, fu):  # success probabilities per episode index out of 20
        return (
            [_run("zero-shot", 0.1, 0, lambda s, t, i: i < z)],
            [_run("supervised", 0.1, s, lambda s, t, i: i < lo) for s in range(3)],
            [_run("supervised", 1.0, s, lambda s, t, i: i < fu) for s in range(3)],
        )

    # the paper's shape (70 / 80 / 90): warm, though its zero-shot is too close to full for a verdict yes
    h = judge("dmc-reacher", *cells(14, 16, 18), shift="warm")
    assert h.regime == "warm" and h.verdict == "no" and h.row()[1] == "warm"
    # warm with a verdict yes: 40 / 55 / 75
    assert judge("dmc-reacher", *cells(8, 11, 15)).regime == "warm"
    assert judge("dmc-reacher", *cells(8, 11, 15)).verdict == "yes"
    assert judge("dmc-reacher", *cells(0, 5, 15)).regime == "cold"  # 0% zero-shot
    assert judge("dmc-reacher", *cells(1, 5, 15)).regime == "cold"  # 5%: still cold
    assert judge("dmc-reacher", *cells(4, 8, 18)).regime == "mid"  # 20% < 0.4 x 90
    assert judge("dmc-reacher", *cells(10, 10, 18)).regime == "mid"  # few labels add nothing
    assert judge("dmc-reacher", *cells(10, 15, 16)).regime == "mid"  # all labels add 5 < 10
    assert regime(None, 50.0, 20.0, 5.0, 5.0) == "" and regime(3.0, None, None, None, None) == "cold"
    assert regime(40.0, 80.0, 10.0, 0.1, 0.1) == "warm" and regime(40.0, 80.0, 10.0, 0.0, 0.1) == "mid"
    assert regime(40.0, 100.0, 30.0, 1.0, 1.0) == "warm" and regime(39.9, 100.0, 30.0, 1.0, 1.0) == "mid"


def test_each_shift_of_a_suite_is_its_own_row():
    cold = [_run("zero-shot", 0.1, 0, lambda s, t, i: False)]
    warm = _with_shift([_run("zero-shot", 0.1, 0, lambda s, t, i: i < 10)], "warm")
    rows = headroom_table([*cold, *warm])
    assert [(h.suite, h.shift) for h in rows] == [("dmc-reacher", "cold"), ("dmc-reacher", "warm")]
    assert rows[0].zero_shot == 0.0 and rows[1].zero_shot == pytest.approx(50.0)
