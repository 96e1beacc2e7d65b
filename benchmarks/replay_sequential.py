"""The sequential comparison on real episodes: the study's stored per-episode records (a store that
imported docs/runs), each row against the preset's supervised row, replayed pair by pair in the
order a sequential evaluation would run them (seed by seed, initial state by initial state, every
task in turn). For each comparison: the fixed-N verdict (the paired bootstrap 95% interval of the
report over all pairs: above 0, below 0, or containing it), the sequential verdict at the same alpha
and cap, and the pairs it used.

Run: HARNESS_HOME=<store> .venv/bin/python benchmarks/replay_sequential.py [--preset many-model]
     [--suites dmc-reacher] [--backbones openvla] [--seeds 3] [--set suite.shift=warm]
"""

from __future__ import annotations

import argparse


def ordered_pairs(mine: dict[tuple, float], base: dict[tuple, float]) -> list[tuple[bool, bool]]:
    """(baseline success, row success) on every shared (column, seed, task, init) key, in evaluation
    order: seed, then initial state, then task."""
    keys = sorted(set(mine) & set(base), key=lambda k: (k[1], k[3], k[2], k[0]))
    return [(bool(base[k]), bool(mine[k])) for k in keys]


def replay(cells, profile: str, extra: dict[str, str], alpha: float = 0.05) -> list[dict]:
    from harness.api.paths import data_dir
    from harness.evaluation.sequential import PairedSequentialTest
    from harness.evaluation.stats import paired_difference
    from harness.results.report.collect import gather
    from harness.results.report.tables import SUP, build_table, episodes_by_key
    from harness.tracking.store import Tracker

    runs, _ = gather(cells, profile, extra, Tracker(data_dir()))
    table = build_table(runs)
    base = next((label for g, label in table.rows if g == SUP), None)
    if base is None:
        raise SystemExit("no supervised row among the finished runs")
    theirs = episodes_by_key([r for r in runs if r.spec.row == base])
    rows = []
    tests: dict[int, PairedSequentialTest] = {}
    for _, row in table.rows:
        if row == base:
            continue
        mine = episodes_by_key([r for r in runs if r.spec.row == row])
        pairs = ordered_pairs(mine, theirs)
        if not pairs:
            continue
        diff, n = paired_difference({k[1:]: v for k, v in mine.items()}, {k[1:]: v for k, v in theirs.items()})
        fixed = "B better" if diff.low > 0 else ("B worse" if diff.high < 0 else "undecided")
        test = tests.setdefault(len(pairs), PairedSequentialTest(alpha, n_max=len(pairs)))
        test.reset()
        v = test.run(pairs)
        rows.append(
            {
                "row": row,
                "baseline": base,
                "pairs": n,
                "difference": diff,
                "fixed": fixed,
                "sequential": v.decision,
                "used": v.pairs,
            }
        )
    return rows


if __name__ == "__main__":
    from harness.api.registry import load_plugins
    from harness.config import parse_set
    from harness.experiments.presets import Options, expand

    ap = argparse.ArgumentParser()
    ap.add_argument("--preset", default="many-model")
    ap.add_argument("--suites", default="dmc-reacher")
    ap.add_argument("--backbones", default="openvla")
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--profile", default="default")
    ap.add_argument("--set", action="append", default=[])
    ap.add_argument("--alpha", type=float, default=0.05)
    args = ap.parse_args()
    load_plugins()
    opts = Options(suites=tuple(args.suites.split(",")), backbones=tuple(args.backbones.split(",")), seeds=args.seeds)
    extra = parse_set(args.set)
    rows = replay(expand(args.preset, opts), args.profile, extra, args.alpha)
    print(
        "| row (B) vs baseline (A) | pairs | paired difference [95% CI] | fixed-N verdict | sequential | pairs used |"
    )
    print("|---|---|---|---|---|---|")
    for r in rows:
        d = r["difference"]
        print(
            f"| {r['row']} vs {r['baseline']} | {r['pairs']} | {100 * d.mean:+.1f} [{100 * d.low:+.1f}, {100 * d.high:+.1f}] "
            f"| {r['fixed']} | {r['sequential']} | {r['used']} |"
        )
    same = sum(r["fixed"] == r["sequential"] for r in rows)
    used, total = sum(r["used"] for r in rows), sum(r["pairs"] for r in rows)
    print(
        f"\n{same}/{len(rows)} verdicts agree; {used}/{total} pairs used ({100 * (1 - used / max(total, 1)):.0f}% saved)"
    )
